"""`whugen stereo`: epipolar pairs of adjacent images in a strip -> disparity maps and the stereo set.

```
OUT/full/<left>-<right>.png          full-size disparity of the left image, 16-bit round(d * 64), 0 = none
OUT/train|test/<unit>/Left/<RRRCCC>.png  Right/<RRRCCC>.png  Disparity/<RRRCCC>.png  shifts.txt
OUT/train_list.txt  test_list.txt    /train/<unit>/Left/<t>.png,/train/<unit>/Right/<t>.png,/train/...
OUT/train_files.txt test_files.txt   train/<unit>/Left/<t>.png train/<unit>/Right/<t>.png train/...
OUT/reports/pairs/<unit>.json        per-pair report (written last: a pair with a report is complete)
OUT/reports/disparity/<unit>.json    each tile's window and shift; reports/frames/<frame>.json
OUT/train|test/<unit>/Semantic|Instances|Normals/<RRRCCC>.*   the left tile's layers (when rendered)
OUT/train|test/<unit>/Occlusion/<RRRCCC>.png        255 where the right tile sees the left pixel (visibility)
OUT/train|test/<unit>/RightDisparity/<RRRCCC>.png   the right tile's disparity, stored as Disparity/ is
```
OUT/rectified/<left>-<right>.json   a rectified pair's rotations and intrinsics (whugen.rectify)
```
Left is image n, right image n + 1 of the same strip (the unit is named after the left image). The nadir,
unrotated images of one strip are epipolar: d = u_left - u_right = f * B / depth. A tile's right window
is its left window moved left by a whole number of pixels s, chosen per tile so every valid disparity
lands in (0, 256); the tile stores round((d - s) * 256) (0 = invalid) and ``shifts.txt`` lists each
tile's s. Disparities are given for every left pixel with a depth (also where the right view is
occluded); pixels whose d - s would leave (0, 256) are set invalid and counted.

Pairs that are not epipolar (turned, crabbed or perturbed images, given cameras) and, with ``pairs:
overlap``, every pair of images that see enough of one another are rectified (:mod:`whugen.rectify`): both
images are resampled bicubically into the common rectified frame, disparity comes from the left image's
float depth (DepthsFloat/, nearest pixel), the unit is named ``<left>-<right>`` and its tiles are those
whose windows lie wholly inside both resampled images. Rectified units carry Left, Right and Disparity
(no layers). Pairs that overlap less than ``min_overlap`` are listed in stereo_report.json, not written.
Where the full-size set has float depths, epipolar pairs take their disparity from them as well.
"""
from __future__ import annotations

import json
import math
import os
from dataclasses import asdict, dataclass
from pathlib import Path

import numba as nb
import numpy as np

from .. import WhugenError
from .. import rectify as rect
from ..buffers import FrameBuffers
from ..formats.atomic import atomic_write_bytes, atomic_write_text, same_or_nested, step_folder, sweep_temporaries
from ..depthgeom import visible_mask
from ..formats.exr import write_exr
from ..formats.images import (DEPTH_SCALE, depth_u16_to_m, encode_x64_png, write_grey8_png, write_rgb16_png,
                              write_rgb_png, write_u16_png)
from ..render.layers import layer_folders
from ..manifest import StepRecord, kept_report, read_json_record, step_meta
from ..formats.png import default_threads
from ..flight import MAX_SIDE_PX
from ..parallel import ExecutorConfig, run_tasks, thread_map
from ..settings import Flag, Int, Num, OneOf, Split, check_fields, setting, split_against
from ..dataset.fullset import FullSet
from ..dataset.streamed import cut_space, source_record

#: arrays kept from one pair (or frame) to the next, per thread
_KEPT = FrameBuffers()

DISP_FULL_SCALE = 64.0
assert DISP_FULL_SCALE == DEPTH_SCALE     # the full maps are stored as the depth PNGs are
DISP_TILE_SCALE = 256.0
DISP_TILE_MAX = 65535 / DISP_TILE_SCALE
PAIR_MODES = ("strip", "overlap")


@dataclass
class StereoConfig:
    tile_w: int = setting(768, Int(1, MAX_SIDE_PX), "the tile width")
    tile_h: int = setting(384, Int(1, MAX_SIDE_PX), "the tile height")
    stride_x: int | None = setting(None, Int(1, MAX_SIDE_PX, none=True))
    stride_y: int | None = setting(None, Int(1, MAX_SIDE_PX, none=True))
    #: keep (d - s) at least this far from 0 and from 256 (pixels)
    margin_px: float = setting(1.0, Num(0, 64, hi_open=True, unit="px"), "the margin")
    split: dict | None = setting(None, Split(), "--split")
    full_maps: bool = setting(True, Flag(), "full maps")
    #: "strip": adjacent images of each strip; "overlap": every pair that overlaps by min_overlap or more
    pairs: str = setting("strip", OneOf(*PAIR_MODES), "the pair selection")
    #: the least share of the left image the right one must see (on the ground plane) for a pair
    min_overlap: float = setting(0.3, Num(0, 1, lo_open=True), "the least overlap")

    def validate(self):
        check_fields(self)


