"""Reading a full-size set (what `whugen render` wrote): names, cameras, images, depths, regions."""
from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..formats.camfile import CamFile, read_camfile
from ..formats.images import read_depth_png, read_rgb_png

NAME_RE = re.compile(r"^(\d{3})_(\d+)$")


def split_name(name: str) -> tuple[int, int]:
    m = NAME_RE.match(name)
    if not m:
        raise WhugenError(f"image name {name!r} is not SSS_N")
    return int(m.group(1)), int(m.group(2))


@dataclass
class FullSet:
    root: Path
    names: list[str]
    info: dict = field(default_factory=dict)

    @classmethod
    def open(cls, root) -> "FullSet":
        root = Path(root)
        if not (root / "Cams").is_dir() or not (root / "Images").is_dir() or not (root / "Depths").is_dir():
            raise WhugenError(f"{root}: not a full-size set (needs Images/, Depths/ and Cams/)")
        names = sorted((p.stem for p in (root / "Cams").glob("*.txt")), key=split_name)
        if not names:
            raise WhugenError(f"{root}: no camera files in Cams/")
        info = {}
        if (root / "render.json").is_file():
            info = json.loads((root / "render.json").read_text())
        return cls(root, names, info)

    def camfile(self, name) -> CamFile:
        return self._camfiles[name]

    @cached_property
    def _camfiles(self) -> dict[str, CamFile]:
        return {n: read_camfile(self.root / "Cams" / f"{n}.txt") for n in self.names}

    def camera(self, name):
        return self.camfile(name).camera

    def image(self, name) -> np.ndarray:
        return read_rgb_png(self.root / "Images" / f"{name}.png")

    def depth(self, name) -> np.ndarray:
        return read_depth_png(self.root / "Depths" / f"{name}.png")

    @property
    def regions(self) -> list[dict]:
        return self.info.get("scene_meta", {}).get("regions", [])

    def by_strip(self) -> dict[int, dict[int, str]]:
        out: dict[int, dict[int, str]] = {}
        for n in self.names:
            s, i = split_name(n)
            out.setdefault(s, {})[i] = n
        return out

    def region_of(self, name, ground_z_m: float) -> dict | None:
        """The region holding the nadir ground point of image ``name`` (its principal ray at ground height)."""
        cam = self.camera(name)
        X = cam.backproject(np.array([cam.x0_px]), np.array([cam.y0_px]),
                            np.array([cam.C_world[2] - ground_z_m]))[0]
        for r in self.regions:
            x0, y0, x1, y1 = r["bounds_xy"]
            if x0 <= X[0] <= x1 and y0 <= X[1] <= y1:
                return r
        return None
