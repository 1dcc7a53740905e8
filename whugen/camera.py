"""The pinhole camera of the WHU dataset and every conversion of its frames, in one place.

Conventions (see docs/conventions.md):

* World frame: local, right-handed, metric; X east, Y north, Z up (recentred on the scene origin).
* Camera frame, photogrammetric "XrightYup": x right, y up, z backwards; the camera looks along -z.
  A nadir camera with (phi, omega, kappa) = (0, 0, 0) has its axes equal to the world axes.
* ``Rwc`` is the camera-to-world rotation (its columns are the camera axes in world coordinates) and
  ``C_world`` the projection centre, so ``X_cam = Rwc.T @ (X_world - C_world)``.
* Projection: ``u = x0 - fx * Xc.x / Xc.z``, ``v = y0 + fy * Xc.y / Xc.z``, ``depth = -Xc.z`` (z-depth, m);
  ``fx = f_px`` and ``fy = fy_px`` (equal unless a camera has non-square pixels).
  ``u`` grows to the right and ``v`` downwards; pixel centres sit at integer coordinates, so pixel
  (0, 0) is centred at u = v = 0 and the image spans [-0.5, W - 0.5] x [-0.5, H - 0.5].
* OpenCV frame: x right, y down, z forward, world-to-camera ``(R_cw, t_cw)``, ``K = [[fx,0,x0],[0,fy,y0],[0,0,1]]``.
  ``R_cw = (Rwc @ FLIP_YZ).T``; both frames give the same pixels.
* OpenGL frame: the camera axes are the photogrammetric ones (x right, y up, looking down -z); the view
  matrix is world-to-camera and the projection maps pixel centres to NDC with the pixel-centre rule above.

Angles: ``(phi, omega, kappa)`` in radians with ``R = R_Y(phi) @ R_X(omega) @ R_Z(kappa)``, the
phi-omega-kappa system of Chinese photogrammetric practice (Y primary axis):
``R_Y(phi) = [[c,0,-s],[0,1,0],[s,0,c]]``, ``R_X(omega) = [[1,0,0],[0,c,-s],[0,s,c]]``,
``R_Z(kappa) = [[c,-s,0],[s,c,0],[0,0,1]]``. The rotation is camera-to-world.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

#: diag(1, -1, -1): turns the photogrammetric camera axes into OpenCV's (and back; it is its own inverse).
FLIP_YZ = np.diag([1.0, -1.0, -1.0])


def rotation_from_angles(phi_rad: float, omega_rad: float, kappa_rad: float) -> np.ndarray:
    """Camera-to-world rotation Rwc from phi-omega-kappa (radians), R = R_Y(phi) R_X(omega) R_Z(kappa)."""
    cp, sp = np.cos(phi_rad), np.sin(phi_rad)
    co, so = np.cos(omega_rad), np.sin(omega_rad)
    ck, sk = np.cos(kappa_rad), np.sin(kappa_rad)
    r_phi = np.array([[cp, 0.0, -sp], [0.0, 1.0, 0.0], [sp, 0.0, cp]])
    r_omega = np.array([[1.0, 0.0, 0.0], [0.0, co, -so], [0.0, so, co]])
    r_kappa = np.array([[ck, -sk, 0.0], [sk, ck, 0.0], [0.0, 0.0, 1.0]])
    return r_phi @ r_omega @ r_kappa


def angles_from_rotation(Rwc: np.ndarray) -> tuple[float, float, float]:
    """Inverse of :func:`rotation_from_angles`: (phi, omega, kappa) in radians, omega in [-pi/2, pi/2].

    From the product: R[1,2] = -sin(omega), R[0,2] = -sin(phi) cos(omega), R[2,2] = cos(phi) cos(omega),
    R[1,0] = cos(omega) sin(kappa), R[1,1] = cos(omega) cos(kappa).
    """
    R = np.asarray(Rwc, dtype=np.float64)
    omega = float(np.arcsin(np.clip(-R[1, 2], -1.0, 1.0)))
    if abs(np.cos(omega)) < 1e-9:  # gimbal lock: take phi = 0, then R = R_X(omega) R_Z(kappa)
        return 0.0, omega, float(np.arctan2(-R[0, 1], R[0, 0]))
    phi = float(np.arctan2(-R[0, 2], R[2, 2]))
    kappa = float(np.arctan2(R[1, 0], R[1, 1]))
    return phi, omega, kappa


@dataclass(frozen=True)
class Camera:
    """A photogrammetric pinhole camera (XrightYup, looking along -z); see the module docstring.

    Attributes:
        Rwc: 3x3 camera-to-world rotation (float64).
        C_world: projection centre in world metres (float64).
        f_px: focal length in pixels.
        x0_px, y0_px: principal point in pixels, relative to the image's top-left pixel centre.
        width, height: image size in pixels.
        name: the image name (``SSS_N``), or "".
    """

    Rwc: np.ndarray
    C_world: np.ndarray
    f_px: float
    x0_px: float
    y0_px: float
    width: int
    height: int
    name: str = ""
    meta: dict = field(default_factory=dict, compare=False)
    #: the focal length along image rows (v), pixels; None: square pixels (fy = fx = f_px)
    fy_px: float | None = None

    def __post_init__(self):
        R = np.array(self.Rwc, dtype=np.float64).reshape(3, 3)
        C = np.array(self.C_world, dtype=np.float64).reshape(3)
        if not np.allclose(R.T @ R, np.eye(3), atol=1e-6) or np.linalg.det(R) <= 0:
            raise ValueError("Rwc is not a rotation matrix")
        if not self.f_px > 0:
            raise ValueError(f"f_px must be > 0, got {self.f_px}")
        object.__setattr__(self, "Rwc", R)
        object.__setattr__(self, "C_world", C)
        object.__setattr__(self, "f_px", float(self.f_px))
        object.__setattr__(self, "fy_px", float(self.f_px if self.fy_px is None else self.fy_px))
        if not (np.isfinite(self.fy_px) and self.fy_px > 0):
            raise ValueError(f"fy_px must be > 0, got {self.fy_px}")
        object.__setattr__(self, "x0_px", float(self.x0_px))
        object.__setattr__(self, "y0_px", float(self.y0_px))
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # ----------------------------------------------------------------------------- construction
    @classmethod
    def from_angles(cls, phi_rad, omega_rad, kappa_rad, C_world, f_px, x0_px, y0_px, width, height, name=""):
        return cls(rotation_from_angles(phi_rad, omega_rad, kappa_rad), C_world, f_px, x0_px, y0_px,
                   width, height, name)

    @classmethod
    def nadir(cls, C_world, f_px, width, height, name=""):
        """A nadir camera (identity rotation) with the principal point at the image centre."""
        return cls(np.eye(3), C_world, f_px, (width - 1) / 2.0, (height - 1) / 2.0, width, height, name)

    @classmethod
    def look_at(cls, eye, target, f_px, width, height, up=(0.0, 0.0, 1.0), name=""):
        """A camera at ``eye`` looking at ``target`` (world), image y as close to world ``up`` as it goes."""
        eye = np.asarray(eye, np.float64)
        fwd = np.asarray(target, np.float64) - eye
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, np.asarray(up, np.float64))
        if np.linalg.norm(right) < 1e-9:
            raise ValueError("look_at: the view direction is parallel to up")
        right /= np.linalg.norm(right)
        cam_up = np.cross(right, fwd)
        Rwc = np.column_stack([right, cam_up, -fwd])      # columns: camera x, y, z in world
        return cls(Rwc, eye, f_px, (width - 1) / 2.0, (height - 1) / 2.0, width, height, name)

    @property
    def fx_px(self) -> float:
        """The focal length along image columns (u), pixels (the WHU camera file's single f)."""
        return self.f_px

    @property
    def square_pixels(self) -> bool:
        return self.fy_px == self.f_px

    def angles(self) -> tuple[float, float, float]:
        """(phi, omega, kappa) in radians."""
        return angles_from_rotation(self.Rwc)

    # ----------------------------------------------------------------------------- matrices
    @property
    def K_photo(self) -> np.ndarray:
        """Intrinsics acting on XrightYup camera coordinates: [u*w, v*w, w] = K_photo @ Xc, w = Xc.z."""
        return np.array([[-self.f_px, 0.0, self.x0_px], [0.0, self.fy_px, self.y0_px], [0.0, 0.0, 1.0]])

    @property
    def K_opencv(self) -> np.ndarray:
        return np.array([[self.f_px, 0.0, self.x0_px], [0.0, self.fy_px, self.y0_px], [0.0, 0.0, 1.0]])

    @property
    def Twc(self) -> np.ndarray:
        """4x4 camera-to-world matrix [Rwc | C_world], as written in the WHU camera file."""
        T = np.eye(4)
        T[:3, :3] = self.Rwc
        T[:3, 3] = self.C_world
        return T

    # ----------------------------------------------------------------------------- projection
    def world_to_camera(self, X_world: np.ndarray) -> np.ndarray:
        """(N,3) world points -> (N,3) XrightYup camera coordinates (float64)."""
        X = np.asarray(X_world, dtype=np.float64).reshape(-1, 3)
        return (X - self.C_world) @ self.Rwc

    def project(self, X_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Project (N,3) world points; returns (u_px, v_px, depth_m). Points behind have depth <= 0."""
        Xc = self.world_to_camera(X_world)
        z = Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            u = self.x0_px - self.f_px * Xc[:, 0] / z
            v = self.y0_px + self.fy_px * Xc[:, 1] / z
        return u, v, -z

    def rays(self, u_px, v_px) -> np.ndarray:
        """World directions of the rays through pixels (u, v), scaled so that z-depth = ray parameter t.

        ``X = C_world + t * d`` has depth t: the direction's camera coordinates are
        ((u - x0) / fx, -(v - y0) / fy, -1).
        """
        u = np.asarray(u_px, dtype=np.float64)
        v = np.asarray(v_px, dtype=np.float64)
        d_cam = np.stack([(u - self.x0_px) / self.f_px, -(v - self.y0_px) / self.fy_px,
                          -np.ones_like(u)], axis=-1)
        return d_cam @ self.Rwc.T

    def backproject(self, u_px, v_px, depth_m) -> np.ndarray:
        """World points (..., 3) at z-depth ``depth_m`` along the rays through pixels (u, v)."""
        d = self.rays(u_px, v_px)
        return self.C_world + d * np.asarray(depth_m, dtype=np.float64)[..., None]

    def backproject_depth(self, depth_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Back-project a depth map (H, W) in metres (0 = invalid): returns (points (N,3), valid mask)."""
        depth_m = np.asarray(depth_m, dtype=np.float64)
        if depth_m.shape != (self.height, self.width):
            raise ValueError(f"depth map shape {depth_m.shape} != camera size {(self.height, self.width)}")
        valid = depth_m > 0
        vv, uu = np.nonzero(valid)
        return self.backproject(uu, vv, depth_m[vv, uu]), valid

    # ----------------------------------------------------------------------------- derived cameras
    def crop(self, x_off_px: int, y_off_px: int, width: int, height: int, name: str | None = None) -> "Camera":
        """The camera of the window whose top-left pixel is (x_off, y_off) in this image.

        The principal point becomes tile-relative: x0_tile = x0 - x_off, y0_tile = y0 - y_off.
        """
        return replace(self, x0_px=self.x0_px - x_off_px, y0_px=self.y0_px - y_off_px,
                       width=int(width), height=int(height), name=self.name if name is None else name)

    def scale(self, s: float) -> "Camera":
        """The camera of this image resampled by factor s (e.g. 0.5 halves it), pixel-centre exact.

        A pixel-edge coordinate scales by s, so with integer pixel centres u' = (u + 0.5) * s - 0.5.
        """
        w = int(round(self.width * s))
        h = int(round(self.height * s))
        return replace(self, f_px=self.f_px * s, fy_px=self.fy_px * s, x0_px=(self.x0_px + 0.5) * s - 0.5,
                       y0_px=(self.y0_px + 0.5) * s - 0.5, width=w, height=h)

    def footprint(self, ground_z_m: float) -> np.ndarray:
        """(4,2) world XY of the image corners (pixel edges) on the plane Z = ground_z_m."""
        W, H = self.width, self.height
        u = np.array([-0.5, W - 0.5, W - 0.5, -0.5])
        v = np.array([-0.5, -0.5, H - 0.5, H - 0.5])
        d = self.rays(u, v)
        t = (ground_z_m - self.C_world[2]) / d[:, 2]
        return (self.C_world + d * t[:, None])[:, :2]

    # ----------------------------------------------------------------------------- OpenCV
    def to_opencv(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(K, R_cw, t_cw) in OpenCV convention: x_cv = R_cw @ X + t_cw, pixel = K @ x_cv / z."""
        R_cw = (self.Rwc @ FLIP_YZ).T
        t_cw = -R_cw @ self.C_world
        return self.K_opencv, R_cw, t_cw

    @classmethod
    def from_opencv(cls, K, R_cw, t_cw, width, height, name="") -> "Camera":
        K = np.asarray(K, dtype=np.float64)
        if abs(K[0, 1]) > 1e-12:
            raise ValueError("only cameras without skew (s == 0) are supported")
        R_cw = np.asarray(R_cw, dtype=np.float64)
        t_cw = np.asarray(t_cw, dtype=np.float64).reshape(3)
        Rwc = R_cw.T @ FLIP_YZ
        C = -R_cw.T @ t_cw
        return cls(Rwc, C, K[0, 0], K[0, 2], K[1, 2], width, height, name, fy_px=K[1, 1])

    # ----------------------------------------------------------------------------- OpenGL
    def to_opengl(self, near_m: float, far_m: float) -> tuple[np.ndarray, np.ndarray]:
        """(view, proj) 4x4 OpenGL matrices. NDC x = 2 (u + 0.5) / W - 1, NDC y = 1 - 2 (v + 0.5) / H."""
        view = np.eye(4)
        view[:3, :3] = self.Rwc.T
        view[:3, 3] = -self.Rwc.T @ self.C_world
        W, H, f, fy = self.width, self.height, self.f_px, self.fy_px
        # With depth = -z_eye: ndc_x = (2 f x / depth + 2 x0 + 1) / W - 1, linear in x/depth.
        proj = np.zeros((4, 4))
        proj[0, 0] = 2.0 * f / W
        proj[0, 2] = -(2.0 * self.x0_px + 1.0) / W + 1.0
        proj[1, 1] = 2.0 * fy / H
        proj[1, 2] = (2.0 * self.y0_px + 1.0) / H - 1.0
        proj[2, 2] = -(far_m + near_m) / (far_m - near_m)
        proj[2, 3] = -2.0 * far_m * near_m / (far_m - near_m)
        proj[3, 2] = -1.0
        return view, proj

    @classmethod
    def from_opengl(cls, view, proj, width, height, name="") -> "Camera":
        view = np.asarray(view, dtype=np.float64)
        proj = np.asarray(proj, dtype=np.float64)
        f = proj[0, 0] * width / 2.0
        fy = proj[1, 1] * height / 2.0
        x0 = ((1.0 - proj[0, 2]) * width - 1.0) / 2.0
        y0 = ((proj[1, 2] + 1.0) * height - 1.0) / 2.0
        Rwc = view[:3, :3].T
        C = -Rwc @ view[:3, 3]
        return cls(Rwc, C, f, x0, y0, width, height, name, fy_px=fy)

    def __eq__(self, other):
        if not isinstance(other, Camera):
            return NotImplemented
        return (np.array_equal(self.Rwc, other.Rwc) and np.array_equal(self.C_world, other.C_world)
                and (self.f_px, self.fy_px, self.x0_px, self.y0_px, self.width, self.height, self.name)
                == (other.f_px, other.fy_px, other.x0_px, other.y0_px, other.width, other.height, other.name))

    __hash__ = None  # mutable arrays inside
