"""whugen's PNG codec for large 8-bit RGB and 16-bit grey images: parallel, and readable by window.

Writing: rows are cut into fixed bands of ``BAND_ROWS`` rows. Inside a band every row is filtered with
PNG's 'Up' filter; the first row of a band is stored unfiltered ('None'), so a band depends on no other.
Each band is deflated on its own in a thread (RGB: one Huffman-only block by whugen's numba block writer,
:mod:`.deflate`; 16-bit maps: zlib-ng level 2, whose string matching pays on smooth depth rows; label maps,
strategy "runs": a run block made from the pixels that differ from the row above, :mod:`.deflate` too; all
release the GIL), and the raw deflate streams are joined with sync flushes into one valid zlib stream
(as pigz does). The band size is fixed,
not tied to the thread count, so the bytes are the same whatever the number of threads. Any PNG reader
decodes the result.

Reading: the file carries a private ancillary chunk ``whIX`` (ignored by other readers, and marked unsafe
to copy, so an editor that rewrites the pixels drops it) with the byte offset of every band in the IDAT
data. :func:`decode_png_rows` then inflates only the bands that cover the rows asked for, in parallel, and
undoes the filter with one cumulative sum per band. A PNG without the chunk (or with any surprise in it)
is read by OpenCV instead, so every PNG reads the same either way; `tests/test_png.py` checks both against
OpenCV and Pillow.
"""
from __future__ import annotations

import os
import struct
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from contextvars import ContextVar

import numba as nb
import numpy as np
from zlib_ng import zlib_ng

from ..buffers import FrameBuffers
from .deflate import CL_ORDER, huffman_block_into, huffman_words, run_block_bytes, run_block_into, run_end, run_event
from .facelayer import FaceLayer, pack_instances

BAND_ROWS = 256
#: (zlib strategy, level) per strategy name; "huffman" is whugen's own Huffman-only block writer
#: (formats/deflate.py), which codes what zlib-ng's Z_HUFFMAN_ONLY does, about 2.8x faster
#: "fast" (level 1) is for the many small 16-bit tiles of crop and stereo: 15 % faster than level 2 for files
#: about 40 % larger (a depth tile is some 4 % of its RGB tile). (ISA-L's level 1 was 1.5-2x faster for the
#: same size, but its output is not reproducible: it varies from process to process, and the files must be
#: byte-identical whatever executor wrote them.)
#: "runs" is for label maps (classes, instance ids), constant over whole objects: the filtered bytes are 0
#: but where a pixel differs from the one above, and whugen's run-block writer (formats/deflate.py) codes
#: their runs from those pixels alone (literals and distance-1 matches); it falls back to "fast" for RGB
_STRATEGIES = {"huffman": (zlib_ng.Z_HUFFMAN_ONLY, 1), "default": (zlib_ng.Z_DEFAULT_STRATEGY, 2),
               "fast": (zlib_ng.Z_DEFAULT_STRATEGY, 1), "runs": (zlib_ng.Z_DEFAULT_STRATEGY, 1),
               **{f"level{n}": (zlib_ng.Z_DEFAULT_STRATEGY, n) for n in range(1, 10)}}

#: the compression level every PNG written in this context takes (1-9: zlib-ng's levels, band by band; None:
#: each writer's own fast choice); set with :func:`png_level` (the executors set it around every task)
PNG_LEVELS = range(1, 10)
_LEVEL: ContextVar[int | None] = ContextVar("whugen_png_level", default=None)


@contextmanager
def png_level(level: int | None):
    """Write the PNGs made inside at zlib ``level`` (1-9; None: the writers' fast defaults). The run-length
    coded label maps keep their own coder; the files decode to the same values whatever the level."""
    if level is not None and level not in PNG_LEVELS:
        raise ValueError(f"the PNG level must be 1 to 9, got {level!r}")
    token = _LEVEL.set(level)
    try:
        yield
    finally:
        _LEVEL.reset(token)
_SIG = b"\x89PNG\r\n\x1a\n"
INDEX_CHUNK = b"whIX"
#: bands are coded or decoded in a thread pool only from this many on: for a tile (two bands of a 768 x 384
#: tile) starting threads costs more than it gains, and tiles are handled in parallel by their callers
MIN_BANDS_FOR_THREADS = 4
_INDEX_HEAD = ">BII"        # version, band rows, number of bands; then one >Q offset per band
_INDEX_VERSION = 1


def default_threads() -> int:
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - not Linux
        return max(1, os.cpu_count() or 1)


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib_ng.crc32(data, zlib_ng.crc32(tag)))


