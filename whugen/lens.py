"""Real cameras: a pinhole with OpenCV's Brown-Conrady lens, and the pinhole whugen renders for it.

Conventions (docs/cameras.md):

* The lens acts on OpenCV's normalised coordinates ``x = Xc_cv.x / Xc_cv.z``, ``y = Xc_cv.y / Xc_cv.z`` (x right,
  y down, z forward), as ``cv2.projectPoints`` does, coefficients in OpenCV's order (k1, k2, p1, p2, k3)::

      r2 = x^2 + y^2,  g = 1 + k1 r2 + k2 r2^2 + k3 r2^3
      x_d = x g + 2 p1 x y + p2 (r2 + 2 x^2)
      y_d = y g + p1 (r2 + 2 y^2) + 2 p2 x y
      u = fx x_d + x0,  v = fy y_d + y0

  with whugen's pixel convention (the centre of the top-left pixel at (0, 0), ``x0``/``y0`` as in
  :class:`whugen.camera.Camera`).
* A :class:`LensCamera` is the photo's camera: a :class:`Camera` (pose, fx = ``f_px``, fy = ``fy_px``, x0, y0,
  size) whose rays pass through the lens. Its **pinhole** (what the WHU set holds: one f, square pixels) keeps
  the pose, the image size and the principal point, and takes ``f = s * fx`` with the smallest ``s`` (the
  widest view) for which every pixel of the pinhole frame maps inside the photo: no empty borders when photos
  are undistorted to it. A camera without distortion and with square pixels is its own pinhole (s = 1).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numba as nb
import numpy as np

from . import WhugenError
from .camera import Camera
from .settings import Num, check_fields, fail, setting

#: the coefficients, in OpenCV's order
COEFFS = ("k1", "k2", "p1", "p2", "k3")
#: a lens whose normalised displacement anywhere in the frame exceeds this is refused (a fisheye, or garbage)
MAX_DISPLACEMENT = 0.5


@dataclass(frozen=True)
class BrownLens:
    k1: float = setting(0.0, Num())
    k2: float = setting(0.0, Num())
    p1: float = setting(0.0, Num())
    p2: float = setting(0.0, Num())
    k3: float = setting(0.0, Num())

    def __post_init__(self):
        for k in COEFFS:        # numbers, or the words of a camera file
            v = getattr(self, k)
            try:
                if isinstance(v, bool):
                    raise TypeError
                object.__setattr__(self, k, float(v))
            except (TypeError, ValueError):
                fail(f"lens coefficient {k}", "a number", v)
        check_fields(self, "lens coefficient ")

    @property
    def is_identity(self) -> bool:
        return all(getattr(self, k) == 0.0 for k in COEFFS)

    def coeffs(self) -> np.ndarray:
        """(k1, k2, p1, p2, k3): OpenCV's ``distCoeffs``."""
        return np.array([getattr(self, k) for k in COEFFS], np.float64)

    def to_dict(self) -> dict:
        return {k: getattr(self, k) for k in COEFFS}

    @classmethod
    def from_dict(cls, d) -> "BrownLens":
        if d is None:
            return cls()
        unknown = set(d) - set(COEFFS)
        if unknown:
            raise WhugenError(f"unknown lens coefficients {sorted(unknown)} (the lens has {', '.join(COEFFS)})")
        return cls(**{k: d.get(k, 0.0) for k in COEFFS})

    def distort(self, x, y):
        """Normalised undistorted (x, y) -> distorted (x_d, y_d), float64."""
        x = np.asarray(x, np.float64)
        y = np.asarray(y, np.float64)
        r2 = x * x + y * y
        g = 1.0 + r2 * (self.k1 + r2 * (self.k2 + r2 * self.k3))
        xy = x * y
        return (x * g + 2.0 * self.p1 * xy + self.p2 * (r2 + 2.0 * x * x),
                y * g + self.p1 * (r2 + 2.0 * y * y) + 2.0 * self.p2 * xy)

    def undistort(self, xd, yd, iterations: int = 20):
        """Distorted normalised (x_d, y_d) -> undistorted (x, y) by Newton's method on the model above (a few
        steps reach float64 precision for aerial lenses); points where it does not converge are NaN."""
        xd = np.asarray(xd, np.float64)
        yd = np.asarray(yd, np.float64)
        x, y = xd.copy(), yd.copy()
        if self.is_identity:
            return x, y
        k1, k2, k3, p1, p2 = self.k1, self.k2, self.k3, self.p1, self.p2
        for _ in range(iterations):
            r2 = x * x + y * y
            g = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            dg = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)          # d g / d r2
            fx = x * g + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
            fy = y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
            a = g + 2.0 * x * x * dg + 2.0 * p1 * y + 6.0 * p2 * x      # d fx / dx
            b = 2.0 * x * y * dg + 2.0 * p1 * x + 2.0 * p2 * y          # d fx / dy (= d fy / dx)
            d = g + 2.0 * y * y * dg + 6.0 * p1 * y + 2.0 * p2 * x      # d fy / dy
            det = a * d - b * b
            x = x - (d * fx - b * fy) / det
            y = y - (a * fy - b * fx) / det
        ex, ey = self.distort(x, y)
        bad = ~(np.abs(ex - xd) + np.abs(ey - yd) < 1e-9)
        if bad.any():
            x = np.where(bad, np.nan, x)
            y = np.where(bad, np.nan, y)
        return x, y


