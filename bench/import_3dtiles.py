"""Benchmark: `whugen scene import tileset.json` of 3D Tiles tilesets of growing size, time and peak memory.

    python bench/import_3dtiles.py [--sizes 4,16,64] [--quads 48] [--tex 512] [--json bench/out/import_3dtiles.json]

Tilesets of 4, 16, 64 and 256 leaves (2 x 2 to 16 x 16 b3dm tiles of 100 m, each a textured height field of
quads x quads quads with a PNG texture of its own and an RTC_CENTER, in ECEF) are built as the tests build
theirs (tests/tilesets.py) and imported in a fresh process with ``--jobs 1`` and ``--jobs 2``. Peak RSS: the
largest resident set of any process of the import and of their sum, sampled every 20 ms (bench/import.py's
sampler). The streaming target (issue #30): peak memory flat in the tileset's size.
"""
from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "bench"))

from render import peak_rss_mib  # noqa: E402

SHAPES = {4: (2, 2), 16: (4, 4), 64: (8, 8), 256: (16, 16)}


def child_import(ts, store, jobs):
    from whugen.parallel import ExecutorConfig
    from whugen.steps.imports import import_scene
    r = import_scene([ts], store, executor=ExecutorConfig(jobs=int(jobs)))
    print(json.dumps({"triangles": r["triangles"], "pieces": r["pieces"], "tiles": r["tiles"],
                      "vmhwm_mib": peak_rss_mib()}))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="4,16,64,256")
    ap.add_argument("--quads", type=int, default=48)
    ap.add_argument("--tex", type=int, default=512)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "import_3dtiles.json"))
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child_import(*args.child)
        return
    import importlib.util
    spec = importlib.util.spec_from_file_location("bench_import", ROOT / "bench" / "import.py")
    bench_import = importlib.util.module_from_spec(spec)       # bench/import.py ("import" is a keyword)
    spec.loader.exec_module(bench_import)
    measured = bench_import.measured
    from tilesets import build_grid_tileset
    work = Path(tempfile.mkdtemp(prefix="whugen-3dtiles-"))
    rows = {}
    try:
        for n in (int(s) for s in args.sizes.split(",")):
            nx, ny = SHAPES[n]
            ts = work / f"ts{n}"
            build_grid_tileset(ts, nx, ny, quads=args.quads, tex_px=args.tex)
            size_mb = sum(p.stat().st_size for p in ts.iterdir()) / 1e6
            rows[n] = {"tileset_mb": size_mb}
            for jobs in (1, 2):
                store = work / f"s{n}-{jobs}"
                r = measured([sys.executable, __file__, "--child", str(ts / "tileset.json"), str(store), str(jobs)])
                rows[n][f"jobs{jobs}"] = r
                shutil.rmtree(store)
            j1, j2 = rows[n]["jobs1"], rows[n]["jobs2"]
            print(f"{n:3d} tiles ({size_mb:6.1f} MB, {j1['triangles']} triangles): --jobs 1 {j1['wall_s']:6.1f} s, "
                  f"peak {j1['max_process_mib']:6.0f} MiB; --jobs 2 {j2['wall_s']:6.1f} s, largest process "
                  f"{j2['max_process_mib']:6.0f} MiB, all {j2['sum_mib']:6.0f} MiB")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
