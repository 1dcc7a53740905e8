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
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))

from frametask import FRAME, demo_town_and_plan, interleaved, medians  # noqa: E402


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "layers.json"))
    a = ap.parse_args()
    sc, plan = demo_town_and_plan()
    tmp = Path(tempfile.mkdtemp(prefix="whugen-bench-layers-"))
    times = interleaved(sc, plan, {"rgb_depth": {}, "all_layers": {"layers": "all"}}, tmp, a.runs)
    med = medians(times)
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
