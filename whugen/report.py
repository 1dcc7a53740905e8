"""Pictures of what was written: a contact sheet of frames (RGB beside colour-mapped depth)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from .formats.atomic import atomic_write_bytes
from .formats.images import encode_rgb_png, read_depth_png, read_rgb_png


def colour_depth(depth_m: np.ndarray, lo: float | None = None, hi: float | None = None) -> np.ndarray:
    """Turbo colour map of a depth map (near = red, far = blue); invalid (0) pixels are black. RGB uint8."""
    valid = depth_m > 0
    if not valid.any():
        return np.zeros(depth_m.shape + (3,), np.uint8)
    lo = float(np.percentile(depth_m[valid], 1)) if lo is None else lo
    hi = float(np.percentile(depth_m[valid], 99)) if hi is None else hi
    t = np.clip((hi - depth_m) / max(hi - lo, 1e-6), 0, 1)
    bgr = cv2.applyColorMap((t * 255).astype(np.uint8), cv2.COLORMAP_TURBO)
    rgb = bgr[:, :, ::-1].copy()
    rgb[~valid] = 0
    return rgb


def label(img, text, scale: float = 0.7):
    """White text with a dark outline at the image's top-left corner (in place; returns the image)."""
    org = (int(round(11 * scale)), int(round(34 * scale)))
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 4 if scale >= 0.6 else 3, cv2.LINE_AA)
    cv2.putText(img, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (255, 255, 255), 1, cv2.LINE_AA)
    return img


def contact_sheet(fullsize_dir, names, out_png, thumb_px: int = 448, rows=None) -> Path:
    """One row per frame: the RGB image and its colour-mapped depth, side by side (``rows``: name -> row
    made before, by :func:`contact_row`, for frames no longer there)."""
    rows = [rows[nm] if rows and nm in rows else contact_row(fullsize_dir, nm, thumb_px) for nm in names]
    width = max(r.shape[1] for r in rows)
    rows = [np.pad(r, ((0, 6), (0, width - r.shape[1]), (0, 0)), constant_values=255) for r in rows]
    sheet = np.concatenate(rows, axis=0)
    return atomic_write_bytes(out_png, encode_rgb_png(sheet, str(out_png)))


def contact_row(fullsize_dir, nm, thumb_px: int = 448) -> np.ndarray:
    """A contact sheet's row of frame ``nm``: its RGB image and colour-mapped depth, side by side."""
    root = Path(fullsize_dir)
    rgb = read_rgb_png(root / "Images" / f"{nm}.png")
    if (root / "Depths" / f"{nm}.exr").is_file():      # a rig's frame: float depth
        from .formats.exr import read_exr
        dep = read_exr(root / "Depths" / f"{nm}.exr")
    else:
        dep = read_depth_png(root / "Depths" / f"{nm}.png")
    s = thumb_px / max(rgb.shape[:2])
    size = (max(1, round(rgb.shape[1] * s)), max(1, round(rgb.shape[0] * s)))
    a = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
    valid = dep > 0
    lo, hi = (float(dep[valid].min()), float(dep[valid].max())) if valid.any() else (0.0, 1.0)
    b = cv2.resize(colour_depth(dep), size, interpolation=cv2.INTER_NEAREST)
    label(a, f"{nm} RGB")
    label(b, f"{nm} depth {lo:.1f}-{hi:.1f} m")
    gap = np.full((size[1], 6, 3), 255, np.uint8)
    return np.concatenate([a, gap, b], axis=1)
