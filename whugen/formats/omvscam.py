"""The WHU-OMVS camera file: a 4 x 4 Twc and a full 3 x 3 K (fx and fy), read token by token.

``words = open(f).read().split()``, as the public readers (Ada-MVS ``tr_read_obliquewhu_cam``, Deep3D_Aerial)
take it:

=========== ======================================================================================
words[0:2]  ``extrinsic Twc``: two header words (never numbers)
words[2:18] the camera-to-world matrix Twc row by row, XrightYup (Rwc's columns are the camera axes in
            the world, then the projection centre; last row 0 0 0 1)
words[18:27] K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] in pixels, applied after the XrightYup ->
            XrightYdown flip (so +fx, +fy), principal point relative to this image (crop)
words[27:30] DEPTH_MIN DEPTH_MAX DEPTH_INTERVAL, metres
words[30:]  **(ours)** the image's name, width, height, and its window's left and top pixel in the frame it
            was cut from (0 0 for a whole frame): the readers stop before them
=========== ======================================================================================
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..camera import Camera
from .atomic import atomic_write_text
from .camfile import _num


@dataclass
class OmvsCam:
    camera: Camera
    depth_min_m: float
    depth_max_m: float
    depth_interval_m: float
    xoff_px: int = 0
    yoff_px: int = 0


def format_omvs_camfile(oc: OmvsCam) -> str:
    cam = oc.camera
    for v in (oc.depth_min_m, oc.depth_max_m, oc.depth_interval_m):
        if not math.isfinite(v):
            raise WhugenError(f"camera {cam.name}: a depth range value is not finite ({v})")
    T = cam.Twc
    K = cam.K_opencv
    lines = ["extrinsic Twc"]
    lines += [" ".join(_num(T[i, j]) for j in range(4)) for i in range(3)]
    lines += ["0 0 0 1", ""]            # no word between Twc and K: the readers count positions
    lines += [" ".join(_num(K[i, j]) for j in range(3)) for i in range(3)]
    lines += ["", f"{_num(oc.depth_min_m)} {_num(oc.depth_max_m)} {_num(oc.depth_interval_m)}",
              f"{cam.name or 'image'} {int(cam.width)} {int(cam.height)} {int(oc.xoff_px)} {int(oc.yoff_px)}"]
    return "\n".join(lines) + "\n"


def write_omvs_camfile(path, oc: OmvsCam) -> Path:
    return atomic_write_text(path, format_omvs_camfile(oc))


def parse_omvs_camfile(text: str, source: str = "<camera file>") -> OmvsCam:
    w = text.split()
    if len(w) < 30:
        raise WhugenError(f"{source}: an OMVS camera file has at least 30 words, found {len(w)}")
    for i in (0, 1):
        try:
            float(w[i])
            raise WhugenError(f"{source}: word {i} is a number ({w[i]}); the readers skip two header words")
        except ValueError:
            pass
    try:
        T = np.array([float(x) for x in w[2:18]]).reshape(4, 4)
        K = np.array([float(x) for x in w[18:27]]).reshape(3, 3)
        dmin, dmax, dint = (float(x) for x in w[27:30])
    except ValueError as e:
        raise WhugenError(f"{source}: not a number where Twc, K or the depth range stand ({e})") from None
    if not (np.isfinite(T).all() and np.isfinite(K).all() and all(map(math.isfinite, (dmin, dmax, dint)))):
        raise WhugenError(f"{source}: NaN or infinite values")
    if not np.allclose(T[3], [0, 0, 0, 1]) or K[0, 1] != 0 or K[1, 0] != 0 or not np.allclose(K[2], [0, 0, 1]):
        raise WhugenError(f"{source}: Twc's last row must be 0 0 0 1 and K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]")
    name, width, height, xoff, yoff = "", 0, 0, 0, 0
    if len(w) >= 35:
        name = w[30]
        try:
            width, height, xoff, yoff = (int(x) for x in w[31:35])
        except ValueError:
            raise WhugenError(f"{source}: the size and window after the depth range are not integers") from None
    try:
        cam = Camera(T[:3, :3], T[:3, 3], K[0, 0], K[0, 2], K[1, 2], width or 1, height or 1, name, fy_px=K[1, 1])
    except ValueError as e:
        raise WhugenError(f"{source}: {e}") from None
    return OmvsCam(cam, dmin, dmax, dint, xoff, yoff)


def read_omvs_camfile(path) -> OmvsCam:
    path = Path(path)
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        raise WhugenError(f"{path}: cannot read camera file ({e})") from None
    return parse_omvs_camfile(text, str(path))
