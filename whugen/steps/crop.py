"""`whugen crop`: the full-size set -> five-view or three-view MVS units of 768 x 384 tiles (docs/format.md, "The multi-view set").

```
OUT/train|test/index.txt  pair.txt  Images/<unit>/<view>/<RRRCCC>.png  Cams/...txt  Depths/...png
OUT/reports/units/<unit>.json     per-unit report (written last: a unit with a report is complete)
OUT/reports/layouts/<unit>.json   the unit's ground height and tile windows
OUT/reports/frames/<frame>.json   what was cut from each frame (tile depth ranges, valid pixels per view)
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
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..buffers import FrameBuffers
from ..flight import MAX_SIDE_PX
from ..formats.atomic import atomic_write_text, same_or_nested, step_folder, sweep_temporaries
from ..formats.camfile import (INTERVAL_RANGE_M, CamFile, outside_share, range_from_u16_min_max,
                               u16_windows_min_max_count, write_camfile)
from ..depthgeom import mean_height_m, visible_mask
from ..render.layers import layer_folders
from ..formats.exr import write_exr
from ..formats.images import write_grey8_png, write_rgb16_png, write_rgb_png, write_u16_png
from ..formats.lists import default_pairs, write_index, write_pairs
from ..manifest import StepRecord, kept_report, read_json_record, step_meta
from ..formats.png import default_threads
from ..parallel import ExecutorConfig, run_tasks, thread_map
from ..dataset.streamed import cut_space, source_record
from ..settings import Int, Num, OneOf, Split, check_fields, is_number, setting, split_against
from ..dataset.fullset import FullSet

DEPTH_POLICIES = ("tile", "unit", "fixed")


@dataclass
class CropConfig:
    views: int = setting(5, OneOf(3, 5), "views")
    tile_w: int = setting(768, Int(16, MAX_SIDE_PX, multiple=16), "the tile width")
    tile_h: int = setting(384, Int(16, MAX_SIDE_PX, multiple=16), "the tile height")
    stride_x: int | None = setting(None, Int(1, MAX_SIDE_PX, none=True))     # default: tile_w (no overlap)
    stride_y: int | None = setting(None, Int(1, MAX_SIDE_PX, none=True))     # default: tile_h
    #: "default" (one record, reference 1) or "all"
    pairs: str = setting("default", OneOf("default", "all"), "pairs")
    #: "tile", "unit" or "fixed"
    depth_range: str = setting("tile", OneOf(*DEPTH_POLICIES), "the depth range policy")
    fixed_range_m: tuple[float, float] | None = None
    depth_interval_m: float = setting(0.1, Num(*INTERVAL_RANGE_M, unit="m"), "the depth interval")
    margin_intervals: int = setting(2, Int(0, 1000))
    #: {"train": [region ids], "test": [region ids]}; None = each region's own "split" (the paper's)
    split: dict | None = setting(None, Split(), "--split")

    def validate(self):
        check_fields(self)
        if self.depth_range == "fixed":
            fr = self.fixed_range_m
            if fr is None or len(fr) != 2 or not all(is_number(x) for x in fr) or not 0 <= fr[0] < fr[1]:
                raise WhugenError(f"the fixed depth range policy needs finite 0 <= DEPTH_MIN < DEPTH_MAX, got {fr}")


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


def layout_unit(fs: FullSet, unit: Unit, cfg: CropConfig, ref_depth_u16: np.ndarray | None = None,
                ground_z_m: float | None = None) -> Unit:
    """The unit's mean ground height (from every fourth pixel of the reference depth, which may be given, in
    metres or as the depth PNG's uint16 values; or ``ground_z_m``, for an estimate before the frames exist),
    tile grid and per-view windows (whole-pixel shifts)."""
    ref = fs.camera(unit.views[1])
    if ground_z_m is None:
        depth = fs.depth_u16(unit.views[1]) if ref_depth_u16 is None else ref_depth_u16
        z_mean = mean_height_m(ref, depth, stride=4)
        if z_mean is None:
            raise WhugenError(f"unit {unit.name}: the reference depth map is empty")
        ground_z_m = z_mean
    unit.ground_z_m = float(ground_z_m)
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


#: bytes of a tile's camera file, and of a unit's reports and lists (measured on the demo's units)
CAMFILE_BYTES = 420
UNIT_BYTES = 60_000


def estimate_crop(fs, cfg: CropConfig, bpp: dict[str, float]) -> tuple[float, str]:
    """(bytes, basis) the multi-view set of ``fs`` (a FullSet, or a :class:`whugen.flight.PlannedSet`) will
    take: its units laid out at the set's ground height, every view's tile at ``bpp``'s "tile_image" and
    "tile_depth" bytes per pixel (:func:`whugen.disk.tile_bytes_per_px`), the layers' at their frames' rate."""
    units = find_units(fs, cfg.views)
    tiles = sum(len(layout_unit(fs, u, cfg, ground_z_m=fs.ground_z_m).tiles) for u in units)
    views = tiles * cfg.views
    per_px = bpp["tile_image"] + bpp["tile_depth"] + sum(v for k, v in bpp.items() if k.startswith("layer_"))
    cams = CAMFILE_BYTES * (views if cfg.depth_range != "unit" else len(units) * cfg.views)
    total = views * cfg.tile_w * cfg.tile_h * per_px + cams + UNIT_BYTES * len(units)
    return total, f"{len(units)} units, {tiles} tiles of {cfg.views} views"


def assign_split(fs: FullSet, unit: Unit, cfg: CropConfig) -> None:
    """The unit's region and split, by where its reference image's principal ray meets the scene's ground."""
    unit.region, unit.split = fs.split_of(unit.views[1], cfg.split)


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
# A crop runs in three rounds of tasks, each journalled, so a re-run redoes only what is missing or damaged:
#   layout U  the unit's ground height and tile windows (from its reference depth) -> reports/layouts/U.json
#   frame F   every tile of every unit that has frame F as a view, cut from F read once (only the rows and
#             columns those windows cover) -> the tiles, their camera files, reports/frames/F.json
#   unit U    the unit's report from its frames' reports (and, for the unit depth range, its camera files)
#             -> reports/units/U.json, written last: a unit with a report is complete
# so each frame is decoded once however many units see it, not once per unit and view.
#: units laid out per layout task (in threads)
LAYOUT_GROUP = 4


