"""The Scene: a georeferenced, recentred, textured triangle mesh, and its on-disk store.

Geometry is in the scene's local frame (metres, X east, Y north, Z up), recentred on ``origin`` (float64,
in the CRS), so every coordinate is small enough for float32. Texturing is a material atlas:

* ``uvs`` are per-vertex, in *repeat units* of the face's material: the texture wraps, so a façade 40 m
  long with a 12 m material has u running from 0 to 3.33.
* ``materials[k] = (x, y, w, h, noise_pct, wrap)``: the material's rectangle in ``atlas`` (pixels), the
  amplitude (percent) of the world-space brightness noise that breaks up repeats (0 for real textures),
  and 1 to repeat the texture or 0 to clamp it at its border. uv = (0, 0) is the rectangle's top-left
  corner, u to the right and v downwards, as in the image.
* ``face_tint`` multiplies the texture per face (value / 128, so 128 = unchanged).

Store layout (byte-identical for the same content: plain .npy files, sorted JSON, PNG):
``SCENE/scene.json``, ``SCENE/mesh/{vertices,faces,uvs,face_material,face_tint,materials}.npy``,
``SCENE/atlas.png``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..formats.atomic import atomic_write_bytes, atomic_write_text
from ..formats.images import read_rgb_png, write_rgb_png

ARRAYS = ("vertices", "faces", "uvs", "face_material", "face_tint", "materials")
DTYPES = {"vertices": np.float32, "faces": np.int32, "uvs": np.float32, "face_material": np.int32,
          "face_tint": np.uint8, "materials": np.int32}


@dataclass
class Scene:
    vertices: np.ndarray            # (N, 3) float32, local metres
    faces: np.ndarray               # (M, 3) int32
    uvs: np.ndarray                 # (N, 2) float32, material repeat units
    face_material: np.ndarray       # (M,) int32
    face_tint: np.ndarray           # (M, 3) uint8, 128 = 1.0
    atlas: np.ndarray               # (H, W, 3) uint8 RGB
    materials: np.ndarray           # (K, 6) int32: x, y, w, h, noise_pct, wrap
    meta: dict = field(default_factory=dict)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        for nm in ARRAYS:
            setattr(self, nm, np.ascontiguousarray(getattr(self, nm), dtype=DTYPES[nm]))
        self.atlas = np.ascontiguousarray(self.atlas, dtype=np.uint8)
        if self.faces.size and (self.faces.min() < 0 or self.faces.max() >= len(self.vertices)):
            raise WhugenError("scene faces index vertices that do not exist")
        if self.face_material.size and self.face_material.max() >= len(self.materials):
            raise WhugenError("scene faces name materials that do not exist")

    @property
    def n_faces(self) -> int:
        return int(len(self.faces))

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) [min, max] of the vertices, local metres."""
        if "bounds" not in self._cache:
            v = self.vertices
            self._cache["bounds"] = np.array([v.min(axis=0), v.max(axis=0)], dtype=np.float64)
        return self._cache["bounds"]

    @property
    def bounds_xy(self) -> tuple[float, float, float, float]:
        b = self.bounds
        return (float(b[0, 0]), float(b[0, 1]), float(b[1, 0]), float(b[1, 1]))

    @property
    def ground_z_m(self) -> float:
        """The ground height flying heights are measured from (metadata, else the 10th height percentile)."""
        if self.meta.get("ground_z_m") is not None:
            return float(self.meta["ground_z_m"])
        return float(np.percentile(self.vertices[:, 2], 10))

    @property
    def origin(self) -> np.ndarray:
        return np.array(self.meta.get("origin", [0.0, 0.0, 0.0]), dtype=np.float64)

    def height_map(self, cell_m: float = 2.0):
        """A DSM of the scene (highest surface per cell centre, NaN where empty) and its extent.

        Returns (heights (rows, cols) north-up, (xmin, xmax, ymin, ymax)) for matplotlib's imshow.
        """
        from ..render.raycast import RayCaster

        x0, y0, x1, y1 = self.bounds_xy
        nx = max(1, int(np.ceil((x1 - x0) / cell_m)))
        ny = max(1, int(np.ceil((y1 - y0) / cell_m)))
        xs = x0 + (np.arange(nx) + 0.5) * cell_m
        ys = y1 - (np.arange(ny) + 0.5) * cell_m
        gx, gy = np.meshgrid(xs, ys)
        top = self.bounds[1, 2] + 10.0
        org = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, top)])
        dirs = np.tile([0.0, 0.0, -1.0], (gx.size, 1))
        t, _ = RayCaster(self).cast(org, dirs)
        h = np.where(np.isfinite(t), top - t, np.nan).reshape(ny, nx)
        return h, (x0, x0 + nx * cell_m, y1 - ny * cell_m, y1)

    # ------------------------------------------------------------------ store
    def save(self, folder) -> Path:
        folder = Path(folder)
        (folder / "mesh").mkdir(parents=True, exist_ok=True)
        import io
        for nm in ARRAYS:
            buf = io.BytesIO()
            np.save(buf, getattr(self, nm), allow_pickle=False)
            atomic_write_bytes(folder / "mesh" / f"{nm}.npy", buf.getvalue())
        write_rgb_png(folder / "atlas.png", self.atlas)
        meta = dict(self.meta)
        meta["whugen_scene"] = 1
        meta["n_vertices"] = int(len(self.vertices))
        meta["n_faces"] = self.n_faces
        meta["bounds_local_m"] = self.bounds.tolist()
        # written last: a scene folder without scene.json is incomplete
        atomic_write_text(folder / "scene.json", json.dumps(meta, indent=1, sort_keys=True) + "\n")
        return folder

    @classmethod
    def load(cls, folder) -> "Scene":
        folder = Path(folder)
        mfile = folder / "scene.json"
        if not mfile.is_file():
            raise WhugenError(f"{folder}: not a whugen scene (no scene.json)")
        try:
            meta = json.loads(mfile.read_text())
        except (OSError, json.JSONDecodeError) as e:
            raise WhugenError(f"{mfile}: cannot read scene metadata: {e}") from None
        arrays = {}
        for nm in ARRAYS:
            p = folder / "mesh" / f"{nm}.npy"
            try:
                arrays[nm] = np.load(p, allow_pickle=False)
            except (OSError, ValueError, EOFError) as e:
                raise WhugenError(f"{p}: cannot read scene array: {e}") from None
        for k in ("whugen_scene", "n_vertices", "n_faces", "bounds_local_m"):
            meta.pop(k, None)
        return cls(atlas=read_rgb_png(folder / "atlas.png"), meta=meta, **arrays)