@nb.njit(parallel=True, cache=True)
def _inverse_maps(fx, fy, x0, y0, k1, k2, k3, p1, p2, pf, pfy, px0, py0, mu, mv):
    """Per photo pixel: undistort by Newton (as BrownLens.undistort), then the pinhole's pixel; NaN if no root."""
    H, W = mu.shape
    for i in nb.prange(H):
        yd = (i - y0) / fy
        for j in range(W):
            xd = (j - x0) / fx
            x, y = xd, yd
            for _ in range(20):
                r2 = x * x + y * y
                g = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
                dg = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
                ex = x * g + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
                ey = y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
                a = g + 2.0 * x * x * dg + 2.0 * p1 * y + 6.0 * p2 * x
                b = 2.0 * x * y * dg + 2.0 * p1 * x + 2.0 * p2 * y
                d = g + 2.0 * y * y * dg + 6.0 * p1 * y + 2.0 * p2 * x
                det = a * d - b * b
                sx = (d * ex - b * ey) / det
                sy = (a * ey - b * ex) / det
                x -= sx
                y -= sy
                if abs(sx) + abs(sy) < 1e-12:      # (x f: nanometres of a pixel)
                    break
            r2 = x * x + y * y
            g = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
            ex = x * g + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x) - xd
            ey = y * g + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y - yd
            if abs(ex) + abs(ey) < 1e-9:
                mu[i, j] = pf * x + px0
                mv[i, j] = pfy * y + py0
            else:
                mu[i, j] = np.nan
                mv[i, j] = np.nan


@nb.njit(parallel=True, cache=True)
def _nearest(a, mu, mv, out):
    """out[i, j] = a at the nearest pixel of (mu, mv)[i, j], clamped to a's edge; (H, W) or (H, W, C)."""
    H, W = a.shape[0], a.shape[1]
    for i in nb.prange(mu.shape[0]):
        for j in range(mu.shape[1]):
            c = min(max(int(np.floor(mu[i, j] + 0.5)), 0), W - 1)
            r = min(max(int(np.floor(mv[i, j] + 0.5)), 0), H - 1)
            out[i, j] = a[r, c]


