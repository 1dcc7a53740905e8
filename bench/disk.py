"""Benchmark: what a run is estimated to write against what it writes, and what the estimate costs.

    python bench/disk.py [--case demo|larger|both] [--jobs 2] [--json bench/out/disk.json]

Each case runs a recipe for real into a fresh folder (demo: recipes/demo.yaml, 15 frames of 5376 x 5376;
larger: the same town with 4 strips of 7 frames, 28 frames) and compares, step by step, the bytes written
with two estimates: the one `whugen run` makes before anything exists (the built-in town's typical bytes a
pixel, and its store's bytes a km²), and the one it makes once the scene is open (a probe of the scene:
whugen.steps.render.probe_bytes). The estimate's own time (the probe, the units' layout) is timed apart and
set against the run's. Target (issue #32): within 10 % of what is written.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from whugen.disk import folder_bytes, human_bytes  # noqa: E402
from whugen.flight import plan_flight  # noqa: E402
from whugen.parallel import ExecutorConfig  # noqa: E402
from whugen.recipe import PACKAGE_RECIPES, estimate_recipe, load_recipe, run_recipe  # noqa: E402
from whugen.scene.core import open_scene  # noqa: E402

FOLDERS = {"scene": "scene", "render": "fullsize", "crop": "mvs", "stereo": "stereo"}


def case(name: str, jobs: int, work: Path) -> dict:
    rc = load_recipe(PACKAGE_RECIPES / "demo.yaml")
    if name == "larger":
        rc.flight = dataclasses.replace(rc.flight, strips=4, images_per_strip=7)
    out = work / name
    typical = estimate_recipe(rc, out)
    t0 = time.perf_counter()
    res = run_recipe(rc, out, executor=ExecutorConfig(jobs=jobs))
    run_s = time.perf_counter() - t0
    sc = open_scene(out / "scene")
    plan = plan_flight(rc.flight, sc.bounds_xy, sc.ground_z_m)
    t1 = time.perf_counter()
    probed = estimate_recipe(rc, work / f"{name}-empty", scene=sc, plan=plan)
    est_s = time.perf_counter() - t1
    written = {step: folder_bytes(out / folder) for step, folder in FOLDERS.items()}
    rows = {}
    print(f"\n{name}: {len(plan.images)} frames, run {run_s:.0f} s on {jobs} process(es), checks "
          + ", ".join(f"{k} {'pass' if v else 'FAIL'}" for k, v in res["checks"].items()))
    print(f"  {'step':8s} {'written':>10s} {'typical':>10s} {'ratio':>6s} {'probe':>10s} {'ratio':>6s}")
    for step, w in written.items():
        t = typical.steps.get(step, 0.0)
        p = probed.steps.get(step) if step != "scene" else None
        rows[step] = {"written": w, "typical": t, "probe": p}
        print(f"  {step:8s} {human_bytes(w):>10s} {human_bytes(t):>10s} {t / w:6.3f} "
              + (f"{human_bytes(p):>10s} {p / w:6.3f}" if p is not None else f"{'':>10s} {'':>6s}"))
    tw = sum(written.values())
    tp = sum(v for k, v in probed.steps.items()) + written["scene"]
    print(f"  {'total':8s} {human_bytes(tw):>10s} {human_bytes(typical.total):>10s} {typical.total / tw:6.3f} "
          f"{human_bytes(tp):>10s} {tp / tw:6.3f}")
    print(f"  the estimate on the open scene took {est_s:.1f} s: {est_s / run_s:.1%} of the run "
          f"(the run makes it once, before the render, which takes its probe)")
    return {"frames": len(plan.images), "run_s": run_s, "estimate_s": est_s, "steps": rows}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--case", choices=["demo", "larger", "both"], default="both")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "disk.json"))
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="whugen-disk-"))
    try:
        out = {c: case(c, args.jobs, work) for c in (["demo", "larger"] if args.case == "both" else [args.case])}
    finally:
        shutil.rmtree(work, ignore_errors=True)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(out, indent=1) + "\n")


if __name__ == "__main__":
    main()
