"""OpenEXR files (OpenCV 5 writes no EXR; the public loaders read EXR with OpenCV 4.x and
``OPENCV_IO_ENABLE_OPENEXR=1``, which ``tests/test_exr.py`` checks against these files).

* one channel: ``Y`` (cv2 reads it as (H, W));
* three channels: ``R``, ``G``, ``B`` holding the array's channels 0, 1, 2: ``cv2.imread`` returns them in
  BGR order, so reversing its channels gives the array (for a normal map: x, y, z);
* ZIP compression (every EXR reader has it), float32 or half, scan lines in increasing y.

Writing is whugen's own (:func:`encode_exr`): the ZIP compression of OpenEXR (16-line chunks, even bytes
then odd bytes, a byte-delta predictor, zlib), the chunks deflated in parallel with zlib-ng at level 1
(ISA-L's level 1 is faster, but its output varies from process to process: files must be byte-identical
whatever executor wrote them). Half-float maps (whugen's are normal maps, constant over each face) are
run-coded instead: their predicted bytes are 128 but where a pixel differs from its left neighbour, so the
chunk's deflate stream (literals and distance-1 matches, one dynamic-Huffman block: what zlib's run-length
strategy finds) is made from the pixels' changes without making or scanning the bytes
(:func:`_run_tokens`, :mod:`whugen.formats.deflate`), about twice as fast as predicting and deflating. On a
5376 x 5376 half-float normal map it is several times faster than the ``openexr`` package's writer
(``bench/exr.py``), which it is tested against (``tests/test_exr.py``: the package and OpenCV 4.x read its
files back to the same values). Reading goes through the ``openexr`` package.

EXR has no checksum of its own, and a chunk whugen stores raw (one that deflate cannot shrink) has none of
zlib's either: a flipped byte there decodes to wrong values. whugen's files carry a CRC-32 of everything
(the header, with the attribute's own value counted as 0, the chunk table and the chunks) in an ``int``
header attribute, ``whugenCRC32``, that every
EXR reader passes over; :func:`read_exr` checks it before decoding (a file without it, written by another
tool, is read as it is).
"""
from __future__ import annotations

import os
import re
import struct
import tempfile
import threading
from contextlib import contextmanager
from pathlib import Path

import numba as nb
import numpy as np
from zlib_ng import zlib_ng

from .. import WhugenError
from ..buffers import FrameBuffers
from .atomic import atomic_write_bytes
from .deflate import run_end, run_event
from .facelayer import FaceLayer

#: the predictor's kept scratch, one per thread
_SCRATCH = FrameBuffers()


def _exr():
    try:
        import OpenEXR
    except ImportError:
        raise WhugenError("EXR files need the openexr package: pip install openexr") from None
    if OpenEXR.global_thread_count() < 2:
        from .png import default_threads
        OpenEXR.set_global_thread_count(default_threads())
    return OpenEXR


ZIP_LINES = 16            # scan lines per chunk of ZIP compression
_HALF, _FLOAT = 1, 2      # EXR pixel types


def _attr(name: str, kind: str, value: bytes) -> bytes:
    return name.encode() + b"\0" + kind.encode() + b"\0" + struct.pack("<i", len(value)) + value


#: the header attribute holding the CRC-32 of the file after its header
CRC_ATTRIBUTE = "whugenCRC32"


def _header(names, ptype, w, h, crc: int = 0) -> bytes:
    chlist = b"".join(n.encode() + b"\0" + struct.pack("<iBBBBii", ptype, 0, 0, 0, 0, 1, 1) for n in names) + b"\0"
    box = struct.pack("<iiii", 0, 0, w - 1, h - 1)
    return (b"\x76\x2f\x31\x01" + struct.pack("<i", 2)
            + _attr("channels", "chlist", chlist)
            + _attr("compression", "compression", b"\x03")          # ZIP_COMPRESSION
            + _attr("dataWindow", "box2i", box)
            + _attr("displayWindow", "box2i", box)
            + _attr("lineOrder", "lineOrder", b"\x00")              # INCREASING_Y
            + _attr("pixelAspectRatio", "float", struct.pack("<f", 1.0))
            + _attr("screenWindowCenter", "v2f", struct.pack("<ff", 0.0, 0.0))
            + _attr("screenWindowWidth", "float", struct.pack("<f", 1.0))
            + _attr(CRC_ATTRIBUTE, "int", struct.pack("<I", crc))
            + b"\0")


