"""Benchmark: one oblique frame (oblique5 camera 1, 40 degrees) against one nadir frame of the same
exposure, rendered and written; and cropping one exposure of five frames into the WHU-OMVS layout.

    python bench/oblique.py [--runs 3] [--size 2400] [--json bench/out/oblique.json]

The town is built at --size metres square so the obliques (which look 460 m out from 550 m) see town, not
sky. Times: the `whugen render` frame task for camera 3 (nadir, the baseline) and camera 1, interleaved in
one process, medians; peak RSS: fresh processes rendering the nadir exposure (`whugen render`, no rig) and
the five-camera exposure (`--rig oblique5`), and `whugen crop --layout omvs` of the exposure (GNU time).
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from whugen.flight import FlightConfig, plan_flight  # noqa: E402
from whugen.formats.atomic import recording  # noqa: E402
from whugen.render.raster import FrameBuffers  # noqa: E402
from whugen.scene.core import Scene  # noqa: E402
from whugen.steps.render import RenderSettings, _render_one  # noqa: E402


def timed(cmd) -> tuple[float, float]:
    t = time.perf_counter()
    r = subprocess.run(["/usr/bin/time", "-f", "%M"] + cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{r.stderr[-2000:]}")
    return time.perf_counter() - t, int(r.stderr.strip().splitlines()[-1]) / 1024


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--size", type=float, default=2400.0)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "oblique.json"))
    a = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="whugen-bench-oblique-"))
    wg = [sys.executable, "-m", "whugen", "-q"]
    build_s, _ = timed(wg + ["scene", "synth", "-o", str(tmp / "town"), "--size", str(a.size)])
    sc = Scene.load(tmp / "town")
    plan = plan_flight(FlightConfig(strips=1, images_per_strip=1, rig="oblique5"), sc.bounds_xy, sc.ground_z_m)
    st = RenderSettings(layers=("normals",))
    st.validate()
    out = tmp / "frames"
    for sub in ("Images", "Depths", "Cams", "Normals"):
        (out / sub).mkdir(parents=True)
    ctx = {"scene": sc, "plan": plan, "out": out, "settings": st, "buffers": FrameBuffers()}
    nadir, obl = "001_1-3", "001_1-1"
    for n in (nadir, obl):
        _render_one(ctx, n)           # warm-up
    times = {nadir: [], obl: []}
    cover = {}
    for _ in range(a.runs):
        for n in (nadir, obl):
            t = time.perf_counter()
            with recording():
                r = _render_one(ctx, n)
            times[n].append(time.perf_counter() - t)
            cover[n] = r["coverage"]
    med = {n: statistics.median(v) for n, v in times.items()}
    plain_s, plain_rss = timed(wg + ["render", "--scene", str(tmp / "town"), "-o", str(tmp / "nadir"), "--strips", "1",
                                     "--images-per-strip", "1"])
    rig_s, rig_rss = timed(wg + ["render", "--scene", str(tmp / "town"), "-o", str(tmp / "rig"), "--strips", "1",
                                 "--images-per-strip", "1", "--rig", "oblique5"])
    crop_s, crop_rss = timed(wg + ["crop", str(tmp / "rig"), "-o", str(tmp / "omvs"), "--layout", "omvs"])
    crops = sum(1 for _ in (tmp / "omvs").rglob("images/*/*.png"))
    res = {"town_m": a.size, "build_s": build_s, "median_s": med, "times_s": times, "coverage": cover,
           "ratio_oblique_to_nadir": med[obl] / med[nadir],
           "nadir_exposure": {"s": plain_s, "peak_rss_mib": plain_rss},
           "rig_exposure_5_frames": {"s": rig_s, "peak_rss_mib": rig_rss},
           "crop_exposure": {"s": crop_s, "peak_rss_mib": crop_rss, "crops": crops}}
    print(f"town {a.size:g} m built in {build_s:.0f} s; frames 5376 x 5376, 550 m, 0.1 m GSD; {a.runs} runs interleaved")
    print(f"nadir frame (camera 3), rendered and written:  {med[nadir]:.2f} s   [baseline]   coverage {cover[nadir]:.1%}")
    print(f"oblique frame (camera 1, 40 deg):              {med[obl]:.2f} s   {med[obl] / med[nadir]:.2f}x   "
          f"coverage {cover[obl]:.1%}")
    print(f"fresh process, nadir exposure (1 frame):  {plain_s:.1f} s, peak RSS {plain_rss:.0f} MiB")
    print(f"fresh process, rig exposure (5 frames):   {rig_s:.1f} s, peak RSS {rig_rss:.0f} MiB")
    print(f"crop --layout omvs of the exposure:       {crop_s:.1f} s, {crops} crops, peak RSS {crop_rss:.0f} MiB")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
