"""The held-out check of the bundled RED-Net checkpoint.

    python bench/rednet_heldout.py [--data DIR] [--max-tiles 24] [--json bench/out/rednet_heldout.json]

1. `whugen run rednet-heldout.yaml -o DIR` (a built-in town with a seed neither training nor any test uses;
   three-view 768 x 384 tiles with a 0.1 m interval; resumes if already there);
2. `whugen rednet eval DIR/mvs --split test` on ``--max-tiles`` tiles spread evenly over the test split
   (regions 2 and 3), with the defaults of `whugen validate` (planes at twice the interval, at most 256);
3. the same set with corrupted cameras (every tile's camera file given the full image's principal point,
   the classic cropping bug), through `whugen validate`, which must fail.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def corrupt(src: Path, dst: Path):
    from whugen.camera import Camera
    from whugen.formats.camfile import read_camfile, write_camfile

    if dst.exists():
        shutil.rmtree(dst)
    shutil.copytree(src, dst, ignore=shutil.ignore_patterns("validate_*"))
    for p in dst.rglob("Cams/*/*/*.txt"):
        cf = read_camfile(p)
        c = cf.camera
        # the full image's principal point: the tile's plus its window offset
        x0 = c.x0_px + cf.xoff_px + cf.col * c.width
        y0 = c.y0_px + cf.yoff_px + cf.row * c.height
        write_camfile(p, dataclasses.replace(cf, camera=Camera(c.Rwc, c.C_world, c.f_px, x0, y0, c.width, c.height)))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="rednet-heldout-data")
    ap.add_argument("--max-tiles", type=int, default=24)
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args()
    data = Path(a.data)
    whugen = [sys.executable, "-m", "whugen"]
    subprocess.run(whugen + ["run", "rednet-heldout.yaml", "-o", str(data), "--quiet"], check=True)
    from whugen.rednet.infer import evaluate, validate
    from whugen.rednet.metrics import format_table
    ck = {"checkpoint": a.checkpoint} if a.checkpoint else {}
    t = time.perf_counter()
    res = evaluate(data / "mvs", split="test", max_tiles=a.max_tiles, **ck)
    secs = time.perf_counter() - t
    print(format_table(res["rows"], f"held-out test split, {len(res['tiles'])} tiles ({secs:.0f} s)"))
    bad = data / "mvs-corrupted-cameras"
    corrupt(data / "mvs", bad)
    v = validate(bad, split="test", max_tiles=min(4, a.max_tiles), **ck)
    print(v["table"])
    print(f"validate on corrupted cameras: {'pass' if v['ok'] else 'FAIL'} (as it must)")
    good = validate(data / "mvs", split="test", max_tiles=min(4, a.max_tiles), **ck)
    print(f"validate on the sound set: {'pass' if good['ok'] else 'FAIL'}")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({"heldout": res["rows"], "tiles": res["tiles"], "seconds": secs,
                                            "corrupted": v["rows"], "corrupted_ok": v["ok"],
                                            "sound_validate_ok": good["ok"]}, indent=1, default=float))


if __name__ == "__main__":
    main()