@nb.njit(cache=True, nogil=True)
def _zip_predict(raw, out):
    """OpenEXR's ZIP preprocessing: even bytes, then odd bytes, then each byte as the difference to the one
    before plus 128 (mod 256). The writer uses :func:`_zip_predict_words`; this is the tests' reference."""
    n = raw.shape[0]
    half = (n + 1) // 2
    for i in range(half):
        out[i] = raw[2 * i]
    for i in range(n // 2):
        out[half + i] = raw[2 * i + 1]
    prev = out[0]
    for i in range(1, n):
        cur = out[i]
        out[i] = np.uint8((np.int64(cur) - np.int64(prev) + 384) & 255)
        prev = cur


@nb.njit(cache=True, nogil=True)
def _zip_predict_words(words, order, y0, y1, out, raw):
    """:func:`_zip_predict` of scan lines [y0, y1) straight from the array: ``words`` (H, Wn, C) uint16 (each
    pixel value as little-endian 16-bit words), each line the channels ``order`` one after the other. The raw
    bytes are the words' low and high bytes in turn, so the even bytes are the low bytes, the odd the high:
    they are split into ``raw`` (scratch of ``out``'s size) first, then the differences taken in one pass
    that vectorises."""
    H, Wn, C = words.shape
    n = (y1 - y0) * C * Wn
    k = 0
    for y in range(y0, y1):
        for ci in range(C):
            c = order[ci]
            for x in range(Wn):
                v = words[y, x, c]
                raw[k] = np.uint8(v & 255)
                raw[n + k] = np.uint8(v >> 8)
                k += 1
    out[0] = raw[0]
    for i in range(1, 2 * n):
        out[i] = np.uint8((np.int32(raw[i]) - np.int32(raw[i - 1]) + 384) & 255)


@nb.njit(cache=True, nogil=True)
def _changes_words(words, y0, y1, xs, vals, offs):
    """Where the pixels of lines [y0, y1) change: for line r, entries offs[r]:offs[r + 1] of ``xs`` (the x of
    the line's first pixel, 0, and of every pixel that differs from its left neighbour) and ``vals`` (those
    pixels' words, (n, C)). ``words``: (H, Wn, C) uint16."""
    H, Wn, C = words.shape
    k = 0
    for r in range(y1 - y0):
        offs[r] = k
        row = words[y0 + r]
        xs[k] = 0
        k += 1
        if C == 3:                  # branch-free: x is kept where any channel differs
            for x in range(1, Wn):
                diff = (row[x, 0] ^ row[x - 1, 0]) | (row[x, 1] ^ row[x - 1, 1]) | (row[x, 2] ^ row[x - 1, 2])
                xs[k] = x
                k += diff != 0
        else:
            for x in range(1, Wn):
                diff = 0
                for c in range(C):
                    diff |= row[x, c] ^ row[x - 1, c]
                xs[k] = x
                k += diff != 0
        for j in range(offs[r], k):
            for c in range(C):
                vals[j, c] = row[xs[j], c]
    offs[y1 - y0] = k


@nb.njit(cache=True, nogil=True)
def _changes_faces(face_id, table, y0, y1, xs, vals, offs):
    """:func:`_changes_words` of a :class:`whugen.formats.facelayer.FaceLayer`: where the face id changes (the
    value may not, which costs nothing), the values from the face's row of ``table`` ((M, C) uint16; 0
    where no face is seen)."""
    C = table.shape[1]
    Wn = face_id.shape[1]
    k = 0
    for r in range(y1 - y0):
        offs[r] = k
        row = face_id[y0 + r]
        xs[k] = 0
        k += 1
        for x in range(1, Wn):
            xs[k] = x
            k += row[x] != row[x - 1]
        for j in range(offs[r], k):
            f = row[xs[j]]
            for c in range(C):
                vals[j, c] = table[f, c] if f >= 0 else 0
    offs[y1 - y0] = k


@nb.njit(cache=True, nogil=True)
def _run_tokens(xs, vals, offs, order, R, Wn, tok, freq):
    """The deflate tokens (:func:`whugen.formats.deflate.run_tokens`) and Adler-32 of R lines' predicted
    bytes (:func:`_zip_predict_words`) from where their pixels change (:func:`_changes_words`), without
    making the bytes: every byte is 128 (no change from the byte before) but where a pixel differs from its
    left neighbour and at each channel line's start. Each of the stream's channel lines (low bytes, then
    high bytes) is walked from change to change."""
    C = vals.shape[1]
    freq[:] = 0
    nt, pos, prev, a, b = 0, 0, -1, np.int64(1), np.int64(0)
    line_start_raw = -1             # the raw byte before this channel line (-1: none)
    for h in range(2):
        sh = 8 * h
        for r in range(R):
            for ci in range(C):
                c = order[ci]
                base = (h * R + r) * C * Wn + ci * Wn
                j0 = offs[r]
                last = np.int64((vals[j0, c] >> sh) & 255)
                d = last if line_start_raw < 0 else (last - line_start_raw + 384) & 255
                if d != 128 or line_start_raw < 0:
                    nt, pos, prev, a, b = run_event(tok, nt, freq, pos, prev, a, b, base, d, 128)
                for j in range(j0 + 1, offs[r + 1]):
                    v = np.int64((vals[j, c] >> sh) & 255)
                    if v != last:
                        nt, pos, prev, a, b = run_event(tok, nt, freq, pos, prev, a, b, base + xs[j],
                                                        (v - last + 384) & 255, 128)
                        last = v
                line_start_raw = last
    return run_end(tok, nt, freq, pos, prev, a, b, 2 * R * C * Wn, 128)


def _run_deflate(src, order, y0, y1) -> bytes | None:
    """The zlib stream of lines [y0, y1)'s predicted bytes, coded from their runs without making the bytes
    (decoded, the stream :func:`_zip_predict_words` gives); ``src``: the (H, Wn, C) words or a FaceLayer's
    (face ids, uint16 table). None for chunks of 2^24 bytes or more."""
    from .deflate import CL_ORDER, run_block_bytes, zlib_run_stream_into
    faces = isinstance(src, tuple)
    H, Wn = (src[0] if faces else src).shape[:2]
    C = src[1].shape[1] if faces else src.shape[2]
    R = y1 - y0
    total = 2 * R * C * Wn
    if total >= 1 << 24:
        return None
    xs = _SCRATCH.window("exr-run-xs", (R * Wn,), np.int32)
    vals = _SCRATCH.window("exr-run-vals", (R * Wn, C), np.uint16)
    offs = _SCRATCH.window("exr-run-offs", (R + 1,), np.int64)
    if faces:
        _changes_faces(src[0], src[1], y0, y1, xs, vals, offs)
    else:
        _changes_words(src, y0, y1, xs, vals, offs)
    tok = _SCRATCH.window("exr-run-tok", (total,), np.uint16)
    freq = _SCRATCH.window("exr-run-freq", (286,), np.int64)
    nt, adler = _run_tokens(xs, vals, offs, order, R, Wn, tok, freq)
    out = _SCRATCH.scratch("exr-run-out", run_block_bytes(total))
    n = zlib_run_stream_into(tok, nt, freq, 128, adler, CL_ORDER, out)
    return out[:n].tobytes()


def _deflate(pred, rle: bool) -> bytes:
    if not rle:
        return zlib_ng.compress(pred, 1)
    c = zlib_ng.compressobj(1, zlib_ng.DEFLATED, 15, 8, zlib_ng.Z_RLE)
    return c.compress(pred) + c.flush()


def _face_words(src, y0, y1) -> np.ndarray:
    """Lines [y0, y1) of a FaceLayer's (face ids, uint16 table) as (y1 - y0, W, C) words."""
    return FaceLayer(src[0], src[1]).values(slice(y0, y1))


def _chunk(src, order, y0, y1, rle: bool = False):
    """One ZIP chunk: scan lines [y0, y1), each line the channels in alphabetical order, little-endian.
    ``src``: the (H, Wn, C) words, or a FaceLayer's (face ids, uint16 table) (run-coded). The predicted
    bytes go into this thread's kept scratch (two fresh 0.5 MB arrays a chunk cost a third of the
    predictor's time on a 5376-wide normal map)."""
    faces = isinstance(src, tuple)
    nbytes = 2 * (y1 - y0) * (src[0] if faces else src).shape[1] * (src[1] if faces else src).shape[-1]
    comp = _run_deflate(src, order, y0, y1) if rle else None
    if comp is None or len(comp) >= nbytes:     # the lines' words themselves are needed
        words, w0 = (_face_words(src, y0, y1), 0) if faces else (src, y0)
        w1 = w0 + y1 - y0
        if comp is None:
            pred = _SCRATCH.scratch("exr-predicted", nbytes)
            _zip_predict_words(words, order, w0, w1, pred, _SCRATCH.scratch("exr-split", nbytes))
            comp = _deflate(pred, rle)
        if len(comp) >= nbytes:     # stored raw: the lines' bytes as they are
            comp = np.ascontiguousarray(words[w0:w1][:, :, order].transpose(0, 2, 1)).astype("<u2").tobytes()
    return struct.pack("<ii", y0, len(comp)) + comp


class ExrParts:
    """An EXR file made in ``parts`` pieces of work: ``ExrParts(array, path, parts)``, then ``run(i)`` for
    every ``i in range(parts)`` (in any threads, in any order: each deflates its own run of chunks) and
    ``join()`` for the file's bytes. A pool that has several files to write balances them better with a
    large file cut in parts (:func:`whugen.steps.render._render_one`)."""

    def __init__(self, array, path_for_errors: str = "image", parts: int = 1, rle: bool | None = None):
        if isinstance(array, FaceLayer) and array.dtype == np.float16 and array.table.ndim == 2 \
                and array.table.shape[1] == 3:      # a normal map kept as face ids: run-coded from them
            self.src = (np.ascontiguousarray(array.face_id, np.int32),
                        np.ascontiguousarray(array.table).view(np.uint16))
            self.order = np.array([2, 1, 0])
            self._setup(["B", "G", "R"], _HALF, array.shape[0], array.shape[1], parts, True if rle is None else rle,
                        path_for_errors)
            return
        a = np.asarray(array)
        if a.dtype not in (np.float16, np.float32):
            a = a.astype(np.float32)
        a = np.ascontiguousarray(a, a.dtype.newbyteorder("<"))
        if a.ndim == 2:                 # a float32 value is two 16-bit words, low word first
            names, self.order = ["Y"], np.array([0])
            self.words = a.view(np.uint16).reshape(a.shape[0], -1, 1)
        elif a.ndim == 3 and a.shape[2] == 3:
            names, self.order = ["B", "G", "R"], np.array([2, 1, 0])
            if a.dtype == np.float16:
                self.words = a.view(np.uint16)
            else:                       # (H, W, 3) float32 -> per channel words interleaved: split them out
                self.words = np.ascontiguousarray(a.view(np.uint16).reshape(a.shape[0], a.shape[1], 3, 2)
                                                  .transpose(0, 1, 3, 2).reshape(a.shape[0], a.shape[1] * 2, 3))
        else:
            raise WhugenError(f"{path_for_errors}: EXR takes (H, W) or (H, W, 3) arrays, got {a.shape}")
        self.src = self.words
        self._setup(names, _HALF if a.dtype == np.float16 else _FLOAT, a.shape[0], a.shape[1], parts,
                    a.dtype == np.float16 if rle is None else rle, path_for_errors)

    def _setup(self, names, ptype, h, w, parts, rle, path_for_errors) -> None:
        if h == 0 or w == 0:
            raise WhugenError(f"{path_for_errors}: an EXR needs at least one pixel")
        self.h = h
        self.head_args = (names, ptype, w, h)
        self.head = _header(names, ptype, w, h)
        self.rle = bool(rle)
        starts = list(range(0, h, ZIP_LINES))
        cuts = [len(starts) * i // max(1, parts) for i in range(max(1, parts) + 1)]
        self.starts = [starts[cuts[i]:cuts[i + 1]] for i in range(max(1, parts))]
        self.chunks = [None] * len(self.starts)

    def run(self, i: int) -> None:
        h = self.h
        self.chunks[i] = [_chunk(self.src, self.order, y, min(h, y + ZIP_LINES), self.rle) for y in self.starts[i]]

    def join(self) -> bytes:
        chunks = [c for part in self.chunks for c in part]
        offsets, pos = [], len(self.head) + 8 * len(chunks)
        for c in chunks:
            offsets.append(pos)
            pos += len(c)
        table = struct.pack(f"<{len(offsets)}Q", *offsets)
        crc = zlib_ng.crc32(table, zlib_ng.crc32(self.head))      # the header with the attribute's 0
        for c in chunks:
            crc = zlib_ng.crc32(c, crc)
        head = _header(*self.head_args, crc=crc)        # the same length as the one the offsets counted
        return b"".join([head, table, *chunks])


def encode_exr(array, path_for_errors: str = "image", threads: int | None = None,
               rle: bool | None = None) -> bytes:
    """EXR bytes of a float (H, W) or (H, W, 3) array (float32 stays float32, float16 is written as half);
    ``threads`` for the chunks (default every core; 1 inside thread pools). ``rle``: code the predicted
    bytes' runs (literals and distance-1 matches, made from the pixels' changes) instead of zlib-ng's level
    1, the default for half arrays (whugen's are normal maps, constant over each face: 30 % smaller and
    about twice as fast; on smooth float32 depth level 1 is 2.4x smaller)."""
    from .png import default_threads
    threads = default_threads() if threads is None else threads
    shape = getattr(array, "shape", None) or np.shape(array)     # a FaceLayer's without making its values
    n_chunks = -(-shape[0] // ZIP_LINES) if len(shape) >= 2 else 0
    parts = ExrParts(array, path_for_errors, min(n_chunks, 4 * threads) if n_chunks >= 8 and threads > 1 else 1, rle)
    if len(parts.starts) > 1:
        from concurrent.futures import ThreadPoolExecutor
        with ThreadPoolExecutor(threads) as ex:
            list(ex.map(parts.run, range(len(parts.starts))))
    else:
        parts.run(0)
    return parts.join()


def write_exr(path, array: np.ndarray, threads: int | None = None) -> Path:
    return atomic_write_bytes(path, encode_exr(array, str(path), threads))


def _header_end(data: bytes, path) -> tuple[int, int | None, int]:
    """(where the header ends, the whugenCRC32 attribute or None, where its value lies) of an EXR file."""
    if len(data) < 8 or bytes(data[:4]) != b"\x76\x2f\x31\x01":
        raise WhugenError(f"{path}: not an EXR file (no EXR magic number)")
    pos, crc, at = 8, None, -1
    while True:
        end = data.find(b"\0", pos)
        if end < 0:
            raise WhugenError(f"{path}: the EXR header is cut short")
        if end == pos:
            return pos + 1, crc, at
        name = bytes(data[pos:end])
        tend = data.find(b"\0", end + 1)
        if tend < 0 or tend + 5 > len(data):
            raise WhugenError(f"{path}: the EXR header is cut short")
        (size,) = struct.unpack_from("<i", data, tend + 1)
        vpos = tend + 5
        if size < 0 or vpos + size > len(data):
            raise WhugenError(f"{path}: an EXR header attribute runs past the end of the file")
        if name == CRC_ATTRIBUTE.encode() and size == 4:
            (crc,), at = struct.unpack_from("<I", data, vpos), vpos
        pos = vpos + size


def verify_exr(path) -> bool:
    """A one-line error where an EXR file whugen wrote is not the bytes it wrote (its whugenCRC32); True when
    the file had such a CRC to check, False for an EXR of another writer (only decoding it tells). The file
    is mapped, not read: its pages are the ones OpenEXR then reads (about 0.2 % of a 47 MB float map's read
    time, against 16 % for reading it into memory first)."""
    import mmap
    try:
        with open(path, "rb") as fh:
            if os.fstat(fh.fileno()).st_size == 0:
                raise WhugenError(f"{path}: not an EXR file (it is empty)")
            with mmap.mmap(fh.fileno(), 0, access=mmap.ACCESS_READ) as data:
                start, crc, at = _header_end(data, path)
                if crc is None:
                    return False
                mv = memoryview(data)
                try:
                    got = zlib_ng.crc32(mv[at + 4:], zlib_ng.crc32(b"\0\0\0\0", zlib_ng.crc32(mv[:at])))
                finally:
                    mv.release()
    except OSError as e:
        raise WhugenError(f"{path}: cannot read the EXR file ({e.strerror or e})") from None
    if got != crc:
        raise WhugenError(f"{path}: the EXR file is damaged (its CRC-32 does not match its data)")
    return True


#: what OpenEXR prints about a file it cannot read (the error raised says it in one line)
_OPENEXR_NOISE = re.compile(r"^(Warning: Exception raised reading|.*\(EXR_ERR_[A-Z_]+\))")
_FD2_LOCK = threading.Lock()


@contextmanager
def _openexr_quiet():
    """Hold what is written on file descriptors 1 and 2 while OpenEXR reads (its core complains on stderr,
    its Python binding on stdout), and pass on all but its own complaints: a damaged file is one line, the
    WhugenError's, and anything else still reaches its stream."""
    import sys
    with _FD2_LOCK:
        for stream in (sys.stdout, sys.stderr):
            try:
                stream.flush()
            except (OSError, ValueError, AttributeError):
                pass
        saved = {fd: os.dup(fd) for fd in (1, 2)}
        held = {fd: tempfile.TemporaryFile() for fd in (1, 2)}
        try:
            for fd in (1, 2):
                os.dup2(held[fd].fileno(), fd)
            yield
        finally:
            for fd in (1, 2):
                os.dup2(saved[fd], fd)
                os.close(saved[fd])
                held[fd].seek(0)
                keep = [ln for ln in held[fd].read().decode("utf-8", "replace").splitlines(True)
                        if not _OPENEXR_NOISE.match(ln)]
                held[fd].close()
                if keep:
                    os.write(fd, "".join(keep).encode())


def read_exr(path) -> np.ndarray:
    """The array :func:`write_exr` wrote: (H, W) for one channel, (H, W, 3) in written order for three.
    A file whugen wrote is checked against its CRC-32 first (:func:`verify_exr`)."""
    OpenEXR = _exr()
    path = Path(path)
    if not path.is_file():
        raise WhugenError(f"{path}: no such EXR file")
    verify_exr(path)
    try:
        with _openexr_quiet(), OpenEXR.File(str(path), separate_channels=True) as f:
            ch = {k: np.array(v.pixels) for k, v in f.channels().items()}
    except Exception as e:  # noqa: BLE001 - OpenEXR raises plain exceptions for bad files
        raise WhugenError(f"{path}: not a readable EXR file ({str(e).splitlines()[0] if str(e) else type(e).__name__})") from None
    if set(ch) == {"Y"}:
        return ch["Y"]
    if {"R", "G", "B"} <= set(ch):
        return np.stack([ch["R"], ch["G"], ch["B"]], axis=-1)
    raise WhugenError(f"{path}: expected channel Y or R, G, B, found {', '.join(sorted(ch))}")
