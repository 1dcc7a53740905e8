"""`whugen crop --layout omvs`: a rig's full-size set cut into the WHU-OMVS layout (and ``omvs-predict``:
its whole frames in the predict layout).

Training layout (``OUT/<split>/``)::

    index.txt                               the split's area folders
    <area>/images/<cam>/<stem>.png          8-bit RGB crop (768 x 384)
    <area>/cams/<cam>/<stem>.txt            OMVS camera file (whugen.formats.omvscam)
    <area>/depths/<cam>/<stem>.exr          float32 z-depth (m), one channel; 0 = none
    <area>/masks/<cam>/<stem>.png           8-bit, 255 where the depth is valid
    <area>/normals/<cam>/<stem>.exr         float32 (n + 1) / 2, channels R, G, B = x, y, z (0 where invalid)
    <area>/info/image_path.txt              N, then "id <cam>/<stem> images/<cam>/<stem>.png" per crop
    <area>/info/viewpair.txt                N, then per reference crop "id" and "K id score ..."
    <area>/info/camera_info.txt image_info.txt   (ours) the rig cameras and every crop's pose

A crop's stem is ``<exposure>_<RRRCCC>`` (row and column of the crop grid of its frame). An area is the
scene region the exposure's nadir camera looks at (``area<id>``), its split the region's.

**View selection** (per reference crop, across cameras and exposures of the area): the reference crop's
valid depth is sampled every ``sample_px`` pixels and back-projected; each sample counts for the crop of
another frame it lands in when it lands in front of that camera and agrees with that frame's depth within
``2 * interval + 0.2 % of the depth`` (visible, not occluded). A candidate's score is the share of the
reference's samples it sees; sources are the best ``n_sources`` with a score of at least ``min_share`` (a
source must see what the reference sees), best first. A crop no source sees enough of has no record in
viewpair.txt (it can still be a source). Crops with less valid depth than ``min_valid`` (sky, the scene's
edge) are not written; the frame report lists them.
"""
from __future__ import annotations

import json
import os
import shutil
from functools import cached_property
from dataclasses import asdict, dataclass
from pathlib import Path

import numba as nb
import numpy as np

from .. import WhugenError
from ..flight import FlightPlan
from ..formats.atomic import atomic_write_text, empty_folder, same_or_nested, step_folder, sweep_temporaries
from ..formats.camfile import depth_range_m
from ..formats.exr import read_exr, write_exr
from ..formats.images import read_png_window, write_grey8_png, write_rgb_png
from ..formats.omvscam import OmvsCam, read_omvs_camfile, write_omvs_camfile
from ..formats.png import default_threads
from ..manifest import StepRecord, content_digests, digest_of, kept_report, read_json_record, refuse_changed, step_meta
from ..parallel import ExecutorConfig, run_tasks, thread_map
from ..settings import Flag, Int, Num, Split, check_fields, setting, split_against
from ..rig import split_frame_name

LAYOUTS = ("whu", "omvs", "omvs-predict")
#: a nominal sensor pixel pitch for camera_info.txt (mm): a rendered pinhole has none; fx, fy are in pixels
PIXEL_SIZE_MM = 0.0046


@dataclass
class OmvsConfig:
    tile_w: int = setting(768, Int(16, 32768))
    tile_h: int = setting(384, Int(16, 32768))
    n_sources: int = setting(8, Int(1, 64))
    min_share: float = setting(0.25, Num(0, 1, noun="a share"))
    min_valid: float = setting(0.05, Num(0, 1, noun="a share"))
    sample_px: int = setting(8, Int(1, 256))
    margin_intervals: int = setting(2, Int(0, 1000))
    #: {"train": [region ids], "test": [...]}; None = the regions' own splits
    split: dict | None = setting(None, Split(("train", "test", "val")), "--split")
    predict: bool = setting(False, Flag())

    def validate(self) -> None:
        check_fields(self)