#: the frame task's decoded windows, kept from task to task (per thread)
_KEPT = FrameBuffers()


def _init(root, cfg_dict, out, planned=False):
    return {"fs": FullSet.open(root, verify=False, planned=planned), "cfg": CropConfig(**cfg_dict), "out": Path(out)}


def _layout_task(ctx, group):
    """The layouts of a few units, side by side in threads (numpy's array work releases the GIL)."""
    fs, cfg, out = ctx["fs"], ctx["cfg"], ctx["out"]

    def one(unit_dict):
        unit = Unit(**unit_dict)
        ref = fs.camera(unit.views[1])          # its depth into an array kept by this thread
        dep = fs.depth_u16(unit.views[1], out=_KEPT.get("layout-depth", (ref.height, ref.width), np.uint16))
        layout_unit(fs, unit, cfg, dep)
        doc = {"unit": unit.name, "ground_z_m": unit.ground_z_m, "tiles": unit.tiles}
        atomic_write_text(out / "reports" / "layouts" / f"{unit.name}.json", json.dumps(doc) + "\n")
        return doc

    return thread_map(one, group, default_threads())


def _tile_camfile(full, t, wx, wy, cfg, dmin, dmax) -> CamFile:
    cam = full.camera.crop(wx, wy, cfg.tile_w, cfg.tile_h, name=t["name"])
    return CamFile(cam, dmin, dmax, cfg.depth_interval_m, full.image_index,
                   wx - t["col"] * cfg.tile_w, wy - t["row"] * cfg.tile_h, t["row"], t["col"])


