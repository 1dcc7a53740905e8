"""The WHU camera file: exactly ten lines (docs/format.md, "The camera file").

```
extrinsic
r11 r12 r13 Xs
r21 r22 r23 Ys
r31 r32 r33 Zs
0 0 0 1

f x0 y0

DEPTH_MIN DEPTH_MAX DEPTH_INTERVAL
IMAGE_INDEX XOFF YOFF ROW COL WIDTH HEIGHT
```
The matrix is camera-to-world [Rwc | C] in metres; f, x0, y0 are pixels (x0, y0 relative to the
image's or tile's top-left pixel); the depth line is metres. Floats are written as Python's shortest
round-trip representation, so a file read back gives bit-identical numbers.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numba as nb
import numpy as np

from .. import WhugenError
from ..camera import Camera
from .atomic import atomic_write_text, read_text


#: DEPTH_INTERVAL may be chosen in this range (metres)
INTERVAL_RANGE_M = (1e-4, 100.0)


@dataclass(frozen=True)
class CamFile:
    """A camera with the depth range and location line of its WHU camera file."""

    camera: Camera
    depth_min_m: float
    depth_max_m: float
    depth_interval_m: float = 0.1
    image_index: int = 0
    xoff_px: float = 0
    yoff_px: float = 0
    row: int = 0
    col: int = 0


def _num(x) -> str:
    """Shortest round-trip text of a number; integral values of int type stay integers."""
    if isinstance(x, (int, np.integer)):
        return str(int(x))
    x = float(x)
    if x == 0.0:
        return "0.0" if math.copysign(1.0, x) > 0 else "-0.0"
    return repr(x)


def format_camfile(cf: CamFile) -> str:
    cam = cf.camera
    T = cam.Twc
    lines = ["extrinsic"]
    for i in range(3):
        lines.append(" ".join(_num(T[i, j]) for j in range(4)))
    lines.append("0 0 0 1")
    lines.append("")
    lines.append(f"{_num(cam.f_px)} {_num(cam.x0_px)} {_num(cam.y0_px)}")
    lines.append("")
    lines.append(f"{_num(cf.depth_min_m)} {_num(cf.depth_max_m)} {_num(cf.depth_interval_m)}")
    xoff = int(cf.xoff_px) if float(cf.xoff_px).is_integer() else float(cf.xoff_px)
    yoff = int(cf.yoff_px) if float(cf.yoff_px).is_integer() else float(cf.yoff_px)
    lines.append(f"{int(cf.image_index)} {_num(xoff)} {_num(yoff)} {int(cf.row)} {int(cf.col)} "
                 f"{int(cam.width)} {int(cam.height)}")
    return "\n".join(lines) + "\n"


def write_camfile(path, cf: CamFile) -> Path:
    return atomic_write_text(path, format_camfile(cf))


def parse_camfile(text: str, source: str = "<camera file>", name: str = "") -> CamFile:
    lines = text.splitlines()
    while lines and lines[-1].strip() == "":
        lines.pop()

    def bad(msg):
        return WhugenError(f"{source}: {msg}")

    if len(lines) != 10:
        raise bad(f"expected 10 lines, found {len(lines)}")
    if lines[0].strip() != "extrinsic":
        raise bad("line 1 must be 'extrinsic'")
    try:
        T = np.array([[float(t) for t in lines[1 + i].split()] for i in range(4)])
    except ValueError as e:
        raise bad(f"extrinsic matrix: {e}") from None
    if T.shape != (4, 4):
        raise bad("extrinsic matrix must be 4 rows of 4 numbers")
    if not np.array_equal(T[3], [0, 0, 0, 1]):
        raise bad("extrinsic row 4 must be '0 0 0 1'")
    if lines[5].strip() or lines[7].strip():
        raise bad("lines 6 and 8 must be blank")
    intr = lines[6].split()
    rng = lines[8].split()
    loc = lines[9].split()
    if len(intr) != 3:
        raise bad("line 7 must be 'f x0 y0'")
    if len(rng) != 3:
        raise bad("line 9 must be 'DEPTH_MIN DEPTH_MAX DEPTH_INTERVAL'")
    if len(loc) != 7:
        raise bad("line 10 must be 'IMAGE_INDEX XOFF YOFF ROW COL WIDTH HEIGHT'")
    try:
        f, x0, y0 = (float(t) for t in intr)
        dmin, dmax, dint = (float(t) for t in rng)
        locf = [float(t) for t in loc]
    except ValueError as e:
        raise bad(str(e)) from None
    if not np.isfinite(T).all():
        raise bad("the extrinsic matrix holds a non-finite number (nan or inf)")
    for label, vals in (("line 7 'f x0 y0'", (f, x0, y0)), ("line 9 'DEPTH_MIN DEPTH_MAX DEPTH_INTERVAL'", (dmin, dmax, dint)),
                        ("line 10", locf)):
        if not all(math.isfinite(v) for v in vals):
            raise bad(f"{label} holds a non-finite number (nan or inf)")
    if not (0 <= dmin <= dmax and dint > 0):
        raise bad(f"the depth line needs 0 <= DEPTH_MIN <= DEPTH_MAX and DEPTH_INTERVAL > 0, got {dmin} {dmax} {dint}")
    if locf[5] < 1 or locf[6] < 1:
        raise bad(f"the image size on line 10 must be positive, got {loc[5]} x {loc[6]}")
    for k in (0, 3, 4, 5, 6):
        if not locf[k].is_integer():
            raise bad(f"line 10 token {k + 1} must be an integer, got {loc[k]!r}")
    try:
        cam = Camera(T[:3, :3], T[:3, 3], f, x0, y0, int(locf[5]), int(locf[6]), name)
    except ValueError as e:
        raise bad(str(e)) from None
    xoff = int(locf[1]) if locf[1].is_integer() else locf[1]
    yoff = int(locf[2]) if locf[2].is_integer() else locf[2]
    return CamFile(cam, dmin, dmax, dint, int(locf[0]), xoff, yoff, int(locf[3]), int(locf[4]))


def read_camfile(path) -> CamFile:
    path = Path(path)
    return parse_camfile(read_text(path, "camera file"), str(path), name=path.stem)


@nb.njit(cache=True)
def valid_min_max(d):
    """(min, max) of the finite depths > 0, or (-1, -1) if there are none; one pass, no copies."""
    lo = np.inf
    hi = -1.0
    for x in d.ravel():
        if x > 0 and x < np.inf:
            if x < lo:
                lo = x
            if x > hi:
                hi = x
    if hi < 0:
        return -1.0, -1.0
    return np.float64(lo), np.float64(hi)


def loader_window_m(depth_min_m: float, depth_max_m: float, interval_m: float) -> tuple[float, float]:
    """The ground truth the public loaders keep for a camera file's depth line: (lo, hi] with
    lo = DEPTH_MIN + interval and hi = DEPTH_MIN + (D - 2) * interval, D = round((max - min) / interval)."""
    D = int(round((depth_max_m - depth_min_m) / interval_m))
    return depth_min_m + interval_m, depth_min_m + (D - 2) * interval_m


@nb.njit(cache=True, nogil=True)
def _outside_count(d, lo, hi, scale):
    """(valid values, of them outside (lo, hi]) of a 2-D array; a value x counts as x * scale metres."""
    n = 0
    bad = 0
    for i in range(d.shape[0]):
        for j in range(d.shape[1]):
            x = np.float64(d[i, j]) * scale
            if x > 0 and x < np.inf:
                n += 1
                if x <= lo or x > hi:
                    bad += 1
    return n, bad


def outside_share(depth_m: np.ndarray, depth_min_m: float, depth_max_m: float, interval_m: float) -> float:
    """The share of the valid (> 0, finite) depths that the loaders would drop under this depth line:
    0 means the line brackets the ground truth. Used by `whugen check` and by crop's fixed ranges alike.
    ``depth_m`` is metres, or a depth PNG's uint16 values (judged as value / 64 m, exactly)."""
    d = np.asarray(depth_m)
    scale = 1.0 / 64.0 if d.dtype == np.uint16 else 1.0
    if d.dtype not in (np.float32, np.float64, np.uint16):
        d = d.astype(np.float64)
    if d.ndim != 2:
        d = d.reshape(1, -1)
    lo, hi = loader_window_m(depth_min_m, depth_max_m, interval_m)
    n, bad = _outside_count(d, lo, hi, scale)
    return bad / n if n else 0.0


