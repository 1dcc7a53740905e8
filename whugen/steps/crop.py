"""`whugen crop`: the full-size set -> five-view or three-view MVS units of 768 x 384 tiles (spec section 4).

```
OUT/train|test/index.txt  pair.txt  Images/<unit>/<view>/<RRRCCC>.png  Cams/...txt  Depths/...png
OUT/reports/units/<unit>.json     per-unit report (written last: a unit with a report is complete)
OUT/crop_report.json              totals
```
A unit is named after its reference image. View 1 is the reference, views 0 and 2 its neighbours in the
strip (before, after), views 3 and 4 the nearest images in the strips below and above. Tiles cover the
ground every view sees; each view's window is its reference window shifted by that view's offset at the
unit's mean ground height, so one tile name covers the same ground in every view.
"""
from __future__ import annotations

import json
import math
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..flight import MAX_SIDE_PX
from ..formats.atomic import atomic_write_text, same_or_nested, step_folder, sweep_temporaries
from ..formats.camfile import INTERVAL_RANGE_M, CamFile, depth_range_m, outside_share, write_camfile
from ..formats.images import write_depth_png, write_rgb_png
from ..formats.lists import default_pairs, write_index, write_pairs
from ..manifest import StepRecord, read_json_record, refuse_changed, step_meta
from ..parallel import ExecutorConfig, run_tasks
from ..dataset.fullset import FullSet

DEPTH_POLICIES = ("tile", "unit", "fixed")


@dataclass
class CropConfig:
    views: int = 5
    tile_w: int = 768
    tile_h: int = 384
    stride_x: int | None = None          # default: tile_w (no overlap)
    stride_y: int | None = None          # default: tile_h
    pairs: str = "default"               # "default" (one record, reference 1) or "all"
    depth_range: str = "tile"            # "tile", "unit" or "fixed"
    fixed_range_m: tuple[float, float] | None = None
    depth_interval_m: float = 0.1
    margin_intervals: int = 2
    #: {"train": [region ids], "test": [region ids]}; None = each region's own "split" (the paper's)
    split: dict | None = None

    def validate(self):
        if self.views not in (3, 5):
            raise WhugenError(f"views must be 3 or 5, got {self.views}")
        if not (_int_in(self.tile_w, 16, MAX_SIDE_PX) and _int_in(self.tile_h, 16, MAX_SIDE_PX)) \
                or self.tile_w % 16 or self.tile_h % 16:
            raise WhugenError(f"tile size must be multiples of 16 in [16, {MAX_SIDE_PX}], got {self.tile_w} x {self.tile_h}")
        for nm in ("stride_x", "stride_y"):
            v = getattr(self, nm)
            if v is not None and not _int_in(v, 1, MAX_SIDE_PX):
                raise WhugenError(f"{nm} must be an integer in [1, {MAX_SIDE_PX}], got {v}")
        if self.pairs not in ("default", "all"):
            raise WhugenError(f"pairs must be 'default' or 'all', got {self.pairs!r}")
        if self.depth_range not in DEPTH_POLICIES:
            raise WhugenError(f"depth range policy must be one of {', '.join(DEPTH_POLICIES)}, got {self.depth_range!r}")
        if self.depth_range == "fixed":
            fr = self.fixed_range_m
            if fr is None or len(fr) != 2 or not all(math.isfinite(float(x)) for x in fr) or not 0 <= fr[0] < fr[1]:
                raise WhugenError(f"the fixed depth range policy needs finite 0 <= DEPTH_MIN < DEPTH_MAX, got {fr}")
        lo, hi = INTERVAL_RANGE_M
        if not (isinstance(self.depth_interval_m, (int, float)) and math.isfinite(self.depth_interval_m)
                and lo <= self.depth_interval_m <= hi):
            raise WhugenError(f"depth interval must be a number in [{lo:g}, {hi:g}] m, got {self.depth_interval_m}")
        if not _int_in(self.margin_intervals, 0, 1000):
            raise WhugenError(f"margin_intervals must be an integer in [0, 1000], got {self.margin_intervals}")


def _int_in(v, lo, hi) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and lo <= v <= hi


@dataclass
class Unit:
    name: str
    views: list[str]                       # image names, index = view number
    split: str = "train"
    region: int | None = None
    ground_z_m: float = 0.0
    tiles: list[dict] = field(default_factory=list)   # {"name", "row", "col", "windows": [(x, y) per view]}


