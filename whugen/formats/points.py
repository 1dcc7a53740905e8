"""Point folders (what `whugen sample` writes and the point renderer reads), one file set per scene tile.

``POINTS/points.json`` describes the folder; ``POINTS/tiles/<tx>_<ty>.*`` hold the points of one scene tile
in local metres (the scene's frame), in one of these formats:

* ``npy`` (default, fastest): ``.xyz.npy`` float32, ``.rgb.npy`` uint8, ``.nrm.npy`` the surface normal as int8
  x 127;
* ``las``: LAS 1.2 point format 2 in CRS coordinates (the scene's origin added back, 1 mm scale), through
  laspy; no normals;
* ``ply`` / ``pcd``: through Open3D, float64 positions in local metres with float normals and colours, for
  viewers and point-cloud tools.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import WhugenError
from .atomic import atomic_write_bytes

POINT_FORMATS = ("npy", "las", "ply", "pcd")


def write_tile(folder: Path, name: str, xyz, rgb, nrm, fmt: str, scene=None):
    import io
    if fmt == "las":
        import laspy
        hdr = laspy.LasHeader(point_format=2, version="1.2")
        origin = np.array((scene.meta.get("origin") if scene is not None else None) or [0.0, 0.0, 0.0])
        world = xyz + origin
        hdr.offsets = origin
        hdr.scales = np.array([0.001, 0.001, 0.001])
        las = laspy.LasData(hdr)
        las.x, las.y, las.z = world[:, 0], world[:, 1], world[:, 2]
        las.red, las.green, las.blue = (rgb[:, c].astype(np.uint16) * 257 for c in range(3))
        buf = io.BytesIO()
        las.write(buf)
        atomic_write_bytes(folder / f"{name}.las", buf.getvalue())
        return
    if fmt in ("ply", "pcd"):
        write_point_cloud(folder / f"{name}.{fmt}", xyz, rgb, nrm)
        return
    for suffix, arr in (("xyz", xyz.astype(np.float32)), ("rgb", np.ascontiguousarray(rgb, np.uint8)),
                        ("nrm", np.ascontiguousarray(nrm, np.int8))):
        buf = io.BytesIO()
        np.save(buf, arr, allow_pickle=False)
        atomic_write_bytes(folder / f"{name}.{suffix}.npy", buf.getvalue())


def write_point_cloud(path, xyz, rgb, nrm=None) -> Path:
    """A PLY or PCD (by ``path``'s suffix) through Open3D: float64 positions, colours from uint8 RGB, normals
    (float, or int8 x 127) when given; written atomically (Open3D writes a temporary, renamed into place)."""
    import os
    from .atomic import temp_name
    path = Path(path)
    fmt = path.suffix.lstrip(".")
    o3d = require_open3d(fmt)
    pc = o3d.geometry.PointCloud()
    pc.points = o3d.utility.Vector3dVector(np.asarray(xyz, np.float64))
    pc.colors = o3d.utility.Vector3dVector(np.asarray(rgb, np.float64) / 255.0)
    if nrm is not None:
        n = np.asarray(nrm, np.float64)
        if nrm.dtype == np.int8:
            n = n / 127.0
        pc.normals = o3d.utility.Vector3dVector(n)
    tmp = temp_name(path) + path.suffix          # Open3D picks its writer by the suffix
    if not o3d.io.write_point_cloud(tmp, pc, write_ascii=False, compressed=False):
        raise WhugenError(f"{path}: Open3D could not write the point cloud")
    with open(tmp, "rb") as f:
        data = f.read()
    os.unlink(tmp)
    return atomic_write_bytes(path, data)


def require_open3d(what: str = "ply", purpose: str | None = None):
    """Open3D, or a one-line error naming ``purpose`` (default: ``--format WHAT``) and the extra."""
    from .. import require_extra
    return require_extra("open3d", purpose or f"--format {what}", "pointclouds", "and apt-get install libusb-1.0-0")


def tile_file(name: str, fmt: str) -> str:
    return f"{name}.{'xyz.npy' if fmt == 'npy' else fmt}"


class PointCloud:
    """A sampled scene on disk, read one tile at a time."""

    def __init__(self, folder):
        self.folder = Path(folder)
        f = self.folder / "points.json"
        if not f.is_file():
            raise WhugenError(f"{self.folder}: not a whugen point folder (no points.json)")
        try:
            self.info = json.loads(f.read_text())
            self.spacing_m = float(self.info["spacing_m"])
        except (OSError, ValueError, KeyError, TypeError) as e:
            raise WhugenError(f"{f}: not a readable point folder description ({e})") from None

    def fingerprint(self) -> str:
        import hashlib
        return hashlib.sha256((self.folder / "points.json").read_bytes()).hexdigest()

    def tiles(self, xy_bounds=None):
        """Yield (xyz float32, rgb uint8, normals int8 or None) of the tiles meeting ``xy_bounds`` (x0, y0, x1, y1)."""
        for t in self.info["tiles"]:
            b = t["bounds"]
            if b is None:
                continue
            if xy_bounds is not None and (b[3] < xy_bounds[0] or b[0] > xy_bounds[2] or b[4] < xy_bounds[1]
                                          or b[1] > xy_bounds[3]):
                continue
            yield self.read_tile(t)

    def read_tile(self, t):
        name = t["name"]
        if self.info.get("format") == "las":
            import laspy
            las = laspy.read(self.folder / "tiles" / f"{name}.las")
            origin = np.array(self.info.get("origin") or [0.0, 0.0, 0.0])
            xyz = np.column_stack([las.x - origin[0], las.y - origin[1], las.z - origin[2]]).astype(np.float32)
            rgb = np.column_stack([las.red >> 8, las.green >> 8, las.blue >> 8]).astype(np.uint8)
            return xyz, rgb, None
        fmt = self.info.get("format")
        if fmt in ("ply", "pcd"):
            o3d = require_open3d(fmt)
            pc = o3d.io.read_point_cloud(str(self.folder / "tiles" / f"{name}.{fmt}"))
            if not pc.has_points():
                raise WhugenError(f"{self.folder / 'tiles' / name}.{fmt}: no points (unreadable?)")
            xyz = np.asarray(pc.points).astype(np.float32)
            rgb = np.clip(np.round(np.asarray(pc.colors) * 255.0), 0, 255).astype(np.uint8)
            nrm = np.clip(np.round(np.asarray(pc.normals) * 127.0), -127, 127).astype(np.int8) if pc.has_normals() else None
            return xyz, rgb, nrm
        base = self.folder / "tiles" / name
        try:
            return (np.load(f"{base}.xyz.npy"), np.load(f"{base}.rgb.npy"), np.load(f"{base}.nrm.npy"))
        except (OSError, ValueError) as e:
            raise WhugenError(f"{self.folder / 'tiles' / name}: cannot read point tile: {e}") from None