@nb.njit(cache=True, nogil=True, inline="always")
def _window_min_max_count(d, y0, y1, x0, x1):
    """(min of the values > 0, max, how many are > 0) of d[y0:y1, x0:x1]; (0, 0, 0) if none is > 0."""
    lo = 65536
    hi = 0
    n = 0
    for i in range(y0, y1):
        for j in range(x0, x1):
            x = d[i, j]
            if x > 0:
                n += 1
                if x < lo:
                    lo = x
                if x > hi:
                    hi = x
    if hi == 0:
        return 0, 0, 0
    return lo, hi, n


@nb.njit(cache=True, nogil=True)
def u16_min_max_count(d):
    """(min of the values > 0, max, how many are > 0) of a 2-D uint16 array of any strides; (0, 0, 0) if
    none is > 0. One pass, no copy."""
    return _window_min_max_count(d, 0, d.shape[0], 0, d.shape[1])


@nb.njit(cache=True, nogil=True)
def u16_windows_min_max_count(d, x0s, y0s, w, h):
    """:func:`u16_min_max_count` of many w x h windows of one array at (x0s[k], y0s[k]): (k, 3) int64."""
    out = np.zeros((x0s.shape[0], 3), np.int64)
    for k in range(x0s.shape[0]):
        lo, hi, n = _window_min_max_count(d, y0s[k], y0s[k] + h, x0s[k], x0s[k] + w)
        out[k, 0] = lo
        out[k, 1] = hi
        out[k, 2] = n
    return out