def find_units(fs: FullSet, n_views: int) -> list[Unit]:
    """Every image with both strip neighbours (and, for five views, an image in both neighbouring strips)."""
    strips = fs.by_strip()
    units = []
    for s in sorted(strips):
        for i in sorted(strips[s]):
            prev, nxt = strips[s].get(i - 1), strips[s].get(i + 1)
            if prev is None or nxt is None:
                continue
            views = [prev, strips[s][i], nxt]
            if n_views == 5:
                side = []
                for s2 in (s - 1, s + 1):
                    if s2 not in strips:
                        break
                    c = fs.camera(strips[s][i]).C_world
                    side.append(min(strips[s2].values(),
                                    key=lambda n: (float(np.linalg.norm(fs.camera(n).C_world[:2] - c[:2])), n)))
                if len(side) < 2:
                    continue
                views += side
            units.append(Unit(strips[s][i], views))
    return units


def _ground_point(cam, u, v, z):
    d = cam.rays(np.array([u], float), np.array([v], float))[0]
    t = (z - cam.C_world[2]) / d[2]
    return cam.C_world + t * d


def _offset(ref, cam, u, v, z):
    """Where the ground point at height z seen at ref pixel (u, v) appears in ``cam``, minus (u, v)."""
    X = _ground_point(ref, u, v, z)
    pu, pv, _ = cam.project(X[None])
    return pu[0] - u, pv[0] - v


