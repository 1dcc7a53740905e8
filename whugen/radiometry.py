"""Colour spaces, in one place: the sRGB transfer function (IEC 61966-2-1) between linear light and the
encoded values images store.

* ``*_lin``: linear light, 0-1 (what glTF's ``baseColorFactor`` and ``COLOR_0`` hold, and what a camera
  integrates).
* ``*_srgb``: sRGB-encoded values, 0-1 (what PNG and JPEG textures, and whugen's frames, hold), or ``*_srgb8``
  as 0-255 bytes.

The two functions are each other's inverse to float precision (tests/test_radiometry.py holds them both
ways).
"""
from __future__ import annotations

import numpy as np

#: the linear value below which sRGB is a straight line (and its encoded counterpart)
_LIN_KNEE = 0.0031308
_SRGB_KNEE = 0.04045


def srgb_from_linear(lin, extended: bool = False) -> np.ndarray:
    """Encoded sRGB (0-1) of linear light (0-1; clipped to that range). ``extended``: values above 1 follow
    the same curve on (a multiplier that brightens: 2 in light is about 1.35 encoded), not clipped."""
    x = np.clip(np.asarray(lin, np.float64), 0.0, None if extended else 1.0)
    return np.where(x <= _LIN_KNEE, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)


def linear_from_srgb(srgb, extended: bool = False) -> np.ndarray:
    """Linear light (0-1) of encoded sRGB values (0-1; clipped to that range; ``extended``: above 1 too)."""
    x = np.clip(np.asarray(srgb, np.float64), 0.0, None if extended else 1.0)
    return np.where(x <= _SRGB_KNEE, x / 12.92, np.power((x + 0.055) / 1.055, 2.4))


def srgb8_from_linear(lin) -> np.ndarray:
    """sRGB bytes (uint8, rounded to nearest) of linear light."""
    return np.round(srgb_from_linear(lin) * 255.0).astype(np.uint8)


def scale_srgb8(img_srgb8: np.ndarray, factor_lin) -> np.ndarray:
    """An sRGB image (uint8, H x W x 3) times a linear factor (per channel), in light: decoded, multiplied,
    encoded again (a glTF base colour texture times its ``baseColorFactor``)."""
    f = np.asarray(factor_lin, np.float64).reshape(1, 1, -1)
    lut = linear_from_srgb(np.arange(256) / 255.0)
    return srgb8_from_linear(lut[img_srgb8] * f)


# ------------------------------------------------------------------------------- the camera's response
#: linear light (0-1, float32) of every sRGB byte: how a texture's texels are decoded (once, exactly)
SRGB8_TO_LINEAR = linear_from_srgb(np.arange(256) / 255.0).astype(np.float32)

#: a frame of light is held as uint16, light times LIGHT16_SCALE rounded to nearest (full scale 1.0 is 16384;
#: room to 4x full scale for surfaces lit brighter than a horizontal one and a flight's exposure): half the
#: size of float32, and steps of 6e-5, under 0.1 DN of the darkest sRGB byte's step
LIGHT16_SCALE = 16384.0


def light16(lin) -> np.ndarray:
    """uint16 light (units of 1/LIGHT16_SCALE, rounded, clipped to 0-65535; NaN: 0) of linear light."""
    x = np.nan_to_num(np.asarray(lin, np.float64) * LIGHT16_SCALE, nan=0.0)
    return np.clip(np.rint(x), 0, 65535).astype(np.uint16)


#: the default response (``--response`` also takes ``gamma:G`` or a CSV table file)
DEFAULT_RESPONSE = "srgb"