def range_from_u16_min_max(lo_u: int, hi_u: int, interval_m: float = 0.1, margin_intervals: int = 2):
    """:func:`depth_range_m` of a depth PNG's values whose smallest valid value is lo_u and largest hi_u."""
    if hi_u == 0:
        return 0.0, 0.0
    return _bracket(lo_u / 64.0, hi_u / 64.0, interval_m, margin_intervals)


def _bracket(dmin, dmax, interval_m, margin_intervals):
    lo = math.floor(dmin / interval_m) - margin_intervals
    hi = math.ceil(dmax / interval_m) + margin_intervals + 1
    return round(max(lo, 0) * interval_m, 9), round(hi * interval_m, 9)


def stored_depth_range_m(depth_m: np.ndarray, interval_m: float = 0.1, margin_intervals: int = 2):
    """:func:`depth_range_m` of the values the depth PNG of ``depth_m`` (metres) stores, round(depth * 64) /
    64, without encoding it: rounding keeps the order, so the stored extremes are the rounded extremes. The
    full-size camera file's depth line is made from them, so its margin holds for what the loaders read."""
    dmin, dmax = valid_min_max(np.ascontiguousarray(depth_m))
    if dmax < 0:
        return 0.0, 0.0
    lo_u = max(1, int(np.rint(dmin * 64.0)))        # the PNG's smallest valid value is 1
    hi_u = min(65535, int(np.rint(dmax * 64.0)))
    if hi_u < lo_u:
        return 0.0, 0.0
    return range_from_u16_min_max(lo_u, hi_u, interval_m, margin_intervals)


def depth_range_m(depth_m: np.ndarray, interval_m: float = 0.1, margin_intervals: int = 2):
    """(DEPTH_MIN, DEPTH_MAX) that bracket every valid (> 0) depth with a margin of whole intervals.

    ``depth_m`` is a depth map in metres, or a depth PNG's uint16 values (round(depth * 64)), which give the
    same range as the metres they decode to (every u16 / 64 is exact in float32 and float64).

    Loaders keep ground truth in (min + interval, min + (D - 2) * interval]; the min side gets
    ``margin_intervals`` intervals below the floor of the smallest depth, the max side one more than that
    above the ceiling of the largest, so either plane-count convention (D or D + 1) keeps every pixel.
    Returns (0.0, 0.0) when nothing is valid.
    """
    if depth_m.dtype == np.uint16 and depth_m.ndim == 2:
        lo_u, hi_u, _ = u16_min_max_count(depth_m)
        return range_from_u16_min_max(lo_u, hi_u, interval_m, margin_intervals)
    dmin, dmax = valid_min_max(np.ascontiguousarray(depth_m))
    if dmax < 0:
        return 0.0, 0.0
    return _bracket(dmin, dmax, interval_m, margin_intervals)
