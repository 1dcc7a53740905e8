"""`whugen fuse`: depth maps fused into one point cloud with a geometric consistency check across views, and
a DSM GeoTIFF from it, the way aerial MVS pipelines end; and the comparison of a fused DSM with the scene's.

Sets: a full-size set (nadir or a rig's: every frame a reference, its sources the first of its viewpair.txt
line) or a multi-view set (every tile of every pair.txt reference, the unit's other views as sources), with
ground-truth depths or, for a multi-view set, ``depths`` = the output folder of ``whugen rednet predict``
(``<unit>/<view>/<tile>_depth.pfm`` and ``_prob.pfm``).

A reference pixel (every ``stride``-th) is kept when its depth, back-projected and projected into its
sources, agrees with at least ``min_views - 1`` of their depths within ``tol_intervals`` depth intervals
(:mod:`whugen.depthgeom`); predicted depths are checked against the sources' predictions where there are
some, else kept where the network's probability of its winning plane is at least ``prob_min`` (0.05). The cloud is written through
Open3D (PLY, positions in the scene's local metres, colours from the reference image). The DSM is the
highest fused point per cell (``dsm_gsd``), nodata -9999, in the scene's CRS (the origin added back).
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..depthgeom import AGREE, reproject
from ..formats.atomic import atomic_write_text, ensure_writable_dir
from ..formats.points import write_point_cloud


#: a prediction whose sources were not predicted is kept where the winning plane's probability is at least
#: this (RED-Net spreads it over hundreds of planes: the median is about 0.1)
PROB_MIN = 0.05


def _fullsize_jobs(root: Path):
    """[(name, camera, depth_m loader, image loader, [(src camera, src depth loader)], interval)]."""
    from ..dataset.fullset import is_rig_set
    rig = is_rig_set(root)
    if rig:
        from ..formats.exr import read_exr
        from ..formats.omvscam import read_omvs_camfile

        def cam_of(n):
            oc = read_omvs_camfile(root / "Cams" / f"{n}.txt")
            return oc.camera, oc.depth_interval_m

        def depth_of(n):
            return read_exr(root / "Depths" / f"{n}.exr")
    else:
        from ..formats.camfile import read_camfile
        from ..formats.images import read_depth_png

        def cam_of(n):
            cf = read_camfile(root / "Cams" / f"{n}.txt")
            return cf.camera, cf.depth_interval_m

        def depth_of(n):
            return read_depth_png(root / "Depths" / f"{n}.png")
    from ..formats.images import read_rgb_png
    lines = (root / "viewpair.txt").read_text().split("\n")
    jobs = []
    for ln in lines[2:]:
        t = ln.split()
        if not t:
            continue
        ref, srcs = t[0], t[2::2]
        jobs.append((ref, lambda n=ref: cam_of(n), lambda n=ref: depth_of(n),
                     lambda n=ref: read_rgb_png(root / "Images" / f"{n}.png"),
                     [(lambda s=s: cam_of(s), lambda s=s: depth_of(s)) for s in srcs]))
    return jobs


def _mvs_jobs(root: Path, depths: Path | None):
    from ..formats.camfile import read_camfile
    from ..formats.images import read_depth_png, read_rgb_png
    from ..formats.lists import read_index, read_pairs
    from ..formats.images import read_pfm
    splits = [root] if (root / "index.txt").is_file() else [root / s for s in ("train", "test")
                                                             if (root / s / "index.txt").is_file()]
    jobs = []
    for d in splits:
        for unit in read_index(d / "index.txt"):
            for ref, srcs in read_pairs(d / "pair.txt")[:1]:
                tiles = sorted(p.stem for p in (d / "Images" / unit / str(ref)).glob("*.png"))
                for t in tiles:
                    def cam_of(v, t=t, unit=unit, d=d):
                        cf = read_camfile(d / "Cams" / unit / str(v) / f"{t}.txt")
                        return cf.camera, cf.depth_interval_m

                    def depth_of(v, t=t, unit=unit, d=d):
                        if depths is not None:
                            p = depths / unit / str(v) / f"{t}_depth.pfm"
                            if not p.is_file():
                                return None
                            dm = read_pfm(p)
                            prob = depths / unit / str(v) / f"{t}_prob.pfm"
                            return dm, (read_pfm(prob) if prob.is_file() else None)
                        return read_depth_png(d / "Depths" / unit / str(v) / f"{t}.png")
                    if depths is not None and depth_of(ref) is None:
                        continue
                    jobs.append((f"{unit}/{ref}/{t}", lambda v=ref, f=cam_of: f(v), lambda v=ref, f=depth_of: f(v),
                                 lambda v=ref, t=t, unit=unit, d=d: read_rgb_png(d / "Images" / unit / str(v) / f"{t}.png"),
                                 [(lambda v=s, f=cam_of: f(v), lambda v=s, f=depth_of: f(v)) for s in srcs]))
    return jobs


def fuse_points(set_path, *, depths=None, min_views: int = 2, stride: int = 2, tol_intervals: float = 2.0,
                prob_min: float = PROB_MIN, progress=None):
    """(points (N, 3) float64 local metres, colours (N, 3) uint8, summary) of a set's fused depths."""
    root = Path(set_path)
    if not root.is_dir():
        raise WhugenError(f"{root}: no such set")
    if (root / "viewpair.txt").is_file() and (root / "Cams").is_dir():
        if depths is not None:
            raise WhugenError("--depths goes with a multi-view set (the folder `whugen rednet predict` read)")
        jobs = _fullsize_jobs(root)
    else:
        jobs = _mvs_jobs(root, Path(depths) if depths is not None else None)
    if not jobs:
        raise WhugenError(f"{root}: nothing to fuse (no reference with a depth map"
                          + (f" in {depths})" if depths else ")"))
    if not (isinstance(min_views, int) and min_views >= 1) or not (isinstance(stride, int) and stride >= 1):
        raise WhugenError(f"min_views and stride must be integers >= 1, got {min_views}, {stride}")
    pts, cols = [], []
    n_ref = n_kept = 0
    for k, (name, cam_f, dep_f, img_f, srcs) in enumerate(jobs):
        cam, interval = cam_f()
        got = dep_f()
        prob = None
        if isinstance(got, tuple):
            got, prob = got
        dep = np.asarray(got, np.float32)
        H, W = dep.shape
        vv, uu = np.mgrid[0:H:stride, 0:W:stride]
        dd = dep[vv, uu]
        valid = dd > 0
        n_ref += int(valid.sum())
        votes = np.zeros(dd.shape, np.int32)
        n_src = 0
        for scam_f, sdep_f in srcs:
            sd = sdep_f()
            if isinstance(sd, tuple):
                sd = sd[0]
            if sd is None:
                continue
            scam, _ = scam_f()
            n_src += 1
            status = reproject(cam, dep, scam, np.asarray(sd, np.float32), tol_intervals * interval, stride)[6]
            votes += status == AGREE
        if n_src >= min_views - 1:
            keep = valid & (votes >= min_views - 1)
        elif prob is not None:          # a prediction without predicted sources: the network's confidence
            keep = valid & (prob[vv, uu] >= prob_min)
        else:
            keep = valid if min_views <= 1 else np.zeros_like(valid)
        if keep.any():
            img = img_f()
            pts.append(cam.backproject(uu[keep].astype(np.float64), vv[keep].astype(np.float64), dd[keep]))
            cols.append(img[vv[keep], uu[keep]])
            n_kept += int(keep.sum())
        if progress:
            progress("fuse", k + 1, len(jobs), "view")
    if not pts:
        raise WhugenError(f"{root}: no point survives the consistency check ({n_ref} reference pixels, "
                          f"--min-views {min_views}): nothing to fuse into a DSM")
    P = np.concatenate(pts)
    C = np.concatenate(cols)
    return P, C, {"references": len(jobs), "reference_pixels": n_ref, "points": int(len(P)),
                  "kept_share": n_kept / max(n_ref, 1)}


