"""Benchmark: the DSM and true orthophoto of the WHU-sized town (6.7 x 2.2 km, a tiled store), time and peak
memory, against rendering one 5376 x 5376 frame of the same store in the same run.

    python bench/dsm.py [--gsd 0.1] [--store DIR] [--json bench/out/dsm.json]

The store is built with `whugen scene synth --preset whu --tile 100` unless --store names one. Each
measurement runs in a fresh process (peak RSS = its VmHWM): `whugen dsm STORE -o dsm.tif --ortho ortho.tif
--gsd G`, and `whugen render` of one frame of the paper's flight over the store.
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


def timed(cmd) -> tuple[float, float]:
    """(wall seconds, peak RSS MiB) of a command in a fresh process (GNU time's maximum resident set)."""
    t = time.perf_counter()
    r = subprocess.run(["/usr/bin/time", "-f", "%M"] + cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    return wall, int(r.stderr.strip().splitlines()[-1]) / 1024


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--gsd", type=float, default=0.1)
    ap.add_argument("--store", default=None)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "dsm.json"))
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="whugen-bench-dsm-"))
    wg = [sys.executable, "-m", "whugen", "-q"]
    store = Path(a.store) if a.store else tmp / "whu-town"
    if not a.store:
        build_s, build_rss = timed(wg + ["scene", "synth", "--preset", "whu", "--tile", "100", "-o", str(store)])
        print(f"built the WHU-sized town in {build_s:.0f} s ({build_rss:.0f} MiB)")
    frame_s, frame_rss = timed(wg + ["render", "--scene", str(store), "-o", str(tmp / "fs"), "--strips", "1",
                                     "--images-per-strip", "1"])
    dsm_s, dsm_rss = timed(wg + ["dsm", str(store), "-o", str(tmp / "dsm.tif"), "--ortho", str(tmp / "ortho.tif"),
                                 "--gsd", str(a.gsd)])
    import rasterio
    with rasterio.open(tmp / "dsm.tif") as ds:
        cols, rows = ds.width, ds.height
    sizes = {p.name: p.stat().st_size for p in (tmp / "dsm.tif", tmp / "ortho.tif")}
    res = {"gsd_m": a.gsd, "cols": cols, "rows": rows, "cells": cols * rows, "dsm_and_ortho_s": dsm_s,
           "dsm_peak_rss_mib": dsm_rss, "one_frame_s": frame_s, "one_frame_peak_rss_mib": frame_rss,
           "ratio_to_one_frame": dsm_s / frame_s, "cells_per_s": cols * rows / dsm_s, "bytes": sizes}
    print(f"one 5376 x 5376 frame from the store (plan, render, write; fresh process): {frame_s:.1f} s, "
          f"{frame_rss:.0f} MiB   [baseline]")
    print(f"DSM + true orthophoto, {cols:,} x {rows:,} cells of {a.gsd:g} m: {dsm_s:.0f} s "
          f"({dsm_s / frame_s:.1f}x the frame; {cols * rows / dsm_s / 1e6:.1f} M cells/s), peak RSS {dsm_rss:.0f} MiB")
    print("files: " + ", ".join(f"{k} {v / 2**30:.2f} GiB" for k, v in sizes.items()))
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
