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
Left is image n, right image n + 1 of the same strip (the unit is named after the left image). The nadir,
unrotated images of one strip are epipolar: d = u_left - u_right = f * B / depth. A tile's right window
is its left window moved left by a whole number of pixels s, chosen per tile so every valid disparity
lands in (0, 256); the tile stores round((d - s) * 256) (0 = invalid) and ``shifts.txt`` lists each
tile's s. Disparities are given for every left pixel with a depth (also where the right view is
occluded); pixels whose d - s would leave (0, 256) are set invalid and counted.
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
from ..formats.atomic import atomic_write_text, same_or_nested, step_folder, sweep_temporaries
from ..depthgeom import visible_mask
from ..formats.exr import write_exr
from ..formats.images import write_grey8_png, write_rgb16_png, write_rgb_png, write_u16_png
from ..render.layers import layer_folders
from ..manifest import StepRecord, kept_report, read_json_record, refuse_changed, step_meta
from ..formats.png import default_threads
from ..parallel import ExecutorConfig, run_tasks, thread_map
from ..dataset.fullset import FullSet

DISP_FULL_SCALE = 64.0
DISP_TILE_SCALE = 256.0
DISP_TILE_MAX = 65535 / DISP_TILE_SCALE


@dataclass
class StereoConfig:
    tile_w: int = 768
    tile_h: int = 384
    stride_x: int | None = None
    stride_y: int | None = None
    #: keep (d - s) at least this far from 0 and from 256 (pixels)
    margin_px: float = 1.0
    split: dict | None = None
    full_maps: bool = True

    def validate(self):
        if self.tile_w <= 0 or self.tile_h <= 0:
            raise WhugenError(f"tile size must be positive, got {self.tile_w} x {self.tile_h}")
        for nm in ("stride_x", "stride_y"):
            v = getattr(self, nm)
            if v is not None and v <= 0:
                raise WhugenError(f"{nm} must be > 0, got {v}")
        if not (isinstance(self.margin_px, (int, float)) and math.isfinite(self.margin_px) and 0 <= self.margin_px < 64):
            raise WhugenError(f"margin must be in [0, 64) px, got {self.margin_px}")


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


# A stereo set is made in three rounds of journalled tasks (as crop's):
#   pair L    the left image's depth -> its full disparity map, the disparity tiles, shifts.txt
#             -> reports/disparity/L.json (each tile's window and shift)
#   frame F   frame F's RGB read once: its Left tiles (of the pair it starts) and its Right tiles (of the
#             pair it ends) -> reports/frames/F.json
#   report L  reports/pairs/L.json, written last: a pair with a report is complete
def _init(root, cfg_dict, out, splits):
    return {"fs": FullSet.open(root, verify=False), "cfg": StereoConfig(**cfg_dict), "out": Path(out),
            "splits": splits}


@nb.njit(cache=True, nogil=True)
def _disparity_from_u16(dep, fB, out):
    """d = f B / depth (float32, 0 where the depth is 0) from a depth PNG's values: depth = u / 64 in float32,
    divided in float64 as :func:`disparity_from_depth` does; returns the largest disparity."""
    mx = np.float32(0.0)
    for i in range(dep.shape[0]):
        for j in range(dep.shape[1]):
            u = dep[i, j]
            if u > 0:
                d = np.float32(fB / np.float64(np.float32(u) / np.float32(64.0)))
                out[i, j] = d
                if d > mx:
                    mx = d
            else:
                out[i, j] = 0.0
    return mx


@nb.njit(cache=True, nogil=True)
def _to_u16_scaled(a, scale, out):
    """round(a * scale) (half to even, in float64) into uint16."""
    for i in range(a.shape[0]):
        for j in range(a.shape[1]):
            out[i, j] = np.uint16(np.rint(np.float64(a[i, j]) * scale))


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