def _frame_task(ctx, job):
    """Cut frame ``job["frame"]`` for every (unit, view) in ``job["uses"]``: read it once, write the tiles
    (and, unless the unit's depth range is shared by all its views, their camera files)."""
    fs, cfg, out = ctx["fs"], ctx["cfg"], ctx["out"]
    name, uses = job["frame"], job["uses"]
    wins = [(w[0], w[1]) for u in uses for w in (t["windows"][u["view"]] for t in u["tiles"])]
    rep = {"frame": name, "uses": []}
    if wins:
        rows = (min(y for _, y in wins), max(y for _, y in wins) + cfg.tile_h)
        cols = (min(x for x, _ in wins), max(x for x, _ in wins) + cfg.tile_w)
        shape = (rows[1] - rows[0], cols[1] - cols[0])
        dep = fs.depth_u16(name, rows, cols, out=_KEPT.window("depth", shape, np.uint16))
        ranges = {}
        for u in uses:
            xy = np.array([t["windows"][u["view"]] for t in u["tiles"]], np.int64).reshape(-1, 2)
            stats = u16_windows_min_max_count(dep, xy[:, 0] - cols[0], xy[:, 1] - rows[0], cfg.tile_w, cfg.tile_h)
            for t, (lo, hi, n) in zip(u["tiles"], stats.tolist()):
                wx, wy = t["windows"][u["view"]]
                d = dep[wy - rows[0]:wy - rows[0] + cfg.tile_h, wx - cols[0]:wx - cols[0] + cfg.tile_w]
                rng = range_from_u16_min_max(lo, hi, cfg.depth_interval_m, cfg.margin_intervals)
                if cfg.depth_range == "fixed" and hi > 0:
                    dmin, dmax = cfg.fixed_range_m
                    if outside_share(d, dmin, dmax, cfg.depth_interval_m) > 0:
                        raise WhugenError(f"unit {u['unit']} view {u['view']} tile {t['name']}: depths "
                                          f"{lo / 64:.1f}-{hi / 64:.1f} m are outside the fixed range {dmin}-{dmax} "
                                          "m (as loaders read it)")
                ranges[(u["unit"], t["name"])] = (rng, int(n), d)
        img = fs.image(name, rows, cols, out=_KEPT.window("image", shape + (3,), np.uint8))
        lay = fs.layers
        sem = fs.semantic(name, rows, cols) if "semantic" in lay else None
        ins = fs.instances(name, rows, cols) if "instance" in lay else None
        nrm = fs.normals(name, rows, cols) if "normals" in lay else None
        full = fs.camfile(name)
        jobs = []
        for u in uses:
            base = out / u["split"]
            for sub in ("Images", "Cams", "Depths") + layer_folders(lay):
                (base / sub / u["unit"] / str(u["view"])).mkdir(parents=True, exist_ok=True)
            for t in u["tiles"]:
                jobs.append((u, t))

        root = os.fspath(out)

        def cut(job):
            u, t = job
            tail = f"{u['unit']}/{u['view']}/{t['name']}"
            wx, wy = t["windows"][u["view"]]
            y, x = wy - rows[0], wx - cols[0]
            rng, _, d = ranges[(u["unit"], t["name"])]
            write_rgb_png(f"{root}/{u['split']}/Images/{tail}.png", img[y:y + cfg.tile_h, x:x + cfg.tile_w], threads=1)
            write_u16_png(f"{root}/{u['split']}/Depths/{tail}.png", d, threads=1, strategy="fast")
            win = (slice(y, y + cfg.tile_h), slice(x, x + cfg.tile_w))
            if sem is not None:
                write_u16_png(f"{root}/{u['split']}/Semantic/{tail}.png", sem[win], threads=1, strategy="fast")
            if ins is not None:
                write_rgb16_png(f"{root}/{u['split']}/Instances/{tail}.png", ins[win], threads=1)
            if nrm is not None:
                write_exr(f"{root}/{u['split']}/Normals/{tail}.exr", nrm[win], threads=1)
            if cfg.depth_range != "unit":
                dmin, dmax = rng if cfg.depth_range == "tile" else cfg.fixed_range_m
                write_camfile(f"{root}/{u['split']}/Cams/{tail}.txt", _tile_camfile(full, t, wx, wy, cfg, dmin, dmax))

        thread_map(cut, jobs, default_threads())
        for u in uses:
            rep["uses"].append({"unit": u["unit"], "view": u["view"],
                                "valid": sum(ranges[(u["unit"], t["name"])][1] for t in u["tiles"]),
                                "ranges": [list(ranges[(u["unit"], t["name"])][0]) for t in u["tiles"]]})
    atomic_write_text(out / "reports" / "frames" / f"{name}.json", json.dumps(rep) + "\n")
    return rep


