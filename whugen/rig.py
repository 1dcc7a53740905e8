"""Camera rigs: several cameras sharing one projection centre, each with its own rotation, size, focal
lengths and principal point.

A rig is flown like the single nadir camera (strips along world X, exposures at the forward base); every
exposure takes one frame per rig camera, named ``<exposure>-<camera id>`` (``002_3-1``). The body frame is
the world frame (heading +X, the strip direction), so a camera's rotation is fixed over the flight.

``oblique5`` (the WHU-OMVS rig): camera 3 looks straight down (exactly the nadir camera of a plain flight);
1 looks forward (+X), 5 backward (-X), 2 right (-Y), 4 left (+Y), each tilted ``tilt_deg`` (40) from the
nadir. An oblique camera's image "up" points to the far side of its view (its top rows see farthest), its
rows stay horizontal. Every camera defaults to the flight's image size and focal length (so the nadir camera
has the flight's GSD and the obliques a coarser one at their far side).

A recipe (or ``--rig-config FILE``) gives a rig as a block::

    rig:
      name: oblique5
      tilt_deg: 40            # every oblique camera
      width_px: 5376          # every camera (overrides the flight's image size) ...
      cameras:                # ... and per camera
        1: {f_px: 7000, fy_px: 7010, height_px: 4000}

Keys: ``name``, ``tilt_deg``, ``width_px``, ``height_px``, ``f_px``, ``fy_px``, ``x0_px``, ``y0_px`` and
``cameras`` (id -> any of those but ``name``). Unknown keys and rig names are refused in one line.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np

from . import WhugenError

#: the rigs whugen knows, by name: camera id -> (look direction, tilted?)
RIGS = {
    "oblique5": {1: "forward", 2: "right", 3: "nadir", 4: "left", 5: "backward"},
}
#: horizontal unit vectors (world) of each look direction; the nadir camera's image up is north
HEADINGS = {"forward": (1.0, 0.0), "backward": (-1.0, 0.0), "right": (0.0, -1.0), "left": (0.0, 1.0),
            "nadir": (0.0, 1.0)}
CAMERA_KEYS = ("tilt_deg", "width_px", "height_px", "f_px", "fy_px", "x0_px", "y0_px")
RIG_KEYS = ("name", "cameras") + CAMERA_KEYS


@dataclass(frozen=True)
class RigCamera:
    """One camera of a rig; None fields take the flight's values (image size, focal length, image centre)."""

    id: int
    look: str
    tilt_deg: float
    width_px: int | None = None
    height_px: int | None = None
    f_px: float | None = None
    fy_px: float | None = None
    x0_px: float | None = None
    y0_px: float | None = None

    @property
    def Rwc(self) -> np.ndarray:
        """Camera-to-world rotation: the view direction tilted ``tilt_deg`` from the nadir towards the look
        direction; image up towards the far side, image rows horizontal (nadir: the identity)."""
        t = math.radians(self.tilt_deg)
        hx, hy = HEADINGS[self.look]
        h = np.array([hx, hy, 0.0])
        up = np.array([0.0, 0.0, 1.0])
        y_cam = math.cos(t) * h + math.sin(t) * up
        z_cam = -math.sin(t) * h + math.cos(t) * up        # the camera looks along -z
        x_cam = np.cross(y_cam, z_cam)
        return np.column_stack([x_cam, y_cam, z_cam])


@dataclass(frozen=True)
class Rig:
    name: str
    cameras: tuple[RigCamera, ...]

    def camera(self, cid: int) -> RigCamera:
        for c in self.cameras:
            if c.id == cid:
                return c
        raise WhugenError(f"rig {self.name!r} has no camera {cid}")

    def to_dict(self) -> dict:
        return {"name": self.name, "cameras": {c.id: {k: v for k, v in asdict(c).items() if k != "id"}
                                               for c in self.cameras}}


def _number(where, key, v, integer=False):
    ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if integer:
        ok = ok and float(v).is_integer() and 0 < v <= 32768
    elif key != "tilt_deg" and key not in ("x0_px", "y0_px"):
        ok = ok and v > 0
    if key == "tilt_deg":
        ok = ok and 0 <= v < 90
    if not ok:
        what = "an integer in [1, 32768]" if integer else ("a number of degrees in [0, 90)" if key == "tilt_deg"
                                                           else "a positive number" if key not in ("x0_px", "y0_px")
                                                           else "a number")
        raise WhugenError(f"{where}: {key} must be {what}, got {v!r}")
    return int(v) if integer else float(v)


def parse_rig(spec, where: str = "rig") -> Rig | None:
    """A Rig from a name ("oblique5"), a rig block (dict, see the module docstring), a Rig, or None (no rig:
    the plain nadir flight)."""
    if spec is None or spec == "" or spec == "nadir":
        return None
    if isinstance(spec, Rig):
        return spec
    if isinstance(spec, str):
        spec = {"name": spec}
    if not isinstance(spec, dict):
        raise WhugenError(f"{where}: a rig is a name ({', '.join(RIGS)}) or a block of keys, got {spec!r}")
    bad = [k for k in spec if k not in RIG_KEYS]
    if bad:
        raise WhugenError(f"{where}: unknown key {bad[0]!r} (keys: {', '.join(RIG_KEYS)})")
    name = spec.get("name", "oblique5")
    if name not in RIGS:
        raise WhugenError(f"{where}: unknown rig {name!r} (known: {', '.join(RIGS)})")
    common = {}
    for k in CAMERA_KEYS:
        if k in spec and spec[k] is not None:
            common[k] = _number(where, k, spec[k], k in ("width_px", "height_px"))
    per = spec.get("cameras") or {}
    if not isinstance(per, dict):
        raise WhugenError(f"{where}: cameras must map camera ids to blocks of keys, got {per!r}")
    per_n = {}
    for cid, block in per.items():
        try:
            cid_i = int(cid)
        except (TypeError, ValueError):
            raise WhugenError(f"{where}: camera id {cid!r} is not a number") from None
        if cid_i not in RIGS[name]:
            raise WhugenError(f"{where}: rig {name!r} has no camera {cid_i} (cameras {', '.join(map(str, RIGS[name]))})")
        if not isinstance(block, dict):
            raise WhugenError(f"{where}: camera {cid_i} must be a block of keys, got {block!r}")
        bad = [k for k in block if k not in CAMERA_KEYS]
        if bad:
            raise WhugenError(f"{where}: camera {cid_i}: unknown key {bad[0]!r} (keys: {', '.join(CAMERA_KEYS)})")
        per_n[cid_i] = {k: _number(f"{where}: camera {cid_i}", k, v, k in ("width_px", "height_px"))
                        for k, v in block.items() if v is not None}
    cams = []
    for cid, look in RIGS[name].items():
        kw = dict(common)
        kw.update(per_n.get(cid, {}))
        tilt = kw.pop("tilt_deg", 40.0)
        if look == "nadir" and "tilt_deg" not in per_n.get(cid, {}):
            tilt = 0.0
        cams.append(RigCamera(cid, look, float(tilt), **kw))
    return Rig(name, tuple(cams))


def frame_name(exposure: str, cid: int) -> str:
    return f"{exposure}-{cid}"


def split_frame_name(name: str) -> tuple[str, int]:
    """(exposure, camera id) of a rig frame name ``<exposure>-<id>``."""
    stem, _, cid = name.rpartition("-")
    if not stem or not cid.isdigit():
        raise WhugenError(f"frame name {name!r} is not <exposure>-<camera id>")
    return stem, int(cid)