def epipolar_baseline(left, right) -> float:
    """The baseline B (m) of an epipolar pair: same rotation, f, principal point, height, and y; right
    displaced along the camera x axis. Raises WhugenError otherwise."""
    if not (np.allclose(left.Rwc, right.Rwc, atol=1e-9) and left.f_px == right.f_px
            and left.x0_px == right.x0_px and left.y0_px == right.y0_px):
        raise WhugenError(f"{left.name} and {right.name} are not an epipolar pair (rotation or intrinsics differ)")
    b_cam = left.Rwc.T @ (right.C_world - left.C_world)
    if abs(b_cam[1]) > 1e-6 or abs(b_cam[2]) > 1e-6 or b_cam[0] <= 0:
        raise WhugenError(f"{left.name} -> {right.name}: the baseline is not along the image rows "
                          f"(camera-frame baseline {b_cam.round(6).tolist()} m)")
    return float(b_cam[0])


def disparity_from_depth(depth_m: np.ndarray, f_px: float, baseline_m: float) -> np.ndarray:
    """d = f * B / depth (pixels, float32), 0 where the depth is 0."""
    d = np.zeros(depth_m.shape, np.float32)
    ok = depth_m > 0
    d[ok] = (f_px * baseline_m / depth_m[ok].astype(np.float64)).astype(np.float32)
    return d


def find_pairs(fs: FullSet) -> list[tuple[str, str]]:
    strips = fs.by_strip()
    return [(strips[s][i], strips[s][i + 1]) for s in sorted(strips) for i in sorted(strips[s]) if i + 1 in strips[s]]


def is_epipolar(left, right) -> bool:
    try:
        epipolar_baseline(left, right)
    except WhugenError:
        return False
    return True


def overlapping_pairs(fs: FullSet) -> list[tuple[str, str]]:
    """Every pair (a, b), a before b, whose ground footprints can overlap (centres closer than the sum of the
    footprints' radii)."""
    g = fs.ground_z_m
    cams = [fs.camera(n) for n in fs.names]
    feet = [c.footprint(g) for c in cams]
    mid = np.array([f.mean(axis=0) for f in feet])
    rad = np.array([np.linalg.norm(f - m, axis=1).max() for f, m in zip(feet, mid)])
    out = []
    for i in range(len(cams)):
        d = np.linalg.norm(mid[i + 1:] - mid[i], axis=1)
        out += [(fs.names[i], fs.names[i + 1 + k]) for k in np.nonzero(d < rad[i] + rad[i + 1:])[0]]
    return out


def plan_units(fs: FullSet, cfg: StereoConfig) -> tuple[list[dict], list[dict]]:
    """The units to make (dicts: unit, left, right, kind "epipolar" or "rectified") and the pairs left out
    for too little overlap (left, right, overlap)."""
    units, small = [], []
    cand = find_pairs(fs) if cfg.pairs == "strip" else overlapping_pairs(fs)
    for a, b in cand:
        A, B = fs.camera(a), fs.camera(b)
        if cfg.pairs == "strip" and is_epipolar(A, B):
            units.append({"unit": a, "left": a, "right": b, "kind": "epipolar"})
            continue
        ov = rect.overlap_share(A, B, fs.ground_z_m)
        if ov < cfg.min_overlap:
            if ov > 0 or cfg.pairs == "strip":
                small.append({"left": a, "right": b, "overlap": round(ov, 4)})
            continue
        r = rect.rectify(A, B)
        units.append({"unit": f"{r.left.name}-{r.right.name}", "left": r.left.name, "right": r.right.name,
                      "kind": "rectified"})
    return units, small


#: bytes of a pair's reports and lists, beside its tiles (measured on the demo's pairs)
PAIR_BYTES = 40_000