def _filter_rgb(img, r0, r1, filt, counts):
    """PNG filter of rows [r0, r1) of an 8-bit RGB image (any strides: a window of a frame is read in place)
    into ``filt`` (one row each, a filter byte first): the first row 'None', the rest 'Up'; ``counts`` gets
    how often each byte value is written (what the Huffman code is built from). The difference is numpy's,
    whose loop over a window's contiguous rows vectorises (numba's over a strided (H, W, 3) window did not:
    1.5x the pass), the count a compiled loop."""
    h, w = r1 - r0, img.shape[1]
    filt[0, 0] = 0
    filt[1:, 0] = 2
    body = filt[:, 1:].reshape(h, w, 3)
    body[0] = img[r0]
    np.subtract(img[r0 + 1:r1], img[r0:r1 - 1], out=body[1:])
    _count_bytes(filt.reshape(-1), counts)


@nb.njit(cache=True, nogil=True)
def _count_bytes(a, counts):
    """counts[v] = how often byte value v occurs in ``a`` (four partial tables: no store-to-load stalls)."""
    c0 = np.zeros(256, np.int64)
    c1 = np.zeros(256, np.int64)
    c2 = np.zeros(256, np.int64)
    c3 = np.zeros(256, np.int64)
    n = a.shape[0]
    m = n - n % 4
    for i in range(0, m, 4):
        c0[a[i]] += 1
        c1[a[i + 1]] += 1
        c2[a[i + 2]] += 1
        c3[a[i + 3]] += 1
    for i in range(m, n):
        c0[a[i]] += 1
    for k in range(256):
        counts[k] = c0[k] + c1[k] + c2[k] + c3[k]


@nb.njit(cache=True, nogil=True)
def _filter_u16(img, r0, r1, filt):
    """The same for a 16-bit grey image, big-endian bytes as PNG stores them (no byte-swapped copy)."""
    w = img.shape[1]
    for i in range(r1 - r0):
        r = r0 + i
        filt[i, 0] = 0 if i == 0 else 2
        o = filt[i, 1:]
        if i == 0:
            for x in range(w):
                v = img[r, x]
                o[2 * x] = np.uint8(v >> 8)
                o[2 * x + 1] = np.uint8(v & 255)
        else:
            for x in range(w):
                v = img[r, x]
                a = img[r - 1, x]
                o[2 * x] = np.uint8(v >> 8) - np.uint8(a >> 8)
                o[2 * x + 1] = np.uint8(v & 255) - np.uint8(a & 255)


@nb.njit(cache=True, nogil=True)
def _filter_bytes(rows, r0, r1, filt):
    """The same for any image given as its rows of stored bytes (h, row bytes)."""
    n = rows.shape[1]
    for i in range(r1 - r0):
        r = r0 + i
        filt[i, 0] = 0 if i == 0 else 2
        o = filt[i, 1:]
        if i == 0:
            for j in range(n):
                o[j] = rows[r, j]
        else:
            for j in range(n):
                o[j] = rows[r, j] - rows[r - 1, j]


@nb.njit(cache=True, nogil=True, inline="always")
def _value_events(tok, nt, freq, pos, prev, a, b, q, v, u, nbytes):
    """The run events (:func:`whugen.formats.deflate.run_event`) of a value ``v`` stored as ``nbytes``
    bytes, high first, at stream position ``q``, 'Up'-filtered against the value above it, ``u``: one for
    each byte that differs."""
    for k in range(nbytes):
        sh = 8 * (nbytes - 1 - k)
        d = ((v >> sh) - (u >> sh)) & 255
        if d:
            nt, pos, prev, a, b = run_event(tok, nt, freq, pos, prev, a, b, q + k, d, 0)
    return nt, pos, prev, a, b


@nb.njit(cache=True, nogil=True)
def _runs_values(img, r0, r1, unit, tok, freq):
    """The run tokens (:func:`whugen.formats.deflate.run_tokens`) and Adler-32 of rows [r0, r1) as
    :func:`_filter_u16` (``unit`` 2: a 16-bit grey image) or :func:`_filter_bytes` (``unit`` 1: an image
    given as its rows of stored bytes) filters them ('None' first, 'Up' below; 0 but where a value differs
    from the one above), found from those values without making the filtered bytes."""
    n = img.shape[1]
    stride = unit * n + 1
    freq[:] = 0
    nt, pos, prev, a, b = 0, 0, -1, np.int64(1), np.int64(0)
    for i in range(r1 - r0):
        r = r0 + i
        o = i * stride + 1
        if i > 0:
            nt, pos, prev, a, b = run_event(tok, nt, freq, pos, prev, a, b, o - 1, 2, 0)
        for j in range(n):
            v = np.int64(img[r, j])
            u = np.int64(img[r - 1, j]) if i > 0 else np.int64(0)
            if v != u:
                nt, pos, prev, a, b = _value_events(tok, nt, freq, pos, prev, a, b, o + unit * j, v, u, unit)
    return run_end(tok, nt, freq, pos, prev, a, b, (r1 - r0) * stride, 0)


