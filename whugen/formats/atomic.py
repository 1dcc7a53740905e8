"""Atomic, durable file writes, per-task records of what was written, and one writer per folder.

* Every file is written under a temporary name, flushed to the disk (``fsync``) and renamed into place,
  so a reader, a re-run after ``kill -9`` or a machine that lost power sees either the complete file or no
  file at all under its final name, never a renamed but empty one. Inside a task (:func:`recording`) the
  temporaries stay until the task ends; then all of them are flushed at once (one ``syncfs``), renamed,
  and the folders fsync'ed, before the step notes the task as done.
  Temporary names start with '.' and contain '.tmp-', so they are easy to find and sweep.
* While a task runs inside :func:`recording`, every atomic write is noted as (absolute path, size,
  SHA-256) in that task's own list. The list lives in a :mod:`contextvars` variable, so tasks running at the
  same time in threads of one process (a Dask worker with ``--nthreads 2``) keep their records apart;
  threads a task starts itself inherit its list through :func:`copy_task_context`.
* :class:`FolderLock` is an advisory lock (``fcntl``) on ``FOLDER/.whugen.lock`` that a step holds while it
  writes into the folder: a second run gets one line naming the holder's pid; the lock of a process that
  died is released by the kernel and simply taken over.
"""
from __future__ import annotations

import contextlib
import contextvars
import fcntl
import hashlib
import os
import socket
import sys
import threading
from pathlib import Path

from .. import WhugenError
from ..buffers import libc_function

TMP_MARK = ".tmp-"
LOCK_NAME = ".whugen.lock"

#: the running task's record: a list of (path, size, sha256) and the set of folders it renamed into
_RECORD: contextvars.ContextVar = contextvars.ContextVar("whugen_task_record", default=None)


def _load_syncfs():
    import ctypes
    fn = libc_function("syncfs")
    if fn is not None:
        fn.argtypes = [ctypes.c_int]
    return fn


_SYNCFS = _load_syncfs()


def sync_files(paths) -> None:
    """Every file of ``paths`` on the disk: one ``syncfs`` per file system they lie on (Linux), else an
    ``fdatasync`` of each. A task's hundreds of tiles cost one journal commit instead of one each."""
    paths = list(paths)
    one_per_fs = {}
    for p in paths:
        one_per_fs.setdefault(os.stat(p).st_dev, p)
    if _SYNCFS is not None and all(_syncfs(p) for p in one_per_fs.values()):
        return
    for p in paths:                 # no syncfs here: file by file
        fd = os.open(p, os.O_RDONLY)
        try:
            os.fdatasync(fd)
        finally:
            os.close(fd)


def _syncfs(path) -> bool:
    fd = os.open(path, os.O_RDONLY)
    try:
        return _SYNCFS(fd) == 0
    finally:
        os.close(fd)


def _remove_quietly(paths) -> None:
    for p in paths:
        try:
            os.unlink(p)
        except OSError:
            pass


class TaskRecord:
    """What one task wrote: files (absolute path, size, SHA-256 hex) and the folders to fsync.

    Inside a task a write leaves its temporary in place; :meth:`finish` makes all of them durable at once
    (:func:`sync_files`), then renames them to their final names and fsyncs the folders. A task that fails
    or is killed leaves no file of its own under a final name (its temporaries are removed, or swept by the
    next run), and the step re-runs it whole."""

    def __init__(self):
        self.files: list[tuple[str, int, str]] = []
        self.dirs: set[str] = set()
        self._lock = threading.Lock()
        self._pending: list[tuple[str, str]] = []

    def add(self, path: str, size: int, sha: str):
        with self._lock:
            self.files.append((path, size, sha))
            self.dirs.add(os.path.dirname(path))

    def pend(self, tmp: str, path: str):
        """A temporary, written and closed, to be synced and renamed to ``path`` when the task ends."""
        with self._lock:
            self._pending.append((tmp, path))

    def finish(self, ok: bool = True):
        """The task's temporaries to the disk, then to their final names, and the folders fsync'ed; when the
        task did not end well (``ok`` false), its temporaries removed instead."""
        with self._lock:
            pending, self._pending = self._pending, []
        if not ok:
            _remove_quietly(tmp for tmp, _ in pending)
            return
        try:
            sync_files(tmp for tmp, _ in pending)
            for tmp, path in pending:
                try:
                    os.replace(tmp, path)
                except OSError as e:
                    _cleanup(tmp, path, e)      # raises, naming the file
        except BaseException:
            _remove_quietly(tmp for tmp, _ in pending)     # those not yet renamed
            raise
        for d in sorted(self.dirs):
            fsync_dir(d)


@contextlib.contextmanager
def recording():
    """Note every atomic write made inside the block (in this context) in a fresh :class:`TaskRecord`;
    on leaving, fsync the folders the files were renamed into."""
    rec = TaskRecord()
    token = _RECORD.set(rec)
    ok = False
    try:
        yield rec
        ok = True
    finally:
        _RECORD.reset(token)
        rec.finish(ok)


