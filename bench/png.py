"""Benchmark: PNG encoders and decoders on whugen's own images, each with as many workers as cores.

    python bench/png.py [--runs 3] [--json bench/out/png.json]

The images are one 5376 x 5376 frame of the built-in town (`002_3` of the demo flight: the RGB image and
its 16-bit depth map) and 196 768 x 384 tiles cut from it (the 98 of the frame, twice) (RGB and depth), what crop and stereo write.
Every codec encodes the same batch with a pool of as many worker threads as there are cores (all of them
release the GIL), so the figure is throughput, not one call: four frames, or all 392 tiles. whugen's own
encoder runs one thread per image inside the pool (and, for one frame alone, its bands on every core).

Encoders: whugen (zlib-ng, Huffman-only for RGB, level 2 for depth, banded), OpenCV `imencode` at
IMWRITE_PNG_COMPRESSION 1 with the default strategy and with IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
imagecodecs `png_encode` (libpng) at level 1 with the Huffman-only strategy and the Up filter, and
imagecodecs `spng_encode` (libspng) at level 1. Decoders: OpenCV `imdecode`, imagecodecs `png_decode` and
`spng_decode`, whugen's band decoder (whole image, and the 60 % of rows a five-view unit's view needs).
The whugen decoder and libpng also decode into an array kept per thread, as the steps do (a fresh 58 MB
output faults its pages in on a virtual machine, which can cost more than the decoding); the 60 % window
decodes into a kept array. Every decoder must give the same pixels. The rule (issue #19): keep whugen's own codec only where it is at
least 1.5x faster than the best library.
"""
from __future__ import annotations

import argparse
import json
import statistics
import struct
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from whugen.flight import FlightConfig, plan_flight  # noqa: E402
from whugen.formats.images import depth_m_to_u16  # noqa: E402
from whugen.formats.png import decode_png_rows, encode_png_fast  # noqa: E402
from whugen.parallel import cpu_count  # noqa: E402
from whugen.render import render_frame  # noqa: E402
from whugen.scene.synth import SynthConfig, synth_town  # noqa: E402

THREADS = cpu_count()


def frame():
    sc = synth_town(SynthConfig(seed=0))
    plan = plan_flight(FlightConfig(strips=3, images_per_strip=5), sc.bounds_xy, sc.ground_z_m)
    fr = render_frame(sc, plan.camera("002_3"))
    return fr.rgb, depth_m_to_u16(fr.depth_m)


def encoders():
    import imagecodecs
    return {
        "whugen": lambda a: encode_png_fast(a, threads=1),
        "opencv c1": lambda a: cv2.imencode(".png", a[..., ::-1] if a.ndim == 3 else a,
                                            [cv2.IMWRITE_PNG_COMPRESSION, 1])[1],
        "opencv c1 huffman": lambda a: cv2.imencode(".png", a[..., ::-1] if a.ndim == 3 else a,
                                                    [cv2.IMWRITE_PNG_COMPRESSION, 1, cv2.IMWRITE_PNG_STRATEGY,
                                                     cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY])[1],
        "imagecodecs libpng 1 huffman up": lambda a: imagecodecs.png_encode(
            a, level=1, strategy=imagecodecs.PNG.STRATEGY.HUFFMAN_ONLY, filter=imagecodecs.PNG.FILTER.UP),
        "imagecodecs libspng 1": lambda a: imagecodecs.spng_encode(a, level=1),
    }


_KEPT = threading.local()


def kept_output(b: bytes, rows=None) -> np.ndarray:
    """This thread's array for the decoded image of PNG ``b`` (its rows [r0, r1) only, with ``rows``), kept
    from call to call as the steps keep theirs: a fresh 58 MB array faults its pages in on this machine."""
    w, h = struct.unpack(">II", b[16:24])
    bits, colour = b[24], b[25]
    n = h if rows is None else rows[1] - rows[0]
    shape, dtype = ((n, w, 3), np.uint8) if (bits, colour) == (8, 2) else ((n, w), np.uint16)
    key = (shape, dtype)
    arrays = getattr(_KEPT, "arrays", None) or {}
    _KEPT.arrays = arrays
    if key not in arrays:
        arrays[key] = np.empty(shape, dtype)
    return arrays[key]


def decoders():
    import imagecodecs
    return {
        "whugen": lambda b: decode_png_rows(b, threads=1),
        "whugen, not verifying (the decoder before its CRC and Adler-32 checks)":
            lambda b: decode_png_rows(b, threads=1, idat_crc=False, adler=False),
        "whugen, into a kept array": lambda b: decode_png_rows(b, threads=1, out=kept_output(b)),
        "opencv": lambda b: cv2.imdecode(np.frombuffer(b, np.uint8), cv2.IMREAD_UNCHANGED),
        "imagecodecs libpng": lambda b: imagecodecs.png_decode(b),
        "imagecodecs libpng, into a kept array": lambda b: imagecodecs.png_decode(b, out=kept_output(b)),
        "imagecodecs libspng": lambda b: imagecodecs.spng_decode(b),
    }


