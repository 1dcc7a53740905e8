"""Benchmark: the whole pipeline on one flight in one run, each step against the render's time per frame.

    python bench/pipeline.py [--strips 5 --images 7] [--jobs 1] [--json bench/out/pipeline.json]

The built-in town (0.8 x 0.8 km, seed 0) and, by default, 5 strips of 7 images of 5376 x 5376 px at 550 m,
0.1 m GSD, 90 % / 80 % overlap: 35 frames, 15 five-view units, 30 stereo pairs (the demo flight, 3 x 5, has
3 units, too few to show how units share frames in a real flight). Every step runs in a fresh process of its own, one
after the other, nothing else running: render, crop (five-view units of 768 x 384 tiles), stereo, and
`whugen check` of the full-size, multi-view and stereo sets. A step's time is measured inside its process
around the library call (interpreter start-up and imports left out, the rest, such as opening the set, in)
and its peak RSS is the process's VmHWM. Per-item times are divided by the render's time per frame of the
same run (the targets of issue #19: a unit <= 1, a pair <= 1, check <= 0.5, every step's peak RSS <= 2 GB).

It then projects the paper's recipe (recipes/whu.yaml: 11 strips over the 6.7 x 2.2 km town, 1,776
frames) from the counts of its plan: on this machine, and on N machines of 16 cores at the per-core rates
measured here (assuming the steps scale with cores, as they do across processes, and storage keeps up).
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
sys.path.insert(0, str(ROOT))

STEP = r'''
import json, sys, time
from pathlib import Path
args = json.loads(sys.argv[1])
from whugen.parallel import ExecutorConfig
ex = ExecutorConfig(jobs=args["jobs"])
t0 = time.perf_counter()
step = args["step"]
if step == "render":
    from whugen.flight import FlightConfig, plan_flight
    from whugen.scene.core import Scene
    from whugen.steps.render import render_flight
    sc = Scene.load(args["scene"])
    plan = plan_flight(FlightConfig(strips=args["strips"], images_per_strip=args["images"]), sc.bounds_xy, sc.ground_z_m)
    res = render_flight(args["scene"] if ex.parallel else sc, plan, args["out"], executor=ex, scene_meta=sc.meta)
    items = res["frames"]
elif step == "crop":
    from whugen.steps.crop import CropConfig, crop
    res = crop(args["src"], args["out"], CropConfig(views=5), executor=ex)
    items = res["units"]
elif step == "stereo":
    from whugen.steps.stereo import stereo
    res = stereo(args["src"], args["out"], executor=ex)
    items = res["pairs"]
else:
    from whugen.dataset.check import check
    rep = check(args["src"])
    assert rep.ok, [c for c in rep.checks if not c["ok"]]
    items = None
seconds = time.perf_counter() - t0
hwm = [int(l.split()[1]) for l in Path("/proc/self/status").read_text().splitlines() if l.startswith("VmHWM")][0]
print(json.dumps({"seconds": seconds, "items": items, "peak_rss_mib": hwm / 1024}))
'''


def run_step(**args) -> dict:
    r = subprocess.run([sys.executable, "-c", STEP, json.dumps(args)], capture_output=True, text=True, cwd=ROOT)
    if r.returncode != 0:
        raise SystemExit(f"step {args['step']} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def paper_counts() -> dict:
    """Frames, five-view units and stereo pairs of recipes/whu.yaml, from its plan (no rendering)."""
    from whugen.flight import plan_flight
    from whugen.recipe import PACKAGE_RECIPES, load_recipe
    rc = load_recipe(PACKAGE_RECIPES / "whu.yaml")
    c = rc.synth
    bounds = (-c.size_x_m / 2, -c.size_y_m / 2, c.size_x_m / 2, c.size_y_m / 2)
    plan = plan_flight(rc.flight, bounds, 0.0)
    per = {}
    for im in plan.images:
        per[im.strip] = max(per.get(im.strip, 0), im.index)
    strips = sorted(per)
    units = sum(per[s] - 2 for s in strips[1:-1])
    pairs = sum(n - 1 for n in per.values())
    return {"frames": len(plan.images), "strips": len(strips), "units": units, "pairs": pairs}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--strips", type=int, default=5)
    ap.add_argument("--images", type=int, default=7)
    ap.add_argument("--jobs", type=int, default=1)
    ap.add_argument("--keep", default=None, help="Keep the sets in this folder (default: a temporary one).")
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "pipeline.json"))
    args = ap.parse_args(argv)
    from whugen.parallel import cpu_count
    from whugen.scene.synth import SynthConfig, synth_town

    work = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="whugen-pipeline-"))
    for sub in ("fullsize", "mvs", "stereo"):
        shutil.rmtree(work / sub, ignore_errors=True)
    scene = work / "scene"
    if not (scene / "scene.json").exists():
        synth_town(SynthConfig(seed=0)).save(scene)
    common = {"jobs": args.jobs, "strips": args.strips, "images": args.images}
    res = {"machine": {"cores": cpu_count()}, "flight": {"strips": args.strips, "images_per_strip": args.images},
           "jobs": args.jobs, "steps": {}}
    steps = [("render", {"scene": str(scene), "out": str(work / "fullsize")}),
             ("crop", {"src": str(work / "fullsize"), "out": str(work / "mvs")}),
             ("stereo", {"src": str(work / "fullsize"), "out": str(work / "stereo")}),
             ("check fullsize", {"src": str(work / "fullsize")}),
             ("check mvs", {"src": str(work / "mvs")}),
             ("check stereo", {"src": str(work / "stereo")})]
    for name, extra in steps:
        r = run_step(step=name.split()[0], **common, **extra)
        res["steps"][name] = r
        print(f"{name:15s} {r['seconds']:7.2f} s  peak RSS {r['peak_rss_mib']:6.0f} MiB"
              + (f"  {r['items']} items" if r["items"] else ""))
    st = res["steps"]
    frame_s = st["render"]["seconds"] / st["render"]["items"]
    per = {"render s per frame": frame_s,
           "crop s per unit": st["crop"]["seconds"] / st["crop"]["items"],
           "stereo s per pair": st["stereo"]["seconds"] / st["stereo"]["items"],
           "check s per frame (full-size)": st["check fullsize"]["seconds"] / st["render"]["items"],
           "check s per unit (multi-view)": st["check mvs"]["seconds"] / st["crop"]["items"],
           "check s per pair (stereo)": st["check stereo"]["seconds"] / st["stereo"]["items"]}
    targets = {"crop s per unit": 1.0, "stereo s per pair": 1.0, "check s per frame (full-size)": 0.5,
               "check s per unit (multi-view)": 0.5, "check s per pair (stereo)": 0.5}
    res["per_item"] = per
    res["ratios_to_render_frame"] = {k: v / frame_s for k, v in per.items()}
    check_total = sum(st[k]["seconds"] for k in ("check fullsize", "check mvs", "check stereo"))
    res["ratios_to_render_frame"]["check, all three sets, per frame"] = check_total / st["render"]["items"] / frame_s
    print("\nper item, and as a multiple of the render's time per frame (target)")
    for k, v in per.items():
        t = targets.get(k)
        print(f"  {k:32s} {v:6.3f} s  {v / frame_s:5.2f}x" + (f"  (<= {t})" if t else ""))
    print(f"  {'check, all three sets, per frame':32s} {check_total / st['render']['items']:6.3f} s  "
          f"{res['ratios_to_render_frame']['check, all three sets, per frame']:5.2f}x")
    worst = max(r["peak_rss_mib"] for r in st.values())
    print(f"  largest peak RSS of a step: {worst:.0f} MiB (<= 2048)")
    # the paper's recipe
    counts = paper_counts()
    cores = cpu_count()
    secs = {"render": counts["frames"] * per["render s per frame"], "crop": counts["units"] * per["crop s per unit"],
            "stereo": counts["pairs"] * per["stereo s per pair"],
            "check": counts["frames"] * check_total / st["render"]["items"]}
    total = sum(secs.values())
    res["paper_recipe"] = {"counts": counts, "this_machine_hours": {k: v / 3600 for k, v in secs.items()},
                           "this_machine_total_hours": total / 3600,
                           "core_hours": total * cores / 3600}
    print(f"\nrecipes/whu.yaml: {counts['frames']} frames, {counts['units']} five-view units, {counts['pairs']} pairs")
    print("  on this machine (" + ", ".join(f"{k} {v / 3600:.2f} h" for k, v in secs.items()) + f"): {total / 3600:.2f} h")
    for n in (1, 4, 10):
        m = total * cores / (16 * n) / 60
        res["paper_recipe"][f"on_{n}_16core_machines_minutes"] = m
        print(f"  on {n} machine{'s' if n > 1 else ''} of 16 cores: {m:.1f} min")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=1))
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