def copy_task_context() -> contextvars.Context:
    """The current context, for running helper threads of a task (``ctx.run(fn, ...)``): their writes are
    recorded with the task's."""
    return contextvars.copy_context()


def temp_name(path) -> str:
    """A temporary name beside ``path`` (same folder, so the rename is atomic): '.NAME.tmp-PID-RANDOM'."""
    d, b = os.path.split(os.fspath(path))
    return os.path.join(d, f".{b}{TMP_MARK}{os.getpid()}-{os.urandom(4).hex()}")


def fsync_dir(folder) -> None:
    try:
        fd = os.open(folder, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError:
        pass            # some file systems cannot fsync a folder; the file itself is on disk
    finally:
        os.close(fd)


def _cleanup(tmp: str, path, e: BaseException):
    try:
        os.unlink(tmp)
    except FileNotFoundError:
        pass
    if isinstance(e, OSError) and e.errno is not None:
        raise OSError(e.errno, e.strerror, str(path)) from None     # name the file, not its temporary
    raise e


def atomic_write_bytes(path, data) -> Path:
    """Write ``data`` (bytes, or a list of bytes-like pieces written one after the other) to ``path``
    atomically and durably: a temporary file in the same folder, fdatasync, os.replace, and the folder
    fsync'ed. Inside a recording task the temporary is synced and renamed when the task ends, with all the
    task's others (:meth:`TaskRecord.finish`); elsewhere at once."""
    spath = os.fspath(path)
    tmp = temp_name(spath)
    rec = _RECORD.get()
    pieces = data if isinstance(data, (list, tuple)) else (data,)
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        try:
            for piece in pieces:
                view = memoryview(piece).cast("B")
                while view:
                    view = view[os.write(fd, view):]
            if rec is None:
                os.fdatasync(fd)
        finally:
            os.close(fd)
        if rec is None:
            os.replace(tmp, spath)
    except BaseException as e:
        _cleanup(tmp, spath, e)
    if rec is not None:
        h = hashlib.sha256()
        for piece in pieces:
            h.update(piece)
        rec.add(os.path.abspath(spath), sum(memoryview(p).nbytes for p in pieces), h.hexdigest())
        rec.pend(tmp, spath)
    else:
        fsync_dir(os.path.dirname(spath) or ".")
    return Path(spath)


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


def sweep_dead_temporaries_of(path) -> int:
    """Remove the temporary files of ``path`` (``.NAME.tmp-PID-...``) whose writing process is gone (a
    killed run of a step that writes one big file); returns the count."""
    path = Path(path)
    n = 0
    for p in path.parent.glob(f".{path.name}{TMP_MARK}*"):
        try:
            pid = int(p.name[len(path.name) + 1 + len(TMP_MARK):].split("-")[0])
        except ValueError:
            continue
        try:
            os.kill(pid, 0)
            continue                # its writer is alive
        except ProcessLookupError:
            pass
        except PermissionError:
            continue
        p.unlink(missing_ok=True)
        n += 1
    return n


def ensure_writable_dir(path) -> Path:
    """Create ``path`` (and parents) and prove a file can be written there, else a one-line WhugenError."""
    path = Path(path)
    try:
        path.mkdir(parents=True, exist_ok=True)
        probe = temp_name(path / "write-test")      # not a recorded write: inside a task it would be deferred
        with open(probe, "wb") as f:
            f.write(b"ok")
        os.unlink(probe)
    except OSError as e:
        raise WhugenError(f"{path}: cannot write output: {e.strerror or e}") from None
    return path


def same_or_nested(a, b) -> bool:
    """Whether folders ``a`` and ``b`` are the same or one lies inside the other (resolved paths)."""
    ra, rb = Path(a).resolve(), Path(b).resolve()
    return ra == rb or ra in rb.parents or rb in ra.parents


# ------------------------------------------------------------------------------------------ the lock
_HELD: dict[str, "FolderLock"] = {}
_HELD_LOCK = threading.Lock()


class FolderLock:
    """An exclusive advisory lock on a folder for one step (``with FolderLock(out, "render"):``).

    POSIX record locks (``fcntl.lockf``) work across processes and, on NFSv4, across machines; within one
    process a registry refuses a second holder too. The lock file stays in the folder (removing it would
    let two runs lock two different files); manifests do not list it.
    """

    def __init__(self, folder, step: str):
        self.folder = Path(folder)
        self.step = step
        self.path = self.folder / LOCK_NAME
        self._fd = None

    def _holder(self) -> str:
        try:
            text = self.path.read_text().strip()
        except OSError:
            return "another process"
        return text or "another process"

    def acquire(self) -> "FolderLock":
        key = str(self.folder.resolve())
        with _HELD_LOCK:
            if key in _HELD:
                raise WhugenError(f"{self.folder}: already being written by this process "
                                  f"({_HELD[key].step}); one writer per folder")
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            except OSError as e:
                raise WhugenError(f"{self.folder}: cannot write output: {e.strerror or e}") from None
            try:
                fcntl.lockf(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except OSError:
                os.close(fd)
                raise WhugenError(f"{self.folder}: another whugen run is writing here ({self._holder()}); "
                                  "wait for it to finish or use another output folder") from None
            # ours now (a dead holder's lock was released by the kernel): say who holds it
            info = (f"pid {os.getpid()} on {socket.gethostname()}, {self.step}: "
                    + " ".join(os.path.basename(a) if i == 0 else a for i, a in enumerate(sys.argv))[:200])
            os.ftruncate(fd, 0)
            os.pwrite(fd, (info + "\n").encode(), 0)
            self._fd = fd
            _HELD[key] = self
        return self

    def release(self) -> None:
        if self._fd is None:
            return
        with _HELD_LOCK:
            _HELD.pop(str(self.folder.resolve()), None)
            try:
                os.ftruncate(self._fd, 0)
                fcntl.lockf(self._fd, fcntl.LOCK_UN)
            finally:
                os.close(self._fd)
                self._fd = None

    def __enter__(self):
        return self.acquire()

    def __exit__(self, *exc):
        self.release()
        return False


def read_text(path, what: str) -> str:
    """A text file's contents (UTF-8), or a one-line error naming the file: one that cannot be read, or
    whose bytes are not UTF-8 text (a binary file given where a text file belongs)."""
    path = Path(path)
    try:
        return path.read_text(encoding="utf-8")
    except OSError as e:
        raise WhugenError(f"{path}: cannot read the {what}: {e.strerror or e}") from None
    except UnicodeDecodeError as e:
        raise WhugenError(f"{path}: not a {what}: byte 0x{e.object[e.start]:02x} at offset {e.start} is not "
                          "UTF-8 text") from None


#: what each kind of output folder is called, and the record that says a folder holds one (the first found
#: wins: an import writes scene.json too, a WHU-OMVS crop a crop.json with its layout)
FOLDER_KINDS = {
    "import": ("import.json", "scene imported by `whugen scene import`"),
    "render": ("render.json", "full-size set (`whugen render`)"),
    "crop": ("crop.json", "multi-view set (`whugen crop`)"),
    "omvs": ("crop.json", "WHU-OMVS set (`whugen crop --layout omvs`)"),
    "stereo": ("stereo.json", "stereo set (`whugen stereo`)"),
    "sample": ("sample.json", "point set (`whugen sample`)"),
    "fuse": ("fuse.json", "fused DSM (`whugen fuse`)"),
    "run": ("run_summary.json", "recipe run (`whugen run`)"),
    "scene": ("scene.json", "built-in town (`whugen scene synth`)"),
}


def folder_kind(path) -> str | None:
    """The kind of output a folder holds (a key of :data:`FOLDER_KINDS`), from its record; None for a folder
    whugen has not written into."""
    import json
    path = Path(path)
    for kind, (record, _) in FOLDER_KINDS.items():
        p = path / record
        if kind == "omvs" or not p.is_file():
            continue
        if kind == "crop":
            try:
                layout = json.loads(p.read_text()).get("layout", "whu")
            except (OSError, ValueError, AttributeError):
                layout = "whu"
            return "omvs" if str(layout).startswith("omvs") else "crop"
        return kind
    return None


def check_folder_kind(out: Path, kind: str, overwrite: bool = False) -> str | None:
    """The kind ``out`` holds (None: nothing of whugen's, or no folder), refused in one line where it is
    another than ``kind`` and not ``overwrite``; reads only (a step says it before it estimates or writes)."""
    have = folder_kind(out) if Path(out).is_dir() else None
    if have is not None and have != kind and not overwrite:
        raise WhugenError(f"{out}: holds a {FOLDER_KINDS[have][1]} ({FOLDER_KINDS[have][0]}), not a "
                          f"{FOLDER_KINDS[kind][1].split(' (')[0]}; choose another folder, or --overwrite to replace "
                          "what it holds")
    return have


def claim_folder(out: Path, kind: str, overwrite: bool = False) -> None:
    """Refuse, in one line, a folder that holds another kind of output than ``kind``; with ``overwrite`` empty
    it instead (what it holds is replaced, as ``--overwrite`` says): two kinds of output in one folder would
    mix their files and records, and `whugen check` would check whichever wrote last."""
    have = check_folder_kind(out, kind, overwrite)
    if have is None or have == kind:
        return
    empty_folder(out)


def empty_folder(out: Path) -> None:
    """Remove everything in ``out`` but its lock (held by the caller)."""
    import shutil
    for entry in sorted(Path(out).iterdir()):
        if entry.name == LOCK_NAME:
            continue
        if entry.is_dir() and not entry.is_symlink():
            shutil.rmtree(entry)
        else:
            entry.unlink()


@contextlib.contextmanager
def step_folder(path, step: str, kind: str | None = None, overwrite: bool = False):
    """Create ``path``, prove it writable and hold its lock for the block: ``with step_folder(out, "crop") as out:``.
    With ``kind``, the folder must hold nothing or that kind of output (:func:`claim_folder`)."""
    out = ensure_writable_dir(path)
    with FolderLock(out, step):
        if kind is not None:
            claim_folder(out, kind, overwrite)
        yield out
