"""Benchmark: `whugen scene import` of OSGB productions of growing size, time and peak memory.

    python bench/import.py [--sizes 4,24,96] [--quads 48] [--tex 512] [--json bench/out/import.json]

Productions of 4, 24 and 96 tiles (2 x 2, 6 x 4, 12 x 8 tiles of 120 m, each tile a root, a PagedLOD level and
four finest files of textured height field with a JPEG texture of their own, embedded) are built with the
real osgconv, as the tests build theirs (tests/productions.py). Each is imported in a fresh process:

* baseline: the production held in memory whole (``load_osgb``, the import before streaming) and saved;
* the streaming import (`whugen scene import`) with ``--jobs 1`` and ``--jobs 2``;

and one frame of the paper's camera (5376 x 5376, 10 cm per pixel, 550 m up) over the store's middle is
rendered and written from the store. Peak RSS: the largest resident set of any process of the import (the
main process, its workers, osgconv) and of their sum, sampled every 20 ms (psutil); the render's is its
process's VmHWM. Ratios are against the baseline of the same run.
"""
from __future__ import annotations

import argparse
import json
import shutil
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

from render import peak_rss_mib  # noqa: E402

SHAPES = {4: (2, 2), 24: (6, 4), 96: (12, 8)}


def _sample_tree(proc, out: dict, stop: threading.Event):
    """Peak RSS (MiB) of the largest process and of the sum over ``proc`` and its descendants."""
    import psutil
    try:
        root = psutil.Process(proc.pid)
    except psutil.NoSuchProcess:
        return
    while not stop.is_set():
        try:
            ps = [root] + root.children(recursive=True)
            rss = []
            for p in ps:
                try:
                    rss.append(p.memory_info().rss)
                except psutil.Error:
                    pass
            if rss:
                out["max_process_mib"] = max(out.get("max_process_mib", 0.0), max(rss) / 2**20)
                out["sum_mib"] = max(out.get("sum_mib", 0.0), sum(rss) / 2**20)
        except psutil.Error:
            pass
        stop.wait(0.02)


def measured(cmd) -> dict:
    """Run ``cmd``; its wall time, its last stdout line (JSON) and the peak RSS of its process tree."""
    t = time.perf_counter()
    p = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    peaks, stop = {}, threading.Event()
    th = threading.Thread(target=_sample_tree, args=(p, peaks, stop), daemon=True)
    th.start()
    out, err = p.communicate()
    stop.set()
    th.join()
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed: {err.strip().splitlines()[-1] if err.strip() else p.returncode}")
    res = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    res.update(wall_s=time.perf_counter() - t, **peaks)
    return res


def child_baseline(prod, store):
    from whugen.scene.osgb import load_osgb
    sc, _ = load_osgb(prod)
    sc.save(store)
    print(json.dumps({"triangles": sc.n_faces, "atlas_px": list(sc.atlas.shape[:2]), "vmhwm_mib": peak_rss_mib()}))


def child_import(prod, store, jobs):
    from whugen.parallel import ExecutorConfig
    from whugen.steps.imports import import_scene
    r = import_scene([prod], store, executor=ExecutorConfig(jobs=int(jobs)))
    print(json.dumps({"triangles": r["triangles"], "pieces": r["pieces"], "vmhwm_mib": peak_rss_mib()}))