def _pair_task(ctx, pair):
    fs, cfg, out = ctx["fs"], ctx["cfg"], ctx["out"]
    left_n, right_n = pair
    L, R = fs.camera(left_n), fs.camera(right_n)
    B = epipolar_baseline(L, R)
    dep = fs.depth_u16(left_n)
    disp = np.empty(dep.shape, np.float32)
    dmax = _disparity_from_u16(dep, L.f_px * B, disp)
    del dep
    split = ctx["splits"][left_n]
    base = out / split / left_n
    for sub in ("Left", "Right", "Disparity"):
        (base / sub).mkdir(parents=True, exist_ok=True)
    if cfg.full_maps:
        if dmax * DISP_FULL_SCALE > 65535:
            raise WhugenError(f"{left_n}: disparity {dmax:.1f} px does not fit the x64 16-bit map")
        full = np.empty(disp.shape, np.uint16)
        _to_u16_scaled(disp, DISP_FULL_SCALE, full)
        write_u16_png(out / "full" / f"{left_n}-{right_n}.png", full)
        del full
    W, H = L.width, L.height
    sx, sy = cfg.stride_x or cfg.tile_w, cfg.stride_y or cfg.tile_h
    hi32 = np.float32(DISP_TILE_MAX - cfg.margin_px)
    jobs = []
    for r in range((H - cfg.tile_h) // sy + 1):
        for c in range((W - cfg.tile_w) // sx + 1):
            x, y = c * sx, r * sy
            mn = float(_tile_min(disp, x, y, cfg.tile_w, cfg.tile_h))
            if mn == 0.0:
                continue
            s = int(math.floor(mn - cfg.margin_px))
            if x - s < 0 or x - s + cfg.tile_w > W:
                continue     # the right window would leave the right image
            jobs.append((f"{r:03d}{c:03d}", s, x, y))

    layers = fs.layers
    if "visibility" in layers:      # the right view's disparity and the left pixels the right view sees
        rdep = fs.depth_u16(right_n)
        rdisp = np.empty(rdep.shape, np.float32)
        _disparity_from_u16(rdep, L.f_px * B, rdisp)
        ldep = fs.depth_u16(left_n)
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
    atomic_write_text(base / "shifts.txt", "# tile shift_px left_x left_y (right window x = left_x - shift_px; "
                      "full disparity = stored / 256 + shift_px)\n"
                      + "".join(f"{n} {s} {x} {y}\n" for n, s, x, y in jobs))
    valid = disp > 0
    rep = {"unit": left_n, "left": left_n, "right": right_n, "split": split, "baseline_m": B,
           "tiles": [list(j) for j in jobs], "dropped_pixels": dropped,
           "disparity_px": [float(disp[valid].min()), float(disp[valid].max())] if valid.any() else None}
    atomic_write_text(out / "reports" / "disparity" / f"{left_n}.json", json.dumps(rep) + "\n")
    return rep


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
        img = fs.image(name, rows, cols)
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
           overwrite: bool = False, executor: ExecutorConfig | None = None, provenance: dict | None = None) -> dict:
    """Make the stereo set at ``out`` from the full-size set at ``fullsize``; returns the totals.

    The folder remembers the settings and the full-size set it was made from (another is refused unless
    ``overwrite``); one run at a time may write into it."""
    cfg = cfg or StereoConfig()
    cfg.validate()
    if same_or_nested(fullsize, out):
        raise WhugenError(f"{out}: the stereo set must not be the full-size set {fullsize} or lie inside it "
                          "(or hold it): choose another output folder")
    fs = FullSet.open(fullsize)
    pairs = find_pairs(fs)
    if not pairs:
        raise WhugenError(f"{fullsize}: no strip has two adjacent images")
    for a, b in pairs:
        epipolar_baseline(fs.camera(a), fs.camera(b))
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
    splits = {a: pair_split(fs, a, cfg) for a, _ in pairs}
    with step_folder(out, "stereo") as out:
        return _stereo_locked(fs, out, cfg, pairs, splits, settings, executor or ExecutorConfig(jobs=jobs),
                              overwrite, provenance, progress)


def _stereo_locked(fs, out, cfg, pairs, splits, settings, executor, overwrite, provenance, progress):
    sfile = out / "stereo.json"
    doc = {"fullsize": str(fs.root), "settings": settings, "source_sha256": fs.identity()}
    old = None if overwrite else read_json_record(sfile, "stereo")
    refuse_changed(out, old, doc, {"settings": "settings", "source_sha256": "full-size set"}, "stereo")
    sweep_temporaries(out)
    record = StepRecord(out, "stereo", step_meta(settings, fs.info.get("scene_meta", {}).get("seed"), provenance))
    if overwrite:
        record.reset()
    atomic_write_text(sfile, json.dumps(doc, indent=1) + "\n")
    for sub in ("pairs", "disparity", "frames"):
        (out / "reports" / sub).mkdir(parents=True, exist_ok=True)
    (out / "full").mkdir(exist_ok=True)
    damaged = set() if overwrite else record.damaged()

    def kept(kind, key, name):
        return kept_report(out, kind, key, name, damaged, overwrite)

    common = dict(executor=executor, init=_init, init_args=(str(fs.root), settings, str(out), splits),
                  progress=progress, record=record)
    left_of = {a: b for a, b in pairs}
    right_of = {b: a for a, b in pairs}
    disp = {a: kept("disparity", "pair", a) for a, _ in pairs}
    frames = {nm: kept("frames", "frame", nm) for nm in fs.names if nm in left_of or nm in right_of}
    reports = {a: kept("pairs", "report", a) for a, _ in pairs}
    try:
        run_pairs = [(a, b) for a, b in pairs if disp[a] is None]
        for _, rep in run_tasks(_pair_task, run_pairs, desc="stereo: disparity", unit="pair",
                                key=lambda ab: f"pair {ab[0]}", **common):
            disp[rep["unit"]] = rep
        redone = {a for a, _ in run_pairs}
        run_frames = [nm for nm in frames if frames[nm] is None or left_of.get(nm) and nm in redone
                      or nm in right_of and right_of[nm] in redone]
        need = [{"frame": nm, "as_left": disp[nm] if nm in left_of else None,
                 "as_right": disp[right_of[nm]] if nm in right_of else None} for nm in run_frames]
        for _, rep in run_tasks(_frame_task, need, desc="stereo: frames", unit="frame",
                                key=lambda j: f"frame {j['frame']}", **common):
            frames[rep["frame"]] = rep
        again = set(run_frames)
        need = [disp[a] for a, b in pairs if reports[a] is None or a in redone or a in again or b in again]
        for _, rep in run_tasks(_report_task, need, desc="stereo: reports", unit="pair",
                                key=lambda r: f"report {r['unit']}", **common):
            reports[rep["unit"]] = rep
        totals = _stereo_lists(out, pairs, splits, reports)
        record.finalise()
    finally:
        record.close()
    totals.update(made=len(run_pairs), skipped=len(pairs) - len(run_pairs))
    return totals


def _stereo_lists(out, pairs, splits, reports):
    """The list files and stereo_report.json: the same whether the step ran once or was resumed."""
    for split in sorted(set(splits.values())):
        comma, space = [], []
        for a, _ in pairs:
            if splits[a] != split:
                continue
            for t in reports[a]["tile_names"]:
                p = [f"{split}/{a}/{sub}/{t}.png" for sub in ("Left", "Right", "Disparity")]
                comma.append(",".join("/" + q for q in p))
                space.append(" ".join(p))
        atomic_write_text(out / f"{split}_list.txt", "".join(ln + "\n" for ln in comma))
        atomic_write_text(out / f"{split}_files.txt", "".join(ln + "\n" for ln in space))
    totals = {"pairs": len(pairs), "tiles": sum(r["tiles"] for r in reports.values()),
              "dropped_pixels": sum(r["dropped_pixels"] for r in reports.values()),
              "per_pair": {a: {k: reports[a][k] for k in ("split", "tiles", "disparity_px", "dropped_pixels")}
                           for a in sorted(reports)}}
    atomic_write_text(out / "stereo_report.json", json.dumps(totals, indent=1) + "\n")
    return totals
