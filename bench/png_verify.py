"""Benchmark: what verifying a PNG costs whugen's decoder (the chunk CRCs and the zlib Adler-32), against the
decoder before it verified and against libpng.

    python bench/png_verify.py [--runs 7] [--pairs 40] [--json bench/out/png_verify.json]

The images are bench/png.py's: one 5376 x 5376 frame of the built-in town (RGB and 16-bit depth), and a
768 x 384 window of it as crop reads a tile's view (the first window of a file checks its whole IDAT's CRC
once; later windows of the same file check only the small chunks). One thread, each decode into an array
kept from run to run (as the steps do), the variants interleaved run by run so the machine's drift falls on
all of them alike, in an order that turns each run (so no variant always reads the file right after another
has brought it into the cache); medians. The cost figure comes from back-to-back pairs of the two decoders,
each in turn first: the median of the pairs' ratios, with its quartiles. Target (issue #29): verifying
costs at most 5 % of the decoder's time.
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
from whugen.formats.png import crc_checked, decode_png_rows, encode_png_fast  # noqa: E402


def _time(fn, runs):
    ts = []
    for _ in range(runs):
        t0 = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t0)
    return ts


def main(argv=None):
    import imagecodecs
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=7)
    ap.add_argument("--pairs", type=int, default=40, help="back-to-back pairs for the cost figure")
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "png_verify.json"))
    args = ap.parse_args(argv)
    rgb, dep = frame()
    res = {}
    for name, img in (("frame RGB", rgb), ("frame depth", dep)):
        b = encode_png_fast(img, threads=1)
        kept = np.empty(img.shape, img.dtype)
        lib_kept = np.empty(img.shape, img.dtype)
        win = np.empty((384, 768) + img.shape[2:], img.dtype)
        variants = {
            "verifying (CRCs, Adler-32)": lambda: decode_png_rows(b, threads=1, out=kept),
            "not verifying (before)": lambda: decode_png_rows(b, threads=1, out=kept, idat_crc=False, adler=False),
            "the checks alone (CRC of every chunk, no decoding)": lambda: crc_checked(b),
            "libpng (imagecodecs), verifying": lambda: imagecodecs.png_decode(b, out=lib_kept),
            "a 768 x 384 window, first read of the file (whole IDAT CRC)":
                lambda: decode_png_rows(b, 2304, 2688, threads=1, x0=2304, x1=3072, out=win),
            "a 768 x 384 window, the file's CRC already checked":
                lambda: decode_png_rows(b, 2304, 2688, threads=1, x0=2304, x1=3072, out=win, idat_crc=False),
        }
        assert np.array_equal(decode_png_rows(b, threads=1), imagecodecs.png_decode(b))
        times = {k: [] for k in variants}
        for fn in variants.values():
            fn()                                        # compiled, pages faulted in
        order = list(variants)
        for r in range(args.runs):
            # the order turns each run, so that no variant always follows the same one (the one before
            # leaves its bytes in the cache: a fixed order had the unverified decoder always read the file
            # right after the verifying one had brought it in)
            for k in order[r % len(order):] + order[:r % len(order)]:
                times[k] += _time(variants[k], 1)
        med = {k: statistics.median(v) for k, v in times.items()}
        base = med["not verifying (before)"]
        print(f"\n{name} ({len(b) / 1e6:.1f} MB file, {img.nbytes / 1e6:.1f} MB pixels), medians of {args.runs}")
        for k, t in med.items():
            print(f"  {k:62s} {t * 1e3:8.1f} ms  {t / base:5.2f}x the decoder before")
        # the cost itself from pairs: the two decoders back to back, in turn first, each pair's ratio (the
        # machine's drift and the cache the pair starts from fall on both of its halves); median and quartiles
        ver, plain = variants["verifying (CRCs, Adler-32)"], variants["not verifying (before)"]
        ratios = []
        for r in range(args.pairs):
            if r % 2:
                tp, tv = _time(plain, 1)[0], _time(ver, 1)[0]
            else:
                tv, tp = _time(ver, 1)[0], _time(plain, 1)[0]
            ratios.append(tv / tp)
        q1, cost, q3 = (q - 1.0 for q in statistics.quantiles(ratios, n=4))
        print(f"  -> verifying costs {cost:+.1%} of the decoder's time (median of {args.pairs} pairs, quartiles "
              f"{q1:+.1%} to {q3:+.1%}; target <= 5 %); the verifying decoder is "
              f"{med['libpng (imagecodecs), verifying'] / med['verifying (CRCs, Adler-32)']:.2f}x libpng")
        res[name] = {"ms": {k: t * 1e3 for k, t in med.items()}, "verify_cost": cost,
                     "verify_cost_quartiles": [q1, q3], "pairs": args.pairs}
    res["frame float depth EXR"] = _exr(dep, args.runs)
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=1) + "\n")


def _exr(dep_u16, runs) -> dict:
    """The frame's depth as a float32 EXR (what DepthsFloat/ holds): OpenEXR's read of the file against
    whugen's read_exr, which checks its CRC-32 first (the file mapped) and holds OpenEXR's own complaints."""
    import tempfile

    from whugen.formats.exr import _exr as openexr, read_exr, write_exr
    OpenEXR = openexr()
    with tempfile.TemporaryDirectory() as tmp:
        path = str(Path(tmp) / "d.exr")
        write_exr(path, dep_u16.astype(np.float32) / 64.0)

        def plain():
            with OpenEXR.File(path, separate_channels=True) as f:
                return {k: np.array(v.pixels) for k, v in f.channels().items()}

        variants = {"OpenEXR, not verifying": plain, "read_exr (CRC-32, quiet)": lambda: read_exr(path)}
        for fn in variants.values():
            fn()
        times = {k: [] for k in variants}
        for _ in range(runs):
            for k, fn in variants.items():
                times[k] += _time(fn, 1)
        med = {k: statistics.median(v) for k, v in times.items()}
        size = Path(path).stat().st_size
    base = med["OpenEXR, not verifying"]
    print(f"\nframe float depth EXR ({size / 1e6:.1f} MB file), medians of {runs}")
    for k, t in med.items():
        print(f"  {k:62s} {t * 1e3:8.1f} ms  {t / base:5.2f}x")
    cost = med["read_exr (CRC-32, quiet)"] / base - 1.0
    print(f"  -> verifying costs {cost:+.1%} of OpenEXR's read (target <= 5 %)")
    return {"ms": {k: t * 1e3 for k, t in med.items()}, "verify_cost": cost}


if __name__ == "__main__":
    main()
