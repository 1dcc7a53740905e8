"""Benchmark: one 5376 x 5376 frame of the built-in town, whugen's rasteriser against Open3D's ray caster.

    python bench/render.py [--runs 5] [--scene DIR] [--json bench/out/render.json]

Baseline: open3d.t.geometry.RaycastingScene.cast_rays on the same mesh and camera, depth only, both cores
(nthreads = all), rays prepared outside the timed call. Measured in the same run, interleaved:
  A  rasteriser, RGB + depth in memory        (whugen.render.render_frame), into fresh output arrays and
     into output arrays reused from frame to frame (what the render step does: FrameBuffers)
  B  rendered and written: RGB PNG + depth PNG + camera file, atomically (the `whugen render` frame task)
Prints medians, ratios against the baseline, peak RSS of a fresh process doing B, and the projected time
of the paper's 1,776 frames. Needs `pip install -e '.[bench]'` (open3d; apt-get install libusb-1.0-0).
"""
from __future__ import annotations

import argparse
import json
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from whugen.flight import FlightConfig, plan_flight  # noqa: E402
from whugen.parallel import cpu_count  # noqa: E402
from whugen.render import render_frame  # noqa: E402
from whugen.render.raster import FrameBuffers  # noqa: E402
from whugen.steps.render import RenderSettings, _render_one  # noqa: E402
from whugen.scene.core import Scene  # noqa: E402
from whugen.scene.synth import SynthConfig, synth_town  # noqa: E402

FRAME = "002_3"     # the centre image of the demo flight


def get_scene(scene_dir):
    if scene_dir:
        return Scene.load(scene_dir)
    return synth_town(SynthConfig(seed=0))


def get_plan(sc):
    return plan_flight(FlightConfig(strips=3, images_per_strip=5), sc.bounds_xy, sc.ground_z_m)


def child_rss(scene_dir, out_dir):
    """Run in a fresh process: load the scene, render and write the frame twice, print peak RSS (MiB)."""
    sc = Scene.load(scene_dir)
    plan = get_plan(sc)
    ctx = {"scene": sc, "plan": plan, "out": Path(out_dir), "settings": RenderSettings()}
    for sub in ("Images", "Depths", "Cams"):
        (Path(out_dir) / sub).mkdir(parents=True, exist_ok=True)
    for _ in range(2):
        _render_one(ctx, FRAME)
    print(json.dumps({"peak_rss_mib": peak_rss_mib()}))


