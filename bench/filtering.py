"""Benchmark: what texture filtering and edge antialiasing (``--filter area``, the default) buy and cost.

    python bench/filtering.py [--size 1024] [--cost-size 5376] [--runs 3] [--json bench/out/filtering.json]

1. PSNR of each renderer mode against the brute-force box integral of the same frame (``--antialias 8``: 64
   point samples a pixel), lit (sun 135, 45) and unlit: a nadir frame of a town of another seed at 0.1 m GSD
   (550 m), every camera of one oblique5 exposure at 300 m over a 600 m town, and a nadir frame of an OSGB
   production (built with osgconv, as tests/productions.py does) whose textures are 3 cm a texel. Target:
   >= 40 dB each for ``area``.
2. Cost: render_frame of a --cost-size nadir frame of the demo town, point against area (unlit), and the lit
   area frame against the unlit point one; medians of --runs, interleaved. Targets: <= 1.2x and <= 1.6x.
3. Photometric consistency: the mean |difference| between a pixel of one frame of the demo flight (forward
   overlap 90 %) and its reprojection (bilinear) into the next frame of the strip and into the frame of the
   next strip, where both see the same surface (depths agree to 5 cm); area against point. Target: <= 0.6x.
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from whugen.camera import Camera  # noqa: E402
from whugen.flight import FlightConfig, plan_flight  # noqa: E402
from whugen.render import render_frame  # noqa: E402
from whugen.scene.synth import SynthConfig, synth_town  # noqa: E402

SUN = {"sun_azimuth_deg": 135.0, "sun_elevation_deg": 45.0}


def psnr(a, b) -> float:
    mse = float(((a.astype(np.float64) - b.astype(np.float64)) ** 2).mean())
    return float("inf") if mse == 0 else 10.0 * np.log10(255.0 ** 2 / mse)


def modes_against_reference(scene, cam, lighting):
    ref = render_frame(scene, cam, antialias=8, lighting=lighting).rgb
    return {m: round(psnr(render_frame(scene, cam, lighting=lighting, texture_filter=m).rgb, ref), 2)
            for m in ("point", "area")}


def osgb_store(tmp: Path):
    from productions import build_production
    from whugen.scene.core import open_scene
    from whugen.steps.imports import import_scene
    build_production(tmp / "prod", tmp / "src", 2, 2, tile_m=60.0, quads=24, tex_px=2048)
    import_scene([tmp / "prod"], tmp / "store")
    return open_scene(tmp / "store")


def reprojection_error(scene, a: Camera, b: Camera, mode: str) -> float:
    fa = render_frame(scene, a, texture_filter=mode)
    fb = render_frame(scene, b, texture_filter=mode)
    vv, uu = np.nonzero(fa.depth_m > 0)
    pts = a.backproject(uu, vv, fa.depth_m[vv, uu])
    u, v, z = b.project(pts)
    inside = (u >= 0) & (v >= 0) & (u <= b.width - 1) & (v <= b.height - 1) & (z > 0)
    u, v, z, uu, vv = u[inside], v[inside], z[inside], uu[inside], vv[inside]
    db = fb.depth_m[np.rint(v).astype(int), np.rint(u).astype(int)]
    seen = np.abs(db - z) < 0.05           # the same surface, not an occluder
    n = int(seen.sum())
    pad = (-n) % 1024                       # remap's maps: fewer than 32,767 rows and columns
    mx = np.concatenate([u[seen], np.zeros(pad)]).astype(np.float32).reshape(-1, 1024)
    my = np.concatenate([v[seen], np.zeros(pad)]).astype(np.float32).reshape(-1, 1024)
    col_b = cv2.remap(fb.rgb, mx, my, cv2.INTER_LINEAR).reshape(-1, 3)[:n].astype(np.float64)
    col_a = fa.rgb[vv[seen], uu[seen]].astype(np.float64)
    return float(np.abs(col_a - col_b).mean())


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=int, default=1024, help="frame side for PSNR and consistency (px)")
    ap.add_argument("--cost-size", type=int, default=5376, help="frame side for the cost (px)")
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "filtering.json"))
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="whugen-bench-filtering-"))
    res = {"psnr_db": {}}
    N = a.size
    f_px = 5500.0                                   # 0.1 m at 550 m
    # 1. PSNR
    town = synth_town(SynthConfig(size_x_m=600.0, size_y_m=600.0, seed=7))
    z0 = town.ground_z_m
    nadir = Camera.nadir([3.0, -2.0, z0 + 550.0], f_px, N, N)
    plan = plan_flight(FlightConfig(strips=1, images_per_strip=1, rig="oblique5", height_agl_m=300.0,
                                    width_px=N, height_px=N, gsd_m=0.1), town.bounds_xy, z0)
    views = [("nadir", town, nadir)] + [(f"oblique5 {n}", town, plan.camera(n)) for n in [im.name for im in plan.images]]
    store = osgb_store(tmp)
    sb = store.bounds
    centre = (sb[0] + sb[1]) / 2
    views.append(("OSGB store, 3 cm texels", store, Camera.nadir([centre[0], centre[1], sb[1, 2] + 550.0], f_px, N, N)))
    for name, sc, cam in views:
        for lit in (None, SUN):
            scene = sc.for_camera(cam) if hasattr(sc, "for_camera") else sc
            key = f"{name}, {'lit' if lit else 'unlit'}"
            res["psnr_db"][key] = modes_against_reference(scene, cam, lit)
            print(f"{key:40s} point {res['psnr_db'][key]['point']:6.2f} dB   area {res['psnr_db'][key]['area']:6.2f} dB",
                  flush=True)
    # 2. cost, on the demo town
    demo = synth_town(SynthConfig(size_x_m=800.0, size_y_m=800.0, seed=0))
    C = a.cost_size
    cam = Camera.nadir([0.0, 0.0, demo.ground_z_m + 550.0], f_px, C, C)
    runs = {"point": [], "area": [], "area lit": []}
    kw = {"point": {"texture_filter": "point"}, "area": {}, "area lit": {"lighting": SUN}}
    for k in runs:
        render_frame(demo, cam, **kw[k])            # warm-up: compiled, pyramid made
    for _ in range(a.runs):
        for k in runs:
            t = time.perf_counter()
            render_frame(demo, cam, **kw[k])
            runs[k].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in runs.items()}
    res["cost_s"] = {"frame_px": C, "median_s": med, "runs_s": runs,
                     "area_over_point": med["area"] / med["point"], "lit_area_over_point": med["area lit"] / med["point"]}
    print(f"cost, {C} x {C} nadir frame of the demo town ({a.runs} runs, medians): point {med['point']:.3f} s, "
          f"area {med['area']:.3f} s ({med['area'] / med['point']:.2f}x, target <= 1.2x), area lit "
          f"{med['area lit']:.3f} s ({med['area lit'] / med['point']:.2f}x, target <= 1.6x)", flush=True)
    # 3. photometric consistency over the demo flight's geometry
    fplan = plan_flight(FlightConfig(strips=3, images_per_strip=5, width_px=N, height_px=N, gsd_m=0.1),
                        demo.bounds_xy, demo.ground_z_m)
    nm = [im.name for im in fplan.images]
    pairs = [(nm[2], nm[3]), (nm[2], nm[7])]        # the next frame along the strip, the next strip's
    cons = {}
    for m in ("point", "area"):
        cons[m] = float(np.mean([reprojection_error(demo, fplan.camera(x), fplan.camera(y), m) for x, y in pairs]))
    res["consistency_dn"] = {**cons, "ratio": cons["area"] / cons["point"]}
    print(f"reprojection |difference|: point {cons['point']:.2f} DN, area {cons['area']:.2f} DN "
          f"({cons['area'] / cons['point']:.2f}x, target <= 0.6x)")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
