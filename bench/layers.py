"""Benchmark: a 5376 x 5376 frame of the built-in town rendered and written with every layer (semantic,
instance, normals) against RGB + depth alone, the `whugen render` frame task both times.

    python bench/layers.py [--runs 5] [--json bench/out/layers.json]

Baseline: the same frame task without layers (RGB PNG + depth PNG + camera file), measured in the same run,
interleaved, each as the render step runs it (its writes recorded and made durable before it ends). Target: all layers <= 1.3x the baseline's time. Also prints the layer files' sizes.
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
from whugen.render.raster import FrameBuffers  # noqa: E402
from whugen.scene.synth import SynthConfig, synth_town  # noqa: E402
from whugen.render.layers import layer_folders  # noqa: E402
from whugen.steps.render import RenderSettings, _render_one  # noqa: E402

FRAME = "002_3"


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "layers.json"))
    a = ap.parse_args()
    sc = synth_town(SynthConfig(seed=0))
    plan = plan_flight(FlightConfig(strips=3, images_per_strip=5), sc.bounds_xy, sc.ground_z_m)
    tmp = Path(tempfile.mkdtemp(prefix="whugen-bench-layers-"))
    ctxs = {}
    for key, layers in (("rgb_depth", ()), ("all_layers", "all")):
        st = RenderSettings(layers=layers)
        st.validate()
        out = tmp / key
        for sub in ("Images", "Depths", "Cams") + layer_folders(st.layers):
            (out / sub).mkdir(parents=True)
        ctxs[key] = {"scene": sc, "plan": plan, "out": out, "settings": st, "buffers": FrameBuffers()}
        _render_one(ctxs[key], FRAME)           # warm-up: compilation, BVH-free caches, buffers
    times = {k: [] for k in ctxs}
    for _ in range(a.runs):
        for k, ctx in ctxs.items():
            t = time.perf_counter()
            with recording():           # as a render task runs: durable writes overlapped, awaited at its end
                _render_one(ctx, FRAME)
            times[k].append(time.perf_counter() - t)
    med = {k: statistics.median(v) for k, v in times.items()}
    ratio = med["all_layers"] / med["rgb_depth"]
    sizes = {p.parent.name: p.stat().st_size for p in (tmp / "all_layers").glob("*/" + FRAME + ".*")}
    print(f"scene {sc.n_faces} triangles, frame {FRAME} 5376 x 5376, {a.runs} runs interleaved")
    print(f"RGB + depth, rendered and written:            {med['rgb_depth']:.3f} s   [baseline]")
    print(f"with semantic, instance and normals layers:   {med['all_layers']:.3f} s   {ratio:.2f}x (target <= 1.3x)")
    print("files: " + ", ".join(f"{k} {v / 2**20:.1f} MiB" for k, v in sorted(sizes.items())))
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps({"times_s": times, "median_s": med, "ratio": ratio, "bytes": sizes}, indent=1) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
