"""What ``whugen check`` measures on the layers (Semantic/, Instances/, Normals/, Visibility/, Occlusion/,
RightDisparity/), each against the depth and the cameras, not against what wrote it:

* **labels agree across views**: a reference pixel that the source sees (its depth reprojects onto the
  source's depth, :mod:`whugen.depthgeom`) has the same class, and the same instance, in the source;
* **normals agree with the depth**: the normal of the surface the depth map describes (the cross product of
  the back-projected neighbours ``NORMAL_STEP_PX`` away, where the surface is locally flat) is within
  ``NORMAL_TOL_DEG`` of the stored normal;
* **visibility agrees with the depth test**: each bit of a Visibility/ mask is the depth test recomputed on the
  tiles; a stereo Occlusion/ mask is the left-right consistency of the two disparity maps.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import WhugenError
from ..depthgeom import AGREE
from ..render.layers import LAYER_FILES

#: labels: the share of compared pixels (those the source sees) whose label must agree across views; the
#: rest are pixels on a label boundary that the nearest-pixel lookup puts on the other side
LABEL_AGREE_MIN = 0.97
#: normals: neighbours this far apart (a 1/64 m depth step over 3 px of 0.1 m is a 3 degree tilt)
NORMAL_STEP_PX = 3
NORMAL_TOL_DEG = 10.0
NORMAL_AGREE_MIN = 0.95
#: a neighbour off the plane of the pixel and its opposite neighbour by more than this (m, as a share of the
#: depth) marks an edge, where a depth map has no normal
FLAT_REL = 2e-4
#: visibility masks: the share of pixels whose bit must equal the recomputed depth test (the same test: only
#: float rounding at the tolerance can differ)
VISIBILITY_AGREE_MIN = 0.9999
#: stereo occlusion masks against left-right disparity consistency, a looser test than the depth test (half
#: a pixel of disparity is metres of depth): a pixel the mask marks seen must be consistent, and most
#: consistent pixels must be marked seen (those that are not are on steep surfaces, where the nearest right
#: pixel's depth is more than two intervals off)
OCCLUSION_SEEN_MIN = 0.999
OCCLUSION_CONSISTENT_MIN = 0.95
LR_TOL_PX = 0.5


def label_agreement(ref_label, src_label, umap, vmap, status, stride=1) -> tuple[int, int]:
    """(agreeing, compared): reference pixels with status AGREE (sampled at ``stride``, as ``status``) whose
    label equals the source's label at the nearest source pixel. Labels: (H, W) or (H, W, C) arrays."""
    m = status == AGREE
    if not m.any():
        return 0, 0
    ref = ref_label[::stride, ::stride][: status.shape[0], : status.shape[1]]
    ui = np.rint(umap[m]).astype(np.int64)
    vi = np.rint(vmap[m]).astype(np.int64)
    a, b = ref[m], src_label[vi, ui]
    same = (a == b) if a.ndim == 1 else (a == b).all(axis=-1)
    return int(same.sum()), int(m.sum())


def depth_normals(cam, depth_m, step=NORMAL_STEP_PX):
    """(normals (H, W, 3) in the camera's XrightYup frame facing the camera, ok (H, W) bool): the normal of the
    surface the depth map describes, where all four neighbours ``step`` px away have depth and lie on the
    pixel's plane (no edge)."""
    H, W = depth_m.shape
    d = depth_m.astype(np.float64)
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    P = np.stack([d * (u - cam.x0_px) / cam.fx_px, -d * (v - cam.y0_px) / cam.fy_px, -d], axis=-1)
    s = step
    ok = np.zeros((H, W), bool)
    n = np.zeros((H, W, 3))
    if H <= 2 * s or W <= 2 * s:
        return n, ok
    c = P[s:-s, s:-s]
    l, r = P[s:-s, :-2 * s], P[s:-s, 2 * s:]
    t, b = P[:-2 * s, s:-s], P[2 * s:, s:-s]
    dc = d[s:-s, s:-s]
    valid = (dc > 0) & (d[s:-s, :-2 * s] > 0) & (d[s:-s, 2 * s:] > 0) & (d[:-2 * s, s:-s] > 0) & (d[2 * s:, s:-s] > 0)
    flat = (np.linalg.norm(l + r - 2 * c, axis=-1) <= FLAT_REL * dc + 0.04) & \
           (np.linalg.norm(t + b - 2 * c, axis=-1) <= FLAT_REL * dc + 0.04)
    nn = np.cross(r - l, t - b)
    ln = np.linalg.norm(nn, axis=-1)
    good = valid & flat & (ln > 0)
    nn[good] /= ln[good, None]
    flip = np.einsum("...i,...i->...", nn, c) > 0        # facing the camera: n . (0 - X) > 0
    nn[flip] *= -1
    n[s:-s, s:-s] = nn
    ok[s:-s, s:-s] = good
    return n, ok


