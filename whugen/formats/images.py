"""RGB images, 16-bit depth PNGs (round(depth_m * 64), 0 = invalid) and float32 PFMs.

Images are 8-bit, 3-channel RGB arrays (H, W, 3) in memory and RGB PNGs on disk (OpenCV's BGR order on
reading is handled here and nowhere else; writing uses whugen's own parallel encoder, formats/png.py). Depth maps are float metres in memory and uint16 "depth64" on disk.
"""
from __future__ import annotations

import mmap
import os
import struct
from pathlib import Path
from zlib import error as zlib_error

import cv2
import numba as nb
import numpy as np

from .. import WhugenError
from .atomic import atomic_write_bytes
from .png import NotIndexed, crc_checked, decode_png_rows, encode_png_fast

#: depth PNG encoding: stored value = round(depth_m * DEPTH_SCALE)
DEPTH_SCALE = 64.0
DEPTH_MAX_M = 65535 / DEPTH_SCALE  # 1023.984375 m


@nb.njit(cache=True, nogil=True)
def _to_u16(d, out):
    """round(d * 64) into out; 0 for d <= 0 or non-finite; returns the largest valid depth (or -1). Serial
    and without the GIL: it runs in an encoder thread beside the others, which keep the cores busy."""
    flat = d.ravel()
    o = out.ravel()
    m = -1.0
    for i in range(flat.size):
        x = np.float64(flat[i])
        if x > 0.0 and x < np.inf:
            if x > m:
                m = x
            v = np.rint(x * DEPTH_SCALE)   # round half to even, as numpy.round
            o[i] = np.uint16(v) if v <= 65535.0 else np.uint16(65535)
        else:
            o[i] = 0
    return m


def depth_m_to_u16(depth_m: np.ndarray, source: str = "depth map") -> np.ndarray:
    """Metres -> uint16 round(depth * 64); 0, negative or non-finite depths become 0 (invalid).

    Refuses (WhugenError naming ``source``) a map whose largest depth does not fit in 16 bits. One pass,
    no float64 copy of the map (a 5376 x 5376 frame would need 230 MB for each).
    """
    d = _float_map(depth_m)
    out = np.empty(d.shape, np.uint16)
    _refuse_too_deep(_to_u16(d, out), source)
    return out


def _float_map(depth_m) -> np.ndarray:
    """A depth map as the quantiser reads it: C-contiguous float32 or float64."""
    d = np.ascontiguousarray(depth_m)
    return d if d.dtype in (np.float32, np.float64) else d.astype(np.float64)


def _refuse_too_deep(dmax: float, source: str) -> None:
    """The one-line error for a map whose largest depth (``dmax``, from :func:`_to_u16`) has no 16-bit value."""
    if np.rint(dmax * DEPTH_SCALE) > 65535:
        raise WhugenError(f"{source}: depth {dmax:.2f} m exceeds the 16-bit PNG range "
                          f"(max {DEPTH_MAX_M:.2f} m); fly lower or write PFM")


def depth_u16_to_m(depth_u16: np.ndarray) -> np.ndarray:
    """uint16 depth64 -> float32 metres (exact: every value/64 is a float32); 0 stays 0 (invalid)."""
    return np.asarray(depth_u16, dtype=np.float32) / np.float32(DEPTH_SCALE)


def encode_png(array: np.ndarray, path_for_errors: str = "image", threads: int | None = None,
               strategy: str | None = None, joined: bool = True):
    """PNG bytes of a uint8 (H, W, 3) RGB or uint16 (H, W) array (parallel encoder, RGB order); with
    ``joined=False`` the file's pieces, in order, for :func:`atomic_write_bytes`."""
    try:
        return encode_png_fast(array, threads, strategy, joined)
    except ValueError as e:
        raise WhugenError(f"{path_for_errors}: {e}") from None


