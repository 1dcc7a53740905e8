"""A camera's sensor and the air in front of it, applied to a rendered frame in linear light (off by default).

The ground truth (depth, cameras, layers) is never touched: these model what a real aerial camera does to
the light that reaches it, in this order (docs/conventions.md, "Light"), all on linear light (a frame's
``Frame.linear``; a point-sampled frame's sRGB bytes decoded first), in units of the 8-bit full scale where a
setting is in DN (1 DN = 1/255 of full-scale light):

1. **haze** (``HazeConfig``): the surface's light c seen through ``d`` metres of air (the ray's slant length,
   from the z-depth and the pixel's ray) becomes ``c t + haze (1 - t)``, ``t = exp(-beta_per_km d / 1000)``,
   ``haze`` the sRGB colour ``rgb`` decoded to light;
2. **exposure**: one gain per strip, ``2 ** N(0, exposure_sigma_stops)``;
3. **vignetting**: gain ``1 - vignetting (r / r_corner)^2`` (r from the principal point), so a corner keeps
   ``1 - vignetting`` of its light;
4. **lens blur**: a Gaussian point-spread function of ``psf_sigma_px``;
5. **motion blur**: a box of ``speed_mps * exposure_s / GSD`` pixels along the image rows (the flight
   direction of whugen's strips), GSD from the median depth of every eighth pixel;
6. **noise**: shot noise of variance ``shot_noise * value`` and read noise of std ``read_noise_dn`` (both in
   linear DN), Gaussian, each sample's draw a function of its index and the frame's key (splitmix64 into a
   table of 65,536 normal quantiles);
7. the camera's response (:class:`whugen.radiometry.Response`: sRGB unless asked otherwise, and the flight's
   exposure) to 8 bits, then **JPEG** at ``jpeg_quality`` (encoded and decoded; the set still stores PNG).

Every random draw is seeded by ``seed`` and the frame's (strip, index) from its name, so a frame gets the same
pixels whatever executor renders it, and every frame of a strip the same exposure.
"""
from __future__ import annotations

import math
import zlib
from dataclasses import asdict, dataclass, fields, replace

import numba as nb
import numpy as np

from ..settings import Int, Ints, Num, check_fields, known_keys, setting

#: (low, high) of every numeric setting
SENSOR_RANGES = {"exposure_sigma_stops": (0.0, 2.0), "vignetting": (0.0, 0.9), "psf_sigma_px": (0.0, 10.0),
                 "speed_mps": (0.0, 300.0), "exposure_s": (0.0, 0.1), "shot_noise": (0.0, 10.0),
                 "read_noise_dn": (0.0, 50.0)}


@dataclass(frozen=True)
class SensorConfig:
    exposure_sigma_stops: float = setting(0.0, Num(*SENSOR_RANGES["exposure_sigma_stops"]))
    vignetting: float = setting(0.0, Num(*SENSOR_RANGES["vignetting"]))
    psf_sigma_px: float = setting(0.0, Num(*SENSOR_RANGES["psf_sigma_px"]))
    speed_mps: float = setting(0.0, Num(*SENSOR_RANGES["speed_mps"]))
    exposure_s: float = setting(0.0, Num(*SENSOR_RANGES["exposure_s"]))
    shot_noise: float = setting(0.0, Num(*SENSOR_RANGES["shot_noise"]))
    read_noise_dn: float = setting(0.0, Num(*SENSOR_RANGES["read_noise_dn"]))
    jpeg_quality: int | None = setting(None, Int(1, 100, none=True))
    seed: int = setting(0, Int())

    @classmethod
    def of(cls, d: dict | None) -> "SensorConfig | None":
        """A validated config from a recipe's or the CLI's mapping (None: no sensor model)."""
        if d is None:
            return None
        cfg = check_fields(cls(**known_keys(d, "sensor", (f.name for f in fields(cls)))), "sensor.")
        return replace(cfg, **{k: float(getattr(cfg, k)) for k in SENSOR_RANGES})

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass(frozen=True)
class HazeConfig:
    beta_per_km: float = setting(0.0, Num(0.0, 20.0))
    rgb: tuple[int, int, int] = setting((200, 208, 220), Ints(3, 0, 255))

    @classmethod
    def of(cls, d: dict | None) -> "HazeConfig | None":
        if d is None:
            return None
        cfg = check_fields(cls(**known_keys(d, "haze", ("beta_per_km", "rgb"))), "haze.")
        return cls(float(cfg.beta_per_km), tuple(cfg.rgb))


