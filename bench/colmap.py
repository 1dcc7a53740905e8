"""Benchmark: what a structure-from-motion matcher makes of whugen's images (issue #15's measure).

    pip install pycolmap                   # not a whugen dependency: this benchmark's alone
    python bench/colmap.py [--set FULLSIZE | --look default|before | --compare] [--max-size 2688]
                           [--json bench/out/colmap.json]

The demo flight (the built-in town, seed 0, 3 strips of 5 images of 5376 x 5376 px at 550 m and 0.1 m GSD;
rendered here unless ``--set`` names a full-size set) goes to COLMAP with the poses unknown: SIFT features
(images read at ``--max-size`` px a side, keypoints in the full image's pixels), exhaustive matching,
incremental mapping with the set's one pinhole camera given and kept (focal length and principal point:
nadir views of a flat town leave the focal length and the flying height one unknown). The model is
then put into the set's world frame by the similarity that best maps its camera centres onto the written
ones (RANSAC, 1 m), and every observation of every triangulated point is compared with the ground truth:
the point's z-depth in the written camera of the image that observes it against the depth map at the pixel
where that camera projects it. Printed: images registered, the camera centres' error after the alignment,
the points and observations measured, |z - depth| (median, p90), and the matching error each observation
implies, |z - depth| x B x f / Z^2 in pixels (B the widest baseline among the views that see the point, Z
its depth, f the focal length): a figure free of the flight's geometry. ``--compare`` runs the demo flight
with the images before issue #28 (flat town, unlit, point-sampled) and with today's default ones (aerial,
sunlit, filtered): issue #28 asks for a median matching error <= 0.6x.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


#: the images the demo flight is rendered with: "default" (the aerial town, sunlit with the default sun,
#: textures filtered: what `whugen demo` renders) and "before" (the flat town, unlit, point-sampled: the
#: images before issue #28)
LOOKS = ("default", "before")


def demo_set(out: Path, look: str = "default") -> Path:
    """The demo flight's full-size set, rendered into ``out`` with the images of ``look`` (LOOKS)."""
    from whugen.flight import FlightConfig, plan_flight
    from whugen.render.lighting import DEFAULT_SUN
    from whugen.scene.synth import SynthConfig, synth_town
    from whugen.steps.render import RenderSettings, render_flight
    before = look == "before"
    sc = synth_town(SynthConfig(seed=0, look="flat" if before else "aerial"))
    plan = plan_flight(FlightConfig(strips=3, images_per_strip=5), sc.bounds_xy, sc.ground_z_m)
    settings = RenderSettings(texture_filter="point", lighting=None) if before else \
        RenderSettings(texture_filter="area", lighting=dict(DEFAULT_SUN))
    render_flight(sc, plan, out, settings, scene_meta=sc.meta)
    return out


def reconstruct(images: Path, work: Path, max_size: int, cam):
    """COLMAP's largest model of the images (poses unknown; the pinhole ``cam``'s intrinsics given and kept:
    with nadir views of a nearly flat town, focal length and flying height are one unknown for COLMAP, and a
    focal length found 2.4x too long put every point hundreds of metres off), and the seconds it took."""
    import pycolmap
    db = work / "database.db"
    db.unlink(missing_ok=True)
    t0 = time.perf_counter()
    ex = pycolmap.FeatureExtractionOptions()
    ex.max_image_size = max_size
    reader = pycolmap.ImageReaderOptions()
    reader.camera_model = "PINHOLE"         # COLMAP's pixel centres are at +0.5, whugen's at integers
    reader.camera_params = f"{cam.f_px},{cam.fy_px},{cam.x0_px + 0.5},{cam.y0_px + 0.5}"
    pycolmap.extract_features(db, images, camera_mode=pycolmap.CameraMode.SINGLE, reader_options=reader,
                              extraction_options=ex, device=pycolmap.Device.cpu)
    t1 = time.perf_counter()
    pycolmap.match_exhaustive(db, device=pycolmap.Device.cpu)
    t2 = time.perf_counter()
    opts = pycolmap.IncrementalPipelineOptions()
    opts.ba_refine_focal_length = False
    opts.ba_refine_principal_point = False
    opts.ba_refine_extra_params = False
    opts.random_seed = 0
    shutil.rmtree(work / "sparse", ignore_errors=True)
    (work / "sparse").mkdir()
    models = pycolmap.incremental_mapping(db, images, work / "sparse", opts)
    t3 = time.perf_counter()
    if not models:
        raise SystemExit("COLMAP registered no model")
    rec = max(models.values(), key=lambda r: r.num_reg_images())
    return rec, {"features_s": t1 - t0, "matching_s": t2 - t1, "mapping_s": t3 - t2}


