"""Benchmark: three 5376 x 5376 frames rendered from an imported OSGB store (24 tiles, 3 cm texels), their
time and peak memory, against another revision measured in the same run.

    python bench/store_frames.py --baseline-rev HEAD~1 [--runs 2] [--json bench/out/store_frames.json]

The production (6 x 4 tiles, 48 quads a side, 512-texel textures: `tests/productions.py`) is made with
osgconv and imported once, by this revision. Each measurement is a fresh process (`--child`) that plans one
strip over the store and writes its three middle frames with `whugen render`'s code (`render_flight`):
unlit and lit with the default area filter, and unlit point-sampled. Peak memory is the process's VmHWM.
The baseline revision is checked out into a temporary git worktree; both revisions' first run of each kind
warms numba's cache and is not counted. The frames of the two revisions are compared byte for byte.

A second child opens the store and renders the middle frame twice in one process (`render_frame` of the
camera's view): the first frame of a freshly opened scene against the next; ``--first-runs`` such processes
(the revisions in turn, after one warm-up each) give the median ratio. It is measured twice: in a fresh
process (the first frame also loads the render kernels from numba's cache), and in a process that has
loaded them first, by a small frame of a corner of the store opened as another instance (whose pieces and
pyramids are its own): what opening the store itself costs.
``--kinds point,area`` times only those kinds (none: ``--kinds ,``).
"""
from __future__ import annotations

import argparse
import hashlib
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
KINDS = ("area", "area-lit", "point")


def _plan(store):
    from whugen.flight import FlightConfig, plan_flight
    from whugen.scene.core import open_scene
    ts = open_scene(store)
    plan = plan_flight(FlightConfig(strips=1), ts.bounds_xy, ts.ground_z_m)
    m = len(plan.images) // 2
    plan.images = plan.images[m - 1:m + 2]
    return ts, plan


def child_frames(store, out, kind):
    from whugen.steps.render import RenderSettings, render_flight
    from render import peak_rss_mib     # (after whugen: bench/render.py puts this checkout on the path)
    ts, plan = _plan(store)
    st = RenderSettings(texture_filter="point" if kind == "point" else "area",
                        lighting={} if kind == "area-lit" else None)
    t = time.perf_counter()
    render_flight(store, plan, out, st, scene_zmin_m=float(ts.bounds[0, 2]))
    digest = hashlib.sha1(b"".join(p.read_bytes() for p in sorted(Path(out, "Images").iterdir()))).hexdigest()
    import whugen
    print(json.dumps({"s": time.perf_counter() - t, "vmhwm_mib": peak_rss_mib(), "images_sha1": digest,
                      "code": str(Path(whugen.__file__).parents[1])}))


def child_first(store, loaded="fresh"):
    from whugen.render import render_frame
    from render import peak_rss_mib
    if loaded == "loaded":      # the kernels loaded first: a small frame of the store opened by another instance
        from whugen.camera import Camera
        from whugen.scene.core import open_scene
        other = open_scene(store)
        b = other.bounds_xy
        cam0 = Camera.nadir([b[0] + 30.0, b[1] + 30.0, other.ground_z_m + 300.0], 3000.0, 256, 256)
        render_frame(other.for_camera(cam0), cam0)
        del other
    ts, plan = _plan(store)
    cam = plan.camera(plan.images[1])
    times = []
    for _ in range(2):
        t = time.perf_counter()
        render_frame(ts.for_camera(cam), cam)
        times.append(time.perf_counter() - t)
    print(json.dumps({"first_s": times[0], "next_s": times[1], "vmhwm_mib": peak_rss_mib()}))


