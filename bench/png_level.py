"""Benchmark: the bytes a frame takes and the seconds its PNGs cost at each --png-level.

    python bench/png_level.py [--runs 3] [--json bench/out/png_level.json]

The frame is bench/png.py's (a 5376 x 5376 frame of the built-in town: RGB and 16-bit depth), encoded the
way the render step writes it (whugen's banded writer, every core) with whugen's fast defaults (no level:
Huffman-only for RGB, level 2 for depth) and at zlib-ng levels 1, 3, 6 and 9 (the level every band takes
under whugen.formats.png.png_level), against libpng (imagecodecs) at level 1 and 9 with its adaptive
filters. Every file must decode to the frame's pixels. Medians of the runs.
"""
from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.png import frame  # noqa: E402
from whugen.formats.png import decode_png_rows, encode_png_fast, png_level  # noqa: E402


def _size(data) -> int:
    return sum(len(p) for p in data) if isinstance(data, list) else len(data)


def main(argv=None):
    import imagecodecs
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "png_level.json"))
    args = ap.parse_args(argv)
    rgb, dep = frame()

    def whugen(level):
        def enc(img):
            with png_level(level):
                return encode_png_fast(img)
        return enc

    variants = {"whugen, fast (the default)": whugen(None),
                **{f"whugen, --png-level {n}": whugen(n) for n in (1, 3, 6, 9)},
                "libpng level 1 (imagecodecs)": lambda a: imagecodecs.png_encode(a, level=1),
                "libpng level 9 (imagecodecs)": lambda a: imagecodecs.png_encode(a, level=9)}
    res = {}
    print(f"{'':34s} {'RGB MB':>8s} {'s':>6s} {'depth MB':>9s} {'s':>6s} {'frame MB':>9s} {'s':>6s}")
    for name, enc in variants.items():
        row = {}
        for kind, img in (("rgb", rgb), ("depth", dep)):
            data = enc(img)
            b = data if isinstance(data, (bytes, bytearray)) else b"".join(data) if isinstance(data, list) else bytes(data)
            got = decode_png_rows(b) if name.startswith("whugen") else imagecodecs.png_decode(b)
            assert np.array_equal(got, img), name
            ts = []
            for _ in range(args.runs):
                t0 = time.perf_counter()
                enc(img)
                ts.append(time.perf_counter() - t0)
            row[kind] = {"bytes": len(b), "s": statistics.median(ts)}
        row["frame"] = {"bytes": row["rgb"]["bytes"] + row["depth"]["bytes"], "s": row["rgb"]["s"] + row["depth"]["s"]}
        res[name] = row
        print(f"{name:34s} {row['rgb']['bytes'] / 1e6:8.1f} {row['rgb']['s']:6.2f} {row['depth']['bytes'] / 1e6:9.1f} "
              f"{row['depth']['s']:6.2f} {row['frame']['bytes'] / 1e6:9.1f} {row['frame']['s']:6.2f}")
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=1) + "\n")


if __name__ == "__main__":
    main()
