"""`whugen check` of a run's three sets (full-size, multi-view, stereo), timed in fresh processes (nothing
cached between runs), against the same check of another revision measured in the same run.

    python bench/check.py --run whugen-demo --baseline-rev HEAD~20 --runs 2

The baseline revision is checked out into a temporary git worktree and imported from there; each check runs
in its own `python -c`, alternating the two revisions, so both see the same page cache. Prints the seconds
of each run and the ratio of the medians, per set and for the three together.
"""
from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SETS = ("fullsize", "mvs", "stereo")
TIMER = ("import sys, time; sys.path.insert(0, sys.argv[1]); from whugen.dataset.check import check; "
         "t = time.perf_counter(); r = check(sys.argv[2], report_json=sys.argv[3] + '.json', "
         "report_png=sys.argv[3] + '.png'); print(time.perf_counter() - t, r.ok)")


def time_check(code_root: Path, folder: Path, scratch: Path) -> tuple[float, bool]:
    out = subprocess.run([sys.executable, "-c", TIMER, str(code_root), str(folder), str(scratch / "report")],
                         capture_output=True, text=True, check=True).stdout.split()
    return float(out[-2]), out[-1] == "True"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--run", type=Path, required=True, help="a `whugen run` / `whugen demo` output folder")
    ap.add_argument("--baseline-rev", default=None, help="git revision to compare with (default: none)")
    ap.add_argument("--runs", type=int, default=2)
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        roots = {"this": ROOT}
        if a.baseline_rev:
            base = tmp / "baseline"
            subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base), a.baseline_rev],
                           check=True, capture_output=True)
            roots["baseline"] = base
        try:
            times = {(k, s): [] for k in roots for s in SETS}
            for _ in range(a.runs):
                for s in SETS:
                    for k, root in roots.items():
                        sec, ok = time_check(root, a.run / s, tmp)
                        times[k, s].append(sec)
                        print(f"{k:9s} {s:9s} {sec:6.2f} s  {'pass' if ok else 'FAIL'}", flush=True)
            med = {key: statistics.median(v) for key, v in times.items()}
            for s in SETS:
                line = f"{s:9s} this {med['this', s]:.2f} s"
                if "baseline" in roots:
                    line += f", baseline {med['baseline', s]:.2f} s: {med['this', s] / med['baseline', s]:.2f}x"
                print(line)
            if "baseline" in roots:
                t, b = (sum(med[k, s] for s in SETS) for k in ("this", "baseline"))
                print(f"all three  this {t:.2f} s, baseline {b:.2f} s: {t / b:.2f}x")
        finally:
            if a.baseline_rev:
                subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tmp / "baseline")],
                               capture_output=True)


if __name__ == "__main__":
    main()
