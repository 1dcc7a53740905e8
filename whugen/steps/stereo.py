"""`whugen stereo`: epipolar pairs of adjacent images in a strip -> disparity maps and the stereo set.

```
OUT/full/<left>-<right>.png          full-size disparity of the left image, 16-bit round(d * 64), 0 = none
OUT/train|test/<unit>/Left/<RRRCCC>.png  Right/<RRRCCC>.png  Disparity/<RRRCCC>.png  shifts.txt
OUT/train_list.txt  test_list.txt    /train/<unit>/Left/<t>.png,/train/<unit>/Right/<t>.png,/train/...
OUT/train_files.txt test_files.txt   train/<unit>/Left/<t>.png train/<unit>/Right/<t>.png train/...
OUT/reports/pairs/<unit>.json        per-pair report (written last: a pair with a report is complete)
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
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..formats.atomic import atomic_write_text, same_or_nested, step_folder, sweep_temporaries
from ..formats.images import write_rgb_png, write_u16_png
from ..manifest import StepRecord, read_json_record, refuse_changed, step_meta
from ..parallel import ExecutorConfig, run_tasks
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


def _init(root, cfg_dict, out, splits):
    return {"fs": FullSet.open(root), "cfg": StereoConfig(**cfg_dict), "out": Path(out), "splits": splits}


def _stereo_pair(ctx, pair):
    fs, cfg, out = ctx["fs"], ctx["cfg"], ctx["out"]
    left_n, right_n = pair
    L, R = fs.camera(left_n), fs.camera(right_n)
    B = epipolar_baseline(L, R)
    depth = fs.depth(left_n)
    disp = disparity_from_depth(depth, L.f_px, B)
    if cfg.full_maps:
        if disp.max() * DISP_FULL_SCALE > 65535:
            raise WhugenError(f"{left_n}: disparity {disp.max():.1f} px does not fit the x64 16-bit map")
        full = np.round(disp.astype(np.float64) * DISP_FULL_SCALE).astype(np.uint16)
        write_u16_png(out / "full" / f"{left_n}-{right_n}.png", full)
    left_img, right_img = fs.image(left_n), fs.image(right_n)
    split = ctx["splits"][left_n]
    base = out / split / left_n
    for sub in ("Left", "Right", "Disparity"):
        (base / sub).mkdir(parents=True, exist_ok=True)
    W, H = L.width, L.height
    sx, sy = cfg.stride_x or cfg.tile_w, cfg.stride_y or cfg.tile_h
    tiles, shifts = [], []
    dropped = 0
    ncol = (W - cfg.tile_w) // sx + 1
    nrow = (H - cfg.tile_h) // sy + 1
    for r in range(nrow):
        for c in range(ncol):
            x, y = c * sx, r * sy
            td = disp[y:y + cfg.tile_h, x:x + cfg.tile_w]
            ok = td > 0
            if not ok.any():
                continue
            s = int(math.floor(float(td[ok].min()) - cfg.margin_px))
            if x - s < 0 or x - s + cfg.tile_w > W:
                continue     # the right window would leave the right image
            rel = np.where(ok, td - s, 0.0)
            bad = ok & ((rel <= 0) | (rel >= DISP_TILE_MAX - cfg.margin_px))
            dropped += int(bad.sum())
            rel[bad] = 0.0
            stored = np.round(rel.astype(np.float64) * DISP_TILE_SCALE).astype(np.uint16)
            name = f"{r:03d}{c:03d}"
            write_rgb_png(base / "Left" / f"{name}.png", left_img[y:y + cfg.tile_h, x:x + cfg.tile_w])
            write_rgb_png(base / "Right" / f"{name}.png", right_img[y:y + cfg.tile_h, x - s:x - s + cfg.tile_w])
            write_u16_png(base / "Disparity" / f"{name}.png", stored)
            tiles.append(name)
            shifts.append((name, s, x, y))
    atomic_write_text(base / "shifts.txt", "# tile shift_px left_x left_y (right window x = left_x - shift_px; "
                      "full disparity = stored / 256 + shift_px)\n"
                      + "".join(f"{n} {s} {x} {y}\n" for n, s, x, y in shifts))
    valid = disp > 0
    rep = {"unit": left_n, "left": left_n, "right": right_n, "split": split, "baseline_m": B, "tiles": len(tiles),
           "tile_names": tiles, "disparity_px": [float(disp[valid].min()), float(disp[valid].max())] if valid.any() else None,
           "dropped_pixels": dropped}
    atomic_write_text(out / "reports" / "pairs" / f"{left_n}.json", json.dumps(rep, indent=1) + "\n")
    return rep


def pair_split(fs: FullSet, left_n: str, cfg: StereoConfig) -> str:
    """train or test, by the region that the left image's nadir point falls in."""
    gz = fs.info.get("scene_meta", {}).get("ground_z_m", 0.0)
    reg = fs.region_of(left_n, gz)
    if cfg.split:
        for split, ids in cfg.split.items():
            if reg and reg["id"] in ids:
                return split
        return "train"
    return reg.get("split", "train") if reg else "train"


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
    (out / "reports" / "pairs").mkdir(parents=True, exist_ok=True)
    (out / "full").mkdir(exist_ok=True)
    reports, todo = {}, []
    damaged = set() if overwrite else record.damaged()
    for a, b in pairs:
        rp = out / "reports" / "pairs" / f"{a}.json"
        if rp.exists() and not overwrite and a not in damaged:
            reports[a] = json.loads(rp.read_text())
        else:
            todo.append((a, b))
    try:
        for _, rep in run_tasks(_stereo_pair, todo, executor=executor, init=_init,
                                init_args=(str(fs.root), settings, str(out), splits), desc="stereo", unit="pair",
                                progress=progress, key=lambda ab: ab[0], record=record):
            reports[rep["unit"]] = rep
        totals = _stereo_lists(out, pairs, splits, reports)
        record.finalise()
    finally:
        record.close()
    totals.update(made=len(todo), skipped=len(pairs) - len(todo))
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