def _visibility(fs: FullSet, cfg: CropConfig, out: Path, unit: Unit) -> None:
    """Visibility/<unit>/<view>/<tile>.png for every view pair.txt uses as a reference: 8-bit, bit k set where
    view k's tile sees the reference pixel (the pixel lands inside view k's tile of the same name, in front,
    and agrees with its depth within two intervals: what an MVS loss can compare); the reference's own bit
    where its depth is valid."""
    records = pair_records(unit, fs, cfg)
    tw, th = cfg.tile_w, cfg.tile_h
    depth, cams = {}, {}
    for v, nm in enumerate(unit.views):          # only the rows and columns the unit's tiles cover
        xy = np.array([t["windows"][v] for t in unit.tiles], np.int64)
        x0, y0 = int(xy[:, 0].min()), int(xy[:, 1].min())
        depth[v] = (fs.depth_u16(nm, (y0, int(xy[:, 1].max()) + th), (x0, int(xy[:, 0].max()) + tw)), x0, y0)
        cams[v] = fs.camera(nm)
    base = out / unit.split / "Visibility" / unit.name
    tol = 2 * cfg.depth_interval_m

    def tile_of(v, t):
        d, x0, y0 = depth[v]
        wx, wy = t["windows"][v]
        return cams[v].crop(wx, wy, tw, th), d[wy - y0:wy - y0 + th, wx - x0:wx - x0 + tw]

    def one(job):
        ref, srcs, t = job
        rc, rd = tile_of(ref, t)
        bits = np.where(rd > 0, np.uint8(1 << ref), np.uint8(0)).astype(np.uint8)
        for s_ in srcs:
            sc, sd = tile_of(s_, t)
            bits |= np.where(visible_mask(rc, rd, sc, sd, tol), np.uint8(1 << s_), np.uint8(0)).astype(np.uint8)
        write_grey8_png(base / str(ref) / f"{t['name']}.png", bits, threads=1)

    jobs = []
    for ref, srcs in records:
        (base / str(ref)).mkdir(parents=True, exist_ok=True)
        jobs += [(ref, srcs, t) for t in unit.tiles]
    thread_map(one, jobs, default_threads())


def _unit_task(ctx, job):
    """The unit's report from its layout and its frames' reports; for the unit-wide depth range, also the
    camera files of all its tiles."""
    fs, cfg, out = ctx["fs"], ctx["cfg"], ctx["out"]
    unit = Unit(**job["unit"])
    lay = job["layout"]
    unit.ground_z_m, unit.tiles = lay["ground_z_m"], lay["tiles"]
    per_view = [next(x for x in job["frames"][v]["uses"] if x["unit"] == unit.name and x["view"] == v)
                for v in range(len(unit.views))]
    n_px = len(unit.tiles) * cfg.tile_w * cfg.tile_h
    if cfg.depth_range == "tile":
        rngs = [tuple(r) for pv in per_view for r in pv["ranges"]]
    elif cfg.depth_range == "fixed":
        rngs = [tuple(cfg.fixed_range_m)] * (len(unit.tiles) * len(unit.views))
    else:
        valid = [tuple(r) for pv in per_view for r in pv["ranges"] if r[1] > 0]
        unit_rng = (min(r[0] for r in valid), max(r[1] for r in valid)) if valid else (0.0, 0.0)
        rngs = [unit_rng] * (len(unit.tiles) * len(unit.views))
        base = out / unit.split
        cams = []
        for v, nm in enumerate(unit.views):
            full = fs.camfile(nm)
            for t in unit.tiles:
                wx, wy = t["windows"][v]
                cams.append((base / "Cams" / unit.name / str(v) / f"{t['name']}.txt",
                             _tile_camfile(full, t, wx, wy, cfg, *unit_rng)))
        thread_map(lambda pc: write_camfile(*pc), cams, default_threads())
    if not unit.tiles:
        base = out / unit.split
        for v in range(len(unit.views)):
            for sub in ("Images", "Cams", "Depths"):
                (base / sub / unit.name / str(v)).mkdir(parents=True, exist_ok=True)
    elif "visibility" in fs.layers:
        _visibility(fs, cfg, out, unit)
    report = {"unit": unit.name, "split": unit.split, "region": unit.region, "views": unit.views,
              "ground_z_m": unit.ground_z_m, "tiles": len(unit.tiles),
              "valid_depth_share": float(np.mean([pv["valid"] / n_px for pv in per_view])) if unit.tiles else 0.0,
              "depth_range_m": [min(r[0] for r in rngs), max(r[1] for r in rngs)] if unit.tiles else None,
              "tile_names": [t["name"] for t in unit.tiles],
              "per_view": [{"image": nm, "valid_share": (pv["valid"] / n_px if n_px else 0.0)}
                           for nm, pv in zip(unit.views, per_view)],
              "pairs": pair_records(unit, fs, cfg)}
    atomic_write_text(out / "reports" / "units" / f"{unit.name}.json", json.dumps(report, indent=1) + "\n")
    return report