@nb.njit(cache=True, nogil=True)
def _runs_words(words, r0, r1, unit, tok, freq):
    """:func:`_runs_values` (``unit`` 2: a word is 4 pixels of a 16-bit grey image; ``unit`` 1: a word is 8
    stored bytes) reading the rows as 64-bit words (H, words a row): a row is
    compared with the one above eight bytes at a time, and only the words that differ are looked into."""
    n8 = words.shape[1]
    stride = 8 * n8 + 1
    per = 8 // unit
    mask = np.uint64((1 << (8 * unit)) - 1)
    freq[:] = 0
    nt, pos, prev, a, b = 0, 0, -1, np.int64(1), np.int64(0)
    zero = np.uint64(0)
    for i in range(r1 - r0):
        r = r0 + i
        o = i * stride + 1
        if i > 0:
            nt, pos, prev, a, b = run_event(tok, nt, freq, pos, prev, a, b, o - 1, 2, 0)
        for j in range(n8):
            v = words[r, j]
            u = words[r - 1, j] if i > 0 else zero
            if v == u:
                continue
            for k in range(per):         # the word's values in the image's order, each as its stored bytes
                sh = np.uint64(8 * unit * k)
                pv = np.int64((v >> sh) & mask)
                pu = np.int64((u >> sh) & mask)
                if pv == pu:
                    continue
                nt, pos, prev, a, b = _value_events(tok, nt, freq, pos, prev, a, b, o + 8 * j + unit * k,
                                                    pv, pu, unit)
    return run_end(tok, nt, freq, pos, prev, a, b, (r1 - r0) * stride, 0)


@nb.njit(cache=True, nogil=True)
def _runs_instances(sem, face_id, table, r0, r1, ring, tok, freq):
    """:func:`_runs_values` of the Instances/ image (16-bit RGB of class, id >> 16, id & 0xFFFF) of rows
    [r0, r1), straight from the class map and the face ids with their instance ids (``table``, uint32 per
    face): each row's pixels are made as 48-bit values (class << 32 | id) into ``ring`` ((2, W) int64, kept
    in cache), and a pixel is looked into only where its value differs from the one above."""
    w = sem.shape[1]
    stride = 6 * w + 1
    freq[:] = 0
    nt, pos, prev, a, b = 0, 0, -1, np.int64(1), np.int64(0)
    for x in range(w):
        ring[1, x] = 0                  # above the band's first row ('None' filter): zeros
    for i in range(r1 - r0):
        r = r0 + i
        o = i * stride + 1
        cur = ring[i % 2]
        up = ring[(i + 1) % 2]
        for x in range(w):
            f = face_id[r, x]
            cur[x] = (np.int64(sem[r, x]) << 32) | (np.int64(table[f]) if f >= 0 else 0)
        if i > 0:
            nt, pos, prev, a, b = run_event(tok, nt, freq, pos, prev, a, b, o - 1, 2, 0)
        for x in range(w):
            p1 = cur[x]
            p0 = up[x]
            if p1 == p0:
                continue
            # the pixel's six stored bytes, high first
            nt, pos, prev, a, b = _value_events(tok, nt, freq, pos, prev, a, b, o + 6 * x, p1, p0, 6)
    return run_end(tok, nt, freq, pos, prev, a, b, (r1 - r0) * stride, 0)


def _instance_band(sem, layer, r0: int, r1: int, last: bool):
    """A band of the Instances/ PNG from the class map and a FaceLayer of instance ids: run-coded, or for a
    band of 2^24 bytes or more its rows packed and deflated by zlib-ng."""
    total = (r1 - r0) * (6 * sem.shape[1] + 1)
    if total >= 1 << 24:
        rows = np.empty((r1 - r0, sem.shape[1], 3), np.uint16)
        pack_instances(np.ascontiguousarray(sem[r0:r1]), np.ascontiguousarray(layer.values(slice(r0, r1))),
                       rows, True)
        return _band(rows.view(np.uint8).reshape(r1 - r0, -1), 0, r1 - r0, last, "fast")
    tok = _SCRATCH.window("run-tok", (total,), np.uint16)
    freq = _SCRATCH.window("run-freq", (286,), np.int64)
    ring = _SCRATCH.window("run-ring", (2, sem.shape[1]), np.int64)
    nt, adler = _runs_instances(sem, layer.face_id, layer.table, r0, r1, ring, tok, freq)
    out = _SCRATCH.scratch("run-out", run_block_bytes(total))
    n = run_block_into(tok, nt, freq, 0, adler, last, False, CL_ORDER, out)
    return out[:n].tobytes(), adler, total