class RigSet:
    """A rig's full-size set: frames ``<exposure>-<cam>`` with PNG images, float EXR depths and normals,
    OMVS camera files, and the plan that names their rig cameras."""

    def __init__(self, root):
        self.root = Path(root)
        if not (self.root / "plan.yaml").is_file():
            raise WhugenError(f"{self.root}: no plan.yaml: not a full-size set whugen rendered")
        self.plan = FlightPlan.load(self.root / "plan.yaml")
        if self.plan.rig is None:
            raise WhugenError(f"{self.root}: a nadir flight; the OMVS layout needs a rig (`whugen render --rig "
                              "oblique5`); cut nadir sets with --layout whu")
        self.info = {}
        if (self.root / "render.json").is_file():
            self.info = json.loads((self.root / "render.json").read_text())
        self.names = [im.name for im in self.plan.images]
        missing = [f"{n}{ext}" for n in self.names for sub, ext in
                   (("Images", ".png"), ("Depths", ".exr"), ("Cams", ".txt"), ("Normals", ".exr"))
                   if not (self.root / sub / f"{n}{ext}").is_file()]
        if missing:
            raise WhugenError(f"{self.root}: incomplete rig set ({len(missing)} files missing, e.g. "
                              f"{', '.join(missing[:3])}); finish it with `whugen render` (it resumes)")
        self._cams = {}

    def cam(self, name) -> OmvsCam:
        if name not in self._cams:
            self._cams[name] = read_omvs_camfile(self.root / "Cams" / f"{name}.txt")
        return self._cams[name]

    def image(self, name):
        return read_png_window(self.root / "Images" / f"{name}.png", None, None, "rgb")

    def depth(self, name):
        return read_exr(self.root / "Depths" / f"{name}.exr")

    def normals(self, name):
        return read_exr(self.root / "Normals" / f"{name}.exr")

    def identity(self) -> str:
        """A digest of every file a cut reads, by content (as :meth:`whugen.dataset.fullset.FullSet.identity`)."""
        return digest_of(self.source_files)

    @cached_property
    def source_files(self) -> dict[str, str]:
        rels = [f"{d}/{n}{ext}" for n in self.names for d, ext in
                (("Cams", ".txt"), ("Images", ".png"), ("Depths", ".exr"), ("Normals", ".exr"))]
        return content_digests(self.root, rels)

    @property
    def regions(self) -> list[dict]:
        return self.info.get("scene_meta", {}).get("regions", [])

    def area_of(self, exposure: str, split: dict | None) -> tuple[str, str]:
        """(area folder, split) of an exposure: the region its nadir camera's principal ray meets at ground."""
        ims = [im for im in self.plan.images if im.exposure == exposure]
        nadir = min(ims, key=lambda im: self.plan.rig.camera(im.camera_id).tilt_deg)
        cam = self.plan.camera(nadir)
        X = cam.backproject(np.array([cam.x0_px]), np.array([cam.y0_px]),
                            np.array([cam.C_world[2] - self.plan.ground_z_m]))[0]
        reg = next((r for r in self.regions if r["bounds_xy"][0] <= X[0] <= r["bounds_xy"][2]
                    and r["bounds_xy"][1] <= X[1] <= r["bounds_xy"][3]), None)
        rid = reg["id"] if reg else 0
        if split:
            sp = next((s for s, ids in split.items() if rid in ids), "train")
        else:
            sp = reg.get("split", "train") if reg else "train"
        return f"area{rid}", sp


