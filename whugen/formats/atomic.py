"""Atomic file writes: every file is written under a temporary name and renamed into place.

A reader (or a re-run after ``kill -9``) therefore sees either the complete file or no file at all under
its final name. Temporary names start with '.' and contain '.tmp-', so they are easy to find and sweep.
"""
from __future__ import annotations

import hashlib
import os
import uuid
from pathlib import Path

TMP_MARK = ".tmp-"

#: while a task runs under :func:`whugen.parallel.run_tasks`, every atomic write is noted here as
#: (absolute path, size, SHA-256 hex) so the step's manifest gets the hashes without reading files back
_RECORDS: list | None = None


def start_recording() -> None:
    global _RECORDS
    _RECORDS = []


def stop_recording() -> list:
    global _RECORDS
    rec, _RECORDS = _RECORDS or [], None
    return rec


def temp_name(path: Path) -> Path:
    path = Path(path)
    return path.with_name(f".{path.name}{TMP_MARK}{os.getpid()}-{uuid.uuid4().hex[:8]}")


def atomic_write_bytes(path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (temporary file in the same folder, then os.replace)."""
    path = Path(path)
    tmp = temp_name(path)
    try:
        with open(tmp, "wb") as fh:
            fh.write(data)
        os.replace(tmp, path)
        if _RECORDS is not None:
            _RECORDS.append((str(path.absolute()), len(data), hashlib.sha256(data).hexdigest()))
    except BaseException as e:
        try:
            tmp.unlink()
        except FileNotFoundError:
            pass
        if isinstance(e, OSError) and e.errno is not None:
            raise OSError(e.errno, e.strerror, str(path)) from None     # name the file, not its temporary
        raise
    return path


def atomic_write_text(path, text: str) -> Path:
    return atomic_write_bytes(path, text.encode("utf-8"))


def sweep_temporaries(folder) -> int:
    """Remove temporary files left by an interrupted run anywhere under ``folder``; returns the count."""
    n = 0
    folder = Path(folder)
    if not folder.exists():
        return 0
    for p in folder.rglob(f".*{TMP_MARK}*"):
        if p.is_file():
            p.unlink()
            n += 1
    return n