def encode_instances_png(sem: np.ndarray, layer, threads: int | None = None, joined: bool = True):
    """The Instances/ PNG (16-bit RGB: class, instance id >> 16, instance id & 0xFFFF) of a class map
    (uint16 (H, W)) and a :class:`whugen.formats.facelayer.FaceLayer` of instance ids, without making the
    per-pixel image: the same pixels as :func:`encode_png_fast` of the packed image."""
    sem = np.ascontiguousarray(sem, np.uint16)
    if layer.face_id.shape != sem.shape or layer.table.dtype != np.uint32 or layer.table.ndim != 1:
        raise ValueError(f"instances: a uint32 FaceLayer of the class map's shape {sem.shape} is needed")
    table = layer.table if len(layer.table) else np.zeros(1, np.uint32)
    layer = FaceLayer(np.ascontiguousarray(layer.face_id, np.int32), table)
    ihdr = struct.pack(">IIBBBBB", sem.shape[1], sem.shape[0], 16, 2, 0, 0, 0)
    return _encode(sem, "rgb16", None, ihdr, threads, "runs", joined, None,
                   band=lambda r0, r1, last: _instance_band(sem, layer, r0, r1, last))


def _run_band(img, kind: str, r0: int, r1: int, last: bool):
    """(bytes, adler32, length) of a band by the "runs" strategy, or None where it does not apply (RGB, or a
    band of 2^24 bytes or more)."""
    if kind == "rgb8":
        return None
    total = (r1 - r0) * ((img.shape[1] * 2 if kind == "grey16" else img.shape[1]) + 1)
    if total >= 1 << 24:
        return None
    tok = _SCRATCH.window("run-tok", (total,), np.uint16)
    freq = _SCRATCH.window("run-freq", (286,), np.int64)
    unit = 2 if kind == "grey16" else 1
    if img.flags.c_contiguous and (img.shape[1] * unit) % 8 == 0 and img.dtype.byteorder in "=|":
        nt, adler = _runs_words(img.view(np.uint64), r0, r1, unit, tok, freq)
    else:
        nt, adler = _runs_values(img, r0, r1, unit, tok, freq)
    out = _SCRATCH.scratch("run-out", run_block_bytes(total))
    n = run_block_into(tok, nt, freq, 0, adler, last, False, CL_ORDER, out)
    return out[:n].tobytes(), adler, total


def _band(img: np.ndarray, r0: int, r1: int, last: bool, strategy: str, quantize=None) -> tuple[bytes, int, int]:
    """Filter rows [r0, r1) of the image ('None' for the band's first row, 'Up' below; a strided window of a
    larger image is read in place) and deflate them; (bytes, adler32, length). ``img`` is uint8 RGB, uint16
    grey, or any other image as its stored bytes (h, row bytes); with ``quantize``, a float map whose rows
    ``quantize`` turns into the stored uint16 values (into this thread's scratch)."""
    if quantize is not None:
        q = _SCRATCH.window("quantized", (r1 - r0, img.shape[1]), np.uint16)
        quantize(img[r0:r1], q)
        img, r0, r1 = q, 0, r1 - r0
    kind = _kind(img)
    if strategy == "runs":
        got = _run_band(img, kind, r0, r1, last)
        if got is not None:
            return got
    if kind == "rgb8":
        filt = _SCRATCH.window("filter", (r1 - r0, img.shape[1] * 3 + 1), np.uint8)
        counts = np.empty(256, np.int64)
        _filter_rgb(img, r0, r1, filt, counts)
    else:
        counts = np.empty(0, np.int64)
        if kind == "grey16":
            filt = _SCRATCH.window("filter", (r1 - r0, img.shape[1] * 2 + 1), np.uint8)
            _filter_u16(img, r0, r1, filt)
        else:
            filt = _SCRATCH.window("filter", (r1 - r0, img.shape[1] + 1), np.uint8)
            _filter_bytes(img, r0, r1, filt)
    if strategy == "huffman":
        out = huffman_block_into(filt.reshape(-1), last, CL_ORDER, counts,
                                 _SCRATCH.window("huffman", (huffman_words(filt.size),), np.uint64),
                                 _SCRATCH.window("pair-code", (65536,), np.uint32),
                                 _SCRATCH.window("pair-len", (65536,), np.uint8)).tobytes()
    else:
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