def layout_unit(fs: FullSet, unit: Unit, cfg: CropConfig) -> Unit:
    """The unit's mean ground height, tile grid and per-view windows (whole-pixel shifts)."""
    ref = fs.camera(unit.views[1])
    depth = fs.depth(unit.views[1])
    sub = depth[::4, ::4]
    vv, uu = np.nonzero(sub > 0)
    if len(vv) == 0:
        raise WhugenError(f"unit {unit.name}: the reference depth map is empty")
    pts = ref.backproject(uu * 4.0, vv * 4.0, sub[vv, uu])
    unit.ground_z_m = float(np.mean(pts[:, 2]))
    z = unit.ground_z_m
    # the region every view sees, in reference pixels
    lo_x, lo_y, hi_x, hi_y = -0.5, -0.5, ref.width - 0.5, ref.height - 0.5
    cu, cv_ = (ref.width - 1) / 2, (ref.height - 1) / 2
    for nm in unit.views:
        cam = fs.camera(nm)
        du, dv = _offset(ref, cam, cu, cv_, z)
        lo_x, hi_x = max(lo_x, -0.5 - du), min(hi_x, cam.width - 0.5 - du)
        lo_y, hi_y = max(lo_y, -0.5 - dv), min(hi_y, cam.height - 0.5 - dv)
    x0, y0 = math.ceil(lo_x + 0.5), math.ceil(lo_y + 0.5)
    x1, y1 = math.floor(hi_x + 0.5), math.floor(hi_y + 0.5)      # exclusive pixel bounds
    sx, sy = cfg.stride_x or cfg.tile_w, cfg.stride_y or cfg.tile_h
    ncol = max(0, (x1 - x0 - cfg.tile_w) // sx + 1)
    nrow = max(0, (y1 - y0 - cfg.tile_h) // sy + 1)
    # centre the grid in the common region
    gx = x0 + ((x1 - x0) - ((ncol - 1) * sx + cfg.tile_w)) // 2 if ncol else x0
    gy = y0 + ((y1 - y0) - ((nrow - 1) * sy + cfg.tile_h)) // 2 if nrow else y0
    unit.tiles = []
    for r in range(nrow):
        for c in range(ncol):
            left, top = gx + c * sx, gy + r * sy
            centre = (left + (cfg.tile_w - 1) / 2, top + (cfg.tile_h - 1) / 2)
            wins = []
            for nm in unit.views:
                cam = fs.camera(nm)
                du, dv = _offset(ref, cam, centre[0], centre[1], z)
                wx, wy = left + int(round(du)), top + int(round(dv))
                if wx < 0 or wy < 0 or wx + cfg.tile_w > cam.width or wy + cfg.tile_h > cam.height:
                    wins = None
                    break
                wins.append((wx, wy))
            if wins:
                unit.tiles.append({"name": f"{r:03d}{c:03d}", "row": r, "col": c, "windows": wins})
    return unit


def assign_split(fs: FullSet, unit: Unit, cfg: CropConfig) -> None:
    reg = fs.region_of(unit.views[1], unit.ground_z_m)
    unit.region = reg["id"] if reg else None
    if cfg.split:
        for split, ids in cfg.split.items():
            if unit.region in ids:
                unit.split = split
                return
        unit.split = "train"
    else:
        unit.split = reg.get("split", "train") if reg else "train"


def pair_records(unit: Unit, fs: FullSet, cfg: CropConfig):
    if cfg.pairs == "default":
        return default_pairs(cfg.views)
    cams = [fs.camera(n) for n in unit.views]
    recs = []
    for v in range(cfg.views):
        others = sorted((float(np.linalg.norm(cams[o].C_world - cams[v].C_world)), o)
                        for o in range(cfg.views) if o != v)
        recs.append((v, [o for _, o in others]))
    return recs


# ------------------------------------------------------------------------------------------ tasks
def _init(root, cfg_dict, out):
    return {"fs": FullSet.open(root), "cfg": CropConfig(**cfg_dict), "out": Path(out)}


def _crop_unit(ctx, unit_dict):
    fs, cfg, out = ctx["fs"], ctx["cfg"], ctx["out"]
    unit = Unit(**unit_dict)
    base = out / unit.split
    per_view = []
    tiles_depth, tile_depths = {}, {}
    for v, nm in enumerate(unit.views):
        img, dep = fs.image(nm), fs.depth(nm)
        for sub in ("Images", "Cams", "Depths"):
            (base / sub / unit.name / str(v)).mkdir(parents=True, exist_ok=True)
        valid, n = 0, 0
        for t in unit.tiles:
            wx, wy = t["windows"][v]
            tile_d = dep[wy:wy + cfg.tile_h, wx:wx + cfg.tile_w]
            write_rgb_png(base / "Images" / unit.name / str(v) / f"{t['name']}.png",
                          img[wy:wy + cfg.tile_h, wx:wx + cfg.tile_w])
            write_depth_png(base / "Depths" / unit.name / str(v) / f"{t['name']}.png", tile_d)
            tiles_depth[(v, t["name"])] = depth_range_m(tile_d, cfg.depth_interval_m, cfg.margin_intervals)
            if cfg.depth_range == "fixed":
                tile_depths[(v, t["name"])] = tile_d
            valid += int((tile_d > 0).sum())
            n += tile_d.size
        per_view.append({"image": nm, "valid_share": valid / n if n else 0.0})
        del img, dep
    if cfg.depth_range == "unit":
        rngs = [r for r in tiles_depth.values() if r[1] > 0]
        unit_rng = (min(r[0] for r in rngs), max(r[1] for r in rngs)) if rngs else (0.0, 0.0)
    lo_all, hi_all = math.inf, -math.inf
    for v, nm in enumerate(unit.views):
        full = fs.camfile(nm)
        for t in unit.tiles:
            wx, wy = t["windows"][v]
            if cfg.depth_range == "tile":
                dmin, dmax = tiles_depth[(v, t["name"])]
            elif cfg.depth_range == "unit":
                dmin, dmax = unit_rng
            else:
                dmin, dmax = cfg.fixed_range_m
                tmin, tmax = tiles_depth[(v, t["name"])]
                if tmax > 0 and outside_share(tile_depths[(v, t["name"])], dmin, dmax, cfg.depth_interval_m) > 0:
                    raise WhugenError(f"unit {unit.name} view {v} tile {t['name']}: depths "
                                      f"{tmin:.1f}-{tmax:.1f} m are outside the fixed range {dmin}-{dmax} m "
                                      "(as loaders read it)")
            lo_all, hi_all = min(lo_all, dmin), max(hi_all, dmax)
            cam = full.camera.crop(wx, wy, cfg.tile_w, cfg.tile_h, name=t["name"])
            cf = CamFile(cam, dmin, dmax, cfg.depth_interval_m, full.image_index,
                         wx - t["col"] * cfg.tile_w, wy - t["row"] * cfg.tile_h, t["row"], t["col"])
            write_camfile(base / "Cams" / unit.name / str(v) / f"{t['name']}.txt", cf)
    report = {"unit": unit.name, "split": unit.split, "region": unit.region, "views": unit.views,
              "ground_z_m": unit.ground_z_m, "tiles": len(unit.tiles),
              "valid_depth_share": float(np.mean([p["valid_share"] for p in per_view])) if unit.tiles else 0.0,
              "depth_range_m": [lo_all, hi_all] if unit.tiles else None,
              "tile_names": [t["name"] for t in unit.tiles], "per_view": per_view,
              "pairs": pair_records(unit, fs, cfg)}
    atomic_write_text(out / "reports" / "units" / f"{unit.name}.json", json.dumps(report, indent=1) + "\n")
    return report


def crop(fullsize, out, cfg: CropConfig | None = None, *, jobs: int = 1, progress=None,
         overwrite: bool = False, executor: ExecutorConfig | None = None, provenance: dict | None = None) -> dict:
    """Cut the full-size set at ``fullsize`` into the multi-view layout at ``out``; returns the totals.

    The folder remembers the settings and the full-size set it was cut from: a re-run with other ones is
    refused unless ``overwrite``. One run at a time may write into a folder."""
    cfg = cfg or CropConfig()
    cfg.validate()
    if same_or_nested(fullsize, out):
        raise WhugenError(f"{out}: the multi-view set must not be the full-size set {fullsize} or lie inside it "
                          "(or hold it): choose another output folder")
    fs = FullSet.open(fullsize)
    units = find_units(fs, cfg.views)
    if not units:
        raise WhugenError(f"{fullsize}: no image has the neighbours a {cfg.views}-view unit needs "
                          "(both strip neighbours" + (" and both neighbouring strips)" if cfg.views == 5 else ")"))
    for u in units:
        layout_unit(fs, u, cfg)
        assign_split(fs, u, cfg)
    check_pair_orders(fs, units, cfg)
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
    with step_folder(out, "crop") as out:
        return _crop_locked(fs, out, cfg, units, settings, executor or ExecutorConfig(jobs=jobs), overwrite,
                            provenance, progress)


def check_pair_orders(fs: FullSet, units: list[Unit], cfg: CropConfig) -> None:
    """With ``pairs: all`` one pair.txt serves every unit of a split: refuse units whose sources, ordered
    by distance, come in another order than the first unit's (the file would be wrong for them)."""
    if cfg.pairs != "all":
        return
    first: dict[str, tuple] = {}
    bad = []
    for u in units:
        recs = pair_records(u, fs, cfg)
        ref = first.setdefault(u.split, (u.name, recs))
        if recs != ref[1]:
            bad.append(f"{u.name} ({u.split})")
    if bad:
        raise WhugenError(f"--pairs all: one pair.txt serves every unit of a split, but the distance order of the "
                          f"views of {', '.join(bad[:5])}{', ...' if len(bad) > 5 else ''} differs from that of the "
                          f"split's first unit; use --pairs default")


def _crop_locked(fs, out, cfg, units, settings, executor, overwrite, provenance, progress):
    settings_file = out / "crop.json"
    doc = {"fullsize": str(fs.root), "settings": settings, "source_sha256": fs.identity()}
    old = None if overwrite else read_json_record(settings_file, "crop")
    refuse_changed(out, old, doc, {"settings": "settings", "source_sha256": "full-size set"}, "crop")
    sweep_temporaries(out)
    record = StepRecord(out, "crop", step_meta(settings, fs.info.get("scene_meta", {}).get("seed"), provenance))
    if overwrite:
        record.reset()
    atomic_write_text(settings_file, json.dumps(doc, indent=1) + "\n")
    (out / "reports" / "units").mkdir(parents=True, exist_ok=True)
    reports = {}
    todo = []
    damaged = set() if overwrite else record.damaged()
    for u in units:
        rp = out / "reports" / "units" / f"{u.name}.json"
        if rp.exists() and not overwrite and u.name not in damaged:
            reports[u.name] = json.loads(rp.read_text())
        else:
            todo.append(asdict(u))
    try:
        for _, rep in run_tasks(_crop_unit, todo, executor=executor, init=_init,
                                init_args=(str(fs.root), settings, str(out)), desc="crop", unit="unit", progress=progress,
                                key=lambda u: u["name"], record=record):
            reports[rep["unit"]] = rep
        totals = _crop_lists(out, cfg, units, reports)
        record.finalise()
    finally:
        record.close()
    totals.update(cropped=len(todo), skipped=len(units) - len(todo))
    return totals


def _crop_lists(out, cfg, units, reports):
    """index.txt and pair.txt of every split, and crop_report.json: the same whether the step ran once or
    was resumed (counts of this run's work are returned, not written)."""
    totals = {"units": len(units), "splits": {}}
    for split in sorted({u.split for u in units}):
        names = [u.name for u in units if u.split == split and reports[u.name]["tiles"] > 0]
        base = out / split
        base.mkdir(exist_ok=True)
        write_index(base / "index.txt", names)
        recs = [reports[n]["pairs"] for n in names]
        write_pairs(base / "pair.txt", [tuple(r) for r in (recs[0] if recs else default_pairs(cfg.views))])
        totals["splits"][split] = {"units": names, "tiles": sum(reports[n]["tiles"] for n in names)}
    totals["tiles"] = sum(r["tiles"] for r in reports.values())
    totals["per_unit"] = {n: {k: reports[n][k] for k in ("split", "region", "tiles", "valid_depth_share",
                                                          "depth_range_m")} for n in sorted(reports)}
    atomic_write_text(out / "crop_report.json", json.dumps(totals, indent=1) + "\n")
    return totals
