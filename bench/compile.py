"""Benchmark: what numba's first compile of the render kernels costs (what a fresh install pays once, and what
`whugen demo` on a fresh install includes), against the same calls from a warm cache.

    python bench/compile.py [--baseline-rev REV] [--json bench/out/compile.json]

The package is copied into a temporary folder without its cache files (``*.nbi``, ``*.nbc``); a fresh process
then renders a 256 x 256 nadir frame of a small town three ways, point-sampled, area-filtered and area lit,
each timed on its own (each compiles what the one before has not). A second fresh process makes the same
calls from the cache the first wrote. With ``--baseline-rev`` that revision's package (``git archive``) is
measured the same way after this one.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import json, sys, time
sys.path.insert(0, sys.argv[1])
t0 = time.perf_counter()
from whugen.camera import Camera
from whugen.render import render_frame
from whugen.scene.synth import SynthConfig, synth_town
town = synth_town(SynthConfig(size_x_m=150.0, size_y_m=150.0, seed=3))
cam = Camera.nadir([0.0, 0.0, town.ground_z_m + 550.0], 5500.0, 256, 256)
out = {"import_and_town_s": time.perf_counter() - t0}
for name, kw in (("point", {"texture_filter": "point"}), ("area", {}),
                 ("area_lit", {"lighting": {"sun_azimuth_deg": 135.0, "sun_elevation_deg": 45.0}})):
    t = time.perf_counter()
    render_frame(town, cam, **kw)
    out[name + "_s"] = time.perf_counter() - t
import whugen
out["code"] = str(whugen.__file__)
print(json.dumps(out))
"""


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--baseline-rev", help="a git revision measured the same way after this one")
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "compile.json"))
    a = ap.parse_args()
    res = {}
    frames = ("point_s", "area_s", "area_lit_s")
    with tempfile.TemporaryDirectory(prefix="whugen-bench-compile-") as d:
        roots = {"this": Path(d) / "this"}
        shutil.copytree(ROOT / "whugen", roots["this"] / "whugen",
                        ignore=shutil.ignore_patterns("*.nbi", "*.nbc", "*.pyc"))
        if a.baseline_rev:
            roots["baseline"] = Path(d) / "baseline"
            roots["baseline"].mkdir()
            tar = subprocess.run(["git", "-C", str(ROOT), "archive", a.baseline_rev, "whugen"], capture_output=True,
                                 check=True).stdout
            subprocess.run(["tar", "-x", "-C", str(roots["baseline"])], input=tar, check=True)
        for name, root in roots.items():
            for kind in ("cold", "warm"):
                r = subprocess.run([sys.executable, "-c", CHILD, str(root)], capture_output=True, text=True,
                                   check=True)
                got = res[f"{name}/{kind}"] = json.loads(r.stdout.strip().splitlines()[-1])
                assert Path(got["code"]).is_relative_to(root), got["code"]
                print(f"{name:8s} {kind}: " + ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in got.items()
                                                         if k.endswith("_s")), flush=True)
            print(f"{name:8s} the three frames: {sum(res[name + '/cold'][k] for k in frames):.1f} s compiling, "
                  f"{sum(res[name + '/warm'][k] for k in frames):.1f} s from the cache", flush=True)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