def frame_key(name: str) -> tuple[int, int]:
    """(strip, index) of a frame name ``SSS_N`` (a CRC of the name for other names)."""
    head, _, tail = name.partition("_")
    if head.isdigit() and tail.isdigit():
        return int(head), int(tail)
    c = zlib.crc32(name.encode())
    return c, c


def slant_m(depth_m: np.ndarray, cam) -> np.ndarray:
    """The length of each pixel's ray to its surface (m): z-depth times the ray's length per unit of z."""
    H, W = depth_m.shape
    x = (np.arange(W, dtype=np.float64) - cam.x0_px) / cam.f_px
    y = (np.arange(H, dtype=np.float64) - cam.y0_px) / cam.fy_px
    return depth_m * np.sqrt(1.0 + x[None, :] ** 2 + y[:, None] ** 2)


@nb.njit(parallel=True, cache=True)
def _haze(lin, depth, x0, y0, fx, fy, beta_per_m, hr, hg, hb, out):
    H, W = depth.shape
    for i in nb.prange(H):
        y = (i - y0) / fy
        for j in range(W):
            d = np.float64(depth[i, j])
            if d > 0:
                x = (j - x0) / fx
                t = np.exp(-beta_per_m * d * np.sqrt(1.0 + x * x + y * y))
                for c, h in ((0, hr), (1, hg), (2, hb)):
                    out[i, j, c] = np.float32(lin[i, j, c] * t + h * (1.0 - t))
            else:
                for c in range(3):
                    out[i, j, c] = lin[i, j, c]


def linear_frame(img) -> np.ndarray:
    """float32 linear light of a frame: as it is where already float32, from 16-bit light
    (whugen.radiometry.LIGHT16_SCALE), or decoded from sRGB bytes."""
    from ..radiometry import LIGHT16_SCALE, SRGB8_TO_LINEAR
    img = np.asarray(img)
    if img.dtype == np.float32:
        return np.ascontiguousarray(img)
    if img.dtype == np.uint16:
        return img.astype(np.float32) * np.float32(1.0 / LIGHT16_SCALE)
    return SRGB8_TO_LINEAR[img]


def apply_haze(lin: np.ndarray, depth_m: np.ndarray, cam, haze: HazeConfig) -> np.ndarray:
    """Haze by distance, in light, on the pixels that see a surface (the background stays); :func:`slant_m`'s
    distance. ``lin``: float32 linear light (or sRGB bytes, decoded); returns float32 linear light."""
    from ..radiometry import SRGB8_TO_LINEAR
    lin = linear_frame(lin)
    if haze.beta_per_km == 0.0:
        return lin
    out = np.empty_like(lin)
    r, g, b = (float(SRGB8_TO_LINEAR[c]) for c in haze.rgb)
    _haze(lin, np.ascontiguousarray(depth_m), cam.x0_px, cam.y0_px, cam.f_px, cam.fy_px,
          haze.beta_per_km / 1000.0, r, g, b, out)
    return out


@nb.njit(parallel=True, cache=True)
def _gain(img, gain, vig, x0, y0, r2c):
    """img *= gain * (1 - vig r^2 / r2c), in place (float32)."""
    H, W = img.shape[0], img.shape[1]
    for i in nb.prange(H):
        dy = np.float32(i - y0)
        for j in range(W):
            dx = np.float32(j - x0)
            g = np.float32(gain) * (np.float32(1.0) - np.float32(vig) * (dx * dx + dy * dy) / np.float32(r2c))
            for c in range(3):
                img[i, j, c] *= g