@dataclass(frozen=True)
class LensCamera:
    """A real photo's camera: ``camera`` (pose and intrinsics, fx = f_px, fy = fy_px) and its ``lens``."""

    camera: Camera
    lens: BrownLens = BrownLens()

    @property
    def name(self) -> str:
        return self.camera.name

    # ------------------------------------------------------------------ projection
    def normalised(self, X_world):
        """OpenCV normalised coordinates (x, y) and z-depth of world points (no lens)."""
        Xc = self.camera.world_to_camera(X_world)
        z = -Xc[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            return Xc[:, 0] / z, -Xc[:, 1] / z, z

    def project(self, X_world):
        """(u, v, depth_m) of world points in the photo's (distorted) pixels."""
        x, y, z = self.normalised(X_world)
        xd, yd = self.lens.distort(x, y)
        c = self.camera
        return c.f_px * xd + c.x0_px, c.fy_px * yd + c.y0_px, z

    def pixel_to_normalised(self, u, v):
        """Photo pixels -> undistorted normalised coordinates (NaN where the lens cannot be inverted)."""
        c = self.camera
        return self.lens.undistort((np.asarray(u, np.float64) - c.x0_px) / c.f_px,
                                   (np.asarray(v, np.float64) - c.y0_px) / c.fy_px)

    # ------------------------------------------------------------------ the pinhole
    def pinhole(self) -> Camera:
        """The square-pixel pinhole whugen renders for this photo (module docstring)."""
        c = self.camera
        if self.lens.is_identity and c.fy_px == c.f_px:
            return replace(c, fy_px=None)
        self.validate_lens()
        u, v = border_pixels(c.width, c.height)

        def inside(s):
            f = s * c.f_px
            xd, yd = self.lens.distort((u - c.x0_px) / f, (v - c.y0_px) / f)
            pu, pv = c.f_px * xd + c.x0_px, c.fy_px * yd + c.y0_px
            return bool(np.all((pu >= -0.5) & (pu <= c.width - 0.5) & (pv >= -0.5) & (pv <= c.height - 0.5)))

        lo, hi = 0.25, 4.0          # s: at most a 4x narrower or wider view than the photo's
        if not inside(hi):
            raise WhugenError(f"camera {c.name}: no pinhole view fits inside the photo (lens {self.lens.to_dict()})")
        if inside(lo):
            hi = lo
        for _ in range(60):
            mid = 0.5 * (lo + hi)
            if inside(mid):
                hi = mid
            else:
                lo = mid
        return Camera(c.Rwc, c.C_world, hi * c.f_px, c.x0_px, c.y0_px, c.width, c.height, c.name, dict(c.meta))

    def validate_lens(self) -> None:
        """Refuse a lens that folds over or displaces points by more than MAX_DISPLACEMENT inside the frame."""
        c = self.camera
        u, v = border_pixels(c.width, c.height, 64)
        x, y = (u - c.x0_px) / c.f_px, (v - c.y0_px) / c.fy_px
        for t in np.linspace(0.05, 1.0, 20):
            xd, yd = self.lens.distort(x * t, y * t)
            if not np.all(np.isfinite(xd)) or np.max(np.hypot(xd - x * t, yd - y * t)) > MAX_DISPLACEMENT:
                raise WhugenError(f"camera {c.name}: the lens {self.lens.to_dict()} displaces the frame's edge by "
                                  f"more than {MAX_DISPLACEMENT} (normalised): not a Brown-Conrady frame lens")

    def to_pinhole_maps(self, pin: Camera):
        """(map_u, map_v) float32 (H, W) of the pinhole ``pin``: where each of its pixels lies in the photo (for
        ``cv2.remap`` of the photo onto the pinhole grid)."""
        import cv2
        c = self.camera
        if not np.allclose(c.Rwc.T @ pin.Rwc, np.eye(3), atol=1e-12):
            raise WhugenError(f"camera {c.name}: the pinhole must share the photo's pose")
        # OpenCV's undistortion map does exactly this (new pixel -> normalised -> lens -> photo pixel), in C++
        return cv2.initUndistortRectifyMap(c.K_opencv, self.lens.coeffs(), None, pin.K_opencv,
                                           (pin.width, pin.height), cv2.CV_32FC1)

    def to_pinhole_maps_numpy(self, pin: Camera):
        """The same maps from :meth:`BrownLens.distort` in float64 numpy (the tests' reference)."""
        c = self.camera
        vv, uu = np.mgrid[0:pin.height, 0:pin.width].astype(np.float64)
        xd, yd = self.lens.distort((uu - pin.x0_px) / pin.f_px, (vv - pin.y0_px) / pin.fy_px)
        return (c.f_px * xd + c.x0_px).astype(np.float32), (c.fy_px * yd + c.y0_px).astype(np.float32)

    def from_pinhole_maps(self, pin: Camera):
        """(map_u, map_v) float32 (H, W) of the photo's pixels: where each lies in the pinhole frame ``pin`` (for
        resampling a render of ``pin`` into the distorted grid); NaN where the lens cannot be inverted. The
        same Newton steps as :meth:`BrownLens.undistort`, compiled and on every core (``bench/lens.py``: 11x
        faster than OpenCV's ``initInverseRectificationMap`` on a 29 MP frame)."""
        c = self.camera
        if not np.allclose(c.Rwc.T @ pin.Rwc, np.eye(3), atol=1e-12):
            raise WhugenError(f"camera {c.name}: the pinhole must share the photo's pose")
        mu = np.empty((c.height, c.width), np.float32)
        mv = np.empty((c.height, c.width), np.float32)
        L = self.lens
        _inverse_maps(c.f_px, c.fy_px, c.x0_px, c.y0_px, L.k1, L.k2, L.k3, L.p1, L.p2,
                      pin.f_px, pin.fy_px, pin.x0_px, pin.y0_px, mu, mv)
        return mu, mv

    def from_pinhole_maps_numpy(self, pin: Camera):
        """The same maps from :meth:`BrownLens.undistort` (Newton, float64; the tests' reference); NaN where
        the lens cannot be inverted."""
        c = self.camera
        vv, uu = np.mgrid[0:c.height, 0:c.width].astype(np.float64)
        x, y = self.pixel_to_normalised(uu, vv)
        return (pin.f_px * x + pin.x0_px).astype(np.float32), (pin.fy_px * y + pin.y0_px).astype(np.float32)

    def render_frame_for_distorted(self, margin_px: int = 2) -> Camera:
        """A pinhole (f = fx, square pixels) with the photo's pose, large enough that every photo pixel's ray
        falls inside it with ``margin_px`` to spare: what ``--lens distorted`` renders and resamples."""
        c = self.camera
        u, v = border_pixels(c.width, c.height)
        x, y = self.pixel_to_normalised(u, v)
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise WhugenError(f"camera {c.name}: the lens cannot be inverted at the frame's edge")
        f = c.f_px
        x0 = math.ceil(max(0.0, -f * float(x.min()))) + margin_px
        y0 = math.ceil(max(0.0, -f * float(y.min()))) + margin_px
        w = int(math.ceil(x0 + max(0.0, f * float(x.max())))) + margin_px + 1
        h = int(math.ceil(y0 + max(0.0, f * float(y.max())))) + margin_px + 1
        return Camera(c.Rwc, c.C_world, f, float(x0), float(y0), w, h, c.name)


def border_pixels(width: int, height: int, n: int | None = None):
    """(u, v) of pixel centres along the frame's edge (every pixel, or ``n`` per side) and its corners' edges."""
    nx = width if n is None else n
    ny = height if n is None else n
    xs = np.linspace(-0.5, width - 0.5, nx + 1)
    ys = np.linspace(-0.5, height - 0.5, ny + 1)
    u = np.concatenate([xs, xs, np.full_like(ys, -0.5), np.full_like(ys, width - 0.5)])
    v = np.concatenate([np.full_like(xs, -0.5), np.full_like(xs, height - 0.5), ys, ys])
    return u, v


# ---------------------------------------------------------------------------- the lens file beside a camera file
#: the lens file's format tag (docs/cameras.md, "Distorted sets")
LENS_FILE_MODEL = "opencv-brown-conrady"


def lens_file_path(cam_txt) -> "Path":
    """``Cams/<name>.lens.json`` beside ``Cams/<name>.txt``."""
    from pathlib import Path
    p = Path(cam_txt)
    return p.with_name(p.stem + ".lens.json")


def lens_file_dict(lc: LensCamera) -> dict:
    c = lc.camera
    return {"model": LENS_FILE_MODEL, "name": c.name, "width": c.width, "height": c.height,
            "fx_px": c.f_px, "fy_px": c.fy_px, "x0_px": c.x0_px, "y0_px": c.y0_px, **lc.lens.to_dict(),
            "convention": "OpenCV normalised coordinates (x right, y down, z forward); u = fx x_d + x0, "
                          "v = fy y_d + y0, the top-left pixel's centre at (0, 0)"}


def read_lens_file(path, camera: Camera) -> LensCamera:
    """The photo camera of a distorted set's frame: its camera file's pose and its lens file's intrinsics and
    coefficients; refused in one line if the two disagree or the file is malformed."""
    import json
    from pathlib import Path
    path = Path(path)
    try:
        d = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise WhugenError(f"{path}: not a readable lens file ({e})") from None
    if not isinstance(d, dict) or d.get("model") != LENS_FILE_MODEL:
        raise WhugenError(f"{path}: not a whugen lens file (model must be {LENS_FILE_MODEL!r})")
    try:
        fx, fy, x0, y0 = (float(d[k]) for k in ("fx_px", "fy_px", "x0_px", "y0_px"))
        w, h = int(d["width"]), int(d["height"])
        lens = BrownLens(**{k: d[k] for k in COEFFS})
    except (KeyError, TypeError, ValueError) as e:
        raise WhugenError(f"{path}: lens file entry missing or not a number ({e})") from None
    if (w, h) != (camera.width, camera.height) or not np.allclose([fx, x0, y0], [camera.f_px, camera.x0_px,
                                                                                 camera.y0_px], rtol=0, atol=1e-9):
        raise WhugenError(f"{path}: its size or intrinsics differ from the camera file's")
    try:
        cam = Camera(camera.Rwc, camera.C_world, fx, x0, y0, w, h, camera.name, fy_px=fy)
    except ValueError as e:
        raise WhugenError(f"{path}: {e}") from None
    return LensCamera(cam, lens)


def exact_depth_resample(depth, face, map_u, map_v, pin: Camera, vertices, faces):
    """(depth float32, face ids int32) of a distorted grid from a render of the pinhole ``pin`` (its z-depth
    and face ids, -1 for none): each pixel's own ray (through ``map_u``, ``map_v``, its place in ``pin``)
    intersected with the faces of the pinhole pixels around it, the nearest hit inside its triangle (so the
    depth is the pixel centre's, exact, not a neighbour's); where no such face holds the ray (a triangle
    smaller than a pixel), the nearest pixel's depth and face. ``vertices`` and ``faces``: the scene whose
    faces the ids number, in the camera's frame."""
    H, W = map_u.shape
    d_out = np.zeros((H, W), np.float32)
    f_out = np.full((H, W), -1, np.int32)
    _exact_depths(np.ascontiguousarray(depth, np.float32), np.ascontiguousarray(face, np.int32),
                  np.ascontiguousarray(map_u, np.float32), np.ascontiguousarray(map_v, np.float32),
                  np.ascontiguousarray(pin.Rwc, np.float64), np.asarray(pin.C_world, np.float64), float(pin.f_px),
                  float(pin.fy_px), float(pin.x0_px), float(pin.y0_px), np.ascontiguousarray(vertices),
                  np.ascontiguousarray(faces), d_out, f_out)
    return d_out, f_out


@nb.njit(cache=True, parallel=True)
def _exact_depths(depth, face, mu, mv, R, C, fx, fy, x0, y0, V, F, d_out, f_out):
    Hp, Wp = depth.shape
    for i in nb.prange(mu.shape[0]):
        cand = np.empty(5, np.int64)
        for j in range(mu.shape[1]):
            u = np.float64(mu[i, j])
            v = np.float64(mv[i, j])
            if not (u == u and v == v):
                continue
            ui = min(max(np.int64(np.rint(u)), 0), Wp - 1)
            vi = min(max(np.int64(np.rint(v)), 0), Hp - 1)
            d_out[i, j] = depth[vi, ui]
            f_out[i, j] = face[vi, ui]
            a = (u - x0) / fx
            b = -(v - y0) / fy
            dx = R[0, 0] * a + R[0, 1] * b - R[0, 2]
            dy = R[1, 0] * a + R[1, 1] * b - R[1, 2]
            dz = R[2, 0] * a + R[2, 1] * b - R[2, 2]
            u0 = np.int64(np.floor(u))
            v0 = np.int64(np.floor(v))
            n = 0
            cand[n] = face[vi, ui]
            n += 1
            for dv in range(2):
                for du in range(2):
                    uu = min(max(u0 + du, 0), Wp - 1)
                    vv = min(max(v0 + dv, 0), Hp - 1)
                    cand[n] = face[vv, uu]
                    n += 1
            best = np.inf
            best_f = -1
            for k in range(n):
                fc = cand[k]
                if fc < 0:
                    continue
                seen = False
                for m in range(k):
                    if cand[m] == fc:
                        seen = True
                if seen:
                    continue
                # Moller-Trumbore in float64 (the vertices relative to the camera centre)
                p0 = F[fc, 0]
                p1 = F[fc, 1]
                p2 = F[fc, 2]
                ax = np.float64(V[p0, 0]) - C[0]
                ay = np.float64(V[p0, 1]) - C[1]
                az = np.float64(V[p0, 2]) - C[2]
                e1x = np.float64(V[p1, 0]) - np.float64(V[p0, 0])
                e1y = np.float64(V[p1, 1]) - np.float64(V[p0, 1])
                e1z = np.float64(V[p1, 2]) - np.float64(V[p0, 2])
                e2x = np.float64(V[p2, 0]) - np.float64(V[p0, 0])
                e2y = np.float64(V[p2, 1]) - np.float64(V[p0, 1])
                e2z = np.float64(V[p2, 2]) - np.float64(V[p0, 2])
                px = dy * e2z - dz * e2y
                py = dz * e2x - dx * e2z
                pz = dx * e2y - dy * e2x
                det = e1x * px + e1y * py + e1z * pz
                if det == 0.0:
                    continue
                inv = 1.0 / det
                tx, ty, tz = -ax, -ay, -az
                bu = (tx * px + ty * py + tz * pz) * inv
                qx = ty * e1z - tz * e1y
                qy = tz * e1x - tx * e1z
                qz = tx * e1y - ty * e1x
                bv = (dx * qx + dy * qy + dz * qz) * inv
                t = (e2x * qx + e2y * qy + e2z * qz) * inv
                tol = 1e-9
                if bu < -tol or bv < -tol or bu + bv > 1.0 + tol or not t > 0:
                    continue
                if t < best:
                    best = t
                    best_f = fc
            if best_f >= 0:
                d_out[i, j] = best
                f_out[i, j] = best_f


def nearest_resample(a: np.ndarray, map_u: np.ndarray, map_v: np.ndarray) -> np.ndarray:
    """``a`` sampled at the nearest pixel of every (map_u, map_v) (any dtype, (H, W) or (H, W, C)), clamped to its
    edge (the maps should lie inside ``a``)."""
    a = np.ascontiguousarray(a)
    out = np.empty(map_u.shape + a.shape[2:], a.dtype)
    if a.dtype in (np.bool_, np.float16):       # copied as their bits
        raw = np.uint8 if a.dtype == np.bool_ else np.uint16
        _nearest(a.view(raw), map_u, map_v, out.view(raw))
    else:
        _nearest(a, map_u, map_v, out)
    return out