def estimate_stereo(fs, cfg: StereoConfig, bpp: dict[str, float]) -> tuple[float, str]:
    """(bytes, basis) the stereo set of ``fs`` (a FullSet, or a :class:`whugen.flight.PlannedSet`) will take:
    each pair's tile grid right of its disparity at the set's ground height, two RGB tiles and a disparity
    tile each at ``bpp``'s rates (:func:`whugen.disk.tile_bytes_per_px`), and the full disparity maps."""
    if not fs.names:
        return 0.0, "no frames"
    units, _small = plan_units(fs, cfg)
    tiles = 0
    full = 0
    sx, sy = cfg.stride_x or cfg.tile_w, cfg.stride_y or cfg.tile_h
    for u in units:
        L, R = fs.camera(u["left"]), fs.camera(u["right"])
        depth = float(L.C_world[2] - fs.ground_z_m)
        dmax = L.f_px * float(np.linalg.norm(np.asarray(R.C_world) - np.asarray(L.C_world))) / max(depth, 1e-6)
        x0 = max(0, int(math.ceil(dmax - cfg.margin_px)))
        tiles += len(_span(x0, L.width, cfg.tile_w, sx)) * len(_span(0, L.height, cfg.tile_h, sy))
        full += L.width * L.height if cfg.full_maps else 0
    px = cfg.tile_w * cfg.tile_h
    total = tiles * px * (2 * bpp["tile_image"] + bpp["tile_disparity"]) + full * bpp["depth"] \
        + PAIR_BYTES * len(units)
    return total, f"{len(units)} pairs, {tiles} tiles"


# A stereo set is made in three rounds of journalled tasks (as crop's):
#   pair L    the left image's depth -> its full disparity map, the disparity tiles, shifts.txt
#             -> reports/disparity/L.json (each tile's window and shift)
#   frame F   frame F's RGB read once: its Left tiles (of the pair it starts) and its Right tiles (of the
#             pair it ends) -> reports/frames/F.json
#   report L  reports/pairs/L.json, written last: a pair with a report is complete
def _init(root, cfg_dict, out, splits, planned=False):
    return {"fs": FullSet.open(root, verify=False, planned=planned), "cfg": StereoConfig(**cfg_dict),
            "out": Path(out), "splits": splits}


def _disparity_from_u16(dep, f_px, baseline_m, out):
    """:func:`disparity_from_depth` of a depth PNG's values (depth = u / 64, :func:`depth_u16_to_m`) into
    ``out``; returns (smallest, largest) disparity above 0 as :func:`_valid_range` does. The 65,536
    possible values are computed once, then looked up."""
    lut = disparity_from_depth(depth_u16_to_m(np.arange(65536, dtype=np.uint16)), f_px, baseline_m)
    lo, hi = _lookup_range(dep, lut, out)
    return float(lo), float(hi)


@nb.njit(cache=True, nogil=True, inline="always")
def _widen(a, b, d):
    """(a, b), the smallest and largest value above 0 so far, widened by ``d``."""
    if d > 0:
        if d < a:
            a = d
        if d > b:
            b = d
    return a, b


@nb.njit(cache=True, nogil=True, parallel=True)
def _lookup_range(dep, lut, out):
    """out = lut[dep]; its :func:`_valid_range`, taken in the same pass."""
    lo = np.empty(dep.shape[0], np.float32)
    hi = np.empty(dep.shape[0], np.float32)
    for i in nb.prange(dep.shape[0]):
        a, b = np.float32(np.inf), np.float32(0.0)
        for j in range(dep.shape[1]):
            d = lut[dep[i, j]]
            out[i, j] = d
            a, b = _widen(a, b, d)
        lo[i], hi[i] = a, b
    return lo.min(), hi.max()


@nb.njit(cache=True, nogil=True, parallel=True)
def _valid_range(disp):
    """(smallest, largest) disparity above 0, or (inf, 0) when none is."""
    lo = np.empty(disp.shape[0], np.float32)
    hi = np.empty(disp.shape[0], np.float32)
    for i in nb.prange(disp.shape[0]):
        a, b = np.float32(np.inf), np.float32(0.0)
        for j in range(disp.shape[1]):
            a, b = _widen(a, b, disp[i, j])
        lo[i], hi[i] = a, b
    return lo.min(), hi.max()


@nb.njit(cache=True, nogil=True)
def _tile_min(disp, x, y, w, h):
    """The smallest valid (> 0) disparity of a window, or 0 if none is valid."""
    mn = np.float32(np.inf)
    for i in range(y, y + h):
        for j in range(x, x + w):
            d = disp[i, j]
            if d > 0 and d < mn:
                mn = d
    return mn if mn < np.inf else np.float32(0.0)


@nb.njit(cache=True, nogil=True)
def _tile_stored(disp, x, y, w, h, s, hi32, out):
    """A tile's stored disparity round((d - s) * 256), 0 where d is invalid or d - s leaves (0, hi32);
    returns how many valid pixels were dropped so. float32 arithmetic as numpy does it on the float32 map."""
    dropped = 0
    s32 = np.float32(s)
    for i in range(h):
        for j in range(w):
            d = disp[y + i, x + j]
            if d > 0:
                rel = np.float32(d - s32)
                if rel <= 0 or rel >= hi32:
                    dropped += 1
                    out[i, j] = 0
                else:
                    out[i, j] = np.uint16(np.rint(np.float64(rel) * 256.0))
            else:
                out[i, j] = 0
    return dropped


