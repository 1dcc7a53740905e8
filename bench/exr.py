"""Benchmark: writing a 5376 x 5376 normal map (half float, 3 channels) and a float32 depth map as ZIP EXR,
whugen's own writer against the openexr package's, each reading back the same values.

    python bench/exr.py [--runs 3] [--json bench/out/exr.json]

The maps are the normals and the depth of frame 002_3 of the built-in town's demo flight. Baseline: the
`openexr` package (OpenEXR.File(...).write, ZIP compression, its global thread pool on every core), measured
in the same run, interleaved. The rule: keep whugen's writer only where it is at least 1.5x faster.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from whugen.flight import FlightConfig, plan_flight  # noqa: E402
from whugen.formats.exr import encode_exr, read_exr  # noqa: E402
from whugen.formats.png import default_threads  # noqa: E402
from whugen.render import render_frame  # noqa: E402
from whugen.scene.synth import SynthConfig, synth_town  # noqa: E402


def write_openexr(path, a):
    import OpenEXR
    if a.ndim == 2:
        channels = {"Y": a}
    else:
        channels = {"R": np.ascontiguousarray(a[:, :, 0]), "G": np.ascontiguousarray(a[:, :, 1]),
                    "B": np.ascontiguousarray(a[:, :, 2])}
    header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
    with OpenEXR.File(header, channels) as f:
        f.write(str(path))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "exr.json"))
    a = ap.parse_args()
    import OpenEXR
    OpenEXR.set_global_thread_count(default_threads())
    sc = synth_town(SynthConfig(seed=0))
    plan = plan_flight(FlightConfig(strips=3, images_per_strip=5), sc.bounds_xy, sc.ground_z_m)
    fr = render_frame(sc, plan.camera("002_3"), layers=("normals",))
    maps = {"normals_half": np.ascontiguousarray(fr.layers["normals"]), "depth_float": fr.depth_m.astype(np.float32)}
    tmp = Path(tempfile.mkdtemp(prefix="whugen-bench-exr-"))
    res = {}
    for key, arr in maps.items():
        times = {"openexr": [], "whugen": []}
        sizes = {}
        for _ in range(a.runs + 1):
            t = time.perf_counter()
            write_openexr(tmp / f"{key}-o.exr", arr)
            times["openexr"].append(time.perf_counter() - t)
            t = time.perf_counter()
            data = encode_exr(arr)
            (tmp / f"{key}-w.exr").write_bytes(data)
            times["whugen"].append(time.perf_counter() - t)
        times = {k: v[1:] for k, v in times.items()}        # the first run warms up (numba, thread pools)
        for k, suffix in (("openexr", "o"), ("whugen", "w")):
            back = read_exr(tmp / f"{key}-{suffix}.exr")
            assert back.dtype == arr.dtype and (back == arr).all(), (key, k)
            sizes[k] = (tmp / f"{key}-{suffix}.exr").stat().st_size
        med = {k: statistics.median(v) for k, v in times.items()}
        res[key] = {"times_s": times, "median_s": med, "bytes": sizes, "speedup": med["openexr"] / med["whugen"]}
        print(f"{key:13s} openexr {med['openexr']:.3f} s ({sizes['openexr'] / 2**20:.1f} MiB)  [baseline]   "
              f"whugen {med['whugen']:.3f} s ({sizes['whugen'] / 2**20:.1f} MiB)   {res[key]['speedup']:.2f}x")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    import shutil
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
