"""Surface colour, shared by every renderer so they agree pixel for pixel.

A hit is (face, b0, b1, b2) with barycentric weights of the face's three vertices (perspective-correct,
summing to 1). Colour = atlas texture at the interpolated uv (bilinear, in integers with 1/64-texel
weights; wrapped or clamped per material)
x the face tint x a per-vertex gain (1 + world-space value noise of the material's amplitude, evaluated
at the vertices once per scene and interpolated, which costs a fraction of evaluating it per pixel).
"""
from __future__ import annotations

import numba as nb
import numpy as np

#: lattice values of the world-space value noise (fixed: the noise is part of the renderer, not the seed)
NOISE_TABLE = np.random.default_rng(20200614).random((256, 256)).astype(np.float64)


@nb.njit(cache=True, inline="always", error_model="numpy")
def pixel_ray(Rwc, f, fy, x0, y0, px, py):
    """(rx, ry, rz): the world direction of the ray through image position (px, py) of a pinhole camera
    (rotation ``Rwc``, focal lengths ``f``, ``fy`` and principal point (x0, y0) in pixels), scaled to z-depth 1:
    the point at z-depth d is C + d r."""
    cx = (px - x0) / f
    cy = -(py - y0) / fy
    return (Rwc[0, 0] * cx + Rwc[0, 1] * cy - Rwc[0, 2],
            Rwc[1, 0] * cx + Rwc[1, 1] * cy - Rwc[1, 2],
            Rwc[2, 0] * cx + Rwc[2, 1] * cy - Rwc[2, 2])


@nb.njit(cache=True, inline="always", error_model="numpy")
def value_noise(tab, x, y):
    """Smooth value noise in [0, 1) on a unit lattice, periodic every 256 units."""
    fx = np.floor(x)
    fy = np.floor(y)
    ix = np.int64(fx) & 255
    iy = np.int64(fy) & 255
    jx = (ix + 1) & 255
    jy = (iy + 1) & 255
    tx = x - fx
    ty = y - fy
    tx = tx * tx * (3.0 - 2.0 * tx)
    ty = ty * ty * (3.0 - 2.0 * ty)
    a = tab[iy, ix] * (1 - tx) + tab[iy, jx] * tx
    b = tab[jy, ix] * (1 - tx) + tab[jy, jx] * tx
    return a * (1 - ty) + b * ty


@nb.njit(cache=True, inline="always", error_model="numpy")
def _texel_pair(t, n, wrap):
    """Texel indices (i0, i1) in [0, n) around texture coordinate t (repeat units) and the weight of i1.

    Texel centres sit at (i + 0.5) / n. Wrapping is done in floating point first (no integer division).
    """
    if wrap:
        t = t - np.floor(t)
    p = t * n - 0.5
    fp = np.floor(p)
    w = p - fp
    i0 = np.int64(fp)
    if wrap:
        if i0 < 0:
            i0 += n
        i1 = i0 + 1
        if i1 >= n:
            i1 -= n
    else:
        i1 = min(max(i0 + 1, 0), n - 1)
        i0 = min(max(i0, 0), n - 1)
    return i0, i1, w


@nb.njit(cache=True, inline="always", error_model="numpy")
def face_params(face, vertex_gain, faces, uvs, face_material, face_tint, materials):
    """What shading needs of one face, gathered once: a renderer that shades many pixels of the same
    face in a row reuses it (the arithmetic per pixel is the same either way)."""
    i0 = faces[face, 0]
    i1 = faces[face, 1]
    i2 = faces[face, 2]
    m = face_material[face]
    return (uvs[i0, 0], uvs[i1, 0], uvs[i2, 0], uvs[i0, 1], uvs[i1, 1], uvs[i2, 1],
            vertex_gain[i0], vertex_gain[i1], vertex_gain[i2],
            materials[m, 0], materials[m, 1], materials[m, 2], materials[m, 3], materials[m, 5] == 1,
            face_tint[face, 0], face_tint[face, 1], face_tint[face, 2])


