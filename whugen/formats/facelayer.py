"""Per-face layers as the encoders take them, and the Instances/ packing.

A layer constant over each face (a renderer's instance ids, its normals) is carried as the frame's face ids
and a per-face table, :class:`FaceLayer`: 4 bytes a pixel instead of a per-pixel image. The renderers
(:mod:`whugen.render.layers`) make them; the codecs (:mod:`.png`, :mod:`.exr`) read them as they are. The type
lives here, in formats/, because formats/ sits below render/: a codec knows the arrays it encodes, not the
renderer that made them.
"""
from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np


@dataclass
class FaceLayer:
    """A layer constant over each face: the frame's face ids (int32 (H, W), -1 = nothing seen) and a table
    of the faces' values ((M,) or (M, C)). ``values()`` or ``np.asarray`` gives the per-pixel array (0
    where nothing is seen); ``shape`` and ``dtype`` are that array's."""

    face_id: np.ndarray
    table: np.ndarray

    @property
    def shape(self) -> tuple:
        return self.face_id.shape + self.table.shape[1:]

    @property
    def dtype(self):
        return self.table.dtype

    def values(self, rows: slice = slice(None)) -> np.ndarray:
        """The per-pixel values of ``rows`` (all by default), gathered in one compiled pass."""
        f = np.ascontiguousarray(self.face_id[rows], np.int32)
        t = self.table
        out = np.zeros(f.shape + t.shape[1:], t.dtype)
        if t.shape[0] and f.size:
            raw = np.dtype(f"u{t.dtype.itemsize}")     # the values' bits (float16 included)
            _gather(f, np.ascontiguousarray(t).view(raw).reshape(t.shape[0], -1),
                    out.view(raw).reshape(f.shape + (-1,)))
        return out

    def __array__(self, dtype=None, copy=None):
        v = self.values()
        return v if dtype is None else v.astype(dtype)

    def resampled(self, face_id: np.ndarray) -> "FaceLayer":
        return FaceLayer(face_id, self.table)


@nb.njit(cache=True, parallel=True)
def _gather(face_id, table, out):
    """out[y, x] = table[face_id[y, x]] (rows of C values), left as it is (zeros) where the id is -1."""
    H, W = face_id.shape
    C = table.shape[1]
    for y in nb.prange(H):
        for x in range(W):
            f = face_id[y, x]
            if f >= 0:
                for c in range(C):
                    out[y, x, c] = table[f, c]


@nb.njit(cache=True, nogil=True)
def pack_instances(semantic, instance, out, big_endian=False):
    """out (H, W, 3) uint16 = (class, id >> 16, id & 0xFFFF): the Instances/ encoding (serial, without the
    GIL: it runs in an encoder thread beside the others). ``big_endian``: each value's bytes
    swapped, so that ``out.view('>u2')`` holds the values in PNG's byte order without a copy."""
    H, W = semantic.shape
    for i in range(H):
        for j in range(W):
            v = instance[i, j]
            a = np.uint16(semantic[i, j])
            b = np.uint16(v >> 16)
            c = np.uint16(v & 0xFFFF)
            if big_endian:
                a = np.uint16(((a & 255) << 8) | (a >> 8))
                b = np.uint16(((b & 255) << 8) | (b >> 8))
                c = np.uint16(((c & 255) << 8) | (c >> 8))
            out[i, j, 0] = a
            out[i, j, 1] = b
            out[i, j, 2] = c