#: the images the codec writes: kind -> (bit depth, PNG colour type, bytes per pixel)
KINDS = {"rgb8": (8, 2, 3), "grey16": (16, 0, 2), "grey8": (8, 0, 1), "rgb16": (16, 2, 6)}


def _kind(img: np.ndarray) -> str:
    if img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3:
        return "rgb8"
    if img.dtype == np.uint16 and img.ndim == 2:
        return "grey16"
    return "bytes"


def _prepare(img: np.ndarray) -> tuple[str, np.ndarray, bytes]:
    """(kind, what the band filter reads, IHDR payload) of a uint8 RGB, uint16 grey, uint8 grey or uint16
    RGB image; 8-bit grey and 16-bit RGB go as rows of stored (big-endian) bytes."""
    if img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3:
        kind, rows = "rgb8", img
    elif img.dtype == np.uint16 and img.ndim == 2:
        kind, rows = "grey16", img
    elif img.dtype == np.uint8 and img.ndim == 2:
        kind, rows = "grey8", img
    elif img.dtype.kind == "u" and img.dtype.itemsize == 2 and img.ndim == 3 and img.shape[2] == 3:
        kind = "rgb16"          # big-endian rows: a '>u2' array is used as it is, without a copy
        big = img if img.dtype.byteorder == ">" else img.astype(">u2")
        rows = np.ascontiguousarray(big).view(np.uint8).reshape(img.shape[0], img.shape[1] * 6)
    else:
        raise ValueError("the PNG encoder takes uint8 (H, W, 3), uint16 (H, W), uint8 (H, W) or uint16 (H, W, 3), "
                         f"got {img.dtype} {img.shape}")
    bits, colour, _ = KINDS[kind]
    return kind, rows, struct.pack(">IIBBBBB", img.shape[1], img.shape[0], bits, colour, 0, 0, 0)


def encode_png_fast(img: np.ndarray, threads: int | None = None, strategy: str | None = None,
                    joined: bool = True, quantize=None):
    """PNG bytes of a uint8 (H, W, 3) RGB image or a uint16 (H, W) grey image (channel order as given).

    ``strategy``: "huffman" (no string matching, level 1: about 1.4x faster on photographic images for
    ~15 % larger files) or "default" (level 2). None picks huffman for 8-bit RGB and default for 16-bit
    maps, whose smooth rows compress well with matching. ``threads``: default, every core. ``joined=False``:
    the file's pieces as a list, in order (:func:`whugen.formats.atomic.atomic_write_bytes` writes them
    without the one copy, as large as the file, that joining them takes). ``quantize``: for a float (H, W)
    map, a function ``(rows, out)`` that writes the rows' stored uint16 values into ``out``; it is called
    band by band in the encoder's threads, so the map is written as 16-bit grey without a uint16 copy of it.
    """
    img = np.asarray(img)
    if quantize is not None:
        if img.ndim != 2 or img.dtype.kind != "f":
            raise ValueError(f"quantize takes a float (H, W) map, got {img.dtype} {img.shape}")
        ihdr = struct.pack(">IIBBBBB", img.shape[1], img.shape[0], 16, 0, 0, 0, 0)
        return _encode(img, "grey16", img, ihdr, threads, strategy, joined, quantize)

    if img.dtype.kind == "u" and img.dtype.itemsize == 2 and img.dtype.byteorder == ">" and img.ndim == 2:
        img = img.astype(np.uint16)
    kind, rows, ihdr = _prepare(img)
    return _encode(img, kind, rows, ihdr, threads, strategy, joined, None)