@nb.njit(cache=True, inline="always")
def _mix64(x):
    """splitmix64's finaliser: a well-mixed 64-bit value of x."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


_NORMAL_TABLE = None


def normal_table() -> np.ndarray:
    """The standard normal's quantiles at the centres of 65,536 equal slices of probability (float32): a
    16-bit random index into it is a normal draw to 1/65,536 of probability (tails to +-4.3 sigma)."""
    global _NORMAL_TABLE
    if _NORMAL_TABLE is None:
        from statistics import NormalDist
        inv = NormalDist().inv_cdf
        _NORMAL_TABLE = np.array([inv((k + 0.5) / 65536) for k in range(65536)], np.float32)
    return _NORMAL_TABLE


@nb.njit(parallel=True, cache=True)
def _noise(img, key, read_var, shot, table):
    """img += z sqrt(read_var + shot max(img, 0)) in place (img in linear DN), z a standard normal drawn
    from the sample's own index and ``key`` (counter-based: the same value whatever the thread or order)."""
    H, W = img.shape[0], img.shape[1]
    for i in nb.prange(H):
        for j in range(W):
            for c in range(3):
                v = img[i, j, c]
                k = np.uint64(((i * W + j) * 3 + c)) * np.uint64(0x9E3779B97F4A7C15) + key
                z = table[np.int64(_mix64(k) >> np.uint64(48))]
                img[i, j, c] = v + z * np.sqrt(np.float32(read_var) + np.float32(shot) * max(v, np.float32(0.0)))


def apply_sensor(lin: np.ndarray, depth_m: np.ndarray, cam, name: str, cfg: SensorConfig, response=None) -> np.ndarray:
    """The frame as the modelled camera records it (module docstring): ``lin`` float32 linear light (or sRGB
    bytes, decoded), the result uint8 through ``response`` (a :class:`whugen.radiometry.Response`; None:
    sRGB)."""
    import cv2
    from ..radiometry import Response
    strip, index = frame_key(name)
    img = linear_frame(lin) * np.float32(255.0)          # linear DN: the noise's units
    gain = 1.0
    if cfg.exposure_sigma_stops > 0:
        gain = 2.0 ** np.random.default_rng([cfg.seed, 1, strip]).normal(0.0, cfg.exposure_sigma_stops)
    if gain != 1.0 or cfg.vignetting > 0:
        H, W = depth_m.shape
        r2c = max((cx - cam.x0_px) ** 2 + (cy - cam.y0_px) ** 2 for cx in (-0.5, W - 0.5) for cy in (-0.5, H - 0.5))
        _gain(img, gain, cfg.vignetting, cam.x0_px, cam.y0_px, r2c)
    if cfg.psf_sigma_px > 0:
        img = cv2.GaussianBlur(img, (0, 0), cfg.psf_sigma_px, borderType=cv2.BORDER_REFLECT)
    if cfg.speed_mps > 0 and cfg.exposure_s > 0:
        sub = depth_m[::8, ::8]
        valid = sub[sub > 0]
        gsd = float(np.median(valid)) / cam.f_px if valid.size else 0.0
        length = cfg.speed_mps * cfg.exposure_s / gsd if gsd > 0 else 0.0
        if length > 1e-3:
            n = int(math.ceil(length)) | 1           # an odd box covering the length, its ends partial
            k = np.ones(n, np.float32)
            k[0] = k[-1] = np.float32((length - (n - 2)) / 2) if n > 1 else np.float32(length)
            k /= k.sum()
            img = cv2.filter2D(img, -1, k[None, :], borderType=cv2.BORDER_REFLECT)
    img = np.ascontiguousarray(img, np.float32)
    if cfg.shot_noise > 0 or cfg.read_noise_dn > 0:
        key = np.random.default_rng([cfg.seed, 2, strip, index]).integers(0, 2 ** 63, dtype=np.uint64)
        _noise(img, np.uint64(key), cfg.read_noise_dn ** 2, cfg.shot_noise, normal_table())
    img *= np.float32(1.0 / 255.0)
    out = (response or Response()).encode8(img)
    if cfg.jpeg_quality is not None:
        ok, buf = cv2.imencode(".jpg", out[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, cfg.jpeg_quality])
        out = np.ascontiguousarray(cv2.imdecode(buf, cv2.IMREAD_COLOR)[:, :, ::-1])
    return out
