"""The parts every mesh reader hands over, made one Scene: vertex colours baked into textures, colour
multipliers over a texture split into a face tint and a per-vertex brightness, textures packed into one atlas
(:func:`assemble_scene`). Shared by the mesh reader (:mod:`whugen.scene.mesh`) and the 3D Tiles reader
(:mod:`whugen.scene.tiles3d`), below both."""
from __future__ import annotations

import math

import numpy as np

from .atlas import pack_images
from .core import Scene

#: a larger texture is scaled down to this many pixels a side (a store's images are at most this size)
MAX_TEXTURE_PX = 8192
#: side of a texture of baked vertex colours
BAKE_PX = 4096

#: faces per baked vertex-colour texture (2 x 2 texels each: at most BAKE_PX on a side)
BAKE_FACES = (BAKE_PX // 2) ** 2


def bake_faces(k: int = 1, margin: int = 0) -> int:
    """Faces per baked texture of (k + 1 + 2 margin) texels a side a face."""
    return (BAKE_PX // (k + 1 + 2 * margin)) ** 2


def bake_vertex_colours(V: np.ndarray, F: np.ndarray, vcol: np.ndarray, k: int = 1, to_bytes=None,
                        margin: int = 0):
    """(image, V', F', uv') for faces coloured by their vertices: face i owns a block of n = k + 1 + 2 margin
    texels a side whose texel (margin + a, margin + b) holds c0 + (a / k) (c1 - c0) + (b / k) (c2 - c0)
    (a, b from -margin to k + margin: the margin carries the same field on, so a filter that reaches past
    the triangle's texels reads its colours, not the next face's), and its three corners (vertices of their
    own) sit at the centres of texels (0, 0), (k, 0) and (0, k) of that lattice, so the bilinear filter gives
    the colours' linear blend on the triangle: exactly with k = 1 (unless a clamped texel enters), and with
    k > 1 a blend made in another space (``to_bytes``: float colours to uint8, say linear light to sRGB;
    default: rounded and clamped to 0-255) is followed to within the bilinear filter's error between texels."""
    nf = len(F)
    n = k + 1 + 2 * margin
    cols = int(math.ceil(math.sqrt(nf)))
    rows = int(math.ceil(nf / cols))
    W, H = n * cols, n * rows
    i = np.arange(nf)
    bx, by = n * (i % cols), n * (i // cols)
    c0, c1, c2 = (vcol[F[:, j]].astype(np.float64) for j in range(3))
    to_bytes = to_bytes or (lambda c: np.clip(np.round(c), 0, 255).astype(np.uint8))
    img = np.zeros((H, W, 3), np.uint8)
    for a in range(-margin, k + 1 + margin):
        for b in range(-margin, k + 1 + margin):
            img[by + margin + b, bx + margin + a] = to_bytes(c0 + (a / k) * (c1 - c0) + (b / k) * (c2 - c0))
    uv = np.empty((nf, 3, 2))
    uv[:, :, 0] = (bx[:, None] + margin + np.array([0.5, k + 0.5, 0.5])) / W
    uv[:, :, 1] = (by[:, None] + margin + np.array([0.5, 0.5, k + 0.5])) / H
    return img, V[F].reshape(-1, 3), np.arange(3 * nf).reshape(nf, 3), uv.reshape(-1, 2)


def split_multipliers(V, F, uv, m):
    """Faces whose vertices carry colour multipliers ``m`` (n, 3: sRGB values, 1 = none) over a texture, as
    the Scene holds them: (V', F', uv', tint per face (uint8, 128 = 1), vertex_shade (float32)) with each face's
    vertices its own: a vertex's brightness (its multiplier's largest channel) as its shade, the face's mean
    hue (multiplier over brightness) as its tint. Exact where a face's multipliers differ only in brightness
    (whugen's exports: a face tint times a brightness per vertex)."""
    nf = len(F)
    mc = np.asarray(m, np.float64)[F].reshape(-1, 3)
    shade = np.maximum(mc.max(axis=1), 1e-6)
    hue = (mc / shade[:, None]).reshape(nf, 3, 3).mean(axis=1)
    tint = np.clip(np.round(hue * 128), 0, 255).astype(np.uint8)
    return (V[F].reshape(-1, 3), np.arange(3 * nf).reshape(nf, 3), uv[F].reshape(-1, 2), tint,
            shade.astype(np.float32))


def pack_textures(images: list[np.ndarray]):
    """Shelf-pack images (:func:`whugen.scene.atlas.pack_images`) into one atlas: (atlas, [(x, y, w, h)])."""
    import cv2

    imgs = []
    for im in images:
        h, w = im.shape[:2]
        s = min(1.0, MAX_TEXTURE_PX / max(h, w))
        if s < 1.0:
            im = cv2.resize(im, (max(1, int(w * s)), max(1, int(h * s))), interpolation=cv2.INTER_AREA)
        imgs.append(im)
    return pack_images(imgs, (8, 1))


def assemble_scene(parts, textures, clamped, origin, meta) -> Scene:
    """One Scene of parts [(V float64 world (n, 3), F (m, 3), uv (n, 2), v down, or None, texture index or -1,
    face tint (m, 3) uint8 (128 = 1.0), face class[, vertex shade (n,) or None])] and their textures (RGB
    uint8; ``clamped``: the indices of those sampled without wrapping), vertices less ``origin`` (None: the
    parts' rounded centre, at their lowest point's metre), packed into one atlas with a white (tinted) and a
    grey material."""
    allV = np.concatenate([p[0] for p in parts])
    if origin is None:
        lo, hi = allV.min(0), allV.max(0)
        origin = np.array([np.round((lo[0] + hi[0]) / 2), np.round((lo[1] + hi[1]) / 2), np.floor(lo[2])])
    origin = np.asarray(origin, np.float64)
    # materials: the textures (baked vertex colours among them), then white (tinted by material and face
    # colours) and grey (nothing)
    white = np.full((4, 4, 3), 255, np.uint8)
    grey = np.full((4, 4, 3), 180, np.uint8)
    atlas, rects = pack_textures(textures + [white, grey])
    materials = np.array([[x, y, w, h, 0, 0 if k in clamped else 1] for k, (x, y, w, h) in enumerate(rects)],
                         np.int32)
    n_tex = len(textures)
    V_out, F_out, UV_out, M_out, T_out, S_out = [], [], [], [], [], []
    nv = 0
    C_out = []
    shaded = any(len(p) > 6 and p[6] is not None for p in parts)
    for part in parts:
        V, F, uv, tex, tint, cls = part[:6]
        if shaded:
            S_out.append(part[6] if len(part) > 6 and part[6] is not None else np.ones(len(V), np.float32))
        C_out.append(np.broadcast_to(np.asarray(cls, np.uint8), (len(F),)).copy())   # a class, or one a face
        V_out.append(V - origin)
        F_out.append(F + nv)
        UV_out.append(uv if uv is not None else np.zeros((len(V), 2)))
        if tex >= 0:
            mat = tex
        elif (tint != 128).any():
            mat = n_tex
        else:
            mat = n_tex + 1
        M_out.append(np.full(len(F), mat, np.int32))
        T_out.append(tint)
        nv += len(V)
    meta = {**meta, "origin": origin.tolist()}
    return Scene(np.concatenate(V_out).astype(np.float32), np.concatenate(F_out), np.concatenate(UV_out),
                 np.concatenate(M_out), np.concatenate(T_out), atlas, materials, meta,
                 face_class=np.concatenate(C_out), vertex_shade=np.concatenate(S_out) if shaded else None)
