"""Benchmark: a 5376 x 5376 frame of the built-in town rendered and written with the sun, sky light and
exact cast shadows, against the same frame unlit, the `whugen render` frame task both times.

    python bench/lighting.py [--runs 5] [--sun 135,45] [--json bench/out/lighting.json]

Baseline: the same frame task without lighting (RGB PNG + depth PNG + camera file), in the same run,
interleaved, each as the render step runs it (its writes recorded and made durable before it ends).
Target: with shadows <= 1.5x the baseline's time. Also times the lighting alone (shadow map and the
per-pixel pass) on the rendered frame.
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

from whugen.flight import FlightConfig, plan_flight  # noqa: E402
from whugen.formats.atomic import recording  # noqa: E402
from whugen.render import raster  # noqa: E402
from whugen.render.lighting import apply_lighting, parse_sun  # noqa: E402
from whugen.render.raster import FrameBuffers  # noqa: E402
from whugen.scene.synth import SynthConfig, synth_town  # noqa: E402
from whugen.steps.render import RenderSettings, _render_one  # noqa: E402

FRAME = "002_3"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--sun", default="135,45")
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "lighting.json"))
    a = ap.parse_args()
    sc = synth_town(SynthConfig(seed=0))
    plan = plan_flight(FlightConfig(strips=3, images_per_strip=5), sc.bounds_xy, sc.ground_z_m)
    tmp = Path(tempfile.mkdtemp(prefix="whugen-bench-lighting-"))
    light = parse_sun(a.sun)
    ctxs = {}
    for key, lighting in (("unlit", None), ("sun_and_shadows", light)):
        st = RenderSettings(lighting=lighting)
        st.validate()
        out = tmp / key
        for sub in ("Images", "Depths", "Cams"):
            (out / sub).mkdir(parents=True)
        ctxs[key] = {"scene": sc, "plan": plan, "out": out, "settings": st, "buffers": FrameBuffers()}
        _render_one(ctxs[key], FRAME)           # warm-up: compilation, caches, buffers
    times = {k: [] for k in ctxs}
    alone = []
    cam = plan.camera(FRAME)
    bufs = FrameBuffers()
    for _ in range(a.runs):
        for k, ctx in ctxs.items():
            t = time.perf_counter()
            with recording():
                _render_one(ctx, FRAME)
            times[k].append(time.perf_counter() - t)
        rgb, depth, face, _, _ = raster.rasterize(sc, cam, True, out=bufs, want_face_id=True)
        t = time.perf_counter()
        lit = apply_lighting(sc, cam, rgb, depth, face, light)
        alone.append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    ratio = med["sun_and_shadows"] / med["unlit"]
    print(f"scene {sc.n_faces} triangles, frame {FRAME} 5376 x 5376, sun {a.sun}, {a.runs} runs interleaved; "
          f"{(lit == 1).mean():.1%} of the pixels in sunlight, {(lit == 0).mean():.1%} in shadow")
    print(f"unlit, rendered and written:               {med['unlit']:.3f} s   [baseline]")
    print(f"sun, sky and cast shadows, the same:       {med['sun_and_shadows']:.3f} s   {ratio:.2f}x (target <= 1.5x)")
    print(f"the lighting alone (shadow map + pixels):  {statistics.median(alone):.3f} s")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps({"times_s": times, "median_s": med, "ratio": ratio,
                                        "lighting_alone_s": alone, "sun": a.sun}, indent=1) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