def peak_rss_mib() -> float:
    """This process's peak resident set (VmHWM: per address space, so a parent's pages before exec do not
    count, unlike getrusage's ru_maxrss)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("VmHWM:"):
                return int(line.split()[1]) / 1024
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--scene", default=None)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "render.json"))
    ap.add_argument("--child-rss", nargs=2, metavar=("SCENE", "OUT"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child_rss:
        return child_rss(*a.child_rss)

    import open3d as o3d

    t0 = time.perf_counter()
    sc = get_scene(a.scene)
    build_s = time.perf_counter() - t0
    plan = get_plan(sc)
    cam = plan.camera(FRAME)
    ncpu = cpu_count()
    print(f"scene: {sc.n_faces} triangles ({'loaded' if a.scene else f'built in {build_s:.1f} s'}); "
          f"frame {FRAME} {cam.width} x {cam.height}; {ncpu} cores")

    # baseline setup (untimed): the BVH and the rays
    rs = o3d.t.geometry.RaycastingScene(nthreads=ncpu)
    rs.add_triangles(o3d.core.Tensor(np.ascontiguousarray(sc.vertices, np.float32)),
                     o3d.core.Tensor(np.ascontiguousarray(sc.faces, np.uint32)))
    vv, uu = np.mgrid[0:cam.height, 0:cam.width]
    d = cam.rays(uu.ravel().astype(np.float64), vv.ravel().astype(np.float64)).astype(np.float32)
    rays = o3d.core.Tensor(np.concatenate([np.broadcast_to(cam.C_world.astype(np.float32), d.shape), d], 1))
    del d, uu, vv

    tmp = Path(tempfile.mkdtemp(prefix="whugen-bench-"))
    for sub in ("Images", "Depths", "Cams"):
        (tmp / sub).mkdir()
    ctx = {"scene": sc, "plan": plan, "out": tmp, "settings": RenderSettings(), "buffers": FrameBuffers()}
    reuse = FrameBuffers()

    # warm-up: numba compilation / caches, Open3D's BVH build
    fr = render_frame(sc, cam)
    hit = rs.cast_rays(rays, nthreads=ncpu)
    t_o3d = hit["t_hit"].numpy().reshape(cam.height, cam.width)
    both = fr.valid & np.isfinite(t_o3d)
    agree = float((np.abs(fr.depth_m - t_o3d)[both] <= 1 / 64).mean())
    _render_one(ctx, FRAME)
    del fr, hit, t_o3d, both

    render_frame(sc, cam, out=reuse)
    times = {"baseline_open3d_cast_s": [], "raster_rgb_depth_s": [], "raster_rgb_depth_reused_s": [],
             "render_and_write_s": []}
    for _ in range(a.runs):
        t = time.perf_counter()
        rs.cast_rays(rays, nthreads=ncpu)["t_hit"].numpy()
        times["baseline_open3d_cast_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        render_frame(sc, cam)
        times["raster_rgb_depth_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        render_frame(sc, cam, out=reuse)
        times["raster_rgb_depth_reused_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        _render_one(ctx, FRAME)
        times["render_and_write_s"].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}

    scene_dir = tmp / "scene"
    sc.save(scene_dir)
    r = subprocess.run([sys.executable, __file__, "--child-rss", str(scene_dir), str(tmp / "rss")],
                       capture_output=True, text=True, check=True)
    rss = json.loads(r.stdout.strip().splitlines()[-1])["peak_rss_mib"]
    sizes = {p.parent.name: p.stat().st_size for p in tmp.glob("*/" + FRAME + ".*")}

    base = med["baseline_open3d_cast_s"]
    res = {
        "frame": FRAME, "width": cam.width, "height": cam.height, "triangles": sc.n_faces, "cores": ncpu,
        "runs": a.runs, "times_s": times, "median_s": med,
        "speedup_raster_vs_open3d": base / med["raster_rgb_depth_s"],
        "speedup_raster_reused_vs_open3d": base / med["raster_rgb_depth_reused_s"],
        "speedup_written_vs_open3d": base / med["render_and_write_s"],
        "peak_rss_mib_render_and_write": rss, "open3d_depth_agreement_1_64m": agree,
        "projected_1776_frames_h": med["render_and_write_s"] * 1776 / 3600, "bytes": sizes,
    }
    print(f"open3d cast_rays (depth only, {ncpu} threads): {base:.3f} s   [baseline]")
    print(f"whugen raster RGB + depth in memory:       {med['raster_rgb_depth_s']:.3f} s   "
          f"{res['speedup_raster_vs_open3d']:.2f}x faster (fresh output arrays)")
    print(f"  ... into reused output arrays (as the render step does): {med['raster_rgb_depth_reused_s']:.3f} s   "
          f"{res['speedup_raster_reused_vs_open3d']:.2f}x faster (target >= 4x)")
    print(f"whugen rendered and written (2 PNG + cam):  {med['render_and_write_s']:.3f} s   "
          f"{res['speedup_written_vs_open3d']:.2f}x faster (target >= 1.5x)")
    print(f"peak RSS, fresh process rendering and writing: {rss:.0f} MiB (target <= 2048)")
    print(f"depth agreement with open3d (<= 1/64 m): {agree:.5f}")
    print(f"projected: 1776 frames x {med['render_and_write_s']:.2f} s = {res['projected_1776_frames_h']:.2f} h "
          f"on this machine")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    import shutil
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
