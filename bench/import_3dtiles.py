"""Benchmark: `whugen scene import tileset.json` of 3D Tiles tilesets of growing size, time and peak memory.

    python bench/import_3dtiles.py [--sizes 4,16,64] [--quads 48] [--tex 512] [--json bench/out/import_3dtiles.json]

Tilesets of 4, 16, 64 and 256 leaves (2 x 2 to 16 x 16 b3dm tiles of 100 m, each a textured height field of
quads x quads quads with a PNG texture of its own and an RTC_CENTER, in ECEF) are built as the tests build
theirs (tests/tilesets.py) and imported in a fresh process with ``--jobs 1`` and ``--jobs 2``. Peak RSS: the
largest resident set of any process of the import and of their sum, sampled every 20 ms (bench/import.py's
sampler). The streaming target (issue #30): peak memory flat in the tileset's size.

    python bench/import_3dtiles.py --roi [--json bench/out/import_3dtiles_roi.json]

The region of interest (issue #41): a 4 x 4 km explicit quadtree (tests/tilesets.py build_quadtree_tileset:
5 levels, 256 leaves of 250 m, every inner tile with coarse content, REPLACE) imported for a 1 x 1 km flight
planned with `whugen plan` (its footprints plus the default 50 m margin, the level its 10 cm GSD picks: the
leaves), against a tileset holding only the leaves that region takes (the same files and transform under one
root). Target: time and peak memory of the region import at most 1.2x those of the small tileset.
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


def child_import(ts, store, jobs, plan=None):
    from whugen.parallel import ExecutorConfig
    from whugen.steps.imports import import_scene
    from tilesets import ORIGIN_UTM
    kw = {"plan": plan, "origin": list(ORIGIN_UTM)} if plan else {}
    r = import_scene([ts], store, executor=ExecutorConfig(jobs=int(jobs)), **kw)
    print(json.dumps({"triangles": r["triangles"], "pieces": r["pieces"], "tiles": r["tiles"],
                      "region": r.get("region"), "vmhwm_mib": peak_rss_mib()}))


def roi(args, measured):
    """The region-of-interest import against a tileset of only the tiles it takes."""
    import subprocess

    from tilesets import build_quadtree_tileset
    work = Path(tempfile.mkdtemp(prefix="whugen-3dtiles-roi-"))
    try:
        ts = work / "city"
        build_quadtree_tileset(ts, size_m=4000.0, levels=4, quads=args.quads, tex_px=args.tex)
        whole_mb = sum(p.stat().st_size for p in (ts / "t").iterdir()) / 1e6
        plan = work / "plan.yaml"
        subprocess.run([sys.executable, "-m", "whugen", "plan", "--area", "-500,-500,500,500", "--height", "300",
                        "--gsd", "0.1", "--ground-z", "0", "-o", str(plan), "--plot", str(work / "plan.png")],
                       check=True, capture_output=True)
        rows = {"tileset_mb": whole_mb, "tileset_contents": len(list((ts / "t").iterdir()))}
        r = measured([sys.executable, __file__, "--child", str(ts / "tileset.json"), str(work / "s-roi"), "1",
                      str(plan)])
        rows["region"] = r
        from whugen.scene.core import open_scene
        taken = [Path(p).name for p in open_scene(work / "s-roi").meta["sources"]]
        doc = json.loads((ts / "tileset.json").read_text())
        small = {"asset": doc["asset"], "geometricError": 1.0,
                 "root": {"boundingVolume": doc["root"]["boundingVolume"], "geometricError": 1.0,
                          "refine": "REPLACE", "transform": doc["root"]["transform"],
                          "children": [{"boundingVolume": {"sphere": [0, 0, 0, 1e4]}, "geometricError": 0.0,
                                        "content": {"uri": f"t/{n}"}} for n in taken]}}
        (ts / "small.json").write_text(json.dumps(small))
        rows["small"] = measured([sys.executable, __file__, "--child", str(ts / "small.json"), str(work / "s-small"),
                                  "1"])
        a, b = rows["region"], rows["small"]
        rows["ratio_wall"] = a["wall_s"] / b["wall_s"]
        rows["ratio_peak"] = a["max_process_mib"] / b["max_process_mib"]
        reg = a["region"]
        print(f"4 x 4 km tileset: {rows['tileset_contents']} contents, {whole_mb:.1f} MB; the 1 x 1 km plan's region "
              f"read {reg['contents']} ({reg['bytes'] / 1e6:.1f} MB), {reg['pruned_tiles']} tiles cut off")
        print(f"region import {a['wall_s']:.2f} s, peak {a['max_process_mib']:.0f} MiB; the tileset of only those "
              f"tiles {b['wall_s']:.2f} s, {b['max_process_mib']:.0f} MiB: x{rows['ratio_wall']:.2f} time, "
              f"x{rows['ratio_peak']:.2f} peak memory (target <= 1.2)")
    finally:
        shutil.rmtree(work, ignore_errors=True)
    _save(args.json, rows)


def _save(path, rows) -> None:
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(rows, indent=1) + "\n")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", default="4,16,64,256")
    ap.add_argument("--quads", type=int, default=48)
    ap.add_argument("--tex", type=int, default=512)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "import_3dtiles.json"))
    ap.add_argument("--roi", action="store_true", help="the region-of-interest bench (issue #41)")
    ap.add_argument("--child", nargs="+", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        child_import(*args.child)
        return
    if args.roi and args.json.endswith("import_3dtiles.json"):
        args.json = args.json.replace("import_3dtiles.json", "import_3dtiles_roi.json")
    import importlib.util
    spec = importlib.util.spec_from_file_location("bench_import", ROOT / "bench" / "import.py")
    bench_import = importlib.util.module_from_spec(spec)       # bench/import.py ("import" is a keyword)
    spec.loader.exec_module(bench_import)
    measured = bench_import.measured
    if args.roi:
        return roi(args, measured)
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
    _save(args.json, rows)


if __name__ == "__main__":
    main()