def _encode(img, kind, rows, ihdr, threads, strategy, joined, quantize, band=None):
    """The PNG of ``img``'s bands (``band(r0, r1, last)`` makes one where given, else :func:`_band`)."""
    h = img.shape[0]
    if _LEVEL.get() is not None and strategy != "runs":
        strategy = f"level{_LEVEL.get()}"
    if strategy is None:
        strategy = "huffman" if kind == "rgb8" else "default"
    if strategy not in _STRATEGIES:
        raise ValueError(f"unknown PNG strategy {strategy!r}")
    starts = list(range(0, h, BAND_ROWS))
    jobs = [(rows, s, min(h, s + BAND_ROWS), i == len(starts) - 1, strategy, quantize) for i, s in enumerate(starts)]
    one = (lambda j: _band(*j)) if band is None else (lambda j: band(j[1], j[2], j[3]))
    threads = default_threads() if threads is None else threads
    if threads > 1 and len(jobs) >= MIN_BANDS_FOR_THREADS:
        with ThreadPoolExecutor(min(threads, len(jobs))) as ex:
            parts = list(ex.map(one, jobs))
    else:
        parts = [one(j) for j in jobs]
    adler = 1
    offsets, pos = [], 2
    for p, a, n in parts:
        adler = _adler32_combine(adler, a, n)
        offsets.append(pos)
        pos += len(p)
    index = struct.pack(_INDEX_HEAD, _INDEX_VERSION, BAND_ROWS, len(parts)) + struct.pack(f">{len(offsets)}Q", *offsets)
    # the IDAT chunk's pieces, its CRC computed over them in order: one copy of the data, in the join
    idat = [b"\x78\x01"] + [p for p, _, _ in parts] + [struct.pack(">I", adler)]
    crc = zlib_ng.crc32(b"IDAT")
    for piece in idat:
        crc = zlib_ng.crc32(piece, crc)
    length = sum(len(piece) for piece in idat)
    pieces = [_SIG + _chunk(b"IHDR", ihdr) + _chunk(INDEX_CHUNK, index) + struct.pack(">I", length) + b"IDAT",
              *idat, struct.pack(">I", crc) + _chunk(b"IEND", b"")]
    return b"".join(pieces) if joined else pieces


# ------------------------------------------------------------------------------------------ reading
def _inflate_band(data, size: int):
    """Inflate one band's raw deflate data to exactly ``size`` bytes (a uint8 array: this thread's kept
    scratch, valid until its next call): libdeflate (through imagecodecs) when it is there, about 1.3x
    zlib-ng on this data; a band ends with a sync flush, so an empty final block (0x03 0x00) closes it for
    libdeflate, which wants a final block."""
    if _LIBDEFLATE is not None:
        n = len(data)
        src = _SCRATCH.scratch("inflate-in", n + 2)
        src[:n] = np.frombuffer(data, np.uint8, n)
        src[n:] = (3, 0)
        try:
            out = _LIBDEFLATE(src, raw=True, out=_SCRATCH.scratch("inflate-out", size))
        except Exception as e:  # noqa: BLE001 - imagecodecs raises its own error type
            raise ValueError(f"a band does not inflate ({e})") from None
        if len(out) != size:
            raise ValueError("a band of the PNG is truncated")
        return out
    raw = zlib_ng.decompressobj(-15).decompress(data)
    if len(raw) < size:
        raise ValueError("a band of the PNG is truncated")
    return np.frombuffer(raw, np.uint8, size)


#: the decoder's scratch (the compressed band with its closing block, the inflated band), kept per thread
_SCRATCH = FrameBuffers()

try:
    from imagecodecs import deflate_decode as _LIBDEFLATE
except ImportError:  # pragma: no cover - imagecodecs is a dependency
    _LIBDEFLATE = None


@nb.njit(cache=True, nogil=True)
def _unfilter_band(f, r_from, r_to, b_from, b_to, out):
    """Undo a band's filters (row 0 'None', the rest 'Up') for band rows [r_from, r_to) and row bytes
    [b_from, b_to) into ``out`` (one row each). 'Up' works column by column, so other bytes are skipped;
    rows above r_from are summed but not kept; rows inside are written straight from the row above (a loop
    that vectorises)."""
    n = b_to - b_from
    prev = f[0, b_from + 1:b_to + 1].copy()
    for i in range(1, r_from):
        row = f[i, b_from + 1:b_to + 1]
        for j in range(n):
            prev[j] += row[j]
    if r_from == 0:
        out[0, :] = prev
    else:
        row = f[r_from, b_from + 1:b_to + 1]
        o = out[0]
        for j in range(n):
            o[j] = prev[j] + row[j]
    for i in range(r_from + 1, r_to):
        row = f[i, b_from + 1:b_to + 1]
        o = out[i - r_from]
        p = out[i - r_from - 1]
        for j in range(n):
            o[j] = p[j] + row[j]


@nb.njit(cache=True, nogil=True)
def _unfilter_band_u16(f, r_from, r_to, x_from, x_to, out):
    """:func:`_unfilter_band` for 16-bit grey: columns [x_from, x_to), big-endian pairs into native uint16."""
    h = r_to - r_from
    tmp = np.empty((h, 2 * (x_to - x_from)), np.uint8)
    _unfilter_band(f, r_from, r_to, 2 * x_from, 2 * x_to, tmp)
    for i in range(h):
        for x in range(x_to - x_from):
            out[i, x] = (np.uint16(tmp[i, 2 * x]) << 8) | np.uint16(tmp[i, 2 * x + 1])


class NotIndexed(Exception):
    """The PNG lacks whugen's band index (or it does not fit the file): read it with a general decoder."""