@nb.njit(cache=True, nogil=True, parallel=True)
def _tile_mins(disp, xs, ys, w, h):
    """:func:`_tile_min` of the windows at (xs[k], ys[k]), in parallel."""
    out = np.empty(xs.shape[0], np.float32)
    for k in nb.prange(xs.shape[0]):
        out[k] = _tile_min(disp, xs[k], ys[k], w, h)
    return out


def _span(lo: int, hi: int, size: int, step: int) -> list[int]:
    """Starts of the windows of ``size`` every ``step`` that fit in [lo, hi), the run centred in it."""
    if hi - lo < size:
        return []
    n = (hi - lo - size) // step + 1
    first = lo + (hi - lo - size - (n - 1) * step) // 2
    return [first + k * step for k in range(n)]


def _tile_jobs(disp, W, H, cfg, inside=None, dmax: float | None = None,
               box: tuple[int, int, int, int] | None = None) -> list[tuple[str, int, int, int]]:
    """(tile name, shift s, x, y) of every tile with a valid disparity whose right window (moved left by s)
    stays in the image, and with ``inside(x, y, s)`` (the rectified pairs' coverage) true. The tiles are laid
    on a grid inside the pair's valid overlap: ``box`` (x0, y0, x1, y1; default the image) and, with the
    pair's largest disparity ``dmax``, right of where a right window moved left by it would leave the right
    image; the grid is centred in that area, so a narrow overlap still holds the tiles that fit it."""
    sx, sy = cfg.stride_x or cfg.tile_w, cfg.stride_y or cfg.tile_h
    x0, y0, x1, y1 = box if box is not None else (0, 0, W, H)
    if dmax is not None and dmax > 0:
        x0 = max(x0, int(math.ceil(dmax - cfg.margin_px)))
    cols = _span(x0, x1, cfg.tile_w, sx)
    rows = _span(y0, y1, cfg.tile_h, sy)
    grid = [(r, c) for r in range(len(rows)) for c in range(len(cols))]
    if not grid:
        return []
    mins = _tile_mins(disp, np.array([cols[c] for _, c in grid], np.int64), np.array([rows[r] for r, _ in grid], np.int64),
                      cfg.tile_w, cfg.tile_h)
    jobs = []
    for (r, c), mn in zip(grid, mins.tolist()):
        x, y = cols[c], rows[r]
        if mn == 0.0:
            continue
        s = int(math.floor(mn - cfg.margin_px))
        if x - s < 0 or x - s + cfg.tile_w > W:
            continue     # the right window would leave the right image
        if inside is not None and not inside(x, y, s):
            continue
        jobs.append((f"{r:03d}{c:03d}", s, x, y))
    return jobs


def _full_map(out, unit_l, unit_r, disp, dmax, cfg):
    if cfg.full_maps:
        if dmax * DISP_FULL_SCALE > 65535:
            raise WhugenError(f"{unit_l}: disparity {dmax:.1f} px does not fit the x64 16-bit map")
        # round(d * 64) quantised band by band inside the encoder: no uint16 copy of the map
        path = out / "full" / f"{unit_l}-{unit_r}.png"
        atomic_write_bytes(path, encode_x64_png(disp, str(path), joined=False)[0])


def _disparity_report(out, unit, left_n, right_n, split, B, jobs, dropped, disp, valid_range=None, **extra) -> dict:
    atomic_write_text(out / split / unit / "shifts.txt",
                      "# tile shift_px left_x left_y (right window x = left_x - shift_px; "
                      "full disparity = stored / 256 + shift_px)\n"
                      + "".join(f"{n} {s} {x} {y}\n" for n, s, x, y in jobs))
    lo, hi = valid_range or _valid_range(np.ascontiguousarray(disp, np.float32))
    rep = {"unit": unit, "left": left_n, "right": right_n, "split": split, "baseline_m": B,
           "tiles": [list(j) for j in jobs], "dropped_pixels": dropped,
           "disparity_px": [float(lo), float(hi)] if hi > 0 else None, **extra}
    atomic_write_text(out / "reports" / "disparity" / f"{unit}.json", json.dumps(rep) + "\n")
    return rep


