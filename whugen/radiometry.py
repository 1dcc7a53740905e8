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