def _child(root: Path, *args) -> dict:
    import os
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]))
    r = subprocess.run([sys.executable, __file__, "--child", *map(str, args)], capture_output=True, text=True,
                       env=env)
    if r.returncode:
        raise SystemExit(f"{root}: {' '.join(map(str, args))} failed:\n{r.stderr[-3000:]}")
    return json.loads(r.stdout.strip().splitlines()[-1])


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--baseline-rev", default=None, help="git revision to compare with (default: none)")
    ap.add_argument("--runs", type=int, default=2)
    ap.add_argument("--first-runs", type=int, default=3, help="fresh processes for the first frame (median)")
    ap.add_argument("--kinds", default=",".join(KINDS), help="the frame kinds to time (default: all)")
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "store_frames.json"))
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        return {"frames": child_frames, "first": child_first}[a.child[0]](*a.child[1:])
    sys.path.insert(0, str(ROOT / "tests"))
    sys.path.insert(0, str(ROOT))
    from productions import build_production
    from whugen.parallel import ExecutorConfig
    from whugen.steps.imports import import_scene
    tmp = Path(tempfile.mkdtemp(prefix="whugen-store-frames-"))
    roots = {"this": ROOT}
    try:
        build_production(tmp / "prod", tmp / "src", 6, 4, quads=48, tex_px=512)
        import_scene([tmp / "prod"], tmp / "store", executor=ExecutorConfig(jobs=2))
        if a.baseline_rev:
            roots["baseline"] = tmp / "baseline"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(roots["baseline"]),
                            a.baseline_rev], check=True, capture_output=True)
        res = {}
        kinds = [k for k in a.kinds.split(",") if k]
        for kind in kinds:
            for name, root in roots.items():
                runs = []
                for i in range(a.runs + 1):
                    shutil.rmtree(tmp / "out", ignore_errors=True)
                    r = _child(root, "frames", tmp / "store", tmp / "out", kind)
                    if i:
                        runs.append(r)
                    assert Path(r["code"]).resolve() == root.resolve(), (r["code"], root)
                    print(f"{name:8s} {kind:8s} 3 frames {r['s']:6.2f} s, peak {r['vmhwm_mib']:6.0f} MiB"
                          + ("" if i else " (warm-up)"), flush=True)
                res[name, kind] = {"s": statistics.median(x["s"] for x in runs),
                                   "vmhwm_mib": max(x["vmhwm_mib"] for x in runs),
                                   "images_sha1": runs[-1]["images_sha1"]}
        firsts = (("first", "fresh", "a fresh process"),
                  ("first-loaded", "loaded", "a process with its kernels loaded"))
        for i in range(a.first_runs + 1):       # the revisions in turn, each run a fresh process
            for key, loaded, what in firsts:
                for name, root in roots.items():
                    r = _child(root, "first", tmp / "store", loaded)
                    if i == 0:                  # a warm-up: numba's cache made where no frames run made it
                        continue
                    r["ratio"] = r["first_s"] / r["next_s"]
                    res.setdefault((name, key), {"runs": []})["runs"].append(r)
                    print(f"{name:8s} first frame of the store in {what} {r['first_s']:.2f} s, the next "
                          f"{r['next_s']:.2f} s ({r['ratio']:.2f}x)", flush=True)
        for key, _, what in firsts:
            for name in roots:
                f = res[name, key]
                f["median_ratio"] = statistics.median(x["ratio"] for x in f["runs"])
                print(f"{name:8s} first frame against the next in {what}, median of {a.first_runs}: "
                      f"{f['median_ratio']:.2f}x")
        for kind in kinds:
            t = res["this", kind]
            line = f"{kind:8s} this {t['s']:.2f} s, {t['vmhwm_mib']:.0f} MiB"
            if "baseline" in roots:
                b = res["baseline", kind]
                line += (f"; baseline {b['s']:.2f} s, {b['vmhwm_mib']:.0f} MiB: time {t['s'] / b['s']:.2f}x, "
                         f"peak {t['vmhwm_mib'] / b['vmhwm_mib']:.2f}x, images "
                         + ("identical" if t["images_sha1"] == b["images_sha1"] else "DIFFER"))
            print(line)
        for kind in [k for k in ("area", "area-lit") if k in kinds and "point" in kinds]:
            print(f"{kind} against point, this revision: {res['this', kind]['s'] / res['this', 'point']['s']:.2f}x")
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({f"{k[0]}/{k[1]}": v for k, v in res.items()}, indent=1) + "\n")
    finally:
        if a.baseline_rev:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(roots["baseline"])],
                           capture_output=True)
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