def measure(rec, fs) -> dict:
    """The model aligned to the set's camera centres, and its points against the set's depth maps."""
    import pycolmap
    names = {im.name: im for im in rec.images.values() if im.has_pose}
    stems = sorted(n for n in names if Path(n).stem in fs._camfiles)
    cams = {n: fs.camera(Path(n).stem) for n in stems}
    locations = np.array([cams[n].C_world for n in stems], np.float64)
    ransac = pycolmap.RANSACOptions()
    ransac.max_error = 1.0
    sim = pycolmap.align_reconstruction_to_locations(rec, stems, locations, 3, ransac)
    if sim is None:
        raise SystemExit("the model could not be aligned to the written camera centres")
    M = np.asarray(sim.matrix())                          # world = M[:, :3] @ model + M[:, 3]
    centre_err = [float(np.linalg.norm(M[:, :3] @ names[n].projection_center() + M[:, 3] - cams[n].C_world))
                  for n in stems]
    id_to_name = {im.image_id: im.name for im in rec.images.values()}
    depth = {}
    diffs = []
    b_over_z = []       # per observation: its point's widest baseline over its depth
    match_px = []       # per observation: the matching error its depth error implies, |dz| B f / Z^2 (px)
    reproj_px = []
    n_points = 0
    for p in rec.points3D.values():
        X = M[:, :3] @ np.asarray(p.xyz) + M[:, 3]
        seen = [cams[id_to_name[el.image_id]] for el in p.track.elements if id_to_name.get(el.image_id) in cams]
        Cs = np.array([c.C_world for c in seen]) if seen else np.zeros((1, 3))
        widest = float(np.max(np.linalg.norm(Cs[:, None] - Cs[None], axis=-1)))
        reproj_px.append(float(p.error))
        used = False
        for el in p.track.elements:
            n = id_to_name.get(el.image_id)
            if n not in cams:
                continue
            cam = cams[n]
            u, v, z = (a[0] for a in cam.project(X[None]))
            iu, iv = int(round(u)), int(round(v))
            if not (0 <= iu < cam.width and 0 <= iv < cam.height) or z <= 0:
                continue
            if n not in depth:
                depth[n] = fs.depth(Path(n).stem)
            gt = float(depth[n][iv, iu])
            if gt > 0:
                diffs.append(z - gt)
                b_over_z.append(widest / gt)
                match_px.append(abs(z - gt) * widest * cam.f_px / gt ** 2)
                used = True
        n_points += used
    d = np.abs(np.array(diffs))
    bz = np.array(b_over_z)
    mp = np.array(match_px)
    by_baseline = {}
    for lo, hi in ((0.0, 0.15), (0.15, 0.25), (0.25, 0.35), (0.35, 10.0)):
        sel = (bz >= lo) & (bz < hi)
        if sel.sum() >= 50:
            by_baseline[f"{lo:.2f}-{hi:.2f}"] = {"observations": int(sel.sum()), "median_m": float(np.median(d[sel]))}
    return {"images": len(fs._camfiles), "registered": len(names), "aligned_on": len(stems),
            "centre_error_m": {"median": float(np.median(centre_err)), "max": float(np.max(centre_err))},
            "focal_px": [float(c.params[0]) for c in rec.cameras.values()],
            "points": n_points, "observations": int(d.size),
            "abs_depth_diff_m": {"median": float(np.median(d)), "p90": float(np.percentile(d, 90)),
                                 "share_within_0.10": float(np.mean(d <= 0.10))},
            "signed_depth_diff_median_m": float(np.median(diffs)),
            "matching_error_px": {"median": float(np.median(mp)), "p90": float(np.percentile(mp, 90))},
            "reprojection_error_px_median": float(np.median(reproj_px)),
            "by_widest_baseline_over_depth": by_baseline}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--set", default=None, help="A full-size set to use (default: render the demo flight).")
    ap.add_argument("--max-size", type=int, default=2688, help="SIFT reads images at most this many px a side.")
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "colmap.json"))
    ap.add_argument("--keep", default=None, help="Work in this folder and keep it (the set, COLMAP's database and model).")
    ap.add_argument("--look", choices=LOOKS, default="default",
                    help="The demo flight's images: default (aerial, sunlit, filtered) or before (flat, unlit, "
                         "point-sampled: the images before issue #28).")
    ap.add_argument("--compare", action="store_true",
                    help="Both looks, one after the other: the ratio of the median matching error (target <= 0.6x).")
    a = ap.parse_args()
    if a.compare:
        if a.set:
            raise SystemExit("--compare renders the demo flight twice; it takes no --set")
        out = {look: run_one(a, look) for look in ("before", "default")}
        ratio = out["default"]["matching_error_px"]["median"] / out["before"]["matching_error_px"]["median"]
        print(f"matching error median: default {out['default']['matching_error_px']['median']:.3f} px, before "
              f"{out['before']['matching_error_px']['median']:.3f} px: {ratio:.2f}x (target <= 0.6x)")
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({**out, "matching_error_ratio": ratio}, indent=1) + "\n")
        return
    res = run_one(a, a.look)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")


