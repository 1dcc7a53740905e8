"""Benchmark: the demo flight (15 frames of 5376 x 5376 px over the built-in town) rendered and written
with the sun, sky light and exact cast shadows, against the same flight unlit, the `whugen render` frame
task frame after frame as one worker runs it; and its centre frame alone.

    python bench/lighting.py [--runs 5] [--flight-runs 3] [--sun 135,45] [--json bench/out/lighting.json]

Baseline: the same frame task without lighting (RGB PNG + depth PNG + camera file), in the same run,
interleaved, each as the render step runs it (its writes recorded and made durable before it ends).
Target: with shadows <= 1.5x the baseline's time, over the flight (where a block of frames shares
one shadow map, made when its first frame is rendered). Also times the centre frame alone with its own
shadow map, and the lighting alone (shadow map and the per-pixel pass) on the rendered frame, with the
frame's own map and with its block's.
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from frametask import FRAME, demo_town_and_plan, interleaved, interleaved_flight, medians  # noqa: E402
from whugen.render import raster  # noqa: E402
from whugen.render.lighting import ShadowMapCache, apply_lighting, parse_sun  # noqa: E402
from whugen.steps.render import RenderSettings, run_shadow_map  # noqa: E402
from whugen.render.raster import FrameBuffers  # noqa: E402


def sheet(sc, cam, path, crop=1200, panel=640):
    """The frame's central crop unlit, with the sun at 45 degrees and at 20 degrees (azimuth 135), side by
    side, each panel ``panel`` px (area-averaged), labelled."""
    import cv2
    import numpy as np
    from whugen.render import render_frame
    from whugen.report import label
    H, W = cam.height, cam.width
    y0, x0 = (H - crop) // 2, (W - crop) // 2
    panels = []
    for text, light in (("unlit", None), ("sun 135/45", {"sun_azimuth_deg": 135.0, "sun_elevation_deg": 45.0}),
                        ("sun 135/20", {"sun_azimuth_deg": 135.0, "sun_elevation_deg": 20.0})):
        fr = render_frame(sc, cam, lighting=light)
        p = cv2.resize(np.ascontiguousarray(fr.rgb[y0:y0 + crop, x0:x0 + crop]), (panel, panel),
                       interpolation=cv2.INTER_AREA)
        label(p, text)
        panels += [p, np.full((panel, 6, 3), 255, np.uint8)]
    img = np.concatenate(panels[:-1], axis=1)
    cv2.imwrite(str(path), cv2.cvtColor(img, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 88])
    print(f"wrote {path}")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--flight-runs", type=int, default=3)
    ap.add_argument("--sun", default="135,45")
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "lighting.json"))
    ap.add_argument("--sheet", default=None, help="Also write a before/after sheet (JPEG) of the frame's centre.")
    a = ap.parse_args()
    sc, plan = demo_town_and_plan()
    tmp = Path(tempfile.mkdtemp(prefix="whugen-bench-lighting-"))
    light = parse_sun(a.sun)
    variants = {"unlit": {}, "sun_and_shadows": {"lighting": light}}
    flight = interleaved_flight(sc, plan, variants, tmp / "flight", a.flight_runs) if a.flight_runs else None
    times = interleaved(sc, plan, variants, tmp / "frame", a.runs)
    cam, bufs = plan.camera(FRAME), FrameBuffers()
    ctx = {"scene": sc, "plan": plan, "settings": RenderSettings(lighting=light), "shadow_maps": ShadowMapCache()}
    run_map = run_shadow_map(ctx, FRAME)
    alone = {"own map": [], "its block's map": []}
    for _ in range(a.runs):
        for k in alone:
            rgb, depth, face, _, _ = raster.rasterize(sc, cam, True, out=bufs, want_face_id=True)
            t = time.perf_counter()
            lit = apply_lighting(sc, cam, rgb, depth, face, light, shadow=run_map if k != "own map" else None)
            alone[k].append(time.perf_counter() - t)
    med = medians(times)
    ratio = med["sun_and_shadows"] / med["unlit"]
    n = len(plan.images)
    print(f"scene {sc.n_faces} triangles, frame {FRAME} 5376 x 5376, sun {a.sun}, {a.runs} runs interleaved; "
          f"{(lit == 1).mean():.1%} of the pixels in sunlight, {(lit == 0).mean():.1%} in shadow")
    out = {"sun": a.sun, "frame": {"times_s": times, "median_s": med, "ratio": ratio},
           "lighting_alone_s": alone}
    if flight:
        fm = medians(flight)
        out["flight"] = {"times_s": flight, "median_s": fm, "ratio": fm["sun_and_shadows"] / fm["unlit"],
                         "frames": n}
        print(f"the flight ({n} frames, {a.flight_runs} runs), unlit:      {fm['unlit']:.2f} s "
              f"({fm['unlit'] / n:.3f} s a frame)   [baseline]")
        print(f"the flight, sun, sky and cast shadows:     {fm['sun_and_shadows']:.2f} s "
              f"({fm['sun_and_shadows'] / n:.3f} s a frame)   {out['flight']['ratio']:.2f}x (target <= 1.5x)")
    print(f"frame {FRAME} alone, unlit:                 {med['unlit']:.3f} s   [baseline]")
    print(f"frame {FRAME} alone, lit (its own map):     {med['sun_and_shadows']:.3f} s   {ratio:.2f}x")
    for k, v in alone.items():
        print(f"the lighting alone, {k + ':':16s}       {statistics.median(v):.3f} s")
    if a.sheet:
        sheet(sc, cam, a.sheet)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(out, indent=1) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