def _pair_task(ctx, pair):
    fs, cfg, out = ctx["fs"], ctx["cfg"], ctx["out"]
    left_n, right_n = pair
    L, R = fs.camera(left_n), fs.camera(right_n)
    B = epipolar_baseline(L, R)
    shape = (L.height, L.width)
    if fs.has_float_depth:          # the render's float depth, where the set keeps it
        disp = disparity_from_depth(fs.depth_float(left_n), L.f_px, B)
        valid = _valid_range(disp)
    else:                           # into arrays kept from pair to pair (fresh ones fault in page by page)
        dep = fs.depth_u16(left_n, out=_KEPT.get("depth", shape, np.uint16))
        disp = _KEPT.get("disparity", shape, np.float32)
        valid = _disparity_from_u16(dep, L.f_px, B, disp)
    dmax = float(valid[1])
    split = ctx["splits"][left_n]
    base = out / split / left_n
    for sub in ("Left", "Right", "Disparity"):
        (base / sub).mkdir(parents=True, exist_ok=True)
    _full_map(out, left_n, right_n, disp, dmax, cfg)
    W, H = L.width, L.height
    hi32 = np.float32(DISP_TILE_MAX - cfg.margin_px)
    jobs = _tile_jobs(disp, W, H, cfg, dmax=dmax)

    layers = fs.layers
    if "visibility" in layers:      # the right view's disparity and the left pixels the right view sees
        rdep = fs.depth_u16(right_n, out=_KEPT.get("right-depth", shape, np.uint16))
        rdisp = _KEPT.get("right-disparity", shape, np.float32)
        _disparity_from_u16(rdep, L.f_px, B, rdisp)
        ldep = fs.depth_u16(left_n) if fs.has_float_depth else dep
        tol = 2 * fs.camfile(left_n).depth_interval_m
        for sub in ("Occlusion", "RightDisparity"):
            (base / sub).mkdir(parents=True, exist_ok=True)

    def tile(job):
        name, s, x, y = job
        stored = np.empty((cfg.tile_h, cfg.tile_w), np.uint16)
        dropped = _tile_stored(disp, x, y, cfg.tile_w, cfg.tile_h, s, hi32, stored)
        write_u16_png(base / "Disparity" / f"{name}.png", stored, threads=1, strategy="fast")
        if "visibility" in layers:
            rstored = np.empty((cfg.tile_h, cfg.tile_w), np.uint16)
            _tile_stored(rdisp, x - s, y, cfg.tile_w, cfg.tile_h, s, hi32, rstored)
            write_u16_png(base / "RightDisparity" / f"{name}.png", rstored, threads=1, strategy="fast")
            seen = visible_mask(L.crop(x, y, cfg.tile_w, cfg.tile_h), ldep[y:y + cfg.tile_h, x:x + cfg.tile_w],
                                R.crop(x - s, y, cfg.tile_w, cfg.tile_h), rdep[y:y + cfg.tile_h, x - s:x - s + cfg.tile_w],
                                tol)
            write_grey8_png(base / "Occlusion" / f"{name}.png", np.where(seen, 255, 0).astype(np.uint8), threads=1)
        return dropped

    dropped = sum(thread_map(tile, jobs, default_threads()))
    return _disparity_report(out, left_n, left_n, right_n, split, B, jobs, dropped, disp, valid)


def _rect_task(ctx, job):
    """A rectified pair, whole: both images resampled into the common frame, the left image's float depth
    turned into the rectified disparity, the tiles cut, the rectification written, the report last."""
    fs, cfg, out = ctx["fs"], ctx["cfg"], ctx["out"]
    unit, split = job["unit"], ctx["splits"][job["unit"]]
    rc = rect.rectify(fs.camera(job["left"]), fs.camera(job["right"]))
    L, R = rc.left, rc.right
    base = out / split / unit
    for sub in ("Left", "Right", "Disparity"):
        (base / sub).mkdir(parents=True, exist_ok=True)
    grid = rect.maps(L, rc.rect_left)
    disp = rect.disparity(fs.depth_float(L.name), L, rc.rect_left, rc.baseline_m, grid)
    cov_l = rect.coverage(grid[0], grid[1], L)
    disp[~cov_l] = 0.0
    img_l = rect.resample_rgb(fs.image(L.name), grid)
    del grid
    grid = rect.maps(R, rc.rect_right)
    cov_r = rect.coverage(grid[0], grid[1], R)
    img_r = rect.resample_rgb(fs.image(R.name), grid)
    del grid
    W, H = rc.rect_left.width, rc.rect_left.height
    tw, th = cfg.tile_w, cfg.tile_h
    valid = _valid_range(disp)
    ys, xs = np.nonzero(cov_l.any(axis=1))[0], np.nonzero(cov_l.any(axis=0))[0]
    box = (int(xs[0]), int(ys[0]), int(xs[-1]) + 1, int(ys[-1]) + 1) if len(xs) and len(ys) else (0, 0, 0, 0)
    jobs = _tile_jobs(disp, W, H, cfg, lambda x, y, s: bool(cov_l[y:y + th, x:x + tw].all()
                                                              and cov_r[y:y + th, x - s:x - s + tw].all()),
                      dmax=float(valid[1]), box=box)
    _full_map(out, L.name, R.name, disp, float(valid[1]), cfg)
    hi32 = np.float32(DISP_TILE_MAX - cfg.margin_px)

    def tile(j):
        name, s, x, y = j
        stored = np.empty((th, tw), np.uint16)
        dropped = _tile_stored(disp, x, y, tw, th, s, hi32, stored)
        write_u16_png(base / "Disparity" / f"{name}.png", stored, threads=1, strategy="fast")
        write_rgb_png(base / "Left" / f"{name}.png", img_l[y:y + th, x:x + tw], threads=1)
        write_rgb_png(base / "Right" / f"{name}.png", img_r[y:y + th, x - s:x - s + tw], threads=1)
        return dropped

    dropped = sum(thread_map(tile, jobs, default_threads()))
    atomic_write_text(out / "rectified" / f"{unit}.json", json.dumps(rc.to_dict(), indent=1) + "\n")
    rep = _disparity_report(out, unit, L.name, R.name, split, rc.baseline_m, jobs, dropped, disp, valid,
                            rectified=True)
    return _report_task(ctx, rep)


