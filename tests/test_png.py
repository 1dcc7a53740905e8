"""whugen's parallel PNG encoder, decoded by two independent readers (OpenCV's libpng and Pillow)."""
import io

import cv2
import numpy as np
import pytest
from PIL import Image

from whugen.formats.deflate import CL_ORDER, huffman_block
from whugen.formats.png import _adler32_combine, decode_png_rows, encode_png_fast


def _images():
    rng = np.random.default_rng(0)
    yield rng.integers(0, 256, (1, 7, 3), dtype=np.uint8)
    yield rng.integers(0, 256, (613, 301, 3), dtype=np.uint8)           # not a multiple of the band
    yield rng.integers(0, 256, (5, 6, 3), dtype=np.uint8)               # an odd number of bytes a band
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


@pytest.mark.parametrize("n", [0, 1, 2, 3, 4, 5, 1001, 70000])
def test_huffman_block_inflates_to_its_data(n):
    """Literals are coded two at a time (pair tables) with a single one for an odd tail: zlib reads every
    length back, as a final block and as a sync-flushed one."""
    import zlib
    rng = np.random.default_rng(n)
    data = (rng.normal(128, 20 if n % 2 else 60, n).clip(0, 255)).astype(np.uint8)
    for final in (True, False):
        block = huffman_block(data, final, CL_ORDER, np.empty(0, np.int64)).tobytes()
        d = zlib.decompressobj(-15)
        assert d.decompress(block + (b"" if final else b"\x03\x00")) == data.tobytes()


def test_windows_decode_into_a_given_array():
    rng = np.random.default_rng(3)
    for img in (rng.integers(0, 256, (700, 90, 3), dtype=np.uint8), rng.integers(0, 65536, (700, 90), dtype=np.uint16)):
        data = encode_png_fast(img)
        out = np.full(img[100:650, 7:80].shape, 77, img.dtype)
        got = decode_png_rows(data, 100, 650, x0=7, x1=80, out=out)
        assert got.base is out or got is out or np.shares_memory(got, out)
        assert np.array_equal(out, img[100:650, 7:80])
        with pytest.raises(TypeError):
            decode_png_rows(data, 100, 650, x0=7, x1=81, out=out)
