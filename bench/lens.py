"""Benchmark: what a real photo costs per frame (`whugen render --cameras ... --photos`), against the render.

    python bench/lens.py [--runs 3] [--json bench/out/lens.json]

The demo flight's centre frame (002_3, 5376 x 5376 px) of the built-in town, given a Brown-Conrady lens
(k1 -0.05, k2 0.01, p1 2e-4, p2 -1e-4: about 40 px at the corners) as a camera source's camera would have.
Interleaved, each run: the rasteriser's frame (RGB + depth in memory, the baseline), choosing the pinhole, the
undistortion maps of the frame, and the bicubic remap of a photo onto the pinhole (both cores, OpenCV); and
what ``--lens distorted`` adds: rendering the larger pinhole that holds every photo pixel's ray, the inverse
lens map (OpenCV), the bicubic remap of its RGB and the nearest-pixel resampling of its depth into the photo's
grid; and a rectified stereo pair (the frame and its strip neighbour, turned by 1 degree of kappa and 0.05
degree of phi): both rectifying maps, both bicubic remaps and the disparity from the float depth. The
figures are per frame and as ratios to the render of the same run.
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

from whugen import rectify as rect  # noqa: E402
from whugen.camera import rotation_from_angles  # noqa: E402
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
             "rgb_to_distorted_s": [], "depth_to_distorted_s": [], "rectify_maps_s": [], "rectify_remaps_s": [],
             "rectify_disparity_s": []}
    plan = get_plan(sc)
    names = [im.name for im in plan.images]
    nxt = plan.camera(names[names.index(FRAME) + 1])
    turn = rotation_from_angles(np.radians(0.05), 0.0, np.radians(1.0))
    left = type(cam)(cam.Rwc @ turn, cam.C_world, cam.f_px, cam.x0_px, cam.y0_px, cam.width, cam.height, cam.name)
    right = type(cam)(nxt.Rwc @ turn.T, nxt.C_world, nxt.f_px, nxt.x0_px, nxt.y0_px, nxt.width, nxt.height, nxt.name)
    ldepth = render_frame(sc, left).depth_m.copy()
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
        t = time.perf_counter()
        rc = rect.rectify(left, right)
        gl, gr = rect.maps(rc.left, rc.rect_left), rect.maps(rc.right, rc.rect_right)
        times["rectify_maps_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        rect.resample_rgb(photo, gl)
        rect.resample_rgb(photo, gr)
        times["rectify_remaps_s"].append(time.perf_counter() - t)
        t = time.perf_counter()
        rect.disparity(ldepth, rc.left, rc.rect_left, rc.baseline_m, gl)
        times["rectify_disparity_s"].append(time.perf_counter() - t)
        del gl, gr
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
    pair = med["rectify_maps_s"] + med["rectify_remaps_s"] + med["rectify_disparity_s"]
    res.update(rectified_pair_s=pair, rectified_pair_vs_render=pair / med["render_s"])
    print("a rectified stereo pair:")
    for k in ("rectify_maps_s", "rectify_remaps_s", "rectify_disparity_s"):
        print(f"  {k[:-2]:18s} {med[k]:.3f} s  {med[k] / med['render_s']:.2f}x the render")
    print(f"a rectified pair: {pair:.3f} s = {pair / med['render_s']:.2f}x the render")
    print(f"a distorted frame: {dist:.3f} s = {dist / med['render_s']:.2f}x the pinhole render "
          f"(resampling alone {dist - med['big_render_s']:.3f} s)")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