def run_one(a, look: str) -> dict:
    """COLMAP on one set (``a.set``, or the demo flight rendered with ``look``), measured and printed."""
    try:
        import pycolmap  # noqa: F401
    except ImportError:
        raise SystemExit("this benchmark needs pycolmap: pip install pycolmap") from None
    from whugen.dataset.fullset import FullSet
    work = Path(a.keep) / look if a.keep else Path(tempfile.mkdtemp(prefix="whugen-colmap-"))
    work.mkdir(parents=True, exist_ok=True)
    try:
        src = Path(a.set) if a.set else demo_set(work / "fullsize", look)
        fs = FullSet.open(src, verify=False)
        first = fs.camera(sorted(fs._camfiles)[0])
        if any(fs.camera(n).f_px != first.f_px or fs.camera(n).x0_px != first.x0_px for n in fs._camfiles):
            raise SystemExit(f"{src}: the images have different intrinsics; this benchmark takes one camera")
        rec, times = reconstruct(src / "Images", work, a.max_size, first)
        res = {"set": str(a.set or f"the demo flight ({look})"), "max_image_size": a.max_size, **times,
               **measure(rec, fs)}
    finally:
        if not a.keep:
            shutil.rmtree(work, ignore_errors=True)
    dd = res["abs_depth_diff_m"]
    print(f"{res['registered']} of {res['images']} images registered; camera centres within "
          f"{res['centre_error_m']['median']:.3f} m (median, max {res['centre_error_m']['max']:.3f} m) after the "
          f"alignment; focal {res['focal_px'][0]:.1f} px")
    print(f"{res['points']} points, {res['observations']} observations: |z - depth| median {dd['median']:.3f} m, "
          f"p90 {dd['p90']:.3f} m, {100 * dd['share_within_0.10']:.1f} % within 0.10 m (issue #15: median <= 0.10 m)")
    print(f"signed median {res['signed_depth_diff_median_m']:+.3f} m; reprojection error median "
          f"{res['reprojection_error_px_median']:.2f} px; median |z - depth| by the point's widest baseline / depth: "
          + ", ".join(f"{k}: {v['median_m']:.3f} m ({v['observations']})" for k, v in res["by_widest_baseline_over_depth"].items()))
    print(f"matching error |z - depth| B f / Z^2: median {res['matching_error_px']['median']:.3f} px, p90 "
          f"{res['matching_error_px']['p90']:.3f} px")
    print(f"features {res['features_s']:.0f} s, matching {res['matching_s']:.0f} s, mapping {res['mapping_s']:.0f} s")
    return res


if __name__ == "__main__":
    main()