def points_to_dsm(points, gsd_m: float, area_xy=None):
    """(heights (rows, cols) float32 with NaN where empty, (x0, y1)): the highest point per cell of a grid of
    ``gsd_m`` (cell edges on multiples of the GSD) over ``area_xy`` or the points' extent."""
    from .dsm import grid_of
    if not (np.isfinite(gsd_m) and gsd_m > 0):
        raise WhugenError(f"--dsm-gsd must be a positive number of metres, got {gsd_m}")
    area = area_xy or (float(points[:, 0].min()), float(points[:, 1].min()), float(points[:, 0].max()),
                       float(points[:, 1].max()))
    x0, y1, cols, rows = grid_of(area, gsd_m)
    if cols * rows > 4e9:
        raise WhugenError(f"--dsm-gsd {gsd_m:g} m makes a {cols:,} x {rows:,} cell DSM: choose a larger GSD")
    return _highest_per_cell(points, x0, y1, gsd_m, rows, cols).astype(np.float32), (x0, y1)


def _highest_per_cell(points, x0, y1, g, rows, cols) -> np.ndarray:
    """(rows, cols) float64: the highest point z in each cell of the north-up grid with top-left corner
    (x0, y1) and cell ``g``, NaN where no point falls."""
    c = np.floor((points[:, 0] - x0) / g).astype(np.int64)
    r = np.floor((y1 - points[:, 1]) / g).astype(np.int64)
    ok = (c >= 0) & (c < cols) & (r >= 0) & (r < rows)
    h = np.full(rows * cols, -np.inf)
    np.maximum.at(h, r[ok] * cols + c[ok], points[ok, 2])
    return np.where(np.isfinite(h), h, np.nan).reshape(rows, cols)


def write_dsm(path, heights, x0_y1, gsd_m, crs=None, origin=(0.0, 0.0, 0.0)) -> Path:
    import os

    import rasterio
    from affine import Affine

    from ..formats.atomic import temp_name
    from .dsm import NODATA_M, _profile
    rows, cols = heights.shape
    T = Affine(gsd_m, 0.0, x0_y1[0] + origin[0], 0.0, -gsd_m, x0_y1[1] + origin[1])
    tmp = temp_name(path)
    try:
        with rasterio.open(tmp, "w", **_profile(cols, rows, 1, "float32", crs, T, NODATA_M)) as ds:
            ds.write(np.where(np.isfinite(heights), heights + np.float32(origin[2]), np.float32(NODATA_M)), 1)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)
    return Path(path)