def _frame_task(ctx, job):
    """Frame F's RGB, read once: the Left tiles of the pair it starts, the Right tiles of the pair it ends."""
    fs, cfg, out = ctx["fs"], ctx["cfg"], ctx["out"]
    name = job["frame"]
    cuts = []           # (path, x, y)
    for role, rep in (("Left", job.get("as_left")), ("Right", job.get("as_right"))):
        if rep is None:
            continue
        base = out / rep["split"] / rep["unit"] / role
        for t, s, x, y in rep["tiles"]:
            cuts.append((os.fspath(base / f"{t}.png"), x if role == "Left" else x - s, y))
    lefts = []          # the left tiles' layers, cut with the same windows
    rep = job.get("as_left")
    if rep is not None:
        for sub in layer_folders(fs.layers):
            (out / rep["split"] / rep["unit"] / sub).mkdir(parents=True, exist_ok=True)
        lefts = [(t, x, y) for t, s, x, y in rep["tiles"]]
    if cuts:
        rows = (min(c[2] for c in cuts), max(c[2] for c in cuts) + cfg.tile_h)
        cols = (min(c[1] for c in cuts), max(c[1] for c in cuts) + cfg.tile_w)
        img = fs.image(name, rows, cols, out=_KEPT.window("image", (rows[1] - rows[0], cols[1] - cols[0], 3), np.uint8))
        lay = fs.layers if lefts else ()
        sem = fs.semantic(name, rows, cols) if "semantic" in lay else None
        ins = fs.instances(name, rows, cols) if "instance" in lay else None
        nrm = fs.normals(name, rows, cols) if "normals" in lay else None

        def cut(c):
            path, x, y = c
            win = (slice(y - rows[0], y - rows[0] + cfg.tile_h), slice(x - cols[0], x - cols[0] + cfg.tile_w))
            write_rgb_png(path, img[win], threads=1)
            if lay and path.endswith(".png") and os.sep + "Left" + os.sep in path:
                stem = path.replace(os.sep + "Left" + os.sep, os.sep + "{}" + os.sep)
                if sem is not None:
                    write_u16_png(stem.format("Semantic"), sem[win], threads=1, strategy="fast")
                if ins is not None:
                    write_rgb16_png(stem.format("Instances"), ins[win], threads=1)
                if nrm is not None:
                    write_exr(stem.format("Normals")[:-4] + ".exr", nrm[win], threads=1)

        thread_map(cut, cuts, default_threads())
    rep = {"frame": name, "tiles": len(cuts)}
    atomic_write_text(out / "reports" / "frames" / f"{name}.json", json.dumps(rep) + "\n")
    return rep


def _report_task(ctx, disp_rep):
    out = ctx["out"]
    rep = {k: disp_rep[k] for k in ("unit", "left", "right", "split", "baseline_m")}
    rep.update(tiles=len(disp_rep["tiles"]), tile_names=[t[0] for t in disp_rep["tiles"]],
               disparity_px=disp_rep["disparity_px"], dropped_pixels=disp_rep["dropped_pixels"])
    atomic_write_text(out / "reports" / "pairs" / f"{rep['unit']}.json", json.dumps(rep, indent=1) + "\n")
    return rep


def pair_split(fs: FullSet, left_n: str, cfg: StereoConfig) -> str:
    """train or test, by the region that the left image's nadir point falls in."""
    return fs.split_of(left_n, cfg.split)[1]


