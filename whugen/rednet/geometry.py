"""Depth planes, camera tensors and the plane-sweep homography warp.

Cameras are the WHU camera file's: camera-to-world ``Rwc``, centre ``C_world`` in metres, photogrammetric
axes (XrightYup: the camera looks along -z). Two equivalent conventions are supported and tested against
each other:

* ``"photo"``: keep the XrightYup frame, ``K = [[-f, 0, x0], [0, f, y0], [0, 0, 1]]``; a point at z-depth d
  on the pixel p is ``Xc = -d K^-1 p``.
* ``"opencv"``: turn the axes to z forward, y down with ``Rwc @ diag(1, -1, -1)`` and ``K`` with ``+f``;
  ``Xc = +d K^-1 p``.

``zsign`` (-1 photo, +1 opencv) is the sign of camera z in front of the camera.
"""
from __future__ import annotations

import math

import numpy as np

from .. import WhugenError
from ..camera import FLIP_YZ
from . import require_torch

torch = require_torch()
F = torch.nn.functional

CONVENTIONS = {"photo": -1.0, "opencv": 1.0}


PLANE_RULES = ("whugen", "authors")


def plane_count(depth_min_m: float, depth_max_m: float, interval_m: float, max_d: int | None = None,
                interval_scale: float = 1.0, rule: str = "whugen") -> tuple[float, int]:
    """(interval_m, D) of the linear planes d_k = DEPTH_MIN + k * interval for a camera file's range.

    The interval is scaled by ``interval_scale``. ``rule`` "whugen": D covers [min, max] and is rounded up
    to a multiple of 8; if it exceeds ``max_d`` the interval is stretched so that ``max_d`` planes cover the
    range. "authors" (their PyTorch loader): D = 32 (int((max - min) / interval / 32) + 1); past ``max_d``
    the interval is stretched by D / max_d and D becomes ``max_d``.
    """
    if not depth_max_m > depth_min_m or not interval_m > 0:
        raise WhugenError(f"bad depth range {depth_min_m} .. {depth_max_m} with interval {interval_m}")
    interval = interval_m * interval_scale
    if rule == "authors":
        d = 32 * (int((depth_max_m - depth_min_m) / interval / 32) + 1)
        if max_d is not None and d > max_d:
            interval, d = interval * d / max_d, max_d
        return float(interval), d
    if rule != "whugen":
        raise WhugenError(f"plane rule must be one of {', '.join(PLANE_RULES)}, got {rule!r}")
    d = int(math.ceil((depth_max_m - depth_min_m) / interval - 1e-9)) + 1
    d = 8 * int(math.ceil(d / 8))
    if max_d is not None and d > max_d:
        if max_d % 8:
            raise WhugenError(f"max_d must be a multiple of 8, got {max_d}")
        d = max_d
        interval = (depth_max_m - depth_min_m) / (max_d - 1)
    return float(interval), d


def camera_matrices(cam, convention: str = "photo", scale: float = 1.0):
    """(K, Rwc, C_world, zsign) as float64 numpy arrays for a whugen Camera, intrinsics scaled by ``scale``
    (0.5 for half-resolution features: f, x0 and y0 are halved, as the network's warp expects)."""
    if convention not in CONVENTIONS:
        raise WhugenError(f"camera convention must be one of {', '.join(CONVENTIONS)}, got {convention!r}")
    K = (cam.K_photo if convention == "photo" else cam.K_opencv).copy()
    K[:2] *= scale                  # f, x0 and y0 times scale, as the network's warp expects
    Rwc = cam.Rwc if convention == "photo" else cam.Rwc @ FLIP_YZ
    return K, Rwc, np.asarray(cam.C_world, dtype=np.float64), CONVENTIONS[convention]


