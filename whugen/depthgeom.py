"""Depth maps seen from other cameras: the one reprojection test that check, crop's visibility masks,
stereo's occlusion masks and fusion all use.

A reference pixel (u, v) with z-depth d is back-projected (``X = C + d Rwc ((u - x0) / fx, -(v - y0) / fy,
-1)``) and projected into the source camera. It **lands** when it falls inside the source image (the
nearest pixel) in front of the camera on a pixel with a depth, and then it **agrees** when the source's depth
there is within ``tol`` of the point's depth in the source, is **occluded** when the source sees something
nearer than that by more than ``tol``, and **disagrees** otherwise. Visible = agrees. Status codes:
0 no data or not landed, 1 agrees, 2 disagrees, 3 occluded.
"""
from __future__ import annotations

import numba as nb
import numpy as np

NO_DATA, AGREE, DISAGREE, OCCLUDED = 0, 1, 2, 3


@nb.njit(cache=True, nogil=True, error_model="numpy")
def reproject_kernel(ref_d, scale, stride, Rr, Cr, fxr, fyr, x0r, y0r, Rs, Cs, fxs, fys, x0s, y0s, src_d, src_scale,
                     tol, umap, vmap, status):
    """Every ``stride``-th reference pixel (depth = ref_d * scale; for a depth PNG's values, scale 1/64)
    into the source (depth src_d * src_scale): fills umap, vmap (source pixel coordinates, float) and status;
    returns the counts (agree, disagree, occluded, landed)."""
    Hs, Ws = src_d.shape
    counts = np.zeros(4, np.int64)      # agree, disagree, occluded, landed
    for ii in range(status.shape[0]):
        i = ii * stride
        for jj in range(status.shape[1]):
            j = jj * stride
            d = np.float64(ref_d[i, j]) * scale
            if not d > 0:
                continue
            a = (j - x0r) / fxr
            b = -(i - y0r) / fyr
            xc, yc, zc = _into_source(d, a, b, Rr, Cr, Rs, Cs)
            u = x0s - fxs * xc / zc
            v = y0s + fys * yc / zc
            umap[ii, jj] = u
            vmap[ii, jj] = v
            z = -zc
            if not z > 0:
                continue
            _tally(_judge(src_d, src_scale, Ws, Hs, u, v, z, tol), status, ii, jj, counts)
    return counts[0], counts[1], counts[2], counts[3]


@nb.njit(cache=True, nogil=True, error_model="numpy")
def reproject_lens_kernel(ref_d, scale, stride, ra, rb, Rr, Cr, Rs, Cs, fxs, fys, x0s, y0s, lens_s, src_d, src_scale,
                          tol, umap, vmap, status):
    """:func:`reproject_kernel` for cameras with a lens: each reference pixel's ray from its undistorted
    normalised coordinates (``ra`` right, ``rb`` up, on the strided grid; NaN where the lens cannot be
    inverted), and the point projected into the source through its lens (``lens_s`` = k1, k2, p1, p2, k3,
    OpenCV's model) onto the source's own pixels."""
    Hs, Ws = src_d.shape
    k1, k2, p1, p2, k3 = lens_s[0], lens_s[1], lens_s[2], lens_s[3], lens_s[4]
    counts = np.zeros(4, np.int64)      # agree, disagree, occluded, landed
    for ii in range(status.shape[0]):
        i = ii * stride
        for jj in range(status.shape[1]):
            j = jj * stride
            d = np.float64(ref_d[i, j]) * scale
            a = ra[ii, jj]
            b = rb[ii, jj]
            if not d > 0 or not (a == a and b == b):
                continue
            xc, yc, zc = _into_source(d, a, b, Rr, Cr, Rs, Cs)
            z = -zc
            if not z > 0:
                continue
            x = -xc / zc            # normalised, x right and y down (the image's)
            y = yc / zc
            r2 = x * x + y * y
            g = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            xd = x * g + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
            yd = y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
            u = x0s + fxs * xd
            v = y0s + fys * yd
            umap[ii, jj] = u
            vmap[ii, jj] = v
            _tally(_judge(src_d, src_scale, Ws, Hs, u, v, z, tol), status, ii, jj, counts)
    return counts[0], counts[1], counts[2], counts[3]


@nb.njit(cache=True, nogil=True, inline="always")
def _into_source(d, a, b, Rr, Cr, Rs, Cs):
    """The source camera's coordinates (x right, y up, z back) of the point at depth ``d`` along the reference
    ray with normalised coordinates (a right, b up)."""
    X0 = Cr[0] + d * (Rr[0, 0] * a + Rr[0, 1] * b - Rr[0, 2])
    X1 = Cr[1] + d * (Rr[1, 0] * a + Rr[1, 1] * b - Rr[1, 2])
    X2 = Cr[2] + d * (Rr[2, 0] * a + Rr[2, 1] * b - Rr[2, 2])
    e0, e1, e2 = X0 - Cs[0], X1 - Cs[1], X2 - Cs[2]
    return (Rs[0, 0] * e0 + Rs[1, 0] * e1 + Rs[2, 0] * e2, Rs[0, 1] * e0 + Rs[1, 1] * e1 + Rs[2, 1] * e2,
            Rs[0, 2] * e0 + Rs[1, 2] * e1 + Rs[2, 2] * e2)


