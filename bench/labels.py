"""Benchmark: the layer files of one 5376 x 5376 frame (the Semantic and Instances PNGs, the Normals EXR),
whugen's run coder against the libraries, one thread per file as the render step's frame task encodes them.

    python bench/labels.py [--runs 5] [--json bench/out/labels.json]

The maps are frame 002_3 of the built-in town's demo flight, rendered with every layer. Coders, interleaved
run by run, medians:
- Semantic (16-bit grey): whugen "runs" (the Up-filtered bytes coded from the pixels that differ from the
  row above), whugen "fast" (zlib-ng level 1, what it used before), imagecodecs `png_encode` (libpng) level 1
  with the Up filter, OpenCV `imencode` level 1.
- Instances (16-bit RGB of class, id >> 16, id & 0xFFFF): whugen from the class map and the face ids (no
  packed image: what the frame task runs), whugen "runs" and "fast" of the packed image (its packing
  timed with them), libpng and OpenCV of the packed image (packing included).
- Normals (half-float EXR, ZIP): whugen run-coded from the face ids (the frame task), from the per-pixel
  array, its predictor + zlib-ng run-length deflate (before), and the `openexr` package (one thread).
Every file must decode to the same pixels (OpenCV for the PNGs, the openexr package for the EXRs). The
rule (issue #19): keep whugen's own coder only where it is at least 1.5x faster than the best library.
"""
from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import cv2  # noqa: E402

from whugen.flight import FlightConfig, plan_flight  # noqa: E402
from whugen.formats import exr  # noqa: E402
from whugen.formats.png import encode_instances_png, encode_png_fast  # noqa: E402
from whugen.render import render_frame  # noqa: E402
from whugen.scene.synth import SynthConfig, synth_town  # noqa: E402
from whugen.steps.render import instance_rgb16  # noqa: E402


def layers():
    sc = synth_town(SynthConfig(seed=0))
    plan = plan_flight(FlightConfig(strips=3, images_per_strip=5), sc.bounds_xy, sc.ground_z_m)
    fr = render_frame(sc, plan.camera("002_3"), layers=("semantic", "instance", "normals"), face_layers=True)
    return fr.layers["semantic"], fr.layers["instance"], fr.layers["normals"]


def _exr_zlib(normals: np.ndarray) -> bytes:
    """The EXR as whugen wrote it before the run coder: predictor, then zlib-ng's run-length deflate."""
    p = exr.ExrParts(normals, "n", 1)
    words, order = p.words, p.order
    chunks = []
    for y in range(0, p.h, exr.ZIP_LINES):
        y1 = min(p.h, y + exr.ZIP_LINES)
        n = 2 * (y1 - y) * words.shape[1] * words.shape[2]
        pred, raw = np.empty(n, np.uint8), np.empty(n, np.uint8)
        exr._zip_predict_words(words, order, y, y1, pred, raw)
        comp = exr._deflate(pred, True)
        chunks.append(np.int32(y).tobytes() + np.int32(len(comp)).tobytes() + comp)
    p.chunks = [chunks]
    return p.join()


def _openexr(path, a):
    import OpenEXR
    channels = {"R": np.ascontiguousarray(a[:, :, 0]), "G": np.ascontiguousarray(a[:, :, 1]),
                "B": np.ascontiguousarray(a[:, :, 2])}
    with OpenEXR.File({"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}, channels) as f:
        f.write(str(path))


def _whole(p: exr.ExrParts) -> bytes:
    p.run(0)
    return p.join()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--json", default=str(ROOT / "bench" / "out" / "labels.json"))
    a = ap.parse_args()
    import imagecodecs
    import OpenEXR
    OpenEXR.set_global_thread_count(1)
    sem, inst, nrm = layers()
    inst_px, nrm_px = np.asarray(inst), np.asarray(nrm)
    packed = lambda: np.asarray(instance_rgb16(sem, inst_px)).astype(np.uint16)   # noqa: E731
    bgr = lambda x: np.ascontiguousarray(x[..., ::-1])                             # noqa: E731
    tmp = Path(tempfile.mkdtemp(prefix="whugen-bench-labels-"))
    files = {
        "semantic": (sem, {
            "whugen runs": lambda: encode_png_fast(sem, 1, "runs"),
            "whugen fast (before)": lambda: encode_png_fast(sem, 1, "fast"),
            "libpng (imagecodecs)": lambda: imagecodecs.png_encode(sem, level=1, filter=imagecodecs.PNG.FILTER.UP),
            "opencv": lambda: cv2.imencode(".png", sem, [cv2.IMWRITE_PNG_COMPRESSION, 1])[1].tobytes()}),
        "instances": (instance_rgb16(sem, inst_px).astype(np.uint16), {
            "whugen from face ids": lambda: encode_instances_png(sem, inst, 1),
            "whugen runs, packed": lambda: encode_png_fast(instance_rgb16(sem, inst_px), 1, "runs"),
            "whugen fast, packed (before)": lambda: encode_png_fast(instance_rgb16(sem, inst_px), 1, "fast"),
            "libpng (imagecodecs), packed": lambda: imagecodecs.png_encode(packed(), level=1,
                                                                            filter=imagecodecs.PNG.FILTER.UP),
            "opencv, packed": lambda: cv2.imencode(".png", bgr(packed()),
                                                   [cv2.IMWRITE_PNG_COMPRESSION, 1])[1].tobytes()}),
        "normals": (nrm_px, {
            "whugen from face ids": lambda: _whole(exr.ExrParts(nrm, "n", 1)),
            "whugen run-coded array": lambda: _whole(exr.ExrParts(nrm_px, "n", 1)),
            "whugen zlib-ng RLE (before)": lambda: _exr_zlib(nrm_px),
            "openexr package": lambda: (_openexr(tmp / "o.exr", nrm_px), (tmp / "o.exr").read_bytes())[1]}),
    }
    res = {}
    for name, (ref, coders) in files.items():
        times = {k: [] for k in coders}
        sizes = {}
        for k, f in coders.items():      # warm-up, and every file decodes to the map
            data = f()
            sizes[k] = len(data)
            path = tmp / f"{name}.{'exr' if name == 'normals' else 'png'}"
            path.write_bytes(data)
            if name == "normals":
                back = exr.read_exr(path)
                assert np.array_equal(back.view(np.uint16), ref.view(np.uint16)), (name, k)
            else:
                back = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
                assert np.array_equal(back if back.ndim == 2 else back[..., ::-1], ref), (name, k)
        for _ in range(a.runs):
            for k, f in coders.items():
                t = time.perf_counter()
                f()
                times[k].append(time.perf_counter() - t)
        med = {k: statistics.median(v) for k, v in times.items()}
        first = next(iter(coders))
        libs = [k for k in coders if not k.startswith("whugen")]
        best = min(libs, key=lambda k: med[k])
        res[name] = {"median_s": med, "bytes": sizes, "times_s": times, "best_library": best,
                     "speedup_vs_best_library": med[best] / med[first]}
        print(f"{name}:")
        for k in coders:
            print(f"  {k:32s} {med[k]:.3f} s  {sizes[k] / 2**20:6.2f} MiB  {med[best] / med[k]:.2f}x the best library")
    Path(a.json).parent.mkdir(parents=True, exist_ok=True)
    Path(a.json).write_text(json.dumps(res, indent=1) + "\n")
    shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
