"""Benchmark: the paper's point grid (0.06 m) against the exact rasteriser on the same frame of the town.

    python bench/points.py [--size 800] [--spacing 0.06] [--runs 3] [--json bench/out/points.json]

Measured in the same run: sampling speed (points per second, tiles written), seconds per 5376 x 5376
frame for the point renderer and the exact rasteriser (medians, interleaved), peak RSS of a fresh process
rendering one frame with each, and how the two frames compare: depth agreement within the grid spacing
(at the pixel, and at the pixel or one of its 8 neighbours), empty pixels, colour difference.
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from render import FRAME, get_plan, peak_rss_mib  # noqa: E402

from whugen.render import render_frame  # noqa: E402
from whugen.formats.points import PointCloud  # noqa: E402
from whugen.steps.sample import sample_scene  # noqa: E402
from whugen.scene.core import Scene  # noqa: E402
from whugen.scene.synth import SynthConfig, synth_town  # noqa: E402


def child(kind, scene_dir, points_dir):
    sc = Scene.load(scene_dir)
    cam = get_plan(sc).camera(FRAME)
    src = PointCloud(points_dir) if kind == "points" else sc
    render_frame(src, cam, kind)
    print(json.dumps({"peak_rss_mib": peak_rss_mib()}))


def neighbourhood_error(depth, ref):
    err = np.full(ref.shape, np.inf, np.float32)
    E = np.pad(ref, 1, constant_values=np.nan)
    H, W = ref.shape
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            err = np.fmin(err, np.abs(depth - E[1 + dy:1 + dy + H, 1 + dx:1 + dx + W]))
    return err


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--size", type=float, default=800.0)
    ap.add_argument("--spacing", type=float, default=0.06)
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "points.json"))
    ap.add_argument("--child", nargs=3, help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        return child(*a.child)
    tmp = Path(tempfile.mkdtemp(prefix="whugen-points-"))
    try:
        sc = synth_town(SynthConfig(size_x_m=a.size, size_y_m=a.size, seed=0))
        sc.save(tmp / "scene")
        t = time.perf_counter()
        info = sample_scene(sc, tmp / "points", a.spacing, 100.0, quiet=True)
        sample_s = time.perf_counter() - t
        disk = sum(p.stat().st_size for p in (tmp / "points").rglob("*") if p.is_file())
        pc = PointCloud(tmp / "points")
        cam = get_plan(sc).camera(FRAME)
        render_frame(sc, cam)           # warm up (compilation)
        render_frame(pc, cam.crop(0, 0, 64, 64), "points")
        times = {"raster_s": [], "points_s": []}
        for _ in range(a.runs):
            t = time.perf_counter()
            ref = render_frame(sc, cam)
            times["raster_s"].append(time.perf_counter() - t)
            t = time.perf_counter()
            pts = render_frame(pc, cam, "points")
            times["points_s"].append(time.perf_counter() - t)
        valid = ref.valid
        strict = float((np.abs(pts.depth_m - ref.depth_m)[valid] <= a.spacing).mean())
        neigh = float((neighbourhood_error(pts.depth_m, ref.depth_m)[valid] <= a.spacing).mean())
        holes = float((valid & ~pts.valid).mean())
        both = valid & pts.valid
        cdiff = np.abs(pts.rgb.astype(np.int16) - ref.rgb.astype(np.int16)).max(axis=-1)[both]
        rss = {}
        for kind in ("raster", "points"):
            r = subprocess.run([sys.executable, __file__, "--child", kind, str(tmp / "scene"), str(tmp / "points")],
                               capture_output=True, text=True, check=True)
            rss[kind] = json.loads(r.stdout.strip().splitlines()[-1])["peak_rss_mib"]
        med = {k: statistics.median(v) for k, v in times.items()}
        res = {"town_m": a.size, "spacing_m": a.spacing, "triangles": sc.n_faces, "points": info["points"],
               "tiles": len(info["tiles"]), "sample_s": sample_s, "points_per_s": info["points"] / sample_s,
               "points_on_disk_bytes": disk, "frame": FRAME, "points_in_view": pts.stats.get("points_projected"),
               "times_s": times, "median_s": med, "peak_rss_mib": rss,
               "depth_agreement_at_pixel": strict, "depth_agreement_pixel_or_neighbour": neigh,
               "empty_share": holes, "colour_mean_abs_diff": float(cdiff.mean()),
               "colour_within_10_levels": float((cdiff <= 10).mean())}
        print(f"town {a.size:g} m, {sc.n_faces} triangles -> {info['points']} points at {a.spacing} m in "
              f"{len(info['tiles'])} tiles, {sample_s:.1f} s ({res['points_per_s'] / 1e6:.2f} M points/s), "
              f"{disk / 2 ** 30:.2f} GiB on disk")
        print(f"frame {FRAME} 5376 x 5376: exact rasteriser {med['raster_s']:.2f} s, {rss['raster']:.0f} MiB; "
              f"point renderer {med['points_s']:.2f} s ({pts.stats.get('points_projected')} points), "
              f"{rss['points']:.0f} MiB")
        print(f"depth within {a.spacing} m: {strict:.2%} at the pixel, {neigh:.2%} at the pixel or a neighbour; "
              f"empty {holes:.4%}; colour: mean |diff| {res['colour_mean_abs_diff']:.1f} levels, "
              f"{res['colour_within_10_levels']:.1%} within 10")
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
