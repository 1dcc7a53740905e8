"""Epipolar rectification of any two pinhole views, and disparity in the rectified frame.

Conventions are those of :mod:`whugen.camera` (XrightYup cameras, ``Rwc`` camera-to-world, integer pixel
centres). The rectified pair shares one rotation ``Rwc_rect``, whose x axis is the baseline
``C_right - C_left`` and whose z axis is the mean of the two cameras' z axes made orthogonal to it, and one
set of intrinsics: the left camera's f and size, with the principal point moved so that the left camera's
optical axis keeps its pixel. In that frame rows correspond and ``d = u_left - u_right = f * B / depth_rect``
with ``B = |C_right - C_left|`` and ``depth_rect`` the z-depth along the rectified axis.

A camera's rectifying rotation ``R_rect_from_cam = Rwc_rect.T @ Rwc`` takes its camera coordinates into the
rectified camera's: ``X_rect = R_rect_from_cam @ X_cam``. The roles are swapped when the right camera lies
on the left of the pair's images (so every disparity is positive).
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numba as nb
import numpy as np

from . import WhugenError
from .camera import Camera


@dataclass(frozen=True)
class Rectification:
    """Two rectified cameras (same rotation and intrinsics, centres those of ``left`` and ``right``)."""
    left: Camera             # the original cameras, in their rectified roles
    right: Camera
    rect_left: Camera
    rect_right: Camera
    baseline_m: float
    swapped: bool            # True when the pair's second camera became the left one

    def R_rect_from_cam(self, cam: Camera) -> np.ndarray:
        return self.rect_left.Rwc.T @ cam.Rwc

    def to_dict(self) -> dict:
        def cam_d(c: Camera) -> dict:
            return {"name": c.name, "Rwc": c.Rwc.tolist(), "C_world_m": c.C_world.tolist(), "f_px": c.f_px,
                    "fy_px": c.fy_px, "x0_px": c.x0_px, "y0_px": c.y0_px, "width": c.width, "height": c.height}
        r = self.rect_left
        return {"left": self.left.name, "right": self.right.name, "swapped": self.swapped,
                "baseline_m": self.baseline_m, "Rwc_rect": r.Rwc.tolist(),
                "K_rect_opencv": r.K_opencv.tolist(), "f_px": r.f_px, "x0_px": r.x0_px, "y0_px": r.y0_px,
                "width": r.width, "height": r.height,
                "R_rect_from_left": self.R_rect_from_cam(self.left).tolist(),
                "R_rect_from_right": self.R_rect_from_cam(self.right).tolist(),
                "original": {"left": cam_d(self.left), "right": cam_d(self.right)},
                "rectified": {"left": cam_d(self.rect_left), "right": cam_d(self.rect_right)}}


def rectify(a: Camera, b: Camera) -> Rectification:
    """The rectification of the pair (a, b); see the module docstring."""
    base = b.C_world - a.C_world
    B = float(np.linalg.norm(base))
    if not B > 1e-6:
        raise WhugenError(f"{a.name} and {b.name} share one projection centre: no stereo baseline")
    x = base / B
    swapped = float(x @ (a.Rwc[:, 0] + b.Rwc[:, 0])) < 0
    if swapped:
        a, b, x = b, a, -x
    z = a.Rwc[:, 2] + b.Rwc[:, 2]
    z = z - (z @ x) * x
    if np.linalg.norm(z) < 1e-6:
        raise WhugenError(f"{a.name} and {b.name}: the baseline is along the viewing direction; they cannot be "
                          "rectified")
    z /= np.linalg.norm(z)
    y = np.cross(z, x)
    Rr = np.column_stack([x, y, z])
    # the left camera's optical axis keeps its pixel
    axis = Rr.T @ (-a.Rwc[:, 2])
    if axis[2] >= -1e-6:
        raise WhugenError(f"{a.name} and {b.name}: the rectified view turns more than 90 degrees from the "
                          "left camera; the views cannot be rectified")
    f = a.f_px
    x0 = a.x0_px - f * axis[0] / -axis[2]
    y0 = a.y0_px + f * axis[1] / -axis[2]
    rl = Camera(Rr, a.C_world, f, x0, y0, a.width, a.height, name=a.name)
    rr = replace(rl, C_world=b.C_world.copy(), name=b.name)
    return Rectification(a, b, rl, rr, B, swapped)


@nb.njit(cache=True, parallel=True)
def _maps(M, fr, x0r, y0r, f, fy, x0, y0, mu, mv, wz):
    """For every rectified pixel: the original camera's pixel (u, v) and -w.z, the ray's z-depth per unit
    of rectified z-depth (w = M @ ray_rect in the original camera's frame)."""
    for i in nb.prange(mu.shape[0]):
        dy = -(i - y0r) / fr
        for j in range(mu.shape[1]):
            dx = (j - x0r) / fr
            wx = M[0, 0] * dx + M[0, 1] * dy - M[0, 2]
            wy = M[1, 0] * dx + M[1, 1] * dy - M[1, 2]
            w3 = M[2, 0] * dx + M[2, 1] * dy - M[2, 2]
            if w3 < 0:
                mu[i, j] = x0 - f * wx / w3
                mv[i, j] = y0 + fy * wy / w3
                wz[i, j] = -w3
            else:                     # behind the original camera
                mu[i, j] = -1e9
                mv[i, j] = -1e9
                wz[i, j] = 0.0


def maps(orig: Camera, rect: Camera) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """float32 (map_u, map_v, scale): the original pixel of every rectified pixel (pixel centres at integers,
    as cv2.remap reads them) and the factor with depth_rect = depth_orig / scale along the same ray."""
    M = orig.Rwc.T @ rect.Rwc
    H, W = rect.height, rect.width
    mu = np.empty((H, W), np.float32)
    mv = np.empty((H, W), np.float32)
    wz = np.empty((H, W), np.float32)
    _maps(M, rect.f_px, rect.x0_px, rect.y0_px, orig.f_px, orig.fy_px, orig.x0_px, orig.y0_px, mu, mv, wz)
    return mu, mv, wz


@nb.njit(cache=True, parallel=True)
def _disparity(depth, mu, mv, wz, fB, out):
    """d = f B / depth_rect from the nearest original pixel's depth (0 where none or outside the image)."""
    H, W = depth.shape
    for i in nb.prange(mu.shape[0]):
        for j in range(mu.shape[1]):
            u = mu[i, j]
            v = mv[i, j]
            out[i, j] = 0.0
            if u >= -0.5 and v >= -0.5 and u < W - 0.5 and v < H - 0.5:
                c = int(np.floor(u + 0.5))
                r = int(np.floor(v + 0.5))
                D = depth[r, c]
                if D > 0 and wz[i, j] > 0:
                    out[i, j] = np.float32(fB * wz[i, j] / np.float64(D))


def disparity(depth_m: np.ndarray, orig: Camera, rect: Camera, baseline_m: float,
              grids=None) -> np.ndarray:
    """The rectified left view's disparity (px, float32, 0 = none) from the original left view's float depth,
    sampled at the nearest original pixel."""
    mu, mv, wz = grids if grids is not None else maps(orig, rect)
    out = np.empty(mu.shape, np.float32)
    _disparity(np.ascontiguousarray(depth_m, np.float32), mu, mv, wz, rect.f_px * baseline_m, out)
    return out


def coverage(mu: np.ndarray, mv: np.ndarray, orig: Camera, margin_px: float = 2.0) -> np.ndarray:
    """Rectified pixels whose original pixel lies inside the original image, ``margin_px`` (the resampling
    filter's reach) from its edge."""
    return ((mu >= margin_px) & (mv >= margin_px) & (mu <= orig.width - 1 - margin_px)
            & (mv <= orig.height - 1 - margin_px))


def resample_rgb(img: np.ndarray, grids) -> np.ndarray:
    """The rectified image: bicubic, as cv2.remap does it, black outside the original."""
    import cv2
    mu, mv, _ = grids
    return cv2.remap(img, mu, mv, cv2.INTER_CUBIC, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def overlap_share(a: Camera, b: Camera, ground_z_m: float, n: int = 24) -> float:
    """The share of a's image whose ground (the plane Z = ground_z_m) b's image also sees."""
    uu, vv = np.meshgrid((np.arange(n) + 0.5) * a.width / n - 0.5, (np.arange(n) + 0.5) * a.height / n - 0.5)
    d = a.rays(uu.ravel(), vv.ravel())
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ground_z_m - a.C_world[2]) / d[:, 2]
    ok = np.isfinite(t) & (t > 0)
    if not ok.any():
        return 0.0
    X = a.C_world + d[ok] * t[ok, None]
    u, v, z = b.project(X)
    seen = (z > 0) & (u >= -0.5) & (u <= b.width - 0.5) & (v >= -0.5) & (v <= b.height - 0.5)
    return float(seen.sum() / (n * n))
