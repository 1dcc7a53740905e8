"""EXR files (normals, and float depth where a layout uses it) as the public loaders read them: OpenCV 4.x with
OPENCV_IO_ENABLE_OPENEXR=1 (in a subprocess: the environment variable is read when cv2 loads), and the
OpenEXR package."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from whugen.formats.exr import read_exr, write_exr

#: a folder holding OpenCV 4.x (``pip install --target DIR opencv-python-headless<5``); .ci/run makes one
CV4 = os.environ.get("WHUGEN_OPENCV4", "")


def test_exr_round_trip_half_and_float(tmp_path):
    rng = np.random.default_rng(3)
    for dtype, shape in ((np.float16, (37, 53, 3)), (np.float32, (37, 53)), (np.float32, (300, 41, 3))):
        a = rng.normal(size=shape).astype(dtype)
        a.flat[::7] = 0
        write_exr(tmp_path / "a.exr", a)
        b = read_exr(tmp_path / "a.exr")
        assert b.dtype == dtype and b.shape == shape and (a == b).all()


@pytest.mark.skipif(not os.path.isdir(os.path.join(CV4, "cv2")), reason="WHUGEN_OPENCV4 names no OpenCV 4 folder")
def test_opencv4_reads_our_exr_exactly(tmp_path):
    rng = np.random.default_rng(4)
    n = rng.normal(size=(96, 130, 3))
    n[:48] = np.repeat(np.repeat(n[:48:6, ::5], 6, 0), 5, 1)[:, :130]   # blocky lines: the run-coded chunks
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    write_exr(tmp_path / "n.exr", n.astype(np.float16))
    d = (rng.random((96, 130)) * 600).astype(np.float32)
    write_exr(tmp_path / "d.exr", d)
    code = (
        "import sys, json, numpy as np, cv2\n"
        "assert cv2.__version__.startswith('4.'), cv2.__version__\n"
        "n = cv2.imread(sys.argv[1], cv2.IMREAD_UNCHANGED)\n"
        "d = cv2.imread(sys.argv[2], cv2.IMREAD_UNCHANGED)\n"
        "np.save(sys.argv[3], n.astype(np.float32)); np.save(sys.argv[4], d)\n"
        "print(json.dumps([cv2.__version__, n.shape, str(n.dtype), d.shape, str(d.dtype)]))\n")
    env = dict(os.environ, OPENCV_IO_ENABLE_OPENEXR="1", PYTHONPATH=CV4)
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "n.exr"), str(tmp_path / "d.exr"),
                        str(tmp_path / "n.npy"), str(tmp_path / "d.npy")], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    ver, nshape, ndtype, dshape, ddtype = json.loads(r.stdout)
    assert tuple(nshape) == (96, 130, 3) and tuple(dshape) == (96, 130) and ddtype == "float32"
    cv_n = np.load(tmp_path / "n.npy")[..., ::-1]          # OpenCV gives B, G, R: channels reversed
    assert (cv_n == n.astype(np.float16).astype(np.float32)).all()
    assert (np.load(tmp_path / "d.npy") == d).all()


def test_the_one_pass_predictor_is_openexrs_split_and_delta():
    """The predictor that reads the array's words in place gives the bytes of the two-step reference (the
    line bytes split into even and odd, then each the difference to the one before plus 128)."""
    from whugen.formats.exr import _zip_predict, _zip_predict_words
    rng = np.random.default_rng(4)
    for a, order in ((rng.random((9, 7, 3)).astype(np.float16).view(np.uint16), np.array([2, 1, 0])),
                     (rng.random((9, 5)).astype(np.float32).view(np.uint16).reshape(9, 10, 1), np.array([0]))):
        for y0, y1 in ((0, 9), (3, 5)):
            raw = np.ascontiguousarray(a[y0:y1][:, :, order].transpose(0, 2, 1)).astype("<u2").view(np.uint8).ravel()
            ref = np.empty_like(raw)
            _zip_predict(raw, ref)
            got = np.empty_like(raw)
            _zip_predict_words(a, order, y0, y1, got, np.empty_like(raw))
            assert np.array_equal(got, ref)