def stereo(fullsize, out, cfg: StereoConfig | None = None, *, jobs: int = 1, progress=None,
           overwrite: bool = False, executor: ExecutorConfig | None = None, provenance: dict | None = None,
           force: bool = False, partial: bool = False, trusted: bool = False) -> dict:
    """Make the stereo set at ``out`` from the full-size set at ``fullsize``; returns the totals.

    The folder remembers the settings and the full-size set it was made from (another is refused unless
    ``overwrite``); one run at a time may write into it. A set that cannot fit the free space
    (:func:`estimate_stereo`) is refused before any work unless ``force``.

    ``partial``: the full-size set is being rendered block by block, as :func:`whugen.steps.crop.crop`
    takes it: every task whose frames are there, the set finished once every pair is made; the totals say
    ``complete`` and which frames are still ``pending``. ``trusted``: the folder's journal was verified by
    an earlier block of the same run."""
    cfg = cfg or StereoConfig()
    cfg.validate()
    if same_or_nested(fullsize, out):
        raise WhugenError(f"{out}: the stereo set must not be the full-size set {fullsize} or lie inside it "
                          "(or hold it): choose another output folder")
    fs = FullSet.open(fullsize, planned=partial)
    split_against(cfg.split, [r["id"] for r in fs.regions])
    units, small = plan_units(fs, cfg)
    if not units:
        raise WhugenError(f"{fullsize}: no pair of images to make" + (
            f" ({len(small)} pairs overlap less than {cfg.min_overlap:g})" if small else
            ": no strip has two adjacent images"))
    if any(u["kind"] == "rectified" for u in units) and not fs.has_float_depth:
        raise WhugenError(f"{fullsize}: its pairs must be rectified, which needs the render's float depths "
                          "(DepthsFloat/): render it again with --float-depth")
    settings = settings_of(cfg)
    for k, default in (("pairs", "strip"), ("min_overlap", 0.3)):   # as folders made before they existed
        if settings[k] == default:
            settings.pop(k)
    splits = {u["unit"]: pair_split(fs, u["left"], cfg) for u in units}
    executor = executor or ExecutorConfig(jobs=jobs)
    space = cut_space("stereo", out, fs, cfg, estimate_stereo, executor, overwrite, force, partial)
    with step_folder(out, "stereo", "stereo", overwrite) as out:
        return _stereo_locked(fs, out, cfg, units, small, splits, settings, executor, overwrite, provenance,
                              progress, space, partial, trusted)