def warp_coefficients(ref, src, height: int, width: int):
    """Per-pixel coefficients (A, b) with source homogeneous pixel ``p_s = d * A + b`` for a reference
    z-depth ``d``; ``ref`` and ``src`` are (K, Rwc, C, zsign) with batched float64 tensors (B,3,3), (B,3,3),
    (B,3). Returns A, b as (B, 3, H*W) and (B, 3, 1) float64, and the source zsign."""
    Kr, Rr, Cr, zr = ref
    Ks, Rs, Cs, zs = src
    v, u = torch.meshgrid(torch.arange(height, dtype=torch.float64, device=Kr.device),
                          torch.arange(width, dtype=torch.float64, device=Kr.device), indexing="ij")
    p = torch.stack([u.reshape(-1), v.reshape(-1), torch.ones(height * width, dtype=torch.float64,
                                                              device=Kr.device)])          # 3 x HW
    R_sr = Rs.transpose(1, 2) @ Rr
    t = (Rs.transpose(1, 2) @ (Cr - Cs).unsqueeze(-1))                                     # B x 3 x 1
    A = zr * (Ks @ R_sr @ torch.linalg.inv(Kr)) @ p                                        # B x 3 x HW
    b = Ks @ t
    return A, b, zs


def warp_grid(A, b, zs, depth_m, height: int, width: int):
    """The grid_sample grid (B, H, W, 2) for plane depth ``depth_m`` (a float or a (B,) tensor); points
    behind the source camera are sent outside the image (zeros)."""
    d = torch.as_tensor(depth_m, dtype=A.dtype, device=A.device).reshape(-1, 1, 1)
    ph = d * A + b
    z = ph[:, 2]
    front = (zs * z) > 1e-9
    zsafe = torch.where(front, z, torch.ones_like(z))
    u = ph[:, 0] / zsafe
    v = ph[:, 1] / zsafe
    gx = torch.where(front, u / ((width - 1) / 2) - 1, torch.full_like(u, 2.0))
    gy = torch.where(front, v / ((height - 1) / 2) - 1, torch.full_like(v, 2.0))
    return torch.stack([gx, gy], dim=-1).reshape(-1, height, width, 2).to(torch.float32)


def warp(src_features, grid):
    """Bilinear sampling of source features on a warp grid, zeros outside (align_corners=True)."""
    return F.grid_sample(src_features, grid.to(src_features.dtype), mode="bilinear", padding_mode="zeros",
                         align_corners=True)


class PlaneSweep:
    """Warps of every source view for a batch of samples; one call per depth plane.

    ``cams``: float64 tensors K (B,V,3,3), Rwc (B,V,3,3), C (B,V,3) at the feature resolution, view 0 the
    reference; ``zsign`` a float. Coefficients are computed once and reused for every plane.
    """

    def __init__(self, K, Rwc, C, zsign, height, width):
        self.h, self.w = height, width
        self.coef = []
        ref = (K[:, 0], Rwc[:, 0], C[:, 0], zsign)
        for v in range(1, K.shape[1]):
            self.coef.append(warp_coefficients(ref, (K[:, v], Rwc[:, v], C[:, v], zsign), height, width))

    def grids(self, depth_m):
        return [warp_grid(A, b, zs, depth_m, self.h, self.w) for A, b, zs in self.coef]


def sweep_cameras(K, Rwc, C, convention="photo", scale=0.5):
    """Batched WHU cameras (photo K (B,V,3,3) at full resolution, Rwc (B,V,3,3), C (B,V,3)) in the chosen
    convention with intrinsics scaled by ``scale``, as float64: PlaneSweep's (K, Rwc, C, zsign)."""
    if convention not in CONVENTIONS:
        raise WhugenError(f"camera convention must be one of {', '.join(CONVENTIONS)}, got {convention!r}")
    K = K.to(torch.float64).clone()
    Rwc = Rwc.to(torch.float64)
    K[..., :2, :] *= scale
    if convention == "opencv":
        K[..., 0, 0] = -K[..., 0, 0]
        Rwc = Rwc @ torch.as_tensor(FLIP_YZ, dtype=torch.float64, device=Rwc.device)
    return K, Rwc, C.to(torch.float64), CONVENTIONS[convention]
