"""Benchmark: what the sensor model and haze cost per frame (`whugen render --sensor ... --haze ...`).

    python bench/sensor.py [--runs 3] [--json bench/out/sensor.json]

Frame 002_3 of the demo town (5376 x 5376 px), interleaved with the rasteriser's frame (RGB + depth in
memory) as the baseline: haze, every sensor effect at once, and each effect alone (the median of the runs,
and as ratios to the render of the same run).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from render import FRAME, get_plan, get_scene  # noqa: E402

from whugen.render import render_frame  # noqa: E402
from whugen.render.raster import FrameBuffers  # noqa: E402
from whugen.render.sensor import HazeConfig, SensorConfig, apply_haze, apply_sensor  # noqa: E402

ALL = SensorConfig(exposure_sigma_stops=0.2, vignetting=0.3, psf_sigma_px=0.7, speed_mps=60.0, exposure_s=1 / 1000,
                   shot_noise=0.5, read_noise_dn=2.0, jpeg_quality=90, seed=1)
ALONE = {"vignetting": {"vignetting": 0.3}, "lens blur": {"psf_sigma_px": 0.7},
         "motion blur": {"speed_mps": 60.0, "exposure_s": 1 / 1000}, "noise": {"shot_noise": 0.5, "read_noise_dn": 2.0},
         "jpeg": {"jpeg_quality": 90}, "nothing (conversion and rounding)": {}}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "sensor.json"))
    a = ap.parse_args()
    sc = get_scene(None)
    cam = get_plan(sc).camera(FRAME)
    bufs = FrameBuffers()
    fr = render_frame(sc, cam, out=bufs)
    apply_sensor(fr.rgb, fr.depth_m, cam, FRAME, ALL)          # compile
    apply_haze(fr.rgb, fr.depth_m, cam, HazeConfig(0.2))
    times = {k: [] for k in ["render", "haze", "every sensor effect"] + list(ALONE)}
    for _ in range(a.runs):
        t = time.perf_counter()
        fr = render_frame(sc, cam, out=bufs)
        times["render"].append(time.perf_counter() - t)
        t = time.perf_counter()
        apply_haze(fr.rgb, fr.depth_m, cam, HazeConfig(0.2))
        times["haze"].append(time.perf_counter() - t)
        t = time.perf_counter()
        apply_sensor(fr.rgb, fr.depth_m, cam, FRAME, ALL)
        times["every sensor effect"].append(time.perf_counter() - t)
        for k, kw in ALONE.items():
            t = time.perf_counter()
            apply_sensor(fr.rgb, fr.depth_m, cam, FRAME, dataclasses.replace(SensorConfig(seed=1), **kw))
            times[k].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    print(f"render (RGB + depth in memory, baseline): {med['render']:.3f} s")
    for k, v in med.items():
        if k != "render":
            print(f"  {k:36s} {v:.3f} s  {v / med['render']:.2f}x the render")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps({"times_s": times, "median_s": med}, indent=1) + "\n")


if __name__ == "__main__":
    main()