@nb.njit(cache=True, inline="always", error_model="numpy")
def face_params_tab(face, ftab, itab):
    """:func:`face_params` from the scene's per-face tables (:func:`face_tables`): the same values in two rows
    instead of gathers from six arrays, for a renderer that changes face every few pixels."""
    return (ftab[face, 0], ftab[face, 1], ftab[face, 2], ftab[face, 3], ftab[face, 4], ftab[face, 5],
            ftab[face, 6], ftab[face, 7], ftab[face, 8],
            itab[face, 0], itab[face, 1], itab[face, 2], itab[face, 3], itab[face, 4] == 1,
            ftab[face, 9], ftab[face, 10], ftab[face, 11])


@nb.njit(parallel=True, cache=True)
def _face_tables(vertex_gain, faces, uvs, face_material, face_tint, materials, ftab, itab):
    for f in nb.prange(faces.shape[0]):
        i0 = faces[f, 0]
        i1 = faces[f, 1]
        i2 = faces[f, 2]
        m = face_material[f]
        ftab[f, 0] = uvs[i0, 0]
        ftab[f, 1] = uvs[i1, 0]
        ftab[f, 2] = uvs[i2, 0]
        ftab[f, 3] = uvs[i0, 1]
        ftab[f, 4] = uvs[i1, 1]
        ftab[f, 5] = uvs[i2, 1]
        ftab[f, 6] = vertex_gain[i0]
        ftab[f, 7] = vertex_gain[i1]
        ftab[f, 8] = vertex_gain[i2]
        for c in range(3):
            ftab[f, 9 + c] = face_tint[f, c]
        for k in range(4):
            itab[f, k] = materials[m, k]
        itab[f, 4] = materials[m, 5]


#: how a face tint and the vertex gain act in light: the point renderer multiplies encoded values by a
#: factor m (tint / 128 times the gain; its bytes unchanged since before filtering); a renderer in linear
#: light multiplies by the light of m's encoded value, sRGB-decoded (and the curve continued above 1): exact for
#: a white texel (a material's colour, an imported mesh's vertex or face colour) and within 2 % of the
#: encoded product's light for mid-grey ones
def factor_in_light(m):
    from ..radiometry import linear_from_srgb
    return linear_from_srgb(np.maximum(m, 0.0), extended=True)


