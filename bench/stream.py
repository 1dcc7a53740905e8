"""Benchmark: the disk peak and the time of a run that keeps only its multi-view and stereo sets
(``keep: [mvs, stereo]``: the full-size set streamed block by block) against a run that keeps everything.

    python bench/stream.py [--recipe demo.yaml] [--jobs 2] [--rounds 1] [--json bench/out/stream.json]

Each round runs the recipe both ways into fresh folders of one file system, one after the other (the order
turns each round), while a thread samples the file system's used bytes (statvfs, every 0.1 s) against what
was used before the run: the peak includes temporaries and everything else the run writes. The kept
outputs are what the streamed run leaves (its scene, sets, reports and the full-size set's camera files).
Targets (issue #32): the streamed run's peak at most the kept outputs plus 25 %; its time at most 1.1x
the whole run's. Both runs' sets are compared file by file.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from whugen.disk import folder_bytes, human_bytes  # noqa: E402
from whugen.parallel import ExecutorConfig  # noqa: E402
from whugen.recipe import PACKAGE_RECIPES, load_recipe, parse_recipe, run_recipe  # noqa: E402

BESIDE = {"whugen.log", ".journal.jsonl", ".whugen.lock"}


def _used(path) -> int:
    st = os.statvfs(path)
    return (st.f_blocks - st.f_bfree) * st.f_frsize


def _timed_run(rc, out: Path, jobs: int) -> dict:
    base = _used(out.parent)
    peak = [0]
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], _used(out.parent) - base)
            stop.wait(0.1)

    th = threading.Thread(target=sample, daemon=True)
    th.start()
    t0 = time.perf_counter()
    res = run_recipe(rc, out, executor=ExecutorConfig(jobs=jobs))
    seconds = time.perf_counter() - t0
    stop.set()
    th.join()
    peak[0] = max(peak[0], _used(out.parent) - base)
    return {"seconds": seconds, "peak": peak[0], "left": folder_bytes(out), "ok": res["ok"],
            "peak_frames": res["steps"]["render"].get("peak_frames")}


def _digests(root: Path) -> dict[str, str]:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name not in BESIDE and p.suffix != ".json"}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--recipe", default="demo.yaml")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--rounds", type=int, default=1)
    ap.add_argument("--work", default=None, help="a folder for the runs (default: a temporary one)")
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "stream.json"))
    args = ap.parse_args(argv)
    whole = load_recipe(PACKAGE_RECIPES / args.recipe if not Path(args.recipe).exists() else args.recipe)
    streamed = parse_recipe({**whole.data, "keep": ["mvs", "stereo"]}, whole.source)
    work = Path(args.work or tempfile.mkdtemp(prefix="whugen-stream-"))
    work.mkdir(parents=True, exist_ok=True)
    runs = {"whole": [], "streamed": []}
    same = None
    try:
        for r in range(args.rounds):
            order = [("whole", whole), ("streamed", streamed)]
            for name, rc in (order if r % 2 == 0 else order[::-1]):
                out = work / name
                shutil.rmtree(out, ignore_errors=True)
                got = _timed_run(rc, out, args.jobs)
                runs[name].append(got)
                print(f"round {r + 1} {name:8s}: {got['seconds']:6.1f} s, peak {human_bytes(got['peak'])}, "
                      f"left {human_bytes(got['left'])}, checks {'pass' if got['ok'] else 'FAIL'}", flush=True)
            same = all(_digests(work / "whole" / d) == _digests(work / "streamed" / d) for d in ("mvs", "stereo"))
    finally:
        if args.work is None:
            shutil.rmtree(work, ignore_errors=True)
    w = {k: min(x[k] for x in runs["whole"]) for k in ("seconds", "peak")}
    s = {k: min(x[k] for x in runs["streamed"]) for k in ("seconds", "peak")}
    kept = runs["streamed"][-1]["left"]
    res = {"recipe": args.recipe, "jobs": args.jobs, "rounds": args.rounds, "runs": runs,
           "kept_bytes": kept, "peak_over_kept": s["peak"] / kept, "whole_peak_over_kept": w["peak"] / kept,
           "time_ratio": s["seconds"] / w["seconds"], "sets_identical": same}
    print(f"\nkept outputs {human_bytes(kept)}; whole run's peak {human_bytes(w['peak'])} "
          f"({w['peak'] / kept:.2f}x the kept), streamed run's peak {human_bytes(s['peak'])} "
          f"(**{s['peak'] / kept:.2f}x** the kept; target <= 1.25x; at most {runs['streamed'][-1]['peak_frames']} "
          f"frames at once)")
    print(f"time: whole {w['seconds']:.1f} s, streamed {s['seconds']:.1f} s (**{s['seconds'] / w['seconds']:.2f}x**; "
          f"target <= 1.1x); multi-view and stereo sets identical file by file: {same}")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