def crop_grid(W: int, H: int, tw: int, th: int) -> list[tuple[int, int, int, int]]:
    """(row, col, x, y) of the crops that fit whole in a W x H frame (a window never leaves its frame)."""
    return [(r, c, c * tw, r * th) for r in range(H // th) for c in range(W // tw)]


#: bytes a frame pixel's share of the view-selection samples and reports takes; a crop's float32 normals
#: against the half-float normals of its frame (both measured on an oblique5 flight of the small town)
SAMPLE_BYTES_PER_PX = 0.11
NORMALS_FLOAT_OVER_HALF = 2.0
MASK_BYTES_PER_PX = 0.01


def estimate_omvs(plan, cfg: "OmvsConfig", bpp: dict[str, float]) -> tuple[float, str]:
    """(bytes, basis) the WHU-OMVS crops of a rig flight will take: every crop of every frame's grid at
    ``bpp``'s "image" and "depth" rates (a rig's depth is a float EXR, as the crops') and twice its frames'
    half-float "layer_normals", with masks and the view-selection samples. Crops that see too little (sky)
    are not written, so this errs high by their share."""
    crops = px = 0
    for im in plan.images:
        cam = plan.camera(im)
        crops += len(crop_grid(cam.width, cam.height, cfg.tile_w, cfg.tile_h))
        px += cam.width * cam.height
    per_px = bpp.get("image", 0.0) + bpp.get("depth", 0.0) + MASK_BYTES_PER_PX + \
        NORMALS_FLOAT_OVER_HALF * bpp.get("layer_normals", 0.0)
    return crops * cfg.tile_w * cfg.tile_h * per_px + SAMPLE_BYTES_PER_PX * px, \
        f"{len(plan.images)} frames, {crops} crops at most"


def rig_bytes_per_px(rs: "RigSet") -> dict[str, float]:
    """The bytes a pixel of a rig set's images, depths and normals take, measured on up to 8 of its frames."""
    names = rs.names[:: max(1, len(rs.names) // 8)][:8]
    px = sum(rs.plan.camera(n).width * rs.plan.camera(n).height for n in names)
    out = {}
    for key, sub, ext in (("image", "Images", ".png"), ("depth", "Depths", ".exr"), ("layer_normals", "Normals", ".exr")):
        files = [rs.root / sub / f"{n}{ext}" for n in names]
        out[key] = sum(f.stat().st_size for f in files if f.is_file()) / px
    return out


def crop_stem(exposure: str, r: int, c: int) -> str:
    return f"{exposure}_{r:03d}{c:03d}"


# --------------------------------------------------------------------------------------------- tasks
def _init(root, cfg_dict, out):
    return {"rs": RigSet(root), "cfg": OmvsConfig(**cfg_dict), "out": Path(out)}


def _frame_task(ctx, job):
    """Cut one frame into its crops: images, depths, masks, normals, camera files; sample points for the
    view selection (reports/samples/<frame>.npz); the frame's report (written last)."""
    rs, cfg, out = ctx["rs"], ctx["cfg"], ctx["out"]
    name, area, split = job["frame"], job["area"], job["split"]
    exposure, cid = split_frame_name(name)
    oc = rs.cam(name)
    cam = oc.camera
    img, dep, nrm = rs.image(name), rs.depth(name), rs.normals(name)
    if dep.shape != (cam.height, cam.width) or img.shape[:2] != dep.shape or nrm.shape[:2] != dep.shape:
        raise WhugenError(f"{rs.root}: frame {name}: image {img.shape[:2]}, depth {dep.shape}, normals "
                          f"{nrm.shape[:2]} and its camera file's {cam.height} x {cam.width} disagree")
    base = out / split / area
    for sub in ("images", "cams", "depths", "masks", "normals"):
        (base / sub / str(cid)).mkdir(parents=True, exist_ok=True)
    crops, skipped, samples = [], [], {}
    tw, th, sp = cfg.tile_w, cfg.tile_h, cfg.sample_px

    def one(rc):
        r, c, x, y = rc
        d = np.ascontiguousarray(dep[y:y + th, x:x + tw])
        valid = d > 0
        share = float(valid.mean())
        stem = crop_stem(exposure, r, c)
        if share < cfg.min_valid:
            return None, stem, share
        tail = f"{cid}/{stem}"
        write_rgb_png(base / "images" / f"{tail}.png", img[y:y + th, x:x + tw], threads=1)
        write_exr(base / "depths" / f"{tail}.exr", d, threads=1)
        write_grey8_png(base / "masks" / f"{tail}.png", np.where(valid, 255, 0).astype(np.uint8), threads=1)
        n = nrm[y:y + th, x:x + tw].astype(np.float32)
        write_exr(base / "normals" / f"{tail}.exr", np.where(valid[..., None], (n + 1.0) / 2.0, 0.0).astype(np.float32),
                  threads=1)
        ccam = cam.crop(x, y, tw, th, name=f"{cid}/{stem}")
        dmin, dmax = depth_range_m(d, oc.depth_interval_m, cfg.margin_intervals)
        write_omvs_camfile(base / "cams" / f"{tail}.txt", OmvsCam(ccam, dmin, dmax, oc.depth_interval_m, x, y))
        vv, uu = np.mgrid[sp // 2:th:sp, sp // 2:tw:sp]
        dd = d[vv, uu]
        ok = dd > 0
        pts = ccam.backproject(uu[ok].astype(np.float64), vv[ok].astype(np.float64), dd[ok])
        return {"stem": stem, "cam": cid, "row": r, "col": c, "x": x, "y": y, "valid": share,
                "depth_range_m": [dmin, dmax]}, stem, pts.astype(np.float32)

    for got, stem, extra in thread_map(one, crop_grid(cam.width, cam.height, tw, th), default_threads()):
        if got is None:
            skipped.append({"stem": stem, "valid": extra})
        else:
            crops.append(got)
            samples[stem] = extra
    (out / "reports" / "samples").mkdir(parents=True, exist_ok=True)
    _save_samples(out / "reports" / "samples" / f"{name}.npz", samples)
    rep = {"frame": name, "exposure": exposure, "cam": cid, "area": area, "split": split, "crops": crops,
           "skipped": skipped}
    atomic_write_text(out / "reports" / "frames" / f"{name}.json", json.dumps(rep) + "\n")
    return rep


def _save_samples(path: Path, samples: dict) -> None:
    import io
    from ..formats.atomic import atomic_write_bytes
    buf = io.BytesIO()
    np.savez(buf, **samples)
    atomic_write_bytes(path, buf.getvalue())


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _see_counts(pts, R, C, fx, fy, x0, y0, depth, tw, th, tol_abs, tol_rel, counts):
    """For each point (world, float32), the crop (row, col) of this frame it lands in, in front, agreeing
    with the frame's depth: counts[row, col] += 1."""
    H, W = depth.shape
    for k in range(pts.shape[0]):
        e0 = np.float64(pts[k, 0]) - C[0]
        e1 = np.float64(pts[k, 1]) - C[1]
        e2 = np.float64(pts[k, 2]) - C[2]
        xc = R[0, 0] * e0 + R[1, 0] * e1 + R[2, 0] * e2
        yc = R[0, 1] * e0 + R[1, 1] * e1 + R[2, 1] * e2
        zc = R[0, 2] * e0 + R[1, 2] * e1 + R[2, 2] * e2
        z = -zc
        if not z > 0:
            continue
        u = x0 - fx * xc / zc
        v = y0 + fy * yc / zc
        ui = np.int64(np.rint(u))
        vi = np.int64(np.rint(v))
        if not (0 <= ui < W and 0 <= vi < H):
            continue
        ds = np.float64(depth[vi, ui])
        if ds > 0 and abs(ds - z) <= tol_abs + tol_rel * z:
            r = vi // th
            c = ui // tw
            if r < counts.shape[0] and c < counts.shape[1]:
                counts[r, c] += 1


def _area_task(ctx, job):
    """The view selection and info files of one area, from its frames' reports and samples."""
    rs, cfg, out = ctx["rs"], ctx["cfg"], ctx["out"]
    area, split, frames = job["area"], job["split"], job["frames"]
    base = out / split / area
    crops = []                  # (frame, crop dict)
    pts = {}
    for fr in frames:
        rep = json.loads((out / "reports" / "frames" / f"{fr}.json").read_text())
        with np.load(out / "reports" / "samples" / f"{fr}.npz") as z:
            for c in rep["crops"]:
                crops.append((fr, c))
                pts[(fr, c["stem"])] = z[c["stem"]]
    ids = {(fr, c["stem"]): i for i, (fr, c) in enumerate(crops)}
    n = len(crops)
    scores = {}                 # (ref id) -> {src id: score}
    tw, th = cfg.tile_w, cfg.tile_h
    iv = rs.cam(frames[0]).depth_interval_m if frames else 0.1
    for fr in frames:           # each candidate frame's depth read once, every reference tested against it
        oc = rs.cam(fr)
        cam = oc.camera
        dep = rs.depth(fr)
        rows, cols = cam.height // th, cam.width // tw
        for (rf, c) in crops:
            if rf == fr:
                continue
            p = pts[(rf, c["stem"])]
            if len(p) == 0:
                continue
            counts = np.zeros((rows, cols), np.int64)
            _see_counts(p, cam.Rwc, cam.C_world, cam.f_px, cam.fy_px, cam.x0_px, cam.y0_px, dep, tw, th,
                        2 * iv, 0.002, counts)
            for r_, c_ in zip(*np.nonzero(counts)):
                sid = ids.get((fr, crop_stem(split_frame_name(fr)[0], int(r_), int(c_))))
                if sid is not None:
                    scores.setdefault(ids[(rf, c["stem"])], {})[sid] = counts[r_, c_] / len(p)
    (base / "info").mkdir(parents=True, exist_ok=True)
    lines_path = [str(n)] + [f"{i} {c['cam']}/{c['stem']} images/{c['cam']}/{c['stem']}.png"
                             for i, (fr, c) in enumerate(crops)]
    atomic_write_text(base / "info" / "image_path.txt", "\n".join(lines_path) + "\n")
    recs = []
    n_src = []
    for i in range(n):
        got = sorted(((-s, j) for j, s in scores.get(i, {}).items() if s >= cfg.min_share))[:cfg.n_sources]
        n_src.append(len(got))
        if got:             # a reference no other crop sees enough of is no training sample
            recs += [str(i), " ".join([str(len(got))] + [f"{j} {-s:.4f}" for s, j in got])]
    atomic_write_text(base / "info" / "viewpair.txt", "\n".join([str(len(recs) // 2)] + recs) + "\n")
    _write_info(base / "info", rs, [(fr, c) for fr, c in crops], crop_cams=True, out_base=base)
    rep = {"area": area, "split": split, "crops": n, "frames": len(frames),
           "no_source": int(sum(1 for k in n_src if k == 0)),
           "mean_sources": float(np.mean(n_src)) if n_src else 0.0}
    atomic_write_text(out / "reports" / "areas" / f"{area}.json", json.dumps(rep) + "\n")
    return rep


def _write_info(folder: Path, rs: RigSet, items, crop_cams: bool, out_base: Path | None = None) -> None:
    """camera_info.txt (one rig camera a row) and image_info.txt (one image a row), with four comment lines
    on top (the readers skip '#' lines, or the first four)."""
    rig_rows = {}
    img_rows = []
    for i, (fr, c) in enumerate(items):
        if crop_cams:
            oc = read_omvs_camfile(out_base / "cams" / f"{c['cam']}/{c['stem']}.txt")
            name = f"{c['cam']}/{c['stem']}"
        else:
            oc = rs.cam(fr)
            exposure, cid = split_frame_name(fr)
            name = f"{cid}/{exposure}"
        cam = oc.camera
        cid = int(name.split("/")[0])
        rig_rows.setdefault(cid, (cam.width, cam.height, cam.f_px, cam.fy_px, cam.x0_px, cam.y0_px))
        img_rows.append(" ".join([str(i), str(cid)] + [repr(float(v)) for v in cam.Rwc.ravel()]
                                 + [repr(float(v)) for v in cam.C_world]
                                 + [repr(float(oc.depth_min_m)), repr(float(oc.depth_max_m)), name]))
    head = ["# whugen: rendered pinhole cameras, no distortion", "# fx fy cx cy in pixels; PIXELSIZE nominal (mm)",
            "# principal points of crops are relative to the crop (image_info rows hold each crop's pose)",
            "# ID WIDTH HEIGHT PIXELSIZE fx fy cx cy K1 K2 K3 P1 P2"]
    rows = [f"{cid} {w} {h} {PIXEL_SIZE_MM} {fx!r} {fy!r} {cx!r} {cy!r} 0 0 0 0 0"
            for cid, (w, h, fx, fy, cx, cy) in sorted(rig_rows.items())]
    atomic_write_text(folder / "camera_info.txt", "\n".join(head + rows) + "\n")
    head2 = ["# whugen: one image a row", "# Rwc camera-to-world (XrightYup), row by row; Xs Ys Zs in the scene's "
             "local frame (m)", "# MINDEPTH MAXDEPTH: the image's depth range (m)",
             "# ID CAMERA_ID r11 r12 r13 r21 r22 r23 r31 r32 r33 Xs Ys Zs MINDEPTH MAXDEPTH NAME"]
    atomic_write_text(folder / "image_info.txt", "\n".join(head2 + img_rows) + "\n")


# ------------------------------------------------------------------------------------------ the step
def crop_omvs(fullsize, out, cfg: OmvsConfig | None = None, *, executor: ExecutorConfig | None = None,
              progress=None, overwrite: bool = False, provenance: dict | None = None, force: bool = False) -> dict:
    """Cut a rig's full-size set into the WHU-OMVS training layout (or, with ``cfg.predict``, the predict
    layout of whole frames); returns totals per split and area. A training layout that cannot fit the free
    space (:func:`estimate_omvs`) is refused before any work unless ``force``."""
    cfg = cfg or OmvsConfig()
    cfg.validate()
    if same_or_nested(fullsize, out):
        raise WhugenError(f"{out}: the OMVS set must not be the full-size set {fullsize} or lie inside it")
    rs = RigSet(fullsize)
    split_against(cfg.split, [r["id"] for r in rs.regions])
    settings = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}
    if not cfg.predict:
        from ..disk import step_space
        step_space("crop", out, *estimate_omvs(rs.plan, cfg, rig_bytes_per_px(rs)), overwrite, force, "omvs")
    existed = Path(out).exists()
    fresh = not existed or not any(Path(out).iterdir())
    try:
        with step_folder(out, "crop", "omvs", overwrite) as o:
            if cfg.predict:
                return _predict_locked(rs, o, cfg, settings, overwrite, provenance, progress)
            return _omvs_locked(rs, o, cfg, settings, executor or ExecutorConfig(), overwrite, provenance, progress)
    except NoViewPairs:
        # known only once every crop is cut and scored: what this run wrote goes, so nothing is left half
        # made and the folder takes the next run with other settings
        if fresh and existed:
            empty_folder(Path(out))
        elif fresh:
            shutil.rmtree(out, ignore_errors=True)
        raise


class NoViewPairs(WhugenError):
    """No crop of the set has a source over --min-share: the view selection leaves every area empty."""


def _open_record(rs, out, layout, settings, overwrite, provenance) -> StepRecord:
    """crop.json (refusing another layout, settings or source unless ``overwrite``), swept temporaries and
    the step's journal, shared by both OMVS layouts."""
    doc = {"fullsize": str(rs.root), "layout": layout, "settings": settings, "source_sha256": rs.identity(),
           "source_files": rs.source_files}
    old = None if overwrite else read_json_record(out / "crop.json", "crop")
    refuse_changed(out, old, doc, {"layout": "layout", "settings": "settings", "source_sha256": "full-size set"},
                   "crop")
    sweep_temporaries(out)
    record = StepRecord(out, "crop", step_meta(settings, rs.info.get("scene_meta", {}).get("seed"), provenance))
    if overwrite:
        record.reset()
    atomic_write_text(out / "crop.json", json.dumps(doc, indent=1) + "\n")
    return record


def _omvs_locked(rs, out, cfg, settings, executor, overwrite, provenance, progress):
    record = _open_record(rs, out, "omvs", settings, overwrite, provenance)
    for sub in ("frames", "areas", "samples"):
        (out / "reports" / sub).mkdir(parents=True, exist_ok=True)
    damaged = set() if overwrite else record.damaged()
    areas = {}
    for im in rs.plan.images:
        areas.setdefault(im.exposure, rs.area_of(im.exposure, cfg.split))
    jobs = [{"frame": im.name, "area": areas[im.exposure][0], "split": areas[im.exposure][1]}
            for im in rs.plan.images]

    def done(kind, name):
        return kept_report(out, kind, kind[:-1], name, damaged, overwrite) is not None

    todo = [j for j in jobs if not done("frames", j["frame"])]
    common = dict(executor=executor, init=_init, init_args=(str(rs.root), settings, str(out)), progress=progress,
                  record=record)
    by_area: dict[tuple, list] = {}
    for j in jobs:
        by_area.setdefault((j["area"], j["split"]), []).append(j["frame"])
    changed = {(j["area"], j["split"]) for j in todo}
    try:
        for _ in run_tasks(_frame_task, todo, desc="crop: frames", unit="frame", key=lambda j: f"frame {j['frame']}",
                           **common):
            pass
        area_jobs = [{"area": a, "split": s, "frames": fr} for (a, s), fr in sorted(by_area.items())
                     if (a, s) in changed or not done("areas", a)]
        for _ in run_tasks(_area_task, area_jobs, desc="crop: view selection", unit="area",
                           key=lambda j: f"area {j['area']}", **common):
            pass
        totals = {"layout": "omvs", "splits": {}, "skipped_crops": [], "areas_without_pairs": []}
        for (a, s), fr in sorted(by_area.items()):
            rep = json.loads((out / "reports" / "areas" / f"{a}.json").read_text())
            if rep["crops"] - rep["no_source"] <= 0:      # its viewpair.txt holds no reference: no sample
                totals["areas_without_pairs"].append(a)
                continue
            sp = totals["splits"].setdefault(s, {"areas": [], "crops": 0})
            sp["areas"].append(a)
            sp["crops"] += rep["crops"]
            for f in fr:
                frep = json.loads((out / "reports" / "frames" / f"{f}.json").read_text())
                totals["skipped_crops"] += [f"{f}:{k['stem']}" for k in frep["skipped"]]
        if not totals["splits"]:
            raise NoViewPairs(f"{out}: no crop is seen by another one over --min-share {cfg.min_share:g} of its "
                              f"points: every area's viewpair.txt would be empty ({', '.join(sorted({a for a, _ in by_area}))}); "
                              "fly with more overlap, or lower --min-share")
        for s, sp in totals["splits"].items():
            atomic_write_text(out / s / "index.txt", "\n".join(sp["areas"]) + "\n")
        atomic_write_text(out / "crop_report.json", json.dumps(totals, indent=1) + "\n")
        if totals["areas_without_pairs"]:
            record.log(f"areas without view pairs, left out of index.txt: {', '.join(totals['areas_without_pairs'])}")
        record.finalise()
    finally:
        record.close()
    totals.update(cropped=len(todo), skipped=len(jobs) - len(todo))
    return totals


def _predict_locked(rs, out, cfg, settings, overwrite, provenance, progress):
    """Whole frames: source/{camera_info,image_info,image_path,viewpair}.txt, source/images/<cam>/<stem>.png,
    GT/GT_Depths/<cam>/<stem>.exr and, when the scene is at hand, GT/GT_DSM/dsm/0_0.tif."""
    record = _open_record(rs, out, "omvs-predict", settings, overwrite, provenance)
    src = out / "source"
    items = []
    try:
        from ..formats.atomic import recording
        with recording() as rec:
            for k, name in enumerate(rs.names):
                exposure, cid = split_frame_name(name)
                (src / "images" / str(cid)).mkdir(parents=True, exist_ok=True)
                (out / "GT" / "GT_Depths" / str(cid)).mkdir(parents=True, exist_ok=True)
                dst = src / "images" / str(cid) / f"{exposure}.png"
                _copy(rs.root / "Images" / f"{name}.png", dst)
                _copy(rs.root / "Depths" / f"{name}.exr", out / "GT" / "GT_Depths" / str(cid) / f"{exposure}.exr")
                items.append((name, {"cam": cid, "stem": exposure}))
                if progress:
                    progress("crop: frames", k + 1, len(rs.names), "frame")
            _write_info(src, rs, items, crop_cams=False)
            lines = [str(len(items))] + [f"{i} {c['cam']}/{c['stem']} {(src / 'images' / str(c['cam']) / (c['stem'] + '.png')).resolve()}"
                                         for i, (fr, c) in enumerate(items)]
            atomic_write_text(src / "image_path.txt", "\n".join(lines) + "\n")
            atomic_write_text(src / "viewpair.txt", _frame_viewpair(rs, [fr for fr, _ in items], cfg))
            dsm = _gt_dsm(rs, out)
        record.done("predict", rec.files)
        totals = {"layout": "omvs-predict", "frames": len(items), "dsm": dsm}
        atomic_write_text(out / "crop_report.json", json.dumps(totals, indent=1) + "\n")
        record.finalise()
    finally:
        record.close()
    return totals


def _copy(a: Path, b: Path) -> None:
    """b becomes a copy of a (a hard link where the file system allows), atomically."""
    from ..formats.atomic import temp_name
    tmp = temp_name(b)
    try:
        os.link(a, tmp)
    except OSError:
        shutil.copyfile(a, tmp)
    os.replace(tmp, b)


def _frame_viewpair(rs: RigSet, names, cfg: OmvsConfig) -> str:
    """viewpair.txt over whole frames, scored as crops are (each frame one crop of its whole size)."""
    iv = rs.cam(names[0]).depth_interval_m
    pts = {}
    for n in names:
        cam = rs.cam(n).camera
        d = rs.depth(n)
        sp = max(cfg.sample_px, min(cam.width, cam.height) // 64)
        vv, uu = np.mgrid[sp // 2:cam.height:sp, sp // 2:cam.width:sp]
        dd = d[vv, uu]
        ok = dd > 0
        pts[n] = cam.backproject(uu[ok].astype(np.float64), vv[ok].astype(np.float64), dd[ok]).astype(np.float32)
    scores = {}
    for j, m in enumerate(names):
        cam = rs.cam(m).camera
        dep = rs.depth(m)
        for i, n in enumerate(names):
            if n == m or len(pts[n]) == 0:
                continue
            counts = np.zeros((1, 1), np.int64)
            _see_counts(pts[n], cam.Rwc, cam.C_world, cam.f_px, cam.fy_px, cam.x0_px, cam.y0_px, dep,
                        cam.width, cam.height, 2 * iv, 0.002, counts)
            scores.setdefault(i, {})[j] = counts[0, 0] / len(pts[n])
    out = [str(len(names))]
    for i in range(len(names)):
        got = sorted(((-s, j) for j, s in scores.get(i, {}).items() if s >= cfg.min_share))[:cfg.n_sources]
        out += [str(i), " ".join([str(len(got))] + [f"{j} {-s:.4f}" for s, j in got])]
    return "\n".join(out) + "\n"


def _gt_dsm(rs: RigSet, out: Path):
    """GT/GT_DSM/dsm/0_0.tif: the DSM of the scene the set was rendered from, over the flight's nadir
    footprint at the nadir GSD (None when render.json names no scene folder that still exists)."""
    scene = rs.info.get("scene_path") or rs.info.get("scene")
    if not scene or scene == "<memory>" or not Path(scene).is_dir():
        return None
    from ..scene.core import read_scene_meta
    try:
        read_scene_meta(Path(scene))
    except WhugenError:
        return None
    import importlib.util
    if importlib.util.find_spec("rasterio") is None:        # the GT DSM needs the raster extra
        return None
    from ..scene.core import open_scene
    from .dsm import DsmSettings, make_dsm
    from .render import scene_identity
    nad = [im for im in rs.plan.images if rs.plan.rig.camera(im.camera_id).tilt_deg == 0]
    pts = np.concatenate([rs.plan.camera(im).footprint(rs.plan.ground_z_m) for im in nad])
    area = (float(pts[:, 0].min()), float(pts[:, 1].min()), float(pts[:, 0].max()), float(pts[:, 1].max()))
    sc = open_scene(scene)
    (out / "GT" / "GT_DSM" / "dsm").mkdir(parents=True, exist_ok=True)
    path = out / "GT" / "GT_DSM" / "dsm" / "0_0.tif"
    make_dsm(sc, path, DsmSettings(gsd_m=rs.plan.config.gsd_m, area_xy=area), scene_id=scene_identity(sc))
    return str(path)
