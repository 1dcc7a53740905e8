"""Surface colour, shared by every renderer so they agree pixel for pixel.

A hit is (face, b0, b1, b2) with barycentric weights of the face's three vertices (perspective-correct,
summing to 1). Colour = atlas texture at the interpolated uv (bilinear; wrapped or clamped per material)
x the face tint x (1 + world-space value noise of the material's amplitude).
"""
from __future__ import annotations

import numba as nb
import numpy as np


@nb.njit(cache=True, inline="always")
def _hash01(ix, iy, salt):
    h = (ix * 374761393 + iy * 668265263 + salt * 2147483647) & 0xFFFFFFFF
    h = ((h ^ (h >> 13)) * 1274126177) & 0xFFFFFFFF
    h = h ^ (h >> 16)
    return (h & 0xFFFFFF) / 16777216.0


@nb.njit(cache=True)
def value_noise(x, y, salt):
    """Smooth value noise in [0, 1) on a unit lattice (deterministic, integer hashing)."""
    fx = np.floor(x)
    fy = np.floor(y)
    ix = np.int64(fx)
    iy = np.int64(fy)
    tx = x - fx
    ty = y - fy
    tx = tx * tx * (3.0 - 2.0 * tx)
    ty = ty * ty * (3.0 - 2.0 * ty)
    a = _hash01(ix, iy, salt)
    b = _hash01(ix + 1, iy, salt)
    c = _hash01(ix, iy + 1, salt)
    d = _hash01(ix + 1, iy + 1, salt)
    return (a * (1 - tx) + b * tx) * (1 - ty) + (c * (1 - tx) + d * tx) * ty


@nb.njit(cache=True)
def _texel(atlas, mx, my, mw, mh, wrap, ix, iy, c):
    if wrap:
        ix = ix % mw
        iy = iy % mh
    else:
        ix = min(max(ix, 0), mw - 1)
        iy = min(max(iy, 0), mh - 1)
    return np.float64(atlas[my + iy, mx + ix, c])


@nb.njit(cache=True)
def shade(face, b0, b1, b2, vertices, faces, uvs, face_material, face_tint, atlas, materials, out, o):
    """Write the colour of hit (face, b0, b1, b2) into out[o, 0:3] (uint8)."""
    i0 = faces[face, 0]
    i1 = faces[face, 1]
    i2 = faces[face, 2]
    u = b0 * uvs[i0, 0] + b1 * uvs[i1, 0] + b2 * uvs[i2, 0]
    v = b0 * uvs[i0, 1] + b1 * uvs[i1, 1] + b2 * uvs[i2, 1]
    m = face_material[face]
    mx = materials[m, 0]
    my = materials[m, 1]
    mw = materials[m, 2]
    mh = materials[m, 3]
    noise_pct = materials[m, 4]
    wrap = materials[m, 5] != 0
    px = u * mw - 0.5
    py = v * mh - 0.5
    fx = np.floor(px)
    fy = np.floor(py)
    tx = px - fx
    ty = py - fy
    ix = np.int64(fx)
    iy = np.int64(fy)
    gain = 1.0
    if noise_pct != 0:
        wx = b0 * vertices[i0, 0] + b1 * vertices[i1, 0] + b2 * vertices[i2, 0]
        wy = b0 * vertices[i0, 1] + b1 * vertices[i1, 1] + b2 * vertices[i2, 1]
        n = 0.6 * value_noise(wx / 7.3, wy / 7.3, 11) + 0.4 * value_noise(wx / 23.1, wy / 23.1, 29)
        gain = 1.0 + noise_pct * 0.01 * (2.0 * n - 1.0)
    for c in range(3):
        t00 = _texel(atlas, mx, my, mw, mh, wrap, ix, iy, c)
        t10 = _texel(atlas, mx, my, mw, mh, wrap, ix + 1, iy, c)
        t01 = _texel(atlas, mx, my, mw, mh, wrap, ix, iy + 1, c)
        t11 = _texel(atlas, mx, my, mw, mh, wrap, ix + 1, iy + 1, c)
        val = (t00 * (1 - tx) + t10 * tx) * (1 - ty) + (t01 * (1 - tx) + t11 * tx) * ty
        val = val * (face_tint[face, c] / 128.0) * gain
        if val < 0.0:
            val = 0.0
        elif val > 255.0:
            val = 255.0
        out[o, c] = np.uint8(val + 0.5)