def child_render(store, out):
    import numpy as np
    from whugen.flight import FlightConfig, plan_flight
    from whugen.scene.core import open_scene
    from whugen.steps.render import render_flight
    ts = open_scene(store)
    x0, y0, x1, y1 = ts.bounds_xy
    plan = plan_flight(FlightConfig(strips=1), ts.bounds_xy, ts.ground_z_m)
    mid = min(plan.images, key=lambda im: float(np.hypot(im.C_world[0] - (x0 + x1) / 2, im.C_world[1] - (y0 + y1) / 2)))
    plan.images = [mid]
    t = time.perf_counter()
    render_flight(str(store), plan, out, scene_zmin_m=float(ts.bounds[0, 2]))
    print(json.dumps({"frame_s": time.perf_counter() - t, "vmhwm_mib": peak_rss_mib()}))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="4,24,96")
    ap.add_argument("--quads", type=int, default=48, help="quads a side of each finest file")
    ap.add_argument("--tex", type=int, default=512, help="texture pixels a side of each finest file")
    ap.add_argument("--baseline-max", type=int, default=96, help="largest production the baseline imports")
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "import.json"))
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.child:
        fn = {"baseline": child_baseline, "import": child_import, "render": child_render}[a.child[0]]
        return fn(*a.child[1:])
    from productions import build_production
    me = [sys.executable, __file__, "--child"]
    res = {"quads": a.quads, "tex_px": a.tex, "runs": {}}
    tmp = Path(tempfile.mkdtemp(prefix="whugen-import-"))
    try:
        for n in [int(s) for s in a.sizes.split(",")]:
            nx, ny = SHAPES[n]
            t = time.perf_counter()
            build_production(tmp / f"p{n}", tmp / f"src{n}", nx, ny, quads=a.quads, tex_px=a.tex)
            shutil.rmtree(tmp / f"src{n}")
            r = {"tiles": n, "build_s": time.perf_counter() - t}
            if n <= a.baseline_max:
                r["baseline"] = measured(me + ["baseline", str(tmp / f"p{n}"), str(tmp / f"b{n}")])
                shutil.rmtree(tmp / f"b{n}")
            for jobs in (1, 2):
                store = tmp / f"s{n}-{jobs}"
                r[f"jobs{jobs}"] = m = measured(me + ["import", str(tmp / f"p{n}"), str(store), str(jobs)])
                m["tiles_per_min"] = n / m["wall_s"] * 60
                if jobs == 1:
                    m["render"] = measured(me + ["render", str(store), str(tmp / f"r{n}")])
                    shutil.rmtree(tmp / f"r{n}")
                shutil.rmtree(store)
            shutil.rmtree(tmp / f"p{n}")
            res["runs"][str(n)] = r
            b = r.get("baseline")
            j1, j2 = r["jobs1"], r["jobs2"]
            print(f"{n} tiles, {j1['triangles']:,} triangles (built in {r['build_s']:.0f} s):"
                  + (f" baseline (whole in memory) {b['wall_s']:.1f} s, peak {b['max_process_mib']:.0f} MiB;" if b else "")
                  + f" streamed --jobs 1 {j1['wall_s']:.1f} s ({j1['tiles_per_min']:.0f} tiles/min), peak "
                  f"{j1['max_process_mib']:.0f} MiB a process, {j1['sum_mib']:.0f} MiB together"
                  + (f" ({j1['max_process_mib'] / b['max_process_mib']:.2f}x the baseline's)" if b else "")
                  + f"; --jobs 2 {j2['wall_s']:.1f} s ({j2['tiles_per_min']:.0f} tiles/min, "
                  f"{j1['wall_s'] / j2['wall_s']:.2f}x faster), peak {j2['max_process_mib']:.0f} MiB a process, "
                  f"{j2['sum_mib']:.0f} MiB together; one 5376 x 5376 frame from the store: {j1['render']['frame_s']:.1f} s, "
                  f"peak {j1['render']['vmhwm_mib']:.0f} MiB", flush=True)
        runs = res["runs"]
        ks = sorted(runs, key=int)
        if len(ks) > 1:
            lo, hi = runs[ks[0]]["jobs1"]["max_process_mib"], runs[ks[-1]]["jobs1"]["max_process_mib"]
            print(f"streamed import peak, {ks[-1]} tiles against {ks[0]}: {hi / lo:.2f}x (target <= 1.25x, "
                  f"and <= 1536 MiB: {hi:.0f} MiB)")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
