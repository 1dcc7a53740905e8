"""The paper's point z-buffer: a point grid (from `whugen sample`, :mod:`whugen.steps.sample`) imaged by
splatting every point into a z-buffer.

Rendering (``render_points``), the footprint rule: every point is projected and covers the pixels whose
centres lie within r = s f / (sqrt(2) depth) pixels of its projection.
r is the radius of the largest circle that fits between the points of a square lattice of spacing s
facing the camera, so no pixel centre on a sampled surface is left uncovered: no see-through holes, also
on steep façades, which have their own lattice and are denser still in the image when seen obliquely.
Within its footprint a point is a small disc in its surface's plane (a surfel): the depth it gives a pixel
is where that pixel's ray meets the plane, so a steep façade, whose depth changes fast from pixel to
pixel, gets the right depth at every covered pixel centre (without a normal, LAS, the point's own depth).
The nearest wins each pixel.
"""
from __future__ import annotations

import numba as nb
import numpy as np

from ..formats.points import PointCloud
from .raster import world_to_camera

@nb.njit(cache=True)
def splat(xyz, rgb, nrm, use_nrm, R_cw, C, f, x0, y0, spacing, zbuf, rgb_out, near, fy):
    """Project points into the z-buffer; each covers the pixel centres within its footprint radius, at the
    depth where the pixel's ray meets the point's surface plane (see the module docstring)."""
    H, W = zbuf.shape
    k = spacing * f / np.sqrt(2.0)
    for i in range(xyz.shape[0]):
        xc, yc, zc = world_to_camera(R_cw, C, xyz[i, 0], xyz[i, 1], xyz[i, 2])
        d = -zc
        if d <= near:
            continue
        u = x0 + f * xc / d
        v = y0 - f * yc / d
        # the surface normal in camera coordinates: depth at a pixel = (n . Xc) / (n . ray)
        nx = 0.0
        ny = 0.0
        nz = 0.0
        nd = 0.0
        if use_nrm:
            gx = np.float64(nrm[i, 0])
            gy = np.float64(nrm[i, 1])
            gz = np.float64(nrm[i, 2])
            nx = R_cw[0, 0] * gx + R_cw[0, 1] * gy + R_cw[0, 2] * gz
            ny = R_cw[1, 0] * gx + R_cw[1, 1] * gy + R_cw[1, 2] * gz
            nz = R_cw[2, 0] * gx + R_cw[2, 1] * gy + R_cw[2, 2] * gz
            nd = nx * xc + ny * yc + nz * zc
        r = k / d
        r2 = r * r
        sy = f / fy                     # an ellipse where pixels are not square (a circle when fx = fy)
        rv = r / sy
        u0 = max(np.int64(np.ceil(u - r)), 0)
        u1 = min(np.int64(np.floor(u + r)), W - 1)
        v0 = max(np.int64(np.ceil(v - rv)), 0)
        v1 = min(np.int64(np.floor(v + rv)), H - 1)
        for py in range(v0, v1 + 1):
            for px in range(u0, u1 + 1):
                if (px - u) ** 2 + ((py - v) * sy) ** 2 > r2:
                    continue
                dpx = d
                if use_nrm:
                    # ray through the pixel centre, camera frame, scaled to z = -1
                    rx = (px - x0) / f
                    ry = -(py - y0) / fy
                    den = nx * rx + ny * ry - nz
                    if abs(den) > 1e-6:
                        t = nd / den
                        if abs(t - d) < 8.0 * spacing:   # grazing planes keep the point's own depth
                            dpx = t
                if dpx < zbuf[py, px]:
                    zbuf[py, px] = dpx
                    rgb_out[py, px, 0] = rgb[i, 0]
                    rgb_out[py, px, 1] = rgb[i, 1]
                    rgb_out[py, px, 2] = rgb[i, 2]


def render_points(cloud: PointCloud, camera, background_rgb=(0, 0, 0)):
    """(rgb uint8, depth float32 m with 0 = no point, stats) of a point cloud seen by ``camera``."""
    H, W = camera.height, camera.width
    zbuf = np.full((H, W), np.inf)
    rgb = np.empty((H, W, 3), np.uint8)
    rgb[:] = np.asarray(background_rgb, np.uint8)
    R_cw = np.ascontiguousarray(camera.Rwc.T)
    # the ground footprint of the view (with a margin for tall buildings) selects the tiles to read
    zs = [cloud.info["scene_bounds_local_m"][0][2], cloud.info["scene_bounds_local_m"][1][2]]
    fps = np.concatenate([camera.footprint(z) for z in zs])
    xy = (fps[:, 0].min(), fps[:, 1].min(), fps[:, 0].max(), fps[:, 1].max())
    n = 0
    none = np.zeros((0, 3), np.int8)
    for xyz, col, nrm in cloud.tiles(xy):
        splat(xyz, col, none if nrm is None else nrm, nrm is not None, R_cw, camera.C_world, camera.f_px,
              camera.x0_px, camera.y0_px, cloud.spacing_m, zbuf, rgb, 1e-3, camera.fy_px)
        n += len(xyz)
    depth = np.where(np.isfinite(zbuf), zbuf, 0.0).astype(np.float32)
    return rgb, depth, {"points_projected": n}
