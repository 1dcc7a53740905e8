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


def _label_maps():
    """Blocky label maps as the layers are (constant over objects), in every kind the "runs" strategy
    codes: 16-bit grey, 8-bit grey, 16-bit RGB; widths that fill 64-bit words and widths that do not."""
    rng = np.random.default_rng(9)
    for h, w in ((600, 260), (300, 131), (3, 1), (257, 16)):
        blocks = rng.integers(0, 2000, size=(-(-h // 7), -(-w // 5)))
        lab = np.repeat(np.repeat(blocks, 7, 0), 5, 1)[:h, :w]
        lab[rng.random((h, w)) < 0.01] = 65535
        yield lab.astype(np.uint16)
        yield (lab % 251).astype(np.uint8)
        yield np.stack([lab, lab * 7, lab ^ 0x5A5A], -1).astype(np.uint16)


@pytest.mark.parametrize("img", list(_label_maps()), ids=lambda a: f"{a.dtype}{a.shape}")
def test_run_coded_label_maps_read_back_exactly(img):
    """The "runs" strategy's PNGs read back by Pillow (grey), OpenCV and whugen's band decoder (its band
    layout is the others'), on whole arrays and on a strided window (coded byte by byte)."""
    for a in (img, img[1:, 1:]) if img.shape[1] > 1 else (img,):
        data = encode_png_fast(a, threads=2, strategy="runs")
        if a.ndim == 2:                                      # (Pillow reads 16-bit RGB as 8-bit)
            assert np.array_equal(np.array(Image.open(io.BytesIO(data))).astype(a.dtype), a)
        cvimg = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        assert np.array_equal(cvimg, a[:, :, ::-1] if a.ndim == 3 else a)
        assert np.array_equal(decode_png_rows(data), a)
    assert encode_png_fast(img, threads=1, strategy="runs") == encode_png_fast(img, threads=3, strategy="runs")


def test_instances_png_from_face_ids_is_the_packed_images():
    """The Instances/ PNG made from the class map and a FaceLayer of instance ids (no packed image) is byte
    for byte the run-coded PNG of the packed image (class, id >> 16, id & 0xFFFF)."""
    from whugen.formats.png import encode_instances_png
    from whugen.render.layers import FaceLayer
    from whugen.steps.render import instance_rgb16
    rng = np.random.default_rng(10)
    for h, w in ((520, 97), (16, 64), (1, 1)):
        fid = np.repeat(np.repeat(rng.integers(-1, 300, size=(-(-h // 6), -(-w // 4))), 6, 0), 4, 1)[:h, :w]
        fid = np.ascontiguousarray(fid, np.int32)
        sem = rng.integers(0, 12, size=300).astype(np.uint16)[np.maximum(fid, 0)] * (fid >= 0)
        sem[rng.random((h, w)) < 0.02] = 3                   # texel labels inside a face
        table = rng.integers(0, 2**32, size=300, dtype=np.uint64).astype(np.uint32)
        layer = FaceLayer(fid, table)
        packed = instance_rgb16(sem.astype(np.uint16), np.asarray(layer))
        data = encode_instances_png(sem.astype(np.uint16), layer, threads=2)
        assert data == encode_png_fast(packed, threads=1, strategy="runs")
        cvimg = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
        assert np.array_equal(cvimg, np.asarray(packed).astype(np.uint16))


@pytest.mark.parametrize("threads", [1, 3])
def test_a_flipped_idat_byte_is_named_as_a_crc_error_on_every_read(threads):
    """The IDAT's CRC is checked band by band as a whole decode inflates each band (and at once for a window):
    a flip in any band's deflate data is the chunk's CRC error however it decodes (wrong pixels, a band that
    does not inflate, foreign filter bytes), with every thread count; the intact file decodes exactly."""
    rng = np.random.default_rng(5)
    yy, xx = np.mgrid[0:900, 0:500]
    img = (30000 + 3 * xx + 7 * yy + (rng.random((900, 500)) < 0.02) * 900).astype(np.uint16)
    good = encode_png_fast(img)
    assert np.array_equal(decode_png_rows(good, threads=threads), img)
    start = good.index(b"IDAT") + 4
    end = len(good) - 12 - 4                     # the IDAT body, less its CRC (IEND follows)
    for pos in rng.integers(start, end, 25):
        bad = bytearray(good)
        bad[pos] ^= 1 << int(rng.integers(0, 8))
        with pytest.raises(ValueError, match="CRC of chunk 'IDAT'"):
            decode_png_rows(bytes(bad), threads=threads)
        with pytest.raises(ValueError, match="CRC of chunk 'IDAT'"):
            decode_png_rows(bytes(bad), 100, 300, threads=threads, x0=20, x1=60)