def _parse(data, idat_crc: bool = True) -> tuple[tuple, tuple, memoryview, int]:
    """(IHDR fields, band index (band rows, offsets), IDAT data, the IDAT's stored CRC) of a PNG written by
    :func:`encode_png_fast`. Every chunk's CRC is checked (the IDAT's too unless ``idat_crc`` is off: a
    caller that checked this file's bytes already, or one that checks the IDAT band by band as it inflates
    it): ValueError for a damaged file."""
    mv = memoryview(data)
    if bytes(mv[:8]) != _SIG:
        raise NotIndexed
    pos, ihdr, index, idat = 8, None, None, None
    n = len(mv)
    while pos + 8 <= n:
        length = int.from_bytes(mv[pos:pos + 4], "big")
        tag = bytes(mv[pos + 4:pos + 8])
        body = mv[pos + 8:pos + 8 + length]
        if len(body) != length or pos + 12 + length > n:
            raise NotIndexed
        stored = int.from_bytes(mv[pos + 8 + length:pos + 12 + length], "big")
        if (tag != b"IDAT" or idat_crc) and zlib_ng.crc32(body, zlib_ng.crc32(tag)) != stored:
            raise _crc_error(tag)
        if tag == b"IHDR":
            ihdr = struct.unpack(">IIBBBBB", body)
        elif tag == INDEX_CHUNK:
            ver, band_rows, nb = struct.unpack(_INDEX_HEAD, body[:9])
            if ver != _INDEX_VERSION or len(body) != 9 + 8 * nb:
                raise NotIndexed
            index = (band_rows, struct.unpack(f">{nb}Q", body[9:]))
        elif tag == b"IDAT":
            if idat is not None:
                raise NotIndexed            # several IDAT chunks: not ours
            idat, idat_stored = body, stored
        elif tag == b"IEND":
            break
        pos += 12 + length
    if ihdr is None or index is None or idat is None:
        raise NotIndexed
    return ihdr, index, idat, idat_stored


def _idat_intact(idat, stored: int) -> bool:
    return zlib_ng.crc32(idat, zlib_ng.crc32(b"IDAT")) == stored


def _crc_error(tag: bytes) -> ValueError:
    return ValueError(f"the CRC of chunk {tag.decode('latin-1')!r} does not match: the file is damaged")


def crc_checked(data) -> None:
    """Check the CRC of every chunk of a PNG's bytes (ValueError naming the chunk whose CRC fails; a file
    cut short is ValueError too): what :func:`decode_png_rows` checks, for a caller that remembers it."""
    mv = memoryview(data)
    if bytes(mv[:8]) != _SIG:
        raise ValueError("not a PNG file")
    pos, n = 8, len(mv)
    while pos + 12 <= n:
        length = int.from_bytes(mv[pos:pos + 4], "big")
        if pos + 12 + length > n:
            break
        tag = bytes(mv[pos + 4:pos + 8])
        if zlib_ng.crc32(mv[pos + 8:pos + 8 + length], zlib_ng.crc32(tag)) != \
                int.from_bytes(mv[pos + 8 + length:pos + 12 + length], "big"):
            raise _crc_error(tag)
        if tag == b"IEND":
            return
        pos += 12 + length
    raise ValueError("the file is cut short (no IEND chunk)")