def encode_rgb_png(rgb: np.ndarray, path_for_errors: str = "image", threads: int | None = None,
                   joined: bool = True):
    rgb = np.asarray(rgb)
    if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
        raise WhugenError(f"{path_for_errors}: RGB images must be uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
    return encode_png(rgb, path_for_errors, threads, joined=joined)


def encode_depth_png(depth_m: np.ndarray, path_for_errors: str = "depth", threads: int | None = None,
                     joined: bool = True):
    """The depth PNG's bytes (or pieces, ``joined=False``): round(depth_m * 64) quantised band by band in
    the encoder's threads, so no uint16 copy of the map is made (a frame's would be 58 MB); refuses depths
    over 1023.98 m, as :func:`depth_m_to_u16` does."""
    data, top = encode_x64_png(depth_m, path_for_errors, threads, joined)
    _refuse_too_deep(top, path_for_errors)
    return data


def encode_x64_png(values: np.ndarray, path_for_errors: str = "map", threads: int | None = None,
                   joined: bool = True):
    """(PNG bytes or pieces, largest value) of a float (H, W) map stored as 16-bit round(value * 64), 0 where
    the value is <= 0 or not finite, values past 65535 / 64 clipped (the caller refuses those): the depth
    PNG's encoding, also that of the stereo set's full-size disparity maps."""
    d = _float_map(values)
    if d.ndim != 2:
        raise WhugenError(f"{path_for_errors}: a depth map is (H, W), got {d.shape}")
    top = []

    def quantize(rows, out):
        top.append(_to_u16(rows, out))

    try:
        data = encode_png_fast(d, threads, None, joined, quantize=quantize)
    except ValueError as e:
        raise WhugenError(f"{path_for_errors}: {e}") from None
    return data, max(top, default=-1.0)


def write_rgb_png(path, rgb: np.ndarray, threads: int | None = None) -> Path:
    """Write an 8-bit RGB image; ``threads`` for the encoder (default every core; 1 inside thread pools)."""
    return atomic_write_bytes(path, encode_rgb_png(rgb, str(path), threads))


def write_depth_png(path, depth_m: np.ndarray, threads: int | None = None) -> Path:
    """Write a depth map in metres as a 16-bit PNG of round(depth * 64); refuses depths over 1023.98 m."""
    return atomic_write_bytes(path, encode_depth_png(depth_m, str(path), threads))


def write_u16_png(path, values_u16: np.ndarray, threads: int | None = None, strategy: str | None = None) -> Path:
    """Write a single-channel 16-bit PNG (``strategy="fast"`` for the many small tiles of a set)."""
    values_u16 = np.asarray(values_u16)
    if values_u16.dtype != np.uint16 or values_u16.ndim != 2:
        raise WhugenError(f"{path}: expected a single-channel uint16 array")
    return atomic_write_bytes(path, encode_png(values_u16, str(path), threads, strategy))


PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def write_grey8_png(path, values: np.ndarray, threads: int | None = None) -> Path:
    """Write a single-channel 8-bit PNG (masks, label atlases)."""
    values = np.asarray(values)
    if values.dtype != np.uint8 or values.ndim != 2:
        raise WhugenError(f"{path}: expected a single-channel uint8 array")
    return atomic_write_bytes(path, encode_png(values, str(path), threads))


def write_rgb16_png(path, values: np.ndarray, threads: int | None = None) -> Path:
    """Write a 3-channel 16-bit PNG (channels in the order given: R, G, B)."""
    values = np.asarray(values)
    if values.dtype != np.uint16 or values.ndim != 3 or values.shape[2] != 3:
        raise WhugenError(f"{path}: expected a uint16 (H, W, 3) array")
    return atomic_write_bytes(path, encode_png(values, str(path), threads, "fast"))


def read_grey8_png(path) -> np.ndarray:
    img = read_png_stored(path)
    if img.dtype != np.uint8 or img.ndim != 2:
        raise WhugenError(f"{path}: expected a single-channel 8-bit PNG, found {img.dtype} {img.shape}")
    return img


def read_rgb16_png(path, rows=None, cols=None) -> np.ndarray:
    """A 3-channel 16-bit PNG (R, G, B order), or a window of it."""
    img = _read_any(path, _bytes(path), rows, cols)
    if img.dtype != np.uint16 or img.ndim != 3 or img.shape[2] != 3:
        raise WhugenError(f"{path}: expected a 16-bit RGB PNG, found {img.dtype} {img.shape}")
    return img


def png_header(path) -> tuple[int, int, int, int]:
    """(width, height, bit depth, colour type) from a PNG's IHDR, without decoding it; a one-line error
    for a file that is not a PNG."""
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            head = fh.read(33)
    except OSError as e:
        raise WhugenError(f"{path}: cannot read: {e.strerror or e}") from None
    if len(head) < 33 or head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
        raise WhugenError(f"{path}: not a PNG file (truncated or corrupt)")
    w, h = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
    return w, h, head[24], head[25]


#: samples a pixel has in each PNG colour type (grey, RGB, palette, grey + alpha, RGBA)
PNG_CHANNELS = {0: 1, 2: 3, 3: 1, 4: 2, 6: 4}
#: the compressed bytes fed to the inflater at once, and the most it may give back per call
_INFLATE_IN, _INFLATE_OUT = 1 << 18, 1 << 24
#: streams up to this many bytes inflated go to libdeflate in one buffer (1.3x zlib-ng on the demo's 768 x
#: 384 tiles); larger ones to zlib-ng a slice at a time (a whole 5376 x 5376 frame's 87 MB buffer costs
#: libdeflate more in fresh pages than it saves: 0.8x, bench/check.py)
LIBDEFLATE_MAX_BYTES = 8 << 20


def _inflate_check(path, idat: list, w: int, h: int, bits: int, colour: int, interlaced: bool) -> str | None:
    """Inflate the IDAT stream (its Adler-32 checked) and count the bytes against the rows the IHDR
    promises. A small stream goes to libdeflate (imagecodecs), into one buffer of the rows' size; a large
    or interlaced one through zlib-ng a slice at a time (:data:`LIBDEFLATE_MAX_BYTES`)."""
    want = h * (1 + (w * PNG_CHANNELS.get(colour, 1) * bits + 7) // 8)
    if not interlaced and want <= LIBDEFLATE_MAX_BYTES:
        try:
            import imagecodecs
        except ImportError:  # pragma: no cover - imagecodecs is a dependency
            imagecodecs = None
        if imagecodecs is not None:
            try:
                got = len(imagecodecs.deflate_decode(b"".join(idat), out=want))
            except Exception as e:  # noqa: BLE001 - imagecodecs raises its own error types
                return f"{path}: corrupt (the image data does not inflate to its {w} x {h} rows: {e})"
            return None if got == want else \
                f"{path}: corrupt (the image stream holds {got} bytes, its {w} x {h} rows {want})"
    from zlib_ng import zlib_ng
    d = zlib_ng.decompressobj()
    got = 0
    try:
        for chunk in idat:
            for i in range(0, len(chunk), _INFLATE_IN):
                data = chunk[i:i + _INFLATE_IN]
                while data:
                    got += len(d.decompress(data, _INFLATE_OUT))
                    data = d.unconsumed_tail
                if d.eof and i + _INFLATE_IN < len(chunk):
                    return f"{path}: corrupt (data after the end of the image stream)"
    except zlib_ng.error as e:
        return f"{path}: corrupt (the image data does not inflate: {e})"
    if not d.eof:
        return f"{path}: truncated or corrupt (the image stream ends early)"
    return None


def verify_png(path, width: int | None = None, height: int | None = None, bits: int | None = None,
               colour: int | None = None, inflate: bool = False) -> str | None:
    """Check a PNG without decoding its pixels: the signature, the IHDR (size, bit depth, colour type as
    asked), every chunk's CRC (so a truncated file or one flipped byte is found) and an IEND at the end; with
    ``inflate`` also its image stream, inflated (its Adler-32, and the byte count its rows need). Returns
    what is wrong, or None."""
    from zlib_ng import zlib_ng
    path = Path(path)
    key = _file_key(path) if inflate else None
    asked = (width, height, bits, colour)
    if key is not None and key in _WHOLE_VERIFIED and (_WHOLE_VERIFIED[key] == asked or asked == (None,) * 4):
        return None         # read whole and intact before (and of this format, where one was asked for)
    try:
        data = path.read_bytes()
    except OSError as e:
        return f"{path}: cannot read: {e.strerror or e}"
    if data[:8] != PNG_SIGNATURE:
        return f"{path}: not a PNG file"
    mv = memoryview(data)
    pos, n, seen_end, ihdr, idat = 8, len(data), False, None, []
    while pos + 12 <= n:
        length = int.from_bytes(mv[pos:pos + 4], "big")
        if pos + 12 + length > n:
            break
        tag = mv[pos + 4:pos + 8]
        crc = int.from_bytes(mv[pos + 8 + length:pos + 12 + length], "big")
        if zlib_ng.crc32(mv[pos + 8:pos + 8 + length], zlib_ng.crc32(tag)) != crc:
            return f"{path}: corrupt (the CRC of chunk {bytes(tag).decode('latin-1')} does not match)"
        if bytes(tag) == b"IHDR":
            if length != 13:
                return f"{path}: corrupt (an IHDR of {length} bytes)"
            ihdr = struct.unpack(">IIBBBBB", mv[pos + 8:pos + 21])
        elif bytes(tag) == b"IDAT":
            idat.append(mv[pos + 8:pos + 8 + length])
        if bytes(tag) == b"IEND":
            seen_end = True
            break
        pos += 12 + length
    if ihdr is None or not seen_end:
        return f"{path}: truncated or corrupt (no IHDR or IEND)"
    w, h, b, c, _, _, interlace = ihdr
    if (width is not None and w != width) or (height is not None and h != height):
        return f"{path}: {w} x {h}, expected {width} x {height}"
    if (bits is not None and b != bits) or (colour is not None and c != colour):
        return f"{path}: bit depth {b}, colour type {c}, expected {bits} and {colour}"
    if inflate:
        if not idat:
            return f"{path}: corrupt (no image data)"
        bad = _inflate_check(path, idat, w, h, b, c, bool(interlace))
        if bad is None and key is not None:
            _remember_verified(key, asked)
        return bad
    return None


def verify_image_file(path) -> str | None:
    """What is wrong with one PNG or EXR, or None: a PNG's chunk CRCs and inflated image stream (its
    Adler-32, its rows' byte count), an EXR's CRC-32 (whugen's; another writer's EXR is decoded)."""
    path = Path(path)
    if path.suffix.lower() == ".png":
        return verify_png(path, inflate=True)
    from .exr import read_exr, verify_exr
    try:
        if not verify_exr(path):
            read_exr(path)
    except WhugenError as e:
        return str(e)
    return None


#: files from this size on are mapped rather than read: the pages come straight from the page cache,
#: without a copy into a freshly zeroed array (a frame's PNG, read once per crop or stereo task)
MAP_FROM_BYTES = 1 << 22


def _bytes(path) -> np.ndarray:
    """A file's bytes as a read-only uint8 array (large files mapped: whugen replaces files by renaming
    new ones over them, so a mapped file is never truncated under the reader)."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size >= MAP_FROM_BYTES:
                try:
                    return np.frombuffer(mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ), np.uint8)
                except (OSError, ValueError):       # a file system that cannot map files: read it
                    pass
            return np.frombuffer(f.read(), np.uint8)
    except OSError as e:
        raise WhugenError(f"{path}: cannot read: {e.strerror or e}") from None


def _decode(path, data: np.ndarray, flags) -> np.ndarray:
    img = cv2.imdecode(data, flags) if data.size else None
    if img is None:
        raise WhugenError(f"{path}: not a readable image (truncated or corrupt)")
    return img


def _decode_whole(path, data: np.ndarray) -> np.ndarray:
    """A whole PNG as stored (RGB order for colour images), through libpng (imagecodecs): 1.2 to 1.4x
    OpenCV on whugen's frames (bench/png.py), and no BGR copy; OpenCV where imagecodecs is missing."""
    try:
        import imagecodecs
    except ImportError:  # pragma: no cover - imagecodecs is a dependency
        img = _decode(path, data, cv2.IMREAD_UNCHANGED)
        return img[:, :, ::-1] if img.ndim == 3 else img
    try:
        return imagecodecs.png_decode(data)       # the file's bytes as they are (mapped: no copy)
    except Exception:  # noqa: BLE001 - imagecodecs raises its own error types
        raise WhugenError(f"{path}: not a readable image (truncated or corrupt)") from None


#: whole 8-bit RGB images taller than this go to libpng unless they are read into a kept array: in
#: bench/png.py (2026-12-18, fifth session) whugen's band decoder read 768 x 384 tiles 2.2x faster than
#: libpng and whole frames 1.9x faster into a kept array, but 0.8x into a fresh one (whose page faults
#: it pays up front); depth maps (2.0-2.7x) and windows of a frame (3.7-4.4x the library's whole image)
#: stay with whugen's decoder
OWN_DECODER_MAX_RGB_ROWS = 1024


#: the files (path, device, inode, size, mtime) whose chunk CRCs this process has checked: a frame read window
#: by window (a crop's tiles) has its whole IDAT's CRC computed once, at its first window; whugen replaces a
#: file by renaming a new one over it (a new inode), so a file changed since is checked again
_CRC_PASSED: set = set()


#: the files (as :func:`_file_key` names them) this process has read whole and found intact: every chunk's
#: CRC and the image stream's Adler-32 (a whole decode by whugen's decoder or libpng, or
#: :func:`verify_png` with ``inflate``), with the (width, height, bits, colour) the verification asked for (a
#: decode: all None); `whugen check` then does not inflate a file twice
_WHOLE_VERIFIED: dict = {}


def _remember_verified(key, asked) -> None:
    if len(_WHOLE_VERIFIED) >= 1 << 16:
        _WHOLE_VERIFIED.clear()
    if _WHOLE_VERIFIED.get(key) in (None, (None,) * 4):       # a format checked stays remembered
        _WHOLE_VERIFIED[key] = asked


def _file_key(path):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return (os.fspath(path), st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns)


def _read_any(path, data, rows=None, cols=None, out=None):
    """Rows x cols (None: all) of a PNG as stored (RGB order for colour): whugen's band decoder for
    whugen's own PNGs where the benchmark says it wins, libpng (imagecodecs) otherwise. ``out``: an array of
    the window's shape and dtype to fill (decoded straight into it by whugen's decoder, copied otherwise)."""
    whole_rgb = rows is None and cols is None and data.size > 26 and data[25] == 2 and data[24] == 8 \
        and int.from_bytes(data[20:24].tobytes(), "big") > OWN_DECODER_MAX_RGB_ROWS
    if not whole_rgb or out is not None:
        r0, r1 = rows if rows is not None else (0, None)
        c0, c1 = cols if cols is not None else (0, None)
        key = _file_key(path)
        try:
            img = decode_png_rows(data, r0, r1, x0=c0, x1=c1, out=out, idat_crc=key is None or key not in _CRC_PASSED)
            if key is not None:
                if len(_CRC_PASSED) >= 1 << 16:
                    _CRC_PASSED.clear()
                _CRC_PASSED.add(key)
                if rows is None and cols is None:       # every band inflated, its Adler-32 checked
                    _remember_verified(key, (None, None, None, None))
            return img
        except NotIndexed:
            pass
        except (ValueError, struct.error, zlib_error) as e:
            raise WhugenError(f"{path}: not a readable image (truncated or corrupt: {e})") from None
    img = _decode_whole(path, data)
    if rows is None and cols is None and (key := _file_key(path)) is not None:
        try:        # libpng checked the image stream's Adler-32 and the critical chunks' CRCs: the rest too
            crc_checked(data)
            _remember_verified(key, (None, None, None, None))
        except ValueError:
            pass    # an ancillary chunk libpng passed over: left for verify_png to name
    if rows is not None:
        img = img[rows[0]:rows[1]]
    if cols is not None:
        img = img[:, cols[0]:cols[1]]
    if out is not None:
        if out.shape != img.shape or out.dtype != img.dtype:
            raise TypeError(f"out: {out.dtype} {out.shape}, the window needs {img.dtype} {img.shape}")
        out[...] = img
        return out
    return img


def read_png_stored(path) -> np.ndarray:
    """A whole PNG as stored (colour images in RGB order, any channel count and bit depth), for callers that
    judge the format themselves (`whugen check`)."""
    return _read_any(path, _bytes(path))


def read_png_window(path, rows=None, cols=None, kind: str = "rgb", out=None) -> np.ndarray:
    """A window of a PNG: rows [r0, r1) and columns [c0, c1) (None: all) of an 8-bit RGB image
    (``kind="rgb"``, RGB order) or a single-channel 16-bit map (``kind="u16"``).

    whugen's own PNGs are read band by band (only the bands under the window are inflated, on every core,
    and only its columns unfiltered); other PNGs, and whole RGB frames, by libpng. One-line errors for a
    missing, corrupt or wrong kind of file. ``out``: an array of the window's shape and dtype to read into
    (one kept from frame to frame spares a fresh array's page faults)."""
    try:
        img = _read_any(path, _bytes(path), rows, cols, out)
    except TypeError as e:          # ``out`` is not the window's shape: the file is not the size expected
        raise WhugenError(f"{path}: {e}") from None
    if kind == "rgb":
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            k = "grey" if img.ndim == 2 else f"{img.shape[2]}-channel"
            raise WhugenError(f"{path}: expected an 8-bit RGB image, found {k} {img.dtype}")
    elif img.dtype != np.uint16 or img.ndim != 2:
        raise WhugenError(f"{path}: expected a single-channel 16-bit PNG, found {img.dtype} {img.shape}")
    return img


def read_rgb_png(path) -> np.ndarray:
    """An 8-bit 3-channel RGB image (H, W, 3); refuses grey, RGBA and 16-bit files."""
    return read_png_window(path, kind="rgb")


def read_u16_png(path) -> np.ndarray:
    return read_png_window(path, kind="u16")


def read_depth_png(path) -> np.ndarray:
    """A depth PNG as float32 metres (0 = invalid)."""
    return depth_u16_to_m(read_u16_png(path))


def write_pfm(path, data: np.ndarray) -> Path:
    """A single-channel float32 PFM (little-endian, rows stored bottom-up as the format requires)."""
    a = np.asarray(data, dtype=np.float32)
    if a.ndim != 2:
        raise WhugenError(f"{path}: PFM writer takes a 2-D array")
    header = f"Pf\n{a.shape[1]} {a.shape[0]}\n-1.0\n".encode("ascii")
    body = np.ascontiguousarray(np.flipud(a)).astype("<f4").tobytes()
    return atomic_write_bytes(path, header + body)


def read_pfm(path) -> np.ndarray:
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as e:
        raise WhugenError(f"{path}: cannot read: {e.strerror or e}") from None
    parts = raw.split(b"\n", 3)
    if len(parts) < 4 or parts[0] not in (b"Pf", b"PF"):
        raise WhugenError(f"{path}: not a PFM file")
    try:
        w, h = (int(t) for t in parts[1].split())
        scale = float(parts[2])
    except ValueError:
        raise WhugenError(f"{path}: bad PFM header") from None
    ch = 3 if parts[0] == b"PF" else 1
    dtype = "<f4" if scale < 0 else ">f4"
    n = w * h * ch
    if len(parts[3]) < 4 * n:
        raise WhugenError(f"{path}: truncated PFM ({len(parts[3])} of {4 * n} data bytes)")
    a = np.frombuffer(parts[3][: 4 * n], dtype=dtype).reshape(h, w, ch) if ch == 3 else \
        np.frombuffer(parts[3][: 4 * n], dtype=dtype).reshape(h, w)
    return np.flipud(a).astype(np.float32)