def normal_agreement(cam, depth_m, normals) -> tuple[int, int]:
    """(within NORMAL_TOL_DEG, compared) of stored normals against the depth's normals."""
    n, ok = depth_normals(cam, depth_m)
    if not ok.any():
        return 0, 0
    st = normals.astype(np.float64)[ok]
    ln = np.linalg.norm(st, axis=-1)
    cosang = np.einsum("ij,ij->i", st, n[ok]) / np.maximum(ln, 1e-12)
    return int((cosang >= np.cos(np.radians(NORMAL_TOL_DEG))).sum()), int(ok.sum())


def lr_consistent(left_stored, right_stored, tol_px=LR_TOL_PX) -> np.ndarray:
    """bool (H, W): left tile pixels whose disparity lands (nearest pixel) on a right tile pixel with the same
    disparity within ``tol_px``; both maps are stored tile disparities (x256, same shift)."""
    H, W = left_stored.shape
    dl = left_stored.astype(np.float64) / 256.0
    u = np.arange(W)[None, :] - dl
    ui = np.rint(u).astype(np.int64)
    inside = (left_stored > 0) & (ui >= 0) & (ui < W)
    dr = np.zeros((H, W))
    rows = np.broadcast_to(np.arange(H)[:, None], (H, W))
    dr[inside] = right_stored[rows[inside], ui[inside]].astype(np.float64) / 256.0
    return inside & (right_stored[rows, np.clip(ui, 0, W - 1)] > 0) & (np.abs(dr - dl) <= tol_px)


class LayerTally:
    """Counts of every layer test over a set (labels, instances, normals, visibility, occlusion)."""

    NAMES = {"semantic": ("labels agree across views", LABEL_AGREE_MIN),
             "instance": ("instances agree across views", LABEL_AGREE_MIN),
             "normals": (f"normals within {NORMAL_TOL_DEG:g} deg of the depth's", NORMAL_AGREE_MIN),
             "visibility": ("visibility masks equal the depth test", VISIBILITY_AGREE_MIN),
             "occlusion_seen": ("pixels an occlusion mask marks seen are left-right consistent", OCCLUSION_SEEN_MIN),
             "occlusion_consistent": ("left-right consistent pixels are marked seen", OCCLUSION_CONSISTENT_MIN)}

    def __init__(self):
        self.counts = {k: [0, 0] for k in self.NAMES}
        self.problems: list[str] = []

    def add(self, key, got: tuple[int, int]) -> None:
        self.counts[key][0] += got[0]
        self.counts[key][1] += got[1]

    def judge(self, rep, label) -> None:
        for key, (what, need) in self.NAMES.items():
            good, n = self.counts[key]
            if n == 0:
                continue
            share = good / n
            rep.add(f"{label}: {what}", share >= need, f"{share:.4%} of {n} pixels (need {need:.2%})",
                    **{f"{key}_agree_share": share})
        for p in self.problems[:1]:
            rep.add(f"{label}: layer files", False, p)


def read_layer(path: Path, kind: str):
    """A layer file: 'semantic' (u16), 'instance' (u16 RGB -> (H, W, 3)), 'normals' (EXR float16 (H, W, 3)),
    'mask' (8-bit grey), 'u16'. A WhugenError names the file when it is not what the layout says."""
    from ..formats.images import read_grey8_png, read_rgb16_png, read_u16_png
    if not path.is_file():
        raise WhugenError(f"{path}: missing")
    if kind in ("semantic", "u16"):
        return read_u16_png(path)
    if kind == "instance":
        return read_rgb16_png(path)
    if kind == "mask":
        return read_grey8_png(path)
    if kind == "normals":
        from ..formats.exr import read_exr
        n = read_exr(path)
        if n.ndim != 3 or n.shape[2] != 3:
            raise WhugenError(f"{path}: expected three channels (R, G, B = normal x, y, z), found {n.shape}")
        return n
    raise ValueError(kind)


#: layer -> (folder, file suffix) in every layout
LAYER_DIRS = LAYER_FILES


def present_layers(root: Path) -> tuple[str, ...]:
    """The frame layers whose folders a set (or split) has."""
    return tuple(k for k, (d, _) in LAYER_DIRS.items() if (root / d).is_dir())