def merge_scenes(parts: list[Scene], meta: dict | None = None) -> Scene:
    """Concatenate scenes that share one atlas and material table (the first part's)."""
    offs = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    return Scene(
        vertices=np.concatenate([p.vertices for p in parts]),
        faces=np.concatenate([p.faces + o for p, o in zip(parts, offs)]),
        uvs=np.concatenate([p.uvs for p in parts]),
        face_material=np.concatenate([p.face_material for p in parts]),
        face_tint=np.concatenate([p.face_tint for p in parts]),
        atlas=parts[0].atlas, materials=parts[0].materials,
        meta=dict(parts[0].meta if meta is None else meta))


def single_texture_scene(vertices, faces, uvs, texture, meta=None, face_tint=None) -> Scene:
    """A scene with one material that is the whole (non-repeating) texture; uvs in [0, 1] image units.

    ``uvs`` follow the image convention used throughout: u to the right, v downwards from the top row.
    """
    texture = np.asarray(texture, dtype=np.uint8)
    h, w = texture.shape[:2]
    faces = np.asarray(faces)
    tint = np.full((len(faces), 3), 128, np.uint8) if face_tint is None else face_tint
    return Scene(vertices, faces, uvs, np.zeros(len(faces), np.int32), tint, texture,
                 np.array([[0, 0, w, h, 0, 0]], np.int32), dict(meta or {}))
