"""The run-block deflate writer (whugen.formats.deflate: tokens made from a stream's events, one dynamic
Huffman block, the zlib wrapper and its Adler-32 taken run by run) and the EXR chunks it codes: checked
by inflating with zlib (which also checks the Adler-32) against the bytes made the plain way."""
import zlib

import numpy as np
import pytest

from whugen.formats.deflate import CL_ORDER, run_block_bytes, run_tokens, zlib_run_stream_into
from whugen.formats.exr import ExrParts, _run_deflate, _zip_predict_words, read_exr, write_exr


def _stream_of(total, fill, pos, val):
    s = np.full(total, fill, np.uint8)
    s[pos] = val
    return s.tobytes()


def _deflate_events(total, fill, pos, val):
    tok = np.empty(total, np.uint16)
    freq = np.empty(286, np.int64)
    nt, adler = run_tokens(pos.astype(np.int32), val.astype(np.int16), len(pos), total, fill, tok, freq)
    out = np.empty(run_block_bytes(total), np.uint8)
    n = zlib_run_stream_into(tok, nt, freq, fill, adler, CL_ORDER, out)
    return out[:n].tobytes(), nt


@pytest.mark.parametrize("total", [1, 2, 3, 4, 258, 259, 260, 261, 517, 5000, 1 << 20])
def test_run_stream_inflates_to_the_stream(total):
    rng = np.random.default_rng(total)
    for fill, density in ((128, 0.3), (0, 0.01), (255, 0.9), (7, 0.0), (128, 1.0)):
        k = int(round(total * density))
        pos = np.sort(rng.choice(total, size=k, replace=False)) if k else np.zeros(0, np.int64)
        val = rng.integers(0, 256, size=k)
        val[::5] = fill                    # events that hold the fill value itself
        comp, nt = _deflate_events(total, fill, pos, val)
        assert zlib.decompress(comp) == _stream_of(total, fill, pos, val)
        assert nt <= total


def test_a_long_run_codes_as_long_matches():
    """A megabyte of one value is some 4,000 matches of 258 bytes, a few hundred bytes of stream (and its
    Adler-32, taken in closed form over the run, is zlib's)."""
    comp, nt = _deflate_events(1 << 20, 128, np.array([0, 700_000]), np.array([3, 9]))
    assert zlib.decompress(comp) == _stream_of(1 << 20, 128, [0, 700_000], [3, 9])
    assert nt < (1 << 20) // 258 + 10 and len(comp) < 2_000


def _blocky_half(rng, h, w, c, block=5):
    """A map constant over blocks (as a normal map is over faces), with some lone pixels."""
    small = rng.normal(size=(-(-h // block), -(-w // block), c)).astype(np.float16)
    a = np.repeat(np.repeat(small, block, 0), block, 1)[:h, :w]
    a[rng.random((h, w)) < 0.02] = np.float16(0.5)
    return np.ascontiguousarray(a)


@pytest.mark.parametrize("shape", [(37, 53, 3), (16, 1, 3), (1, 2, 3), (40, 9, 1), (33, 70, 3)])
def test_run_chunks_are_the_predicted_bytes(shape):
    """Each chunk's stream, inflated, is the ZIP predictor's bytes of its lines (the plain way)."""
    rng = np.random.default_rng(sum(shape))
    h, w, c = shape
    a = _blocky_half(rng, h, w, c)
    if c == 1:
        a = a[:, :, 0]
    p = ExrParts(a, "a")
    for y0 in range(0, h, 16):
        y1 = min(h, y0 + 16)
        n = 2 * (y1 - y0) * p.words.shape[1] * p.words.shape[2]
        ref = np.empty(n, np.uint8)
        _zip_predict_words(p.words, p.order, y0, y1, ref, np.empty(n, np.uint8))
        assert zlib.decompress(_run_deflate(p.words, p.order, y0, y1)) == ref.tobytes()


def test_blocky_half_maps_round_trip(tmp_path):
    rng = np.random.default_rng(8)
    for shape in ((300, 257, 3), (64, 64, 3), (17, 3)):
        a = _blocky_half(rng, shape[0], shape[1], 3)
        a = a if len(shape) == 3 else a[:, :, 0]
        write_exr(tmp_path / "a.exr", a)
        b = read_exr(tmp_path / "a.exr")
        assert b.dtype == np.float16 and b.shape == a.shape and np.array_equal(a.view(np.uint16), b.view(np.uint16))


def test_a_normal_map_kept_as_face_ids_writes_the_same_file():
    """A FaceLayer (face ids and a per-face table: the rasteriser's form) is run-coded from the face ids;
    the file is byte for byte the one its per-pixel array gives (faces that share a value included)."""
    from whugen.formats.exr import encode_exr
    from whugen.render.layers import FaceLayer
    rng = np.random.default_rng(5)
    for h, w in ((70, 131), (16, 16), (5, 1)):
        fid = np.repeat(np.repeat(rng.integers(-1, 40, size=(-(-h // 4), -(-w // 3))), 4, 0), 3, 1)[:h, :w]
        fid = np.ascontiguousarray(fid, np.int32)
        table = rng.normal(size=(40, 3)).astype(np.float16)
        table[7] = table[3]                                  # two faces, one normal
        layer = FaceLayer(fid, table)
        a = np.asarray(layer)
        assert a.dtype == np.float16 and a.shape == (h, w, 3) and (a[fid < 0] == 0).all()
        assert encode_exr(layer, threads=1) == encode_exr(a, threads=1)
    # a face a pixel, each of random bits: no runs, the chunks stored raw (their words gathered from the table)
    fid = rng.integers(-1, 4000, size=(20, 37)).astype(np.int32)
    table = (rng.integers(0, 65536, size=(4000, 3)) & 0x7BFF).astype(np.uint16).view(np.float16)
    layer = FaceLayer(fid, table)
    assert len(_run_deflate((fid, table.view(np.uint16)), np.array([2, 1, 0]), 0, 16)) >= 2 * 16 * 37 * 3
    assert encode_exr(layer, threads=1) == encode_exr(np.asarray(layer), threads=1)
    assert np.array_equal(read_exr_bits(encode_exr(layer, threads=1)), np.asarray(layer).view(np.uint16))


def read_exr_bits(data: bytes) -> np.ndarray:
    import tempfile
    from pathlib import Path
    with tempfile.TemporaryDirectory() as d:
        (Path(d) / "a.exr").write_bytes(data)
        return read_exr(Path(d) / "a.exr").view(np.uint16)
