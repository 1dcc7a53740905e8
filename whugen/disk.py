"""The disk a run writes to: what a step will write, what the file system has free, and a full disk as the
end of a run rather than a task's failure.

* :func:`free_bytes` is the space an unprivileged writer has on the file system that holds a path (or the
  nearest folder above it that exists);
* :class:`Estimate` is what a step (or a whole recipe) will write, step by step: it is printed before any
  work with the free space, and :meth:`Estimate.check_fits` refuses in one line a run that cannot fit
  (``force`` starts it anyway);
* :func:`disk_full` tells a full disk (``ENOSPC``, a quota's ``EDQUOT``, a file system gone read-only's
  ``EROFS``, a file-size limit's ``EFBIG``) from other errors: :func:`whugen.parallel.run_tasks` stops the
  run at the first one and raises :class:`DiskFull`, which says what was written, about how much more is
  needed and that a re-run resumes;
* :class:`Space` is a running step's side of it: as its first tasks land, the bytes they wrote refine the
  estimate, and a run that will not fit is stopped then (not when the disk is full).
"""
from __future__ import annotations

import errno
import os
from dataclasses import dataclass, field
from pathlib import Path

from . import WhugenError

#: the errors that mean the disk (or the quota, or the file-size limit) has no room for what is written
DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT, errno.EROFS, errno.EFBIG})

#: an estimate is refused when it needs more than the free space less this share (file-system overhead,
#: the journal, the temporaries of the tasks in flight)
HEADROOM = 0.02

#: tasks that must land before their bytes replace the estimate of a running step
REFINE_AFTER = 2


def human_bytes(n: float) -> str:
    """1234567 -> '1.2 MB' (decimal units, as df -H and file managers show them)."""
    n = float(n)
    for unit in ("B", "kB", "MB", "GB", "TB", "PB"):
        if abs(n) < 1000 or unit == "PB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    return f"{n:.1f} PB"  # pragma: no cover


def free_bytes(path) -> int:
    """Bytes an unprivileged writer may still write on the file system of ``path`` (the nearest existing
    folder above it when it does not exist yet)."""
    p = Path(os.path.abspath(path))
    while not p.exists() and p != p.parent:
        p = p.parent
    st = os.statvfs(p)
    return int(st.f_bavail) * int(st.f_frsize)


def folder_bytes(path) -> int:
    """The bytes of every file under ``path`` (0 when it does not exist)."""
    total = 0
    for root, _dirs, files in os.walk(path):
        for f in files:
            try:
                total += os.lstat(os.path.join(root, f)).st_size
            except OSError:
                pass
    return total


def disk_full(e: BaseException | None) -> OSError | None:
    """The OSError in ``e`` or its causes that says the disk is full (see :data:`DISK_FULL_ERRNOS`)."""
    seen = set()
    while e is not None and id(e) not in seen:
        seen.add(id(e))
        if isinstance(e, OSError) and e.errno in DISK_FULL_ERRNOS:
            return e
        e = e.__cause__ or e.__context__
    return None


class DiskFull(WhugenError):
    """The disk filled during a step: the run stopped there (nothing half-written; a re-run resumes)."""

    def __init__(self, desc: str, unit: str, done: int, total: int, err: OSError, out=None,
                 per_task_bytes: float | None = None):
        self.done, self.total, self.err = done, total, err
        where = f" ({err.filename})" if getattr(err, "filename", None) else ""
        written = folder_bytes(out) if out is not None else None
        left = max(0, total - done)
        more = per_task_bytes * left if per_task_bytes else None
        parts = [f"{desc}: the disk is full ({err.strerror or os.strerror(err.errno)}{where}); "
                 f"stopped after {done} of {total} {unit}s"]
        if written is not None:
            parts.append(f"{human_bytes(written)} written to {out}")
        if more is not None:
            parts.append(f"about {human_bytes(more)} more needed for the other {left}")
        super().__init__("; ".join(parts) + ": make room (or choose another folder) and re-run to resume")


@dataclass
class Estimate:
    """What a run will write, step by step (bytes), and how each figure was made."""

    #: step -> bytes it will still write
    steps: dict[str, float] = field(default_factory=dict)
    #: step -> how the figure was made ("measured on 3 frames of the set", "a probe of the middle frame")
    basis: dict[str, str] = field(default_factory=dict)

    def add(self, step: str, nbytes: float, basis: str = "") -> "Estimate":
        self.steps[step] = self.steps.get(step, 0.0) + float(nbytes)
        if basis:
            self.basis[step] = basis
        return self

    @property
    def total(self) -> float:
        return float(sum(self.steps.values()))

    def lines(self) -> list[str]:
        """One line per step and one for the total."""
        out = [f"  {s:10s} {human_bytes(b):>10s}" + (f"   ({self.basis[s]})" if s in self.basis else "")
               for s, b in self.steps.items()]
        if len(self.steps) > 1:
            out.append(f"  {'total':10s} {human_bytes(self.total):>10s}")
        return out

    def summary(self, out) -> str:
        """'about 2.4 GB to write into OUT, 40.2 GB free there'."""
        return f"about {human_bytes(self.total)} to write into {out}, {human_bytes(free_bytes(out))} free there"

    def check_fits(self, out, force: bool = False, what: str = "this run") -> None:
        """Refuse (one line) a run whose estimate exceeds the free space of ``out``'s file system."""
        free = free_bytes(out)
        if force or self.total <= free * (1.0 - HEADROOM):
            return
        biggest = max(self.steps, key=self.steps.get)
        raise WhugenError(f"{out}: {what} needs about {human_bytes(self.total)} "
                          + (f"({', '.join(f'{s} {human_bytes(b)}' for s, b in self.steps.items())}) "
                             if len(self.steps) > 1 else "")
                          + f"and its file system has {human_bytes(free)} free; make room, choose another folder"
                          + (", keep less" if biggest != "render" and len(self.steps) > 1 else "")
                          + " or --force to start anyway")


@dataclass
class Space:
    """A running step's disk: the folder it writes, the estimate it started with, ``force``."""

    out: Path
    per_task_bytes: float | None = None
    force: bool = False

    def refined(self, desc: str, unit: str, done: int, left: int, done_bytes: float) -> None:
        """After ``done`` tasks that wrote ``done_bytes``: stop a run whose other ``left`` tasks will not fit."""
        if done < REFINE_AFTER or done_bytes <= 0:
            return
        self.per_task_bytes = done_bytes / done
        if self.force or left <= 0:
            return
        need = self.per_task_bytes * left
        free = free_bytes(self.out)
        if need > free * (1.0 - HEADROOM):
            raise WhugenError(f"{desc}: the first {done} {unit}s wrote {human_bytes(self.per_task_bytes)} each: "
                              f"the other {left} need about {human_bytes(need)}, {self.out} has "
                              f"{human_bytes(free)} free; stopped with the {done} kept (a re-run resumes): make "
                              "room, choose another folder or --force to go on anyway")