def _scene_geo(set_path: Path):
    """(crs, origin) recorded by the render the set comes from (full-size, or a multi-view set's source)."""
    for cand in (set_path / "render.json", set_path / "crop.json"):
        if cand.is_file():
            doc = json.loads(cand.read_text())
            if cand.name == "crop.json":
                src = Path(doc.get("fullsize", "")) / "render.json"
                if not src.is_file():
                    continue
                doc = json.loads(src.read_text())
            meta = doc.get("scene_meta", {})
            return meta.get("crs"), tuple(meta.get("origin") or (0.0, 0.0, 0.0))
    return None, (0.0, 0.0, 0.0)


def fuse(set_path, out, *, depths=None, dsm_gsd=None, min_views: int = 2, stride: int = 2, progress=None,
         tol_intervals: float = 2.0) -> dict:
    """Fuse a set into OUT/points.ply (and OUT/dsm.tif with ``dsm_gsd``); returns the summary (OUT/fuse.json)."""
    from ..formats.points import require_open3d
    from .. import require_extra
    set_path = Path(set_path)
    # the writers' libraries first: an optional one missing is said before the fusing, not after it
    require_open3d(purpose="whugen fuse (it writes points.ply through Open3D)")
    if dsm_gsd is not None:
        require_extra("rasterio", "whugen fuse --dsm-gsd (it writes dsm.tif through rasterio)", "raster")
    out = ensure_writable_dir(out)
    P, C, summ = fuse_points(set_path, depths=depths, min_views=min_views, stride=stride, progress=progress,
                             tol_intervals=tol_intervals)
    write_point_cloud(out / "points.ply", P, C)
    summ["ply"] = str(out / "points.ply")
    if dsm_gsd is not None:
        h, xy = points_to_dsm(P, float(dsm_gsd))
        crs, origin = _scene_geo(set_path)
        write_dsm(out / "dsm.tif", h, xy, float(dsm_gsd), crs, origin)
        summ.update(dsm=str(out / "dsm.tif"), dsm_cells=int(h.size), dsm_valid_share=float(np.isfinite(h).mean()))
    atomic_write_text(out / "fuse.json", json.dumps(summ, indent=1) + "\n")
    return summ


def compare_dsm(fused_points, reference_dsm, area_xy_local=None, origin=(0.0, 0.0, 0.0)) -> dict:
    """The fused points' DSM on the reference DSM's grid against it: MAE, RMSE, share within 0.6 m and
    completeness (cells of the reference with a surface, inside ``area_xy_local`` (scene metres; default
    the fused points' extent), that the fused DSM fills)."""
    import rasterio
    with rasterio.open(reference_dsm) as ds:
        ref = ds.read(1).astype(np.float64)
        T = ds.transform
        nod = ds.nodata
    if abs(T.a + T.e) > 1e-9 or T.b or T.d:
        raise WhugenError(f"{reference_dsm}: a north-up DSM with square cells is needed")
    g = T.a
    x0, y1 = T.c - origin[0], T.f - origin[1]
    rows, cols = ref.shape
    P = fused_points
    fz = _highest_per_cell(P, x0, y1, g, rows, cols) + origin[2]
    area = area_xy_local or (float(P[:, 0].min()), float(P[:, 1].min()), float(P[:, 0].max()), float(P[:, 1].max()))
    cx = x0 + (np.arange(cols) + 0.5) * g
    cy = y1 - (np.arange(rows) + 0.5) * g
    inside = ((cx >= area[0]) & (cx <= area[2]))[None, :] & ((cy >= area[1]) & (cy <= area[3]))[:, None]
    has_ref = inside & (ref != nod) & np.isfinite(ref)
    both = has_ref & np.isfinite(fz)
    if not both.any():
        raise WhugenError(f"{reference_dsm}: the fused points meet none of its cells (another area or CRS?)")
    e = np.abs(fz[both] - ref[both])
    return {"cells": int(has_ref.sum()), "compared": int(both.sum()), "mae_m": float(e.mean()),
            "rmse_m": float(np.sqrt((e ** 2).mean())), "within_0.6m": float((e <= 0.6).mean()),
            "completeness": float(both.sum() / has_ref.sum())}


def flight_area(set_path: Path):
    """The XY area (scene metres) of the flight a set comes from (its plan.yaml, or its source full-size
    set's), or None when no plan is found."""
    from ..flight import FlightPlan
    from .dsm import plan_area
    cands = [set_path / "plan.yaml"]
    if (set_path / "crop.json").is_file():
        src = json.loads((set_path / "crop.json").read_text()).get("fullsize")
        if src:
            cands.append(Path(src) / "plan.yaml")
    for c in cands:
        if c.is_file():
            return plan_area(FlightPlan.load(c))
    return None
