"""A parallel PNG encoder for large 8-bit RGB and 16-bit grey images.

Rows are filtered with PNG's 'Up' filter and cut into fixed bands of rows; each band is deflated on its
own in a thread (zlib-ng, about twice as fast as zlib, releases the GIL); the raw deflate streams are
joined with sync flushes into one valid zlib stream, as pigz does. The band size is fixed, not tied to the thread count,
so the bytes are the same whatever the number of threads. Any PNG reader decodes the result.
"""
from __future__ import annotations

import struct
from concurrent.futures import ThreadPoolExecutor

import numpy as np
from zlib_ng import zlib_ng

BAND_ROWS = 256
#: (zlib strategy, level) per strategy name
_STRATEGIES = {"huffman": (zlib_ng.Z_HUFFMAN_ONLY, 1), "default": (zlib_ng.Z_DEFAULT_STRATEGY, 2)}
_SIG = b"\x89PNG\r\n\x1a\n"


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib_ng.crc32(data, zlib_ng.crc32(tag)))


def _band(rows: np.ndarray, above: np.ndarray | None, last: bool, strategy: str) -> tuple[bytes, int, int]:
    """Filter rows with 'Up' (byte minus the byte above), prefix filter type 2, deflate one band."""
    h, n = rows.shape
    filt = np.empty((h, n + 1), np.uint8)
    filt[:, 0] = 2
    filt[0, 1:] = rows[0] if above is None else rows[0] - above
    np.subtract(rows[1:], rows[:-1], out=filt[1:, 1:])
    strat, level = _STRATEGIES[strategy]
    comp = zlib_ng.compressobj(level, zlib_ng.DEFLATED, -15, 9, strat)
    out = comp.compress(filt) + comp.flush(zlib_ng.Z_FINISH if last else zlib_ng.Z_SYNC_FLUSH)
    return out, zlib_ng.adler32(filt), filt.size


def _adler32_combine(a1: int, a2: int, len2: int) -> int:
    BASE = 65521
    rem = len2 % BASE
    s1a, s2a = a1 & 0xFFFF, a1 >> 16
    s1b, s2b = a2 & 0xFFFF, a2 >> 16
    s1 = (s1a + s1b - 1) % BASE
    s2 = (s2a + s2b + rem * s1a - rem) % BASE
    return (s2 << 16) | s1


def encode_png_fast(img: np.ndarray, threads: int = 2, strategy: str | None = None) -> bytes:
    """PNG bytes of a uint8 (H, W, 3) RGB image or a uint16 (H, W) grey image (channel order as given).

    ``strategy``: "huffman" (no string matching, level 1: about 1.4x faster on photographic images for
    ~15 % larger files) or "default" (level 2). None picks huffman for 8-bit RGB and default for 16-bit
    maps, whose smooth rows compress well with matching.
    """
    img = np.ascontiguousarray(img)
    if img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3:
        h, w = img.shape[:2]
        rows = img.reshape(h, w * 3)
        ihdr = struct.pack(">IIBBBBB", w, h, 8, 2, 0, 0, 0)
    elif img.dtype == np.uint16 and img.ndim == 2:
        h, w = img.shape
        rows = img.astype(">u2").view(np.uint8).reshape(h, w * 2)
        ihdr = struct.pack(">IIBBBBB", w, h, 16, 0, 0, 0, 0)
    else:
        raise ValueError(f"encode_png_fast takes uint8 (H, W, 3) or uint16 (H, W), got {img.dtype} {img.shape}")
    if strategy is None:
        strategy = "huffman" if img.ndim == 3 else "default"
    if strategy not in _STRATEGIES:
        raise ValueError(f"unknown PNG strategy {strategy!r}")
    starts = list(range(0, h, BAND_ROWS))
    jobs = [(rows[s:s + BAND_ROWS], rows[s - 1] if s else None, i == len(starts) - 1, strategy)
            for i, s in enumerate(starts)]
    if threads > 1 and len(jobs) > 1:
        with ThreadPoolExecutor(threads) as ex:
            parts = list(ex.map(lambda j: _band(*j), jobs))
    else:
        parts = [_band(*j) for j in jobs]
    adler = 1
    for _, a, n in parts:
        adler = _adler32_combine(adler, a, n)
    # the IDAT chunk's pieces, its CRC computed over them in order: one copy of the data, in the join
    idat = [b"\x78\x01"] + [p for p, _, _ in parts] + [struct.pack(">I", adler)]
    crc = zlib_ng.crc32(b"IDAT")
    for piece in idat:
        crc = zlib_ng.crc32(piece, crc)
    length = sum(len(piece) for piece in idat)
    return b"".join([_SIG, _chunk(b"IHDR", ihdr), struct.pack(">I", length), b"IDAT", *idat,
                     struct.pack(">I", crc), _chunk(b"IEND", b"")])
