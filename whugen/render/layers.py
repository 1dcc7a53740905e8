"""Layers: what a renderer writes besides RGB and depth, from the face each pixel sees.

========== ======================== ====================================================================
layer      in memory                what
========== ======================== ====================================================================
semantic   uint16 (H, W)            the class id (:mod:`whugen.scene.labels`): the face's class, or its
                                    material's texel label where the material paints one (road markings)
instance   uint32 (H, W)            the object's instance id (0 = not an object), stable across views
normals    float16 (H, W, 3)        the surface's unit normal in the camera's XrightYup frame, turned to
                                    face the camera (n . (C - X) > 0 for the seen point X)
========== ======================== ====================================================================

Pixels that see nothing hold 0 in every layer (their depth is 0). Normals are per face: exact for the
planar triangles of a mesh. The rasteriser writes a class and a face id per pixel; instance ids and normals,
constant over each face, are :class:`FaceLayer` s (the face ids and a per-face table: 4 bytes a pixel for
both instead of 10), made per pixel only where asked (``render_frame(..., face_layers=False)``, the
default, or ``np.asarray``); the render step's encoders read them as they are. Visibility, the fourth layer of ``--layers``, needs other views and is made by
crop and stereo (:mod:`whugen.steps.crop`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numba as nb
import numpy as np

from .. import WhugenError
from ..formats.facelayer import FaceLayer

FRAME_LAYERS = ("semantic", "instance", "normals")
#: every name ``--layers`` takes ("all" is all of them)
LAYERS = FRAME_LAYERS + ("visibility",)


#: where a layer's files go in every layout (beside Images/, Depths/, Cams/): folder and suffix
LAYER_FILES = {"semantic": ("Semantic", ".png"), "instance": ("Instances", ".png"), "normals": ("Normals", ".exr")}


def layer_folders(layers) -> tuple[str, ...]:
    """The folders of the frame layers among ``layers``, in the table's order."""
    return tuple(d for k, (d, _) in LAYER_FILES.items() if k in layers)


def parse_layers(value) -> tuple[str, ...]:
    """A layer list ("semantic,normals", "all", a list, or None) as a tuple in the table's order."""
    if value is None or value == "" or value == ():
        return ()
    items = value.split(",") if isinstance(value, str) else list(value)
    names = [str(x).strip().lower() for x in items if str(x).strip()]
    if "all" in names:
        return LAYERS
    bad = [n for n in names if n not in LAYERS]
    if bad:
        raise WhugenError(f"unknown layer {bad[0]!r} (choose from {', '.join(LAYERS)}, or all)")
    return tuple(n for n in LAYERS if n in names)