@nb.njit(cache=True, nogil=True, inline="always")
def _tally(st, status, ii, jj, counts):
    """Count a judged point (agree, disagree, occluded; all that landed) and note its status."""
    if st == NO_DATA:
        return
    counts[3] += 1
    status[ii, jj] = st
    if st == AGREE:
        counts[0] += 1
    elif st == OCCLUDED:
        counts[2] += 1
    else:
        counts[1] += 1


@nb.njit(cache=True, nogil=True, inline="always")
def _judge(src_d, src_scale, Ws, Hs, u, v, z, tol):
    """The status of a point at depth ``z`` landing at source pixel (u, v) (the module docstring)."""
    ui = np.rint(u)
    vi = np.rint(v)
    if not (0 <= ui < Ws and 0 <= vi < Hs):
        return NO_DATA
    ds = np.float64(src_d[np.int64(vi), np.int64(ui)]) * src_scale
    if not ds > 0:
        return NO_DATA
    if abs(ds - z) <= tol:
        return AGREE
    if ds < z - tol:
        return OCCLUDED
    return DISAGREE


def reproject_lens(ref, ref_depth, src, src_depth, tol_m, stride=1):
    """:func:`reproject` of two :class:`whugen.lens.LensCamera` s, each in its own distorted pixel grid (no
    resampling: the reference pixels' rays through its lens, the points through the source's lens)."""
    H, W = ref_depth.shape
    shape = ((H + stride - 1) // stride, (W + stride - 1) // stride)
    status = np.zeros(shape, np.uint8)
    umap = np.full(shape, -1e4, np.float32)
    vmap = np.full(shape, -1e4, np.float32)
    vv, uu = np.mgrid[0:H:stride, 0:W:stride]
    x, y = ref.pixel_to_normalised(uu.astype(np.float64), vv.astype(np.float64))
    r, s = ref.camera, src.camera
    counts = reproject_lens_kernel(ref_depth, _scale(ref_depth), stride, np.ascontiguousarray(x),
                                   np.ascontiguousarray(-y), r.Rwc, r.C_world, s.Rwc, s.C_world, s.fx_px, s.fy_px,
                                   s.x0_px, s.y0_px, src.lens.coeffs(), src_depth, _scale(src_depth), float(tol_m),
                                   umap, vmap, status)
    return (*[int(c) for c in counts], umap, vmap, status)


def _scale(depth) -> float:
    return 1.0 / 64.0 if np.asarray(depth).dtype == np.uint16 else 1.0


def reproject(ref_cam, ref_depth, src_cam, src_depth, tol_m, stride=1):
    """(agree, disagree, occluded, landed, umap, vmap, status) of the reference depth seen by the source (see
    the module docstring); depths in metres, or a depth PNG's uint16 values."""
    H, W = ref_depth.shape
    shape = ((H + stride - 1) // stride, (W + stride - 1) // stride)
    status = np.zeros(shape, np.uint8)
    umap = np.full(shape, -1e4, np.float32)
    vmap = np.full(shape, -1e4, np.float32)
    r, s = ref_cam, src_cam
    counts = reproject_kernel(ref_depth, _scale(ref_depth), stride, r.Rwc, r.C_world, r.fx_px, r.fy_px, r.x0_px,
                              r.y0_px, s.Rwc, s.C_world, s.fx_px, s.fy_px, s.x0_px, s.y0_px, src_depth,
                              _scale(src_depth), float(tol_m), umap, vmap, status)
    return (*[int(c) for c in counts], umap, vmap, status)


def visible_mask(ref_cam, ref_depth, src_cam, src_depth, tol_m) -> np.ndarray:
    """bool (H, W): the reference pixels the source sees (they land in it and agree with its depth)."""
    return reproject(ref_cam, ref_depth, src_cam, src_depth, tol_m)[6] == AGREE


@nb.njit(cache=True, nogil=True, error_model="numpy")
def _mean_height_kernel(depth, scale, stride, R, C, fx, fy, x0, y0):
    """Sum and count of the world heights of every ``stride``-th pixel with a depth (in rows and columns)."""
    s = 0.0
    n = 0
    for i in range(0, depth.shape[0], stride):
        b = -(i - y0) / fy
        for j in range(0, depth.shape[1], stride):
            d = np.float64(depth[i, j]) * scale
            if d > 0:
                s += C[2] + d * (R[2, 0] * ((j - x0) / fx) + R[2, 1] * b - R[2, 2])
                n += 1
    return s, n


def mean_height_m(cam, depth, stride: int = 1) -> float | None:
    """The mean world height (m) of the points a depth map (metres, or a depth PNG's uint16 values) sees,
    from every ``stride``-th pixel in rows and columns, without building the points; None if none has a
    depth. The same as ``cam.backproject(...)[:, 2].mean()`` up to rounding."""
    s, n = _mean_height_kernel(depth, _scale(depth), int(stride), cam.Rwc, cam.C_world, cam.fx_px, cam.fy_px,
                               cam.x0_px, cam.y0_px)
    return s / n if n else None