def decode_png_rows(data, y0: int = 0, y1: int | None = None, threads: int | None = None,
                    x0: int = 0, x1: int | None = None, out: np.ndarray | None = None,
                    idat_crc: bool = True, adler: bool = True) -> np.ndarray:
    """Rows [y0, y1) and columns [x0, x1) of a PNG written by :func:`encode_png_fast`: uint8 (rows, cols, 3)
    RGB (in RGB order) or uint16 (rows, cols). Only the bands that cover the rows are inflated, in
    parallel, and only the columns asked for are unfiltered. Raises :class:`NotIndexed` for a PNG without
    whugen's band index, and ValueError for a damaged one. ``out``: an array of the result's shape and
    dtype (C-contiguous) to decode into, instead of a new one.

    Nothing damaged decodes: every chunk's CRC is checked (the IDAT's unless ``idat_crc`` is off, for a
    caller that checked these bytes before: :func:`crc_checked`), each band must inflate to exactly its
    rows, and a decode of every band checks the zlib stream's Adler-32 too (the bands' own, combined;
    ``adler`` off skips it: with ``idat_crc`` off too, the decoder as it was before it verified, for
    bench/png.py)."""
    head = _parse(data, False)
    (w, h, bits, colour, comp, filt_m, interlace), (band_rows, offsets), idat, idat_stored = head
    kind = next((k for k, (b, c, _) in KINDS.items() if (b, c) == (bits, colour)), None)
    if kind is None or comp or filt_m or interlace:
        raise NotIndexed
    y1 = h if y1 is None else y1
    x1 = w if x1 is None else x1
    if not 0 <= y0 <= y1 <= h or not 0 <= x0 <= x1 <= w:
        raise ValueError(f"window {y0}:{y1} x {x0}:{x1} outside an image of {w} x {h}")
    bpp = KINDS[kind][2]
    row_bytes = w * bpp
    nb = len(offsets)
    if nb != (h + band_rows - 1) // band_rows:
        raise NotIndexed
    ends = list(offsets[1:]) + [len(idat) - 4]
    b0, b1 = y0 // band_rows, (y1 - 1) // band_rows + 1 if y1 > y0 else y0 // band_rows
    shape = (y1 - y0, x1 - x0) if kind == "grey16" else (y1 - y0, (x1 - x0) * bpp)
    dtype = np.uint16 if kind == "grey16" else np.uint8
    given = out
    if given is not None:
        want = (y1 - y0, x1 - x0, 3) if kind == "rgb8" else shape if kind == "grey16" else None
        if want is None or given.shape != want or given.dtype != dtype or not given.flags.c_contiguous:
            raise TypeError(f"out: {given.dtype} {given.shape}, the window needs {np.dtype(dtype)} {want}")
        out = given.reshape(shape)
    else:
        out = np.empty(shape, dtype)

    def band(k):
        r0 = k * band_rows
        r1 = min(h, r0 + band_rows)
        need = (r1 - r0) * (row_bytes + 1)
        part = idat[offsets[k]:ends[k]]
        if band_crc:
            crcs[k] = zlib_ng.crc32(part)       # read just before the inflate reads the same bytes
        try:
            f = _inflate_band(part, need).reshape(r1 - r0, row_bytes + 1)
            if f[0, 0] != 0 or (r1 - r0 > 1 and not (f[1:, 0] == 2).all()):
                raise NotIndexed        # other filters: not a file of this codec
        except (ValueError, NotIndexed):
            if band_crc and not _idat_intact(idat, idat_stored):
                raise _crc_error(b"IDAT") from None     # a damaged file is named as such, not as foreign
            raise
        if whole:
            adlers[k] = zlib_ng.adler32(f)
        lo, hi = max(r0, y0), min(r1, y1)
        if kind == "grey16":
            _unfilter_band_u16(f, lo - r0, hi - r0, x0, x1, out[lo - y0:hi - y0])
        else:
            _unfilter_band(f, lo - r0, hi - r0, x0 * bpp, x1 * bpp, out[lo - y0:hi - y0])

    ks = list(range(b0, b1))
    every = b0 == 0 and b1 == nb and nb > 0 and offsets[0] <= len(idat) - 4
    whole = adler and every                     # every band inflated: the stream's Adler-32 can be checked
    # the IDAT's CRC: at once for a window, else band by band as each is inflated (the bytes are then read
    # from the cache the CRC just brought them into) and combined at the end
    band_crc = idat_crc and every
    if idat_crc and not band_crc and not _idat_intact(idat, idat_stored):
        raise _crc_error(b"IDAT")
    adlers = [0] * nb
    crcs = [0] * nb
    threads = default_threads() if threads is None else threads
    if threads > 1 and len(ks) >= MIN_BANDS_FOR_THREADS:
        with ThreadPoolExecutor(min(threads, len(ks))) as ex:
            list(ex.map(band, ks))
    else:
        for k in ks:
            band(k)
    if band_crc:
        crc = zlib_ng.crc32(idat[:offsets[0]], zlib_ng.crc32(b"IDAT"))
        for k in range(nb):
            crc = zlib_ng.crc32_combine(crc, crcs[k], ends[k] - offsets[k])
        if zlib_ng.crc32(idat[ends[-1]:], crc) != idat_stored:
            raise _crc_error(b"IDAT")
    if whole:
        total = adlers[0]
        for k in range(1, nb):
            total = _adler32_combine(total, adlers[k], (min(h, (k + 1) * band_rows) - k * band_rows) * (row_bytes + 1))
        if total != int.from_bytes(idat[len(idat) - 4:], "big"):
            raise ValueError("the zlib stream's Adler-32 does not match its data: the file is damaged")
    if kind == "rgb8":
        return out.reshape(y1 - y0, x1 - x0, 3)
    if kind == "rgb16":
        return out.view(">u2").reshape(y1 - y0, x1 - x0, 3).astype(np.uint16)
    return out