def face_tables(scene, linear: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(ftab (F, 12) float64: the three vertices' u, v and gain and the face tint; itab (F, 5) int32: the
    material's atlas window and wrap flag), cached on the scene. The values are exactly those
    :func:`face_params` gathers (float32 uvs and uint8 tints are exact in float64). ``linear``: the table a
    renderer in linear light reads: the gains and the tints' factors (tint / 128) in light
    (:func:`factor_in_light`)."""
    key = "face_tables_linear" if linear else "face_tables"
    t = scene._cache.get(key)
    if t is None:
        if linear:
            ftab, itab = face_tables(scene)
            ftab = ftab.copy()
            ftab[:, 6:9] = factor_in_light(ftab[:, 6:9])
            ftab[:, 9:12] = factor_in_light(ftab[:, 9:12] / 128.0)
            t = scene._cache[key] = (ftab, itab)
            return t
        F = len(scene.faces)
        ftab = np.empty((F, 12), np.float64)
        itab = np.empty((F, 5), np.int32)
        if F:
            _face_tables(vertex_gain(scene), scene.faces, scene.uvs, scene.face_material, scene.face_tint,
                         scene.materials, ftab, itab)
        t = scene._cache[key] = (ftab, itab)
    return t


@nb.njit(cache=True, inline="always", error_model="numpy")
def shade_params(P, b0, b1, b2, atlas, out, o):
    """Write the colour of a hit with barycentrics (b0, b1, b2) on the face of ``P`` into out[o, 0:3]."""
    u = b0 * P[0] + b1 * P[1] + b2 * P[2]
    v = b0 * P[3] + b1 * P[4] + b2 * P[5]
    x0, x1, tx = _texel_pair(u, P[11], P[13])
    y0, y1, ty = _texel_pair(v, P[12], P[13])
    x0 += P[9]
    x1 += P[9]
    y0 += P[10]
    y1 += P[10]
    gain = (b0 * P[6] + b1 * P[7] + b2 * P[8]) * (1.0 / 128.0)
    ax = np.int64(tx * 64.0)
    ay = np.int64(ty * 64.0)
    w00 = (64 - ax) * (64 - ay)
    w10 = ax * (64 - ay)
    w01 = (64 - ax) * ay
    w11 = ax * ay
    k = gain * (1.0 / 4096.0)
    tint = (P[14], P[15], P[16])
    for c in range(3):
        acc = (w00 * np.int64(atlas[y0, x0, c]) + w10 * np.int64(atlas[y0, x1, c])
               + w01 * np.int64(atlas[y1, x0, c]) + w11 * np.int64(atlas[y1, x1, c]))
        val = np.float64(acc) * (tint[c] * k)
        if val > 255.0:
            val = 255.0
        out[o, c] = np.uint8(val + 0.5)


@nb.njit(cache=True, inline="always", error_model="numpy")
def texel_label(P, b0, b1, b2, label_atlas):
    """The label atlas's class at the texel nearest to a hit's texture coordinate (the texel with the largest
    bilinear weight, so a label follows the painted pixels of its texture)."""
    u = b0 * P[0] + b1 * P[1] + b2 * P[2]
    v = b0 * P[3] + b1 * P[4] + b2 * P[5]
    x0, x1, tx = _texel_pair(u, P[11], P[13])
    y0, y1, ty = _texel_pair(v, P[12], P[13])
    x = (x0 if tx < 0.5 else x1) + P[9]
    y = (y0 if ty < 0.5 else y1) + P[10]
    return label_atlas[y, x]


@nb.njit(cache=True, inline="always", error_model="numpy")
def shade(face, b0, b1, b2, vertex_gain, faces, uvs, face_material, face_tint, atlas, materials, out, o):
    """Write the colour of hit (face, b0, b1, b2) into out[o, 0:3] (uint8)."""
    shade_params(face_params(face, vertex_gain, faces, uvs, face_material, face_tint, materials),
                 b0, b1, b2, atlas, out, o)


@nb.njit(parallel=True, cache=True, error_model="numpy")
def _vertex_gain(vertices, faces, face_material, materials, noise_tab, out):
    pct = np.zeros(vertices.shape[0])
    for f in range(faces.shape[0]):
        p = materials[face_material[f], 4]
        for k in range(3):
            pct[faces[f, k]] = p
    for i in nb.prange(vertices.shape[0]):
        wx = np.float64(vertices[i, 0])
        wy = np.float64(vertices[i, 1])
        n = 0.6 * value_noise(noise_tab, wx / 7.3, wy / 7.3) + 0.4 * value_noise(noise_tab, wx / 23.1 + 91.0, wy / 23.1)
        out[i] = 1.0 + pct[i] * 0.01 * (2.0 * n - 1.0)


def vertex_gain(scene) -> np.ndarray:
    """Per-vertex brightness gain of the scene (cached on it): 1 + noise_pct% x world-space value noise, times
    the scene's own ``vertex_shade`` where it has one."""
    g = scene._cache.get("vertex_gain")
    if g is None:
        g = np.empty(len(scene.vertices))
        _vertex_gain(scene.vertices, scene.faces, scene.face_material, scene.materials, NOISE_TABLE, g)
        shade = getattr(scene, "vertex_shade", None)
        if shade is not None:
            g *= shade
        scene._cache["vertex_gain"] = g
    return g

