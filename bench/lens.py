"""Benchmark: what a real photo costs per frame (`whugen render --cameras ... --photos`), against the render.

    python bench/lens.py [--runs 3] [--json bench/out/lens.json]

The demo flight's centre frame (002_3, 5376 x 5376 px) of the built-in town, given a Brown-Conrady lens
(k1 -0.05, k2 0.01, p1 2e-4, p2 -1e-4: about 40 px at the corners) as a camera source's camera would have.
Interleaved, each run: the rasteriser's frame (RGB + depth in memory, the baseline), choosing the pinhole, the
undistortion maps of the frame, and the bicubic remap of a photo onto the pinhole (both cores, OpenCV); and
what ``--lens distorted`` adds: rendering the larger pinhole that holds every photo pixel's ray, the inverse
lens map (OpenCV), the bicubic remap of its RGB and the nearest-pixel resampling of its depth into the photo's
grid. The figures are per frame and as ratios to the render of the same run.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from render import FRAME, get_plan, get_scene  # noqa: E402

from whugen.lens import BrownLens, LensCamera, nearest_resample  # noqa: E402
from whugen.render import render_frame  # noqa: E402
from whugen.render.raster import FrameBuffers  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "lens.json"))
    a = ap.parse_args()
    sc = get_scene(None)
    cam = get_plan(sc).camera(FRAME)
    lc = LensCamera(cam, BrownLens(-0.05, 0.01, 2e-4, -1e-4, 0.0))
    bufs = FrameBuffers()
    fr = render_frame(sc, cam, out=bufs)
    photo = fr.rgb.copy()
    times = {"render_s": [], "pinhole_s": [], "maps_s": [], "remap_s": [], "big_render_s": [], "inverse_maps_s": [],
             "rgb_to_distorted_s": [], "depth_to_distorted_s": []}
    big = lc.render_frame_for_distorted()
    for _ in range(a.runs):
        t = time.perf_counter()
        render_frame(sc, cam, out=bufs)
        times["render_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        pin = lc.pinhole()
        times["pinhole_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        mu, mv = lc.to_pinhole_maps(pin)
        times["maps_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        cv2.remap(photo, mu, mv, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
        times["remap_s"].append(time.perf_counter() - t)
        del mu, mv
        t = time.perf_counter()
        bf = render_frame(sc, big)
        times["big_render_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        mu, mv = lc.from_pinhole_maps(big)
        times["inverse_maps_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        cv2.remap(bf.rgb, mu, mv, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REPLICATE)
        times["rgb_to_distorted_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        nearest_resample(bf.depth_m, mu, mv)
        times["depth_to_distorted_s"].append(time.perf_counter() - t)
        del mu, mv, bf
    med = {k: statistics.median(v) for k, v in times.items()}
    extra = med["pinhole_s"] + med["maps_s"] + med["remap_s"]
    dist = med["big_render_s"] + med["inverse_maps_s"] + med["rgb_to_distorted_s"] + med["depth_to_distorted_s"]
    res = {"frame": FRAME, "size": [cam.width, cam.height], "runs": a.runs, "times_s": times, "median_s": med,
           "photo_per_frame_s": extra, "photo_vs_render": extra / med["render_s"],
           "pinhole_scale": pin.f_px / cam.f_px, "big_frame": [big.width, big.height],
           "distorted_frame_s": dist, "distorted_vs_render": dist / med["render_s"]}
    print(f"render (RGB + depth in memory, baseline): {med['render_s']:.3f} s")
    for k in ("pinhole_s", "maps_s", "remap_s"):
        print(f"  {k[:-2]:8s} {med[k]:.3f} s  {med[k] / med['render_s']:.2f}x the render")
    print(f"a photo per frame: {extra:.3f} s = {extra / med['render_s']:.2f}x the render; pinhole f = "
          f"{res['pinhole_scale']:.5f} fx")
    print(f"--lens distorted, frame of {big.width} x {big.height} px rendered and resampled:")
    for k in ("big_render_s", "inverse_maps_s", "rgb_to_distorted_s", "depth_to_distorted_s"):
        print(f"  {k[:-2]:18s} {med[k]:.3f} s  {med[k] / med['render_s']:.2f}x the render")
    print(f"a distorted frame: {dist:.3f} s = {dist / med['render_s']:.2f}x the pinhole render "
          f"(resampling alone {dist - med['big_render_s']:.3f} s)")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
