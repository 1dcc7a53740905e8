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


def _existing(path) -> Path:
    p = Path(os.path.abspath(path))
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def free_bytes(path) -> int:
    """Bytes an unprivileged writer may still write on the file system of ``path`` (the nearest existing
    folder above it when it does not exist yet)."""
    st = os.statvfs(_existing(path))
    return int(st.f_bavail) * int(st.f_frsize)


def check_writable(path) -> None:
    """A one-line error where ``path`` (or the folder it would be made in) cannot be written at all: a
    read-only file system, or no permission (no estimate of space means anything there)."""
    p = _existing(path)
    if not p.is_dir():
        raise WhugenError(f"{path}: cannot write output: {os.strerror(errno.ENOTDIR)} ({p} is a file)")
    if os.statvfs(p).f_flag & os.ST_RDONLY:
        raise WhugenError(f"{path}: cannot write output: {os.strerror(errno.EROFS)}")
    if not os.access(p, os.W_OK):
        raise WhugenError(f"{path}: cannot write output: {os.strerror(errno.EACCES)}")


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
    #: the bytes a pixel it was made from (whugen.steps.render.probe_bytes), for a step to reuse
    probe: dict | None = None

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

    def check_fits(self, out, force: bool = False, what: str = "this run", reclaim: float = 0) -> None:
        """Refuse (one line) a run whose estimate exceeds the free space of ``out``'s file system (and the
        ``reclaim`` bytes of the files it replaces)."""
        check_writable(out)
        free = free_bytes(out) + reclaim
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


#: the tiles' bytes per pixel of the built-in town at the paper's 0.1 m GSD, sunlit (what whugen's writers
#: gave on the demo flight, 2026-12-24): the estimate of a run whose scene is not built yet
TYPICAL_BYTES_PER_PX = {"image": 1.68, "depth": 0.14, "tile_image": 1.68, "tile_depth": 0.16,
                        "tile_disparity": 0.19}


#: the same for a rig's frames (float EXR depth, half-float normals), on an oblique5 flight of a small town
TYPICAL_RIG_BYTES_PER_PX = {"image": 1.37, "depth": 1.52, "layer_normals": 0.39}


def tile_bytes_per_px(rgb, depth_u16, f_px: float, base_m: float, tile_w: int, tile_h: int,
                      margin_px: float = 1.0) -> dict[str, float]:
    """Bytes per pixel of the tiles later steps cut from a frame, measured on a window of it (``rgb`` uint8
    (h, w, 3), ``depth_u16`` its depth PNG's values): "tile_image" and "tile_depth" as crop writes them,
    "tile_disparity" as stereo stores a strip pair's disparity (``base_m`` apart)."""
    import numpy as np

    from .formats.images import DEPTH_SCALE, encode_png, encode_rgb_png
    h, w = depth_u16.shape
    th, tw = min(tile_h, h), min(tile_w, w)
    wins = [(y, x) for y in range(0, h - th + 1, th) for x in range(0, w - tw + 1, tw)]
    out = {"tile_image": 0.0, "tile_depth": 0.0, "tile_disparity": 0.0}
    for y, x in wins:
        d = np.ascontiguousarray(depth_u16[y:y + th, x:x + tw])
        out["tile_image"] += _nbytes(encode_rgb_png(np.ascontiguousarray(rgb[y:y + th, x:x + tw]), threads=1))
        out["tile_depth"] += _nbytes(encode_png(d, threads=1, strategy="fast"))
        valid = d > 0
        disp = np.zeros(d.shape, np.float64)
        disp[valid] = f_px * base_m / (d[valid] / DEPTH_SCALE)
        s = np.floor(disp[valid].min() - margin_px) if valid.any() else 0.0
        stored = np.where(valid, np.clip(np.rint((disp - s) * 256.0), 1, 65535), 0).astype(np.uint16)
        out["tile_disparity"] += _nbytes(encode_png(stored, threads=1, strategy="fast"))
    n = max(1, len(wins)) * th * tw
    return {k: v / n for k, v in out.items()}


def _nbytes(data) -> int:
    if isinstance(data, (list, tuple)):
        return sum(memoryview(p).nbytes for p in data)
    return memoryview(data).nbytes


def set_bytes_per_px(fs, tile_w: int, tile_h: int) -> dict[str, float]:
    """:func:`tile_bytes_per_px` of a full-size set ``fs`` (a :class:`whugen.dataset.fullset.FullSet`),
    measured on a window of its middle frame, with "depth" the bytes per pixel of that frame's depth file
    (what a stereo pair's full disparity map takes)."""
    names = list(fs.names)
    mid = names[len(names) // 2]
    cam = fs.camera(mid)
    w, h = min(cam.width, 2 * tile_w), min(cam.height, 2 * tile_h)
    x, y = (cam.width - w) // 2, (cam.height - h) // 2
    rgb = fs.image(mid, (y, y + h), (x, x + w))
    dep = fs.depth_u16(mid, (y, y + h), (x, x + w))
    row, i = next((row, i) for row in fs.by_strip().values() for i, n in row.items() if n == mid)
    other = row.get(i + 1, row.get(i - 1))
    base = float(sum((a - b) ** 2 for a, b in zip(fs.camera(other).C_world, cam.C_world)) ** 0.5) if other else 0.0
    out = tile_bytes_per_px(rgb, dep, cam.f_px, base, tile_w, tile_h)
    try:
        out["depth"] = (Path(fs.root) / "Depths" / f"{mid}.png").stat().st_size / (cam.width * cam.height)
    except OSError:
        out["depth"] = out["tile_depth"]
    return out


def step_space(step: str, out, nbytes: float, basis: str, overwrite: bool, force: bool,
               kind: str | None = None) -> Space:
    """A step's estimate of ``nbytes`` for its whole output: what it still has to write (less what the
    folder already holds, on a resume; the files it replaces are room, with ``overwrite``) said, checked
    against the free space (refused in one line unless ``force``) and its :class:`Space` for the run."""
    import logging
    if kind is not None:            # a folder of another kind is refused before the estimate is said
        from .formats.atomic import check_folder_kind
        check_folder_kind(out, kind, overwrite)
    check_writable(out)
    have = folder_bytes(out) if Path(out).is_dir() else 0
    left = nbytes if overwrite else max(0.0, nbytes - have)
    est = Estimate().add(step, left, basis)
    logging.getLogger(f"whugen.{step}").info(f"{step}: {est.summary(out)}")
    est.check_fits(out, force, f"the {step} step", have if overwrite else 0)
    return Space(Path(out), None, force)