class Response:
    """A camera's response: linear light (scene-referred, 0-1 full scale, after the exposure gain) to the
    encoded 0-1 value a frame stores, monotonic. ``srgb`` (IEC 61966-2-1, the default), ``gamma:G``
    (encoded = linear^(1/G)) or a table (a CSV file of ``linear,encoded`` rows, both rising, from (0, 0) to
    (1, 1), linear interpolation between them). ``exposure_stops``: one gain, 2^stops, for the whole flight,
    applied before the curve. Light above full scale clips to 255 (the sensor saturates)."""

    def __init__(self, spec: str = DEFAULT_RESPONSE, exposure_stops: float = 0.0):
        from . import WhugenError
        self.spec = str(spec)
        self.exposure_stops = float(exposure_stops)
        if not np.isfinite(self.exposure_stops) or abs(self.exposure_stops) > 10:
            raise WhugenError(f"the exposure must be a number of stops in [-10, 10], got {exposure_stops!r}")
        codes = (np.arange(255) + 0.5) / 255.0        # the encoded values halfway between two bytes
        if self.spec == "srgb":
            lin = linear_from_srgb(codes)
            self._to_lin = lambda e: linear_from_srgb(e)
        elif self.spec.startswith("gamma:"):
            try:
                g = float(self.spec[6:])
            except ValueError:
                g = float("nan")
            if not (0.2 <= g <= 5.0):
                raise WhugenError(f"the response {self.spec!r}: a gamma must be a number in [0.2, 5]")
            lin = codes ** g
            self._to_lin = lambda e: np.clip(np.asarray(e, np.float64), 0, 1) ** g
        else:
            t = _read_response_table(self.spec)
            lin = np.interp(codes, t[:, 1], t[:, 0])
            self._to_lin = lambda e: np.interp(np.clip(np.asarray(e, np.float64), 0, 1), t[:, 1], t[:, 0])
        gain = 2.0 ** -self.exposure_stops
        #: the linear light (before the exposure gain) at which byte k + 1 takes over from byte k (float32, as
        #: the float frames the sensor model makes, so the comparison is the same for every caller)
        self.thresholds = (lin * gain).astype(np.float32)
        self.table = _coarse_table(self.thresholds)
        #: the byte of every uint16 light value (:data:`LIGHT16_SCALE`): byte k + 1 from the first value at or
        #: above threshold k
        q = np.arange(65536, dtype=np.float64) / LIGHT16_SCALE
        self.table16 = np.searchsorted(lin * gain, q, side="right").astype(np.uint8)

    @property
    def is_default(self) -> bool:
        return self.spec == DEFAULT_RESPONSE and self.exposure_stops == 0.0

    def encode8(self, lin: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """uint8 frame of a linear one (float32, or uint16 light, :data:`LIGHT16_SCALE`): each value's byte is
        the one whose interval of linear light (:attr:`thresholds`) holds it, the nearest encoded byte, exactly
        (not through a rounded table)."""
        lin = np.ascontiguousarray(lin)
        if out is None:
            out = np.empty(lin.shape, np.uint8)
        if lin.dtype == np.uint16:
            _lookup16(lin.reshape(-1), self.table16, out.reshape(-1))
            return out
        lin = np.ascontiguousarray(lin, np.float32)
        _encode8(lin.reshape(-1), self.thresholds, self.table, out.reshape(-1))
        return out

    def linear_of8(self, img8: np.ndarray) -> np.ndarray:
        """float32 linear light of an encoded uint8 frame (the table of its 256 bytes; the inverse of
        :meth:`encode8` at every byte's own value)."""
        lut = (self._to_lin(np.arange(256) / 255.0) * 2.0 ** -self.exposure_stops).astype(np.float32)
        return lut[np.asarray(img8, np.uint8)]


def _read_response_table(path: str) -> np.ndarray:
    from . import WhugenError
    try:
        t = np.loadtxt(path, delimiter=",", ndmin=2, comments="#")
    except (OSError, ValueError) as e:
        raise WhugenError(f"{path}: not a response table (CSV rows of linear,encoded): {e}") from None
    if t.shape[1] != 2 or len(t) < 2 or not np.isfinite(t).all():
        raise WhugenError(f"{path}: a response table needs two finite columns (linear,encoded) and 2 rows or more")
    if not (np.all(np.diff(t[:, 0]) > 0) and np.all(np.diff(t[:, 1]) > 0)):
        raise WhugenError(f"{path}: a response table must rise in both columns")
    if not (t[0] == 0).all() or not (t[-1] == 1).all():
        raise WhugenError(f"{path}: a response table must run from 0,0 to 1,1")
    return t


#: the coarse table's slots over linear 0-1 (each holds the byte of its slot's start)
_COARSE = 4096


def _coarse_table(thr: np.ndarray) -> np.ndarray:
    """Per slot [k / _COARSE, (k + 1) / _COARSE) of linear light, the byte at its start: a value's byte is
    then that one or a few above (walked up through the thresholds)."""
    starts = (np.arange(_COARSE, dtype=np.float64) / _COARSE).astype(np.float32)
    return np.searchsorted(thr, starts, side="right").astype(np.uint8)


import numba as _nb  # noqa: E402 - after the pure-numpy part, which needs no compiler


@_nb.njit(parallel=True, cache=True)
def _encode8(lin, thr, table, out):
    n = lin.shape[0]
    nblk = (n + 65535) // 65536
    for b in _nb.prange(nblk):
        for i in range(b * 65536, min(n, (b + 1) * 65536)):
            x = lin[i]
            if not x > 0.0:           # (NaN too: no light)
                c = 0
            else:
                s = np.int64(x * _COARSE) if x < 1.0 else _COARSE - 1
                c = np.int64(table[s])
                while c < 255 and x >= thr[c]:
                    c += 1
            out[i] = c


@_nb.njit(parallel=True, cache=True)
def _lookup16(q, table, out):
    n = q.shape[0]
    nblk = (n + 65535) // 65536
    for b in _nb.prange(nblk):
        for i in range(b * 65536, min(n, (b + 1) * 65536)):
            out[i] = table[q[i]]