def crop(fullsize, out, cfg: CropConfig | None = None, *, jobs: int = 1, progress=None,
         overwrite: bool = False, executor: ExecutorConfig | None = None, provenance: dict | None = None,
         force: bool = False, partial: bool = False, trusted: bool = False) -> dict:
    """Cut the full-size set at ``fullsize`` into the multi-view layout at ``out``; returns the totals.

    The folder remembers the settings and the full-size set it was cut from: a re-run with other ones is
    refused unless ``overwrite``. One run at a time may write into a folder. A set that cannot fit the free
    space (:func:`estimate_crop`) is refused before any work unless ``force``.

    ``partial``: the full-size set is being rendered block by block (whugen.steps.stream): every task whose
    frames are there is done, and the set is finished (its lists, crop.json naming every frame by
    content, the manifest) once every unit is cut. The totals then say ``complete`` and which frames later tasks still
    ``pending`` need. ``trusted``: the folder's journal was verified by an earlier block of the same run."""
    cfg = cfg or CropConfig()
    cfg.validate()
    if same_or_nested(fullsize, out):
        raise WhugenError(f"{out}: the multi-view set must not be the full-size set {fullsize} or lie inside it "
                          "(or hold it): choose another output folder")
    fs = FullSet.open(fullsize, planned=partial)
    turned = [n for n in fs.names if not np.allclose(fs.camera(n).Rwc, np.eye(3), atol=1e-12)]
    if turned:      # a unit's windows are whole-pixel shifts of one another: unrotated nadir frames only
        raise WhugenError(f"{fullsize}: {len(turned)} frames are turned or tilted (e.g. {turned[0]}: a serpentine, "
                          "crabbed or perturbed flight); WHU units need unrotated nadir frames")
    units = find_units(fs, cfg.views)
    if not units:
        raise WhugenError(f"{fullsize}: no image has the neighbours a {cfg.views}-view unit needs "
                          "(both strip neighbours" + (" and both neighbouring strips)" if cfg.views == 5 else ")"))
    split_against(cfg.split, [r["id"] for r in fs.regions])
    for u in units:
        assign_split(fs, u, cfg)
    check_pair_orders(fs, units, cfg)
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
    executor = executor or ExecutorConfig(jobs=jobs)
    space = cut_space("crop", out, fs, cfg, estimate_crop, executor, overwrite, force, partial)
    with step_folder(out, "crop", "crop", overwrite) as out:
        return _crop_locked(fs, out, cfg, units, settings, executor, overwrite, provenance, progress, space,
                            partial, trusted)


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