def _stereo_locked(fs, out, cfg, units, small, splits, settings, executor, overwrite, provenance, progress,
                   space=None, partial=False, trusted=False):
    sfile = out / "stereo.json"
    old = None if overwrite else read_json_record(sfile, "stereo")
    doc = source_record(fs, settings, old, "stereo", out, partial)
    sweep_temporaries(out)
    record = StepRecord(out, "stereo", step_meta(settings, fs.info.get("scene_meta", {}).get("seed"), provenance))
    if overwrite:
        record.reset()
    atomic_write_text(sfile, json.dumps(doc, indent=1) + "\n")
    for sub in ("pairs", "disparity", "frames"):
        (out / "reports" / sub).mkdir(parents=True, exist_ok=True)
    (out / "full").mkdir(exist_ok=True)
    rectified = [u for u in units if u["kind"] == "rectified"]
    if rectified:
        (out / "rectified").mkdir(exist_ok=True)
    pairs = [(u["left"], u["right"]) for u in units if u["kind"] == "epipolar"]
    # a streaming run's later blocks: the journal was verified (every file's size and SHA-256) at its
    # first, and has since grown only by this run's own tasks
    damaged = set() if overwrite or trusted else record.damaged()

    def kept(kind, key, name):
        return kept_report(out, kind, key, name, damaged, overwrite)

    common = dict(executor=executor, init=_init,
                  init_args=(str(fs.root), settings_of(cfg), str(out), splits, fs.planned),
                  progress=progress, record=record, space=space)
    left_of = {a: b for a, b in pairs}
    right_of = {b: a for a, b in pairs}
    disp = {a: kept("disparity", "pair", a) for a, _ in pairs}
    frames = {nm: kept("frames", "frame", nm) for nm in fs.names if nm in left_of or nm in right_of}
    reports = {u["unit"]: kept("pairs", "report", u["unit"]) for u in units}
    # a set being streamed: only what the frames on disk allow (a pair needs its left depth, and its right
    # one for the visibility layer; a frame both its pairs' disparities; a rectified pair both frames)
    there = {n for n in fs.names if fs.present(n)} if partial else set(fs.names)
    visible = "visibility" in fs.layers

    def can_pair(a, b):
        return a in there and (b in there or not visible)

    try:
        run_pairs = [(a, b) for a, b in pairs if disp[a] is None and can_pair(a, b)]
        for _, rep in run_tasks(_pair_task, run_pairs, desc="stereo: disparity", unit="pair",
                                key=lambda ab: f"pair {ab[0]}", **common):
            disp[rep["unit"]] = rep
        redone = {a for a, _ in run_pairs}
        run_frames = [nm for nm in frames if (frames[nm] is None or left_of.get(nm) and nm in redone
                                              or nm in right_of and right_of[nm] in redone)
                      and nm in there and (nm not in left_of or disp[nm] is not None)
                      and (nm not in right_of or disp[right_of[nm]] is not None)]
        need = [{"frame": nm, "as_left": disp[nm] if nm in left_of else None,
                 "as_right": disp[right_of[nm]] if nm in right_of else None} for nm in run_frames]
        for _, rep in run_tasks(_frame_task, need, desc="stereo: frames", unit="frame",
                                key=lambda j: f"frame {j['frame']}", **common):
            frames[rep["frame"]] = rep
        again = set(run_frames)
        need = [disp[a] for a, b in pairs if (reports[a] is None or a in redone or a in again or b in again)
                and disp[a] is not None and frames[a] is not None and frames[b] is not None]
        for _, rep in run_tasks(_report_task, need, desc="stereo: reports", unit="pair",
                                key=lambda r: f"report {r['unit']}", **common):
            reports[rep["unit"]] = rep
        run_rect = [u for u in rectified if reports[u["unit"]] is None and u["left"] in there
                    and u["right"] in there]
        for _, rep in run_tasks(_rect_task, run_rect, desc="stereo: rectified pairs", unit="pair",
                                key=lambda u: f"report {u['unit']}", **common):
            reports[rep["unit"]] = rep
        pending = {nm for nm in frames if frames[nm] is None}
        for a, b in pairs:
            if disp[a] is None:
                pending |= {a, b} if visible else {a}
        for u in rectified:
            if reports[u["unit"]] is None:
                pending |= {u["left"], u["right"]}
        if pending and not partial:
            raise WhugenError(f"{out}: {len(pending)} frames were left unpaired ({', '.join(sorted(pending)[:3])}): "
                              "a bug")
        if pending:                 # streaming, and frames still to come: the set is not finished yet
            record.log(f"{sum(r is not None for r in reports.values())} of {len(units)} pairs made; "
                       f"{len(pending)} frames still needed")
            return {"complete": False, "pending": pending, "pairs": len(units),
                    "made": len(run_pairs) + len(run_rect), "skipped": 0}
        if partial:                 # the last block: the record names every frame by content, as a full run's
            doc = source_record(fs, settings, read_json_record(sfile, "stereo"), "stereo", out, True)
            atomic_write_text(sfile, json.dumps(doc, indent=1) + "\n")
        totals = _stereo_lists(out, [u["unit"] for u in units], splits, reports, small)
        if totals["tiles"] == 0:
            raise WhugenError(f"{out}: none of the {len(units)} pairs gave a {cfg.tile_w} x {cfg.tile_h} tile whose "
                              "pixels both images see: try a smaller --tile-size, or a flight with more overlap")
        record.finalise()
    finally:
        record.close()
    totals.update(made=len(run_pairs) + len(run_rect), skipped=len(units) - len(run_pairs) - len(run_rect),
                  complete=True, pending=set())
    return totals


def settings_of(cfg: StereoConfig) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}


def _stereo_lists(out, units, splits, reports, small=()):
    """The list files and stereo_report.json: the same whether the step ran once or was resumed."""
    for split in sorted(set(splits.values())):
        comma, space = [], []
        for a in units:
            if splits[a] != split:
                continue
            for t in reports[a]["tile_names"]:
                p = [f"{split}/{a}/{sub}/{t}.png" for sub in ("Left", "Right", "Disparity")]
                comma.append(",".join("/" + q for q in p))
                space.append(" ".join(p))
        atomic_write_text(out / f"{split}_list.txt", "".join(ln + "\n" for ln in comma))
        atomic_write_text(out / f"{split}_files.txt", "".join(ln + "\n" for ln in space))
    totals = {"pairs": len(units), "tiles": sum(r["tiles"] for r in reports.values()),
              "dropped_pixels": sum(r["dropped_pixels"] for r in reports.values()),
              "per_pair": {a: {k: reports[a][k] for k in ("split", "tiles", "disparity_px", "dropped_pixels")}
                           for a in sorted(reports)}}
    if small:
        totals["too_little_overlap"] = list(small)
    empty = [a for a in sorted(reports) if reports[a]["tiles"] == 0]
    if empty:
        totals["pairs_without_tiles"] = empty
    atomic_write_text(out / "stereo_report.json", json.dumps(totals, indent=1) + "\n")
    return totals