def face_normals_world(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(M, 3) float64 unit normals of the faces, (v1 - v0) x (v2 - v0) normalised (degenerate faces: 0)."""
    v = vertices.astype(np.float64)
    a, b, c = v[faces[:, 0]], v[faces[:, 1]], v[faces[:, 2]]
    n = np.cross(b - a, c - a)
    ln = np.linalg.norm(n, axis=1)
    ok = ln > 0
    n[ok] /= ln[ok, None]
    n[~ok] = 0.0
    return n


def face_normals_camera(scene, camera) -> np.ndarray:
    """(M, 3) float64 face normals in the camera's XrightYup frame, each turned towards the camera (a plane's
    side the camera is on is the same for all its points, so one sign per face is exact)."""
    n = scene._cache.get("face_normals")
    if n is None:
        n = scene._cache["face_normals"] = face_normals_world(scene.vertices, scene.faces)
    out = np.empty(n.shape, np.float64)
    _normals_to_camera(n, scene.vertices, scene.faces, np.asarray(camera.C_world, np.float64),
                       np.ascontiguousarray(camera.Rwc, np.float64), out)
    return out


@nb.njit(cache=True, parallel=True)
def _normals_to_camera(n, vertices, faces, C, Rwc, out):
    """out[i] = n[i] @ Rwc, negated where the camera centre C is behind face i's plane (through its vertex
    0): the per-face sign and rotation in one pass over the faces."""
    for i in nb.prange(n.shape[0]):
        v = faces[i, 0]
        s = ((C[0] - np.float64(vertices[v, 0])) * n[i, 0] + (C[1] - np.float64(vertices[v, 1])) * n[i, 1]
             + (C[2] - np.float64(vertices[v, 2])) * n[i, 2])
        g = -1.0 if s < 0 else 1.0
        for k in range(3):
            out[i, k] = g * (n[i, 0] * Rwc[0, k] + n[i, 1] * Rwc[1, k] + n[i, 2] * Rwc[2, k])


def materialized(layers: dict) -> dict:
    """``layers`` with every :class:`FaceLayer` made a per-pixel array."""
    return {k: (v.values() if isinstance(v, FaceLayer) else v) for k, v in layers.items()}


@dataclass
class LayerInputs:
    """What the rasteriser's layer pass reads, per face and per material."""

    face_class: np.ndarray          # (M,) uint8
    face_instance: np.ndarray       # (M,) uint32
    face_normal16: np.ndarray       # (M, 3) uint16: float16 bits of the camera-frame normal
    label_atlas: np.ndarray         # (H, W) uint8, or (1, 1) when no material labels its texels
    mat_labelled: np.ndarray        # (K,) uint8: 1 where the material has texel labels

    @classmethod
    def of(cls, scene, camera) -> "LayerInputs":
        lab = scene.label_atlas
        mats = scene.materials
        if lab is None:
            lab, flags = np.zeros((1, 1), np.uint8), np.zeros(len(mats), np.uint8)
        else:
            flags = scene._cache.get("mat_labelled")
            if flags is None:       # per scene: which materials paint labels on their texels
                flags = scene._cache["mat_labelled"] = np.array(
                    [bool(lab[y:y + h, x:x + w].any()) for x, y, w, h in mats[:, :4]], np.uint8)
        n16 = face_normals_camera(scene, camera).astype(np.float16).view(np.uint16)
        return cls(scene.face_class, scene.face_instance, np.ascontiguousarray(n16), lab, flags)

    @classmethod
    def none(cls, scene) -> "LayerInputs":
        return cls(np.zeros(1, np.uint8), np.zeros(1, np.uint32), np.zeros((1, 3), np.uint16),
                   np.zeros((1, 1), np.uint8), np.zeros(max(1, len(scene.materials)), np.uint8))


def layers_from_hits(scene, camera, face: np.ndarray, bary: np.ndarray | None, layers) -> dict:
    """The layers of a frame from each pixel's face (-1 = nothing) and barycentrics (H, W, 3): the
    reference the ray caster uses (numpy, no fast paths), against which the rasteriser's pass is tested."""
    H, W = face.shape
    hit = face >= 0
    f = np.where(hit, face, 0)
    out = {}
    if "semantic" in layers:
        sem = scene.face_class[f].astype(np.uint16)
        if scene.label_atlas is not None and bary is not None:
            m = scene.face_material[f]
            labelled = LayerInputs.of(scene, camera).mat_labelled[m].astype(bool) & hit
            if labelled.any():
                idx = np.flatnonzero(labelled)
                ff, b = f.ravel()[idx], bary.reshape(-1, 3)[idx]
                tri = scene.faces[ff]
                uv = (scene.uvs[tri] * b[:, :, None]).sum(1)
                mat = scene.materials[scene.face_material[ff]]
                lab = np.empty(len(idx), np.uint8)
                for k in range(len(idx)):
                    lab[k] = _nearest_label(uv[k], mat[k], scene.label_atlas)
                flat = sem.ravel()
                flat[idx] = np.where(lab > 0, lab, flat[idx])
                sem = flat.reshape(H, W)
        out["semantic"] = np.where(hit, sem, 0).astype(np.uint16)
    if "instance" in layers:
        out["instance"] = np.where(hit, scene.face_instance[f], 0).astype(np.uint32)
    if "normals" in layers:
        n = face_normals_camera(scene, camera)[f].astype(np.float16)
        n[~hit] = 0
        out["normals"] = n
    return out


def _nearest_label(uv, mat, label_atlas) -> int:
    """The label of the texel nearest to uv in a material (the shading's texel rule, in plain Python)."""
    x, y, w, h, _, wrap = (int(t) for t in mat)
    idx = []
    for t, n in ((float(uv[0]), w), (float(uv[1]), h)):
        if wrap:
            t = t - np.floor(t)
        p = t * n - 0.5
        fp = np.floor(p)
        i0 = int(fp)
        wgt = p - fp
        if wrap:
            i0 = i0 + n if i0 < 0 else i0
            i1 = i0 + 1 - n if i0 + 1 >= n else i0 + 1
        else:
            i1 = min(max(i0 + 1, 0), n - 1)
            i0 = min(max(i0, 0), n - 1)
        idx.append(i0 if wgt < 0.5 else i1)
    return int(label_atlas[y + idx[1], x + idx[0]])