def _crop_locked(fs, out, cfg, units, settings, executor, overwrite, provenance, progress, space=None,
                 partial=False, trusted=False):
    settings_file = out / "crop.json"
    old = None if overwrite else read_json_record(settings_file, "crop")
    doc = source_record(fs, settings, old, "crop", out, partial)
    sweep_temporaries(out)
    record = StepRecord(out, "crop", step_meta(settings, fs.info.get("scene_meta", {}).get("seed"), provenance))
    if overwrite:
        record.reset()
    atomic_write_text(settings_file, json.dumps(doc, indent=1) + "\n")
    for sub in ("units", "layouts", "frames"):
        (out / "reports" / sub).mkdir(parents=True, exist_ok=True)
    # a streaming run's later blocks: the journal was verified (every file's size and SHA-256) at its
    # first, and has since grown only by this run's own tasks
    damaged = set() if overwrite or trusted else record.damaged()
    damaged |= {f"layout {un}" for key in damaged if key.startswith("layout ") for un in key.split()[1:]}

    def kept(kind, name):           # the journal key of reports/<kind>/ is the kind without its plural s
        return kept_report(out, kind, kind[:-1], name, damaged, overwrite)

    common = dict(executor=executor, init=_init, init_args=(str(fs.root), settings, str(out), fs.planned),
                  progress=progress,
                  record=record, space=space)
    by_name = {u.name: u for u in units}
    users: dict[str, list] = {}                     # frame -> [(unit, view)] of every unit
    for u in units:
        for v, nm in enumerate(u.views):
            users.setdefault(nm, []).append((u.name, v))
    reports = {u.name: kept("units", u.name) for u in units}
    frames = {nm: kept("frames", nm) for nm in users}
    run_frames = [nm for nm in fs.names if nm in users and frames[nm] is None]
    todo_units = [u for u in units if reports[u.name] is None
                  or any(frames[nm] is None for nm in u.views)]
    # a set being streamed: only what the frames on disk allow (a frame needs every unit that uses it laid
    # out; a unit its frames cut, and their pixels for the visibility layer)
    there = {n for n in fs.names if fs.present(n)} if partial else set(fs.names)
    visible = "visibility" in fs.layers
    try:
        # 1. layouts of the units whose frames or reports are to be made
        involved = {un for nm in run_frames for un, _ in users[nm]} | {u.name for u in todo_units}
        layouts = {un: kept("layouts", un) for un in sorted(involved)}
        need = [asdict(by_name[un]) for un in sorted(involved) if layouts[un] is None
                and by_name[un].views[1] in there]
        groups = [need[i:i + LAYOUT_GROUP] for i in range(0, len(need), LAYOUT_GROUP)]
        for _, lays in run_tasks(_layout_task, groups, desc="crop: layout", unit="group",
                                 key=lambda g: "layout " + " ".join(u["name"] for u in g), **common):
            for lay in lays:
                layouts[lay["unit"]] = lay
        # 2. frames, each read once for every (unit, view) that uses it
        run_frames = [nm for nm in run_frames if nm in there and all(layouts[un] for un, _ in users[nm])]
        need = [{"frame": nm, "uses": [{"unit": un, "view": v, "split": by_name[un].split,
                                        "tiles": layouts[un]["tiles"]} for un, v in users[nm]]}
                for nm in run_frames]
        for _, rep in run_tasks(_frame_task, need, desc="crop: frames", unit="frame",
                                key=lambda j: f"frame {j['frame']}", **common):
            frames[rep["frame"]] = rep
        # 3. unit reports
        ready = [u for u in todo_units if all(frames[nm] is not None for nm in u.views)
                 and (not visible or all(nm in there for nm in u.views))]
        need = [{"unit": asdict(u), "layout": layouts[u.name], "frames": [frames[nm] for nm in u.views]}
                for u in ready]
        for _, rep in run_tasks(_unit_task, need, desc="crop: units", unit="unit",
                                key=lambda j: f"unit {j['unit']['name']}", **common):
            reports[rep["unit"]] = rep
        pending = set()
        for u in units:
            if layouts.get(u.name) is None and reports[u.name] is None:
                pending.add(u.views[1])
            if reports[u.name] is None and visible:
                pending.update(u.views)
        pending |= {nm for nm in users if frames[nm] is None}
        if pending and not partial:
            raise WhugenError(f"{out}: {len(pending)} frames were left uncut ({', '.join(sorted(pending)[:3])}): a bug")
        if pending:                 # streaming, and frames still to come: the set is not finished yet
            record.log(f"{sum(r is not None for r in reports.values())} of {len(units)} units cut; "
                       f"{len(pending)} frames still needed")
            return {"complete": False, "pending": pending, "units": len(units),
                    "cropped": len(ready), "skipped": 0}
        if partial:                 # the last block: the record names every frame by content, as a full run's
            doc = source_record(fs, settings, read_json_record(settings_file, "crop"), "crop", out, True)
            atomic_write_text(settings_file, json.dumps(doc, indent=1) + "\n")
        totals = _crop_lists(out, cfg, units, reports)
        record.finalise()
    finally:
        record.close()
    totals.update(cropped=len(todo_units), skipped=len(units) - len(todo_units), complete=True, pending=set())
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