def pool_time(fn, items, runs):
    """Median wall time of fn over all items with THREADS worker threads."""
    ts = []
    for _ in range(runs):
        with ThreadPoolExecutor(THREADS) as ex:
            t0 = time.perf_counter()
            out = list(ex.map(fn, items))
            ts.append(time.perf_counter() - t0)
    return statistics.median(ts), out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=int, default=3)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "png.json"))
    args = ap.parse_args(argv)
    rgb, dep = frame()
    tiles_rgb = [np.ascontiguousarray(rgb[384 * (i // 7):384 * (i // 7) + 384, 768 * (i % 7):768 * (i % 7) + 768])
                 for i in range(98)] * 2
    tiles_dep = [np.ascontiguousarray(dep[384 * (i // 7):384 * (i // 7) + 384, 768 * (i % 7):768 * (i % 7) + 768])
                 for i in range(98)] * 2
    batches = {"frame RGB x4": [rgb] * 4, "frame depth x4": [dep] * 4, "tile RGB x196": tiles_rgb,
               "tile depth x196": tiles_dep}
    res = {"threads": THREADS, "encode": {}, "decode": {}}
    print(f"{THREADS} worker threads; MB/s of raw pixels (higher is better), file sizes in MB")
    encoded = {}
    for batch, items in batches.items():
        raw_mb = sum(a.nbytes for a in items) / 1e6
        row = {}
        for name, enc in encoders().items():
            t, outs = pool_time(enc, items, args.runs)
            row[name] = {"seconds": t, "mb_per_s": raw_mb / t, "size_mb": sum(len(o) for o in outs) / len(items) / 1e6}
            if name == "whugen":
                encoded[batch] = [bytes(o) for o in outs]
        if batch.startswith("frame"):      # one frame alone, bands on every core (what render does)
            ts = []
            for _ in range(args.runs):
                t0 = time.perf_counter()
                for a in items:
                    encode_png_fast(a, threads=THREADS)
                ts.append(time.perf_counter() - t0)
            t = statistics.median(ts)
            row["whugen (bands on every core, one image at a time)"] = {"seconds": t, "mb_per_s": raw_mb / t,
                                                                       "size_mb": row["whugen"]["size_mb"]}
        best = max((v["mb_per_s"], k) for k, v in row.items() if not k.startswith("whugen"))
        own = max(v["mb_per_s"] for k, v in row.items() if k.startswith("whugen"))
        row["_verdict"] = {"best_library": best[1], "whugen_vs_best": own / best[0]}
        res["encode"][batch] = row
        print(f"\nencode {batch} ({raw_mb:.0f} MB raw)")
        for k, v in row.items():
            if not k.startswith("_"):
                print(f"  {k:52s} {v['mb_per_s']:7.0f} MB/s  {v['size_mb']:7.2f} MB")
        print(f"  -> whugen / best library ({best[1]}): {own / best[0]:.2f}x")
    for batch, blobs in encoded.items():
        items = batches[batch]
        raw_mb = sum(a.nbytes for a in items) / 1e6
        row = {}
        for name, dec in decoders().items():
            try:
                t, outs = pool_time(dec, blobs, args.runs)
            except Exception as e:  # noqa: BLE001 - a decoder that cannot read this kind of PNG
                row[name] = {"unsupported": f"{type(e).__name__}: {e}"}
                continue
            first = dec(blobs[0])           # decoded again: a kept array holds the batch's last image
            a0 = first[..., ::-1] if name == "opencv" and first.ndim == 3 else first
            assert np.array_equal(np.asarray(a0).reshape(items[0].shape), items[0]), f"{name} decodes other pixels"
            row[name] = {"seconds": t, "mb_per_s": raw_mb / t}
        if batch.startswith("frame"):
            h = items[0].shape[0]
            r0, r1 = int(0.2 * h), int(0.8 * h)
            t, _ = pool_time(lambda b: decode_png_rows(b, r0, r1, threads=1, out=kept_output(b, (r0, r1))), blobs,
                             args.runs)
            row["whugen, 60 % of the rows"] = {"seconds": t, "mb_per_s": raw_mb / t}
        best = max((v["mb_per_s"], k) for k, v in row.items() if not k.startswith("whugen") and "mb_per_s" in v)
        own = max(v["mb_per_s"] for k, v in row.items() if k.startswith("whugen") and "60 %" not in k)
        row["_verdict"] = {"best_library": best[1], "whugen_vs_best": own / best[0]}
        if "whugen, 60 % of the rows" in row:
            row["_verdict"]["whugen_window_vs_best_whole"] = row["whugen, 60 % of the rows"]["mb_per_s"] / best[0]
        res["decode"][batch] = row
        print(f"\ndecode {batch}")
        for k, v in row.items():
            if not k.startswith("_"):
                print(f"  {k:52s} " + (f"{v['mb_per_s']:7.0f} MB/s" if "mb_per_s" in v else "cannot read it"))
        print(f"  -> whugen / best library ({best[1]}): {row['_verdict']['whugen_vs_best']:.2f}x"
              + (f"; a 60 % window against the library's whole image: {row['_verdict']['whugen_window_vs_best_whole']:.2f}x"
                 if "whugen_window_vs_best_whole" in row["_verdict"] else ""))
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
