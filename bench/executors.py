"""Benchmark: frames per minute with --jobs 1, --jobs 2 and a two-worker Dask LocalCluster, in one run,
and the scheduler's own overhead per task.

    python bench/executors.py [--frames 6] [--json bench/out/executors.json]

The demo town (0.8 x 0.8 km, seed 0) is built once; each executor renders and writes the same strip of
5376 x 5376 frames into a fresh folder (cluster start-up is timed apart from the frames). The outputs are
compared byte for byte. Overhead: 200 tasks that do nothing, through each executor, against a plain loop.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _noop(ctx, t):
    return t


def _data(root):
    skip = {"whugen.log", ".journal.jsonl", "render.json"}
    return {p.relative_to(root).as_posix(): p.read_bytes() for p in sorted(Path(root).rglob("*"))
            if p.is_file() and p.name not in skip}


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=6)
    ap.add_argument("--tasks", type=int, default=200)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    from whugen.flight import FlightConfig, plan_flight
    from whugen.parallel import ExecutorConfig, dask_client, run_tasks
    from whugen.steps.render import render_flight
    from whugen.scene.core import open_scene
    from whugen.scene.synth import SynthConfig, synth_town

    tmp = Path(tempfile.mkdtemp(prefix="whugen-bench-ex-"))
    try:
        synth_town(SynthConfig(size_x_m=800, size_y_m=800, seed=0)).save(tmp / "scene")
        sc = open_scene(tmp / "scene")
        plan = plan_flight(FlightConfig(strips=1, images_per_strip=a.frames), sc.bounds_xy, sc.ground_z_m)
        rows = {}
        for name, ex in (("jobs 1", ExecutorConfig(jobs=1)), ("jobs 2", ExecutorConfig(jobs=2)),
                         ("dask LocalCluster 2", ExecutorConfig(dask_local=2))):
            out = tmp / name.replace(" ", "_")
            startup = 0.0
            if ex.uses_dask:        # start the cluster apart, then hand its address to the render
                t = time.perf_counter()
                client, cluster = dask_client(ex)
                startup = time.perf_counter() - t
                ex = ExecutorConfig(scheduler=cluster.scheduler_address)
            t = time.perf_counter()
            render_flight(str(tmp / "scene"), plan, out, executor=ex, quiet=True)
            secs = time.perf_counter() - t
            if name.startswith("dask"):
                client.close()
                cluster.close()
            rows[name] = {"frames": a.frames, "seconds": secs, "frames_per_min": 60 * a.frames / secs,
                          "cluster_startup_s": startup}
            print(f"{name:22s}: {a.frames} frames in {secs:6.1f} s = {rows[name]['frames_per_min']:5.1f} frames/min"
                  + (f" (cluster start-up {startup:.1f} s apart)" if startup else ""), flush=True)
        ref = _data(tmp / "jobs_1")
        for name in rows:
            other = _data(tmp / name.replace(" ", "_"))
            rows[name]["identical_to_jobs_1"] = other == ref
        base = rows["jobs 1"]["frames_per_min"]
        for name, r in rows.items():
            print(f"{name:22s}: {r['frames_per_min'] / base:.2f} x jobs 1, byte-identical: {r['identical_to_jobs_1']}")
        # scheduler overhead per task
        n = a.tasks
        t = time.perf_counter()
        for i in range(n):
            _noop(None, i)
        plain = time.perf_counter() - t
        over = {}
        for name, ex in (("in process", ExecutorConfig(jobs=1)), ("jobs 2", ExecutorConfig(jobs=2)),
                         ("dask LocalCluster 2", ExecutorConfig(dask_local=2))):
            startup = 0.0
            if ex.uses_dask:
                t = time.perf_counter()
                client, cluster = dask_client(ex)
                startup = time.perf_counter() - t
                ex = ExecutorConfig(scheduler=cluster.scheduler_address)
            t = time.perf_counter()
            list(run_tasks(_noop, range(n), executor=ex, quiet=True))
            secs = time.perf_counter() - t
            if name.startswith("dask"):
                client.close()
                cluster.close()
            over[name] = {"per_task_ms": 1000 * (secs - plain) / n, "total_s": secs}
            print(f"overhead {name:22s}: {over[name]['per_task_ms']:.2f} ms per task ({n} no-op tasks in {secs:.2f} s)")
        if a.json:
            Path(a.json).parent.mkdir(parents=True, exist_ok=True)
            Path(a.json).write_text(json.dumps({"render": rows, "overhead": over}, indent=1))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
