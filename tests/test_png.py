"""whugen's parallel PNG encoder, decoded by two independent readers (OpenCV's libpng and Pillow)."""
import io

import cv2
import numpy as np
import pytest
from PIL import Image

from whugen.formats.png import _adler32_combine, encode_png_fast


def _images():
    rng = np.random.default_rng(0)
    yield rng.integers(0, 256, (1, 7, 3), dtype=np.uint8)
    yield rng.integers(0, 256, (613, 301, 3), dtype=np.uint8)           # not a multiple of the band
    grad = np.add.outer(np.arange(700), np.arange(500)).astype(np.uint16) * 37
    yield grad
    yield rng.integers(0, 65536, (257, 129), dtype=np.uint16)


@pytest.mark.parametrize("img", list(_images()), ids=lambda a: f"{a.dtype}{a.shape}")
def test_decoders_read_back_exactly(img):
    data = encode_png_fast(img)
    pil = np.array(Image.open(io.BytesIO(data)))
    assert pil.dtype == img.dtype or (img.dtype == np.uint16 and pil.astype(np.uint16).tolist() == img.tolist())
    assert np.array_equal(pil.astype(img.dtype), img)
    cvimg = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    expect = img[:, :, ::-1] if img.ndim == 3 else img       # OpenCV returns BGR
    assert cvimg.dtype == img.dtype and np.array_equal(cvimg, expect)


def test_bytes_do_not_depend_on_thread_count():
    img = np.random.default_rng(1).integers(0, 256, (1000, 333, 3), dtype=np.uint8)
    assert encode_png_fast(img, threads=1) == encode_png_fast(img, threads=2) == encode_png_fast(img, threads=5)


def test_adler32_combine():
    import zlib
    a, b = b"abc" * 5000, bytes(range(256)) * 300
    assert _adler32_combine(zlib.adler32(a), zlib.adler32(b), len(b)) == zlib.adler32(a + b)


def test_refuses_other_arrays():
    with pytest.raises(ValueError):
        encode_png_fast(np.zeros((4, 4), np.float32))
    with pytest.raises(ValueError):
        encode_png_fast(np.zeros((4, 4, 4), np.uint8))
