"""Benchmark: peak RSS of rendering frames from tiled scene stores of growing extent.

    python bench/memory.py [--tile 100] [--json bench/out/memory.json]

For the demo town (0.8 x 0.8 km) and the WHU-sized town (6.7 x 2.2 km): build it region by region into a
tiled store (time, peak RSS of the build), then in a fresh process plan the paper's flight over it and render and
write two 5376 x 5376 frames (`whugen render` with the tiled store: each frame loads only the tiles it can
see). Peak RSS is the process's VmHWM.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from render import peak_rss_mib  # noqa: E402

TOWNS = {"demo": (800.0, 800.0), "whu": (6700.0, 2200.0)}


def build(kind, out, tile_m):
    """The town built region by region straight into a tiled store (`whugen scene synth --tile`)."""
    from whugen.scene.synth import SynthConfig, synth_town_to_store
    sx, sy = TOWNS[kind]
    t = time.perf_counter()
    info = synth_town_to_store(out, SynthConfig(size_x_m=sx, size_y_m=sy, seed=0), tile_m=tile_m)
    print(json.dumps({"triangles": info["n_faces"], "tile_pieces": len(info["tiles"]),
                      "build_s": time.perf_counter() - t, "build_peak_rss_mib": peak_rss_mib()}))


def render(scene_dir, out):
    from whugen.flight import FlightConfig, plan_flight
    from whugen.steps.render import render_flight
    from whugen.scene.core import open_scene
    ts = open_scene(scene_dir)
    plan = plan_flight(FlightConfig(strips=11), ts.bounds_xy, ts.ground_z_m)
    n_images = len(plan.images)
    mid = n_images // 2
    plan.images = plan.images[mid:mid + 2]
    t = time.perf_counter()
    render_flight(str(scene_dir), plan, out, scene_zmin_m=float(ts.bounds[0, 2]))
    print(json.dumps({"frames": 2, "frame_s": (time.perf_counter() - t) / 2, "render_peak_rss_mib": peak_rss_mib(),
                      "flight_images": n_images}))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--tile", type=float, default=100.0)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "memory.json"))
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        return build(a.child[1], Path(a.child[2]), a.tile) if a.child[0] == "build" else render(*a.child[1:])
    res = {}
    tmp = Path(tempfile.mkdtemp(prefix="whugen-mem-"))
    try:
        for kind in TOWNS:
            run = lambda *args: json.loads(subprocess.run(  # noqa: E731
                [sys.executable, __file__, "--tile", str(a.tile), "--child", *args], capture_output=True,
                text=True, check=True).stdout.strip().splitlines()[-1])
            r = run("build", kind, str(tmp / kind))
            r.update(run("render", str(tmp / kind), str(tmp / f"{kind}-out")))
            res[kind] = r
            print(f"{kind}: {TOWNS[kind][0]:g} x {TOWNS[kind][1]:g} m, {r['triangles']} triangles; built into "
                  f"{r['tile_pieces']} tile pieces in {r['build_s']:.1f} s (peak {r['build_peak_rss_mib']:.0f} MiB); "
                  f"rendering and writing frames from the tiles: {r['frame_s']:.2f} s per frame, peak RSS "
                  f"{r['render_peak_rss_mib']:.0f} MiB")
            shutil.rmtree(tmp / kind, ignore_errors=True)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
