"""The Scene: a georeferenced, recentred, textured triangle mesh, and its on-disk store.

Geometry is in the scene's local frame (metres, X east, Y north, Z up), recentred on ``origin`` (float64,
in the CRS), so every coordinate is small enough for float32. Texturing is a material atlas:

* ``uvs`` are per-vertex, in *repeat units* of the face's material: the texture wraps, so a façade 40 m
  long with a 12 m material has u running from 0 to 3.33.
* ``materials[k] = (x, y, w, h, noise_pct, wrap)``: the material's rectangle in ``atlas`` (pixels), the
  amplitude (percent) of the world-space brightness noise that breaks up repeats (0 for real textures),
  and 1 to repeat the texture or 0 to clamp it at its border (2: clamped, and one continuous chart: a
  store piece's cut of a repeating texture, which the area filter does not split by its faces). uv = (0, 0) is the rectangle's top-left
  corner, u to the right and v downwards, as in the image.
* ``face_tint`` multiplies the texture per face (value / 128, so 128 = unchanged).
* ``vertex_shade`` (optional, float32 per vertex, None = 1 everywhere) multiplies it per vertex,
  interpolated across each face (an imported glTF's vertex colours over a texture: their brightness per
  vertex, their hue in the face tint); it multiplies the materials' brightness noise.

Store layout (byte-identical for the same content: plain .npy files, sorted JSON, PNG):
``SCENE/scene.json``, ``SCENE/mesh/{vertices,faces,uvs,face_material,face_tint,materials}.npy``,
``SCENE/atlas.png``.
"""
from __future__ import annotations

import json
import threading
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..buffers import release_freed_memory
from ..formats.atomic import atomic_write_bytes, atomic_write_text
from ..formats.images import read_rgb_png, write_grey8_png, write_rgb_png
from .atlas import pack_images

ARRAYS = ("vertices", "faces", "uvs", "face_material", "face_tint", "materials")
#: per-face labels (scene/labels.py); a store without them reads as class unknown, instance 0
LABEL_ARRAYS = ("face_class", "face_instance")
#: optional per-vertex arrays (a store without them reads as None: 1 everywhere)
VERTEX_ARRAYS = ("vertex_shade",)
#: every array a store piece may hold
STORE_ARRAYS = ARRAYS + LABEL_ARRAYS + VERTEX_ARRAYS
DTYPES = {"vertices": np.float32, "faces": np.int32, "uvs": np.float32, "face_material": np.int32,
          "face_tint": np.uint8, "materials": np.int32, "face_class": np.uint8, "face_instance": np.uint32,
          "vertex_shade": np.float32}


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
    face_class: np.ndarray | None = None        # (M,) uint8 class id (scene/labels.py); None: all unknown
    face_instance: np.ndarray | None = None     # (M,) uint32 instance id, 0 = none
    label_atlas: np.ndarray | None = None       # (H, W) uint8 class of each atlas texel, 0 = the face's class
    vertex_shade: np.ndarray | None = None      # (N,) float32 brightness per vertex; None = 1

    def __post_init__(self):
        for nm in ARRAYS:
            setattr(self, nm, np.ascontiguousarray(getattr(self, nm), dtype=DTYPES[nm]))
        m = len(self.faces)
        for nm in LABEL_ARRAYS:
            a = getattr(self, nm)
            setattr(self, nm, np.zeros(m, DTYPES[nm]) if a is None else np.ascontiguousarray(a, dtype=DTYPES[nm]))
            if len(getattr(self, nm)) != m:
                raise WhugenError(f"scene {nm} has {len(getattr(self, nm))} entries for {m} faces")
        self.atlas = np.ascontiguousarray(self.atlas, dtype=np.uint8)
        if self.vertex_shade is not None:
            self.vertex_shade = np.ascontiguousarray(self.vertex_shade, dtype=np.float32).reshape(-1)
            if len(self.vertex_shade) != len(self.vertices):
                raise WhugenError(f"scene vertex_shade has {len(self.vertex_shade)} entries for {len(self.vertices)} "
                                  "vertices")
        if self.label_atlas is not None:
            self.label_atlas = np.ascontiguousarray(self.label_atlas, dtype=np.uint8)
            if self.label_atlas.shape != self.atlas.shape[:2]:
                raise WhugenError(f"the label atlas is {self.label_atlas.shape}, the atlas {self.atlas.shape[:2]}")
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
        return xy_of_bounds(self.bounds)

    @property
    def area_xy(self) -> tuple[float, float, float, float]:
        """The area a flight plans over by default (:func:`flight_area_xy`)."""
        return flight_area_xy(self.meta, self.bounds)

    @property
    def ground_z_m(self) -> float:
        """The ground height flying heights are measured from (metadata, else the 10th height percentile)."""
        if self.meta.get("ground_z_m") is not None:
            return float(self.meta["ground_z_m"])
        return float(np.percentile(self.vertices[:, 2], 10))

    @property
    def origin(self) -> np.ndarray:
        return np.array(self.meta.get("origin", [0.0, 0.0, 0.0]), dtype=np.float64)

    # ------------------------------------------------------------------ store
    def save(self, folder, tile_m: float | None = None) -> Path:
        """Write the store; with ``tile_m`` the faces go to square XY tiles (by centroid) that a renderer
        loads one camera footprint at a time (see :class:`TiledScene`)."""
        folder = Path(folder)
        if tile_m is not None:
            w = TiledStoreWriter(folder, self.atlas, self.materials, tuple(self.bounds[0, :2]), tile_m, self.label_atlas)
            w.add(self)
            w.close(self.meta)
            return folder
        meta = dict(self.meta)
        meta.update(whugen_scene=1, n_vertices=int(len(self.vertices)), n_faces=self.n_faces,
                    bounds_local_m=self.bounds.tolist())
        _write_arrays(folder / "mesh", store_arrays(self))
        write_rgb_png(folder / "atlas.png", self.atlas)
        if self.label_atlas is not None:
            write_grey8_png(folder / "labels.png", self.label_atlas)
        # written last: a scene folder without scene.json is incomplete
        atomic_write_text(folder / "scene.json", json.dumps(meta, indent=1, sort_keys=True) + "\n")
        return folder

    @classmethod
    def load(cls, folder) -> "Scene":
        """The whole scene (all tiles of a tiled store, merged)."""
        folder = Path(folder)
        meta = read_scene_meta(folder)
        if "tiles" in meta:
            sc = TiledScene(folder).load_all()
        else:
            arrays = _read_arrays(folder / "mesh", ARRAYS)
            arrays.update(_read_arrays(folder / "mesh", LABEL_ARRAYS + VERTEX_ARRAYS, optional=True))
            sc = cls(atlas=read_rgb_png(folder / "atlas.png"), meta=_public_meta(meta),
                     label_atlas=read_label_atlas(folder), **arrays)
        sc._cache["fingerprint"] = store_fingerprint(folder)
        return sc

    def fingerprint(self) -> str:
        """A digest of the scene, so an output folder can tell whether it was made from this scene: the store's
        (:func:`store_fingerprint`) for a scene loaded from a folder, else one of its arrays and metadata."""
        fp = self._cache.get("fingerprint")
        if fp is None:
            import hashlib
            h = hashlib.sha256()
            for nm in ARRAYS + LABEL_ARRAYS + tuple(n for n in VERTEX_ARRAYS if getattr(self, n) is not None):
                a = getattr(self, nm)
                h.update(f"{nm}{a.dtype.str}{a.shape}".encode())
                h.update(memoryview(np.ascontiguousarray(a)).cast("B"))
            h.update(memoryview(self.atlas).cast("B"))
            if self.label_atlas is not None:
                h.update(memoryview(self.label_atlas).cast("B"))
            h.update(json.dumps(self.meta, sort_keys=True, default=str).encode())
            fp = self._cache["fingerprint"] = h.hexdigest()
        return fp


def store_fingerprint(folder) -> str:
    """A digest of a scene store on disk that costs no geometry reading: scene.json's bytes and the name and
    size of every file of the store (a rebuilt or edited scene changes one or the other)."""
    import hashlib
    import os
    folder = Path(folder)
    h = hashlib.sha256()
    try:
        h.update((folder / "scene.json").read_bytes())
        for dirpath, dirnames, filenames in os.walk(folder):
            dirnames.sort()
            for fn in sorted(filenames):
                if fn.endswith((".npy", ".png", ".json")) and not fn.startswith("."):
                    p = Path(dirpath) / fn
                    h.update(f"{p.relative_to(folder).as_posix()}:{p.stat().st_size}\n".encode())
    except OSError as e:
        raise WhugenError(f"{folder}: cannot read the scene store: {e.strerror or e}") from None
    return h.hexdigest()


def read_label_atlas(folder: Path):
    p = Path(folder) / "labels.png"
    if not p.exists():
        return None
    from ..formats.images import read_grey8_png
    return read_grey8_png(p)


def flight_area_xy(meta: dict, bounds) -> tuple[float, float, float, float]:
    """The area a flight over a scene covers unless told otherwise (xmin, ymin, xmax, ymax, local metres):
    the built-in town's layout, its size centred on the origin, whatever its trees or walls reach beyond
    it, so that both looks of one seed plan the same cameras; for any other scene its bounds."""
    cfg = meta.get("synth_config") if meta.get("generator") == "whugen.scene.synth" else None
    if isinstance(cfg, dict) and cfg.get("size_x_m") and cfg.get("size_y_m"):
        sx, sy = float(cfg["size_x_m"]), float(cfg["size_y_m"])
        return (-sx / 2, -sy / 2, sx / 2, sy / 2)
    return xy_of_bounds(bounds)


def xy_of_bounds(b) -> tuple[float, float, float, float]:
    """(xmin, ymin, xmax, ymax) of (2, 3) [min, max] bounds."""
    return (float(b[0, 0]), float(b[0, 1]), float(b[1, 0]), float(b[1, 1]))


STORE_KEYS = ("whugen_scene", "n_vertices", "n_faces", "bounds_local_m", "tiles", "tile_m")


def _public_meta(meta: dict) -> dict:
    return {k: v for k, v in meta.items() if k not in STORE_KEYS}


def read_scene_meta(folder: Path) -> dict:
    mfile = Path(folder) / "scene.json"
    if not mfile.is_file():
        raise WhugenError(f"{folder}: not a whugen scene (no scene.json)")
    try:
        return json.loads(mfile.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise WhugenError(f"{mfile}: cannot read scene metadata: {e}") from None


def store_arrays(scene: Scene, skip=()) -> dict:
    """The arrays of a scene a store holds (its optional per-vertex ones only where it has them)."""
    return {nm: getattr(scene, nm) for nm in STORE_ARRAYS if nm not in skip and getattr(scene, nm) is not None}


def _write_arrays(folder: Path, arrays: dict):
    import io
    folder.mkdir(parents=True, exist_ok=True)
    for nm, a in arrays.items():
        buf = io.BytesIO()
        np.save(buf, a, allow_pickle=False)
        atomic_write_bytes(folder / f"{nm}.npy", buf.getvalue())


def _read_arrays(folder: Path, names, optional: bool = False) -> dict:
    out = {}
    for nm in names:
        p = folder / f"{nm}.npy"
        if optional and not p.exists():
            continue
        try:
            out[nm] = np.load(p, allow_pickle=False)
        except (OSError, ValueError, EOFError) as e:
            raise WhugenError(f"{p}: cannot read scene array: {e}") from None
    return out


def face_cells(scene: Scene, tile_m: float, anchor_xy) -> tuple[np.ndarray, np.ndarray]:
    """(tx, ty): the square XY cell of ``tile_m`` (counted from ``anchor_xy``) of every face's centroid."""
    v = scene.vertices
    f = scene.faces
    cen = (v[f[:, 0], :2].astype(np.float64) + v[f[:, 1], :2] + v[f[:, 2], :2]) / 3.0
    return (np.floor((cen[:, 0] - anchor_xy[0]) / tile_m).astype(np.int64),
            np.floor((cen[:, 1] - anchor_xy[1]) / tile_m).astype(np.int64))


def cell_groups(tx: np.ndarray, ty: np.ndarray):
    """(tx, ty, face indices in the scene's order) of every cell that holds faces, rows of cells (ty) first."""
    order = np.lexsort((np.arange(len(tx)), tx, ty))
    kx, ky = tx[order], ty[order]
    starts = np.flatnonzero(np.r_[True, (kx[1:] != kx[:-1]) | (ky[1:] != ky[:-1])])
    ends = np.r_[starts[1:], len(order)]
    for s0, s1 in zip(starts, ends):
        yield int(kx[s0]), int(ky[s0]), np.sort(order[s0:s1])


def split_tiles(scene: Scene, tile_m: float, anchor_xy=None):
    """(name, sub-scene) per square XY tile of ``tile_m`` counted from ``anchor_xy`` (default: the scene's
    lower corner), faces assigned by centroid, in name order."""
    v = scene.vertices
    f = scene.faces
    if len(f) == 0:
        return
    tx, ty = face_cells(scene, tile_m, scene.bounds[0, :2] if anchor_xy is None else anchor_xy)
    for i, j, faces_idx in cell_groups(tx, ty):       # the scene's face order inside a tile
        used, inv = np.unique(f[faces_idx].ravel(), return_inverse=True)
        part = Scene(v[used], inv.reshape(-1, 3), scene.uvs[used], scene.face_material[faces_idx],
                     scene.face_tint[faces_idx], scene.atlas, scene.materials, {},
                     face_class=scene.face_class[faces_idx], face_instance=scene.face_instance[faces_idx],
                     label_atlas=scene.label_atlas,
                     vertex_shade=None if scene.vertex_shade is None else scene.vertex_shade[used])
        yield f"{i:03d}_{j:03d}", part


class TiledStoreWriter:
    """Writes a tiled store piece by piece (e.g. one region of a town at a time); scene.json comes last."""

    def __init__(self, folder, atlas, materials, anchor_xy, tile_m: float, label_atlas=None):
        if not tile_m > 0:
            raise WhugenError(f"scene tile size must be > 0 m, got {tile_m}")
        self.folder = Path(folder)
        self.anchor = tuple(float(a) for a in anchor_xy)
        self.tile_m = float(tile_m)
        self.tiles = []
        self.n_faces = self.n_vertices = 0
        self.lo = np.full(3, np.inf)
        self.hi = np.full(3, -np.inf)
        _write_arrays(self.folder / "mesh", {"materials": np.asarray(materials, np.int32)})
        write_rgb_png(self.folder / "atlas.png", atlas)
        if label_atlas is not None:
            write_grey8_png(self.folder / "labels.png", label_atlas)

    def add(self, scene: Scene, suffix: str = ""):
        for name, part in split_tiles(scene, self.tile_m, self.anchor):
            pname = f"{name}-{suffix}" if suffix else name
            _write_arrays(self.folder / "tiles" / pname, store_arrays(part, skip=("materials",)))
            b = part.bounds
            self.tiles.append({"name": pname, "n_faces": part.n_faces, "bounds_local_m": b.tolist()})
            self.n_faces += part.n_faces
            self.n_vertices += int(len(part.vertices))
            self.lo = np.minimum(self.lo, b[0])
            self.hi = np.maximum(self.hi, b[1])

    def close(self, meta: dict) -> dict:
        info = dict(meta)
        info.update(whugen_scene=1, n_vertices=self.n_vertices, n_faces=self.n_faces,
                    bounds_local_m=[self.lo.tolist(), self.hi.tolist()], tile_m=self.tile_m,
                    tiles=sorted(self.tiles, key=lambda t: t["name"]))
        atomic_write_text(self.folder / "scene.json", json.dumps(info, indent=1, sort_keys=True) + "\n")
        return info


class TiledScene:
    """A tiled scene store, read one camera footprint at a time: memory follows what a camera sees.

    Offers what planning needs without loading geometry (bounds, ground height, metadata) and
    ``for_camera(camera)``: the merged Scene of the tiles whose bounds meet the camera's view of the scene's
    height range. Loaded tiles are kept in a cache bounded by ``cache_faces`` and, for pieces with atlases
    of their own, ``cache_texels``.

    A tile entry with ``offset_world`` (imported stores) holds float32 vertices relative to that CRS point
    (float64) and its own ``atlas.png`` and ``materials.npy``: its vertices are moved to the scene's origin
    (in float64, then float32) as it is read.
    """

    def __init__(self, folder, cache_faces: int = 12_000_000, cache_texels: int = 400_000_000):
        self.folder = Path(folder)
        raw = read_scene_meta(self.folder)
        if "tiles" not in raw:
            raise WhugenError(f"{self.folder}: not a tiled scene store")
        self.tiles = raw["tiles"]
        self.tile_m = raw.get("tile_m")
        self.meta = _public_meta(raw)
        if raw.get("import_grid") == "world" and raw.get("ground_z_frame") != "local" and \
                raw.get("ground_z_m") is not None:      # imported before ground heights were local: CRS heights
            self.meta["ground_z_m"] = float(raw["ground_z_m"]) - float(raw.get("origin", [0, 0, 0])[2])
            self.meta["ground_z_frame"] = "local"
        self.bounds = np.array(raw["bounds_local_m"], np.float64)
        self.n_faces = int(raw["n_faces"])
        # a store of imported pieces has no shared atlas: every piece carries its own
        shared = (self.folder / "atlas.png").exists()
        self.atlas = read_rgb_png(self.folder / "atlas.png") if shared else None
        self.label_atlas = read_label_atlas(self.folder) if shared else None
        self.materials = _read_arrays(self.folder / "mesh", ["materials"])["materials"] if shared else None
        self.cache_faces = cache_faces
        self.cache_texels = cache_texels
        self._fingerprint = None
        self._tiles: dict[str, Scene] = {}
        self._lru: list[str] = []
        # the cache is shared by the threads of a worker (a Dask worker with --nthreads 2 renders two
        # cameras at once): reading pieces and handing the texels to a camera's atlas take turns
        self._lock = threading.RLock()

    @property
    def bounds_xy(self):
        return xy_of_bounds(self.bounds)

    @property
    def area_xy(self) -> tuple[float, float, float, float]:
        """The area a flight plans over by default (:func:`flight_area_xy`)."""
        return flight_area_xy(self.meta, self.bounds)

    def fingerprint(self) -> str:
        if self._fingerprint is None:
            self._fingerprint = store_fingerprint(self.folder)
        return self._fingerprint

    @property
    def ground_z_m(self) -> float:
        if self.meta.get("ground_z_m") is not None:
            return float(self.meta["ground_z_m"])
        return float(self.bounds[0, 2])

    def tile_scene(self, t) -> Scene:
        """The Scene of one tile piece (an entry of ``tiles``), through the bounded cache."""
        sc = self._tile(t)
        if not sc.atlas.flags.c_contiguous:         # a window of the last camera's atlas (for_camera)
            sc = replace(sc)                         # its own contiguous copy, as the piece was read
        return sc

    def _tile(self, t) -> Scene:
        with self._lock:
            return self._tile_locked(t)

    def _tile_locked(self, t, read: dict | None = None) -> Scene:
        name = t["name"]
        if name not in self._tiles:
            self._tiles[name] = read.pop(name) if read and name in read else self._read_tile(t)
            while len(self._lru) > 0 and (
                    sum(s.n_faces for s in self._tiles.values()) > self.cache_faces
                    or sum(s.atlas.size // 3 for n, s in self._tiles.items() if s.atlas is not self.atlas)
                    > self.cache_texels):
                self._tiles.pop(self._lru.pop(0), None)
        if name in self._lru:
            self._lru.remove(name)
        self._lru.append(name)
        return self._tiles[name]

    def _read_tile(self, t) -> Scene:
        folder = self.folder / "tiles" / t["name"]
        own = "offset_world" in t
        arr = _read_arrays(folder, [nm for nm in ARRAYS if own or nm != "materials"])
        arr.update(_read_arrays(folder, LABEL_ARRAYS + VERTEX_ARRAYS, optional=True))
        if own:
            shift = np.asarray(t["offset_world"], np.float64) - self.origin
            arr["vertices"] = (arr["vertices"].astype(np.float64) + shift).astype(np.float32)
            return Scene(atlas=read_rgb_png(folder / "atlas.png"), meta={}, label_atlas=read_label_atlas(folder),
                         **arr)
        return Scene(atlas=self.atlas, materials=self.materials, meta={}, label_atlas=self.label_atlas, **arr)

    @property
    def origin(self) -> np.ndarray:
        return np.array(self.meta.get("origin", [0.0, 0.0, 0.0]), dtype=np.float64)

    def tiles_for(self, camera, margin_m: float = 0.0) -> list[dict]:
        zs = (self.bounds[0, 2], self.bounds[1, 2])
        fp = np.concatenate([camera.footprint(z) for z in zs])
        x0, y0 = fp.min(0) - margin_m
        x1, y1 = fp.max(0) + margin_m
        out = []
        for t in self.tiles:
            b = t["bounds_local_m"]
            if b[1][0] >= x0 and b[0][0] <= x1 and b[1][1] >= y0 and b[0][1] <= y1:
                out.append(t)
        return out

    def for_area(self, area_xy) -> Scene:
        """The merged Scene of the tiles whose bounds meet ``area_xy`` (xmin, ymin, xmax, ymax, local metres)."""
        x0, y0, x1, y1 = area_xy
        picked = [t for t in self.tiles if t["bounds_local_m"][1][0] >= x0 and t["bounds_local_m"][0][0] <= x1
                  and t["bounds_local_m"][1][1] >= y0 and t["bounds_local_m"][0][1] <= y1]
        if not picked:
            return empty_scene(self.atlas, self.materials, dict(self.meta), self.label_atlas)
        return merge_scenes([self._tile(t) for t in picked], dict(self.meta))

    def for_camera(self, camera, margin_m: float = 1.0) -> Scene:
        """The merged Scene of the tiles the camera can see. In a store whose pieces have atlases of their
        own, the pieces kept for the next camera hold windows of this camera's merged atlas rather than
        arrays of their own (each texel is held once), and pieces this camera does not see leave the cache:
        the next camera copies its shared pieces' texels from here and reads only the new ones."""
        picked = self.tiles_for(camera, margin_m)
        if not picked:
            return empty_scene(self.atlas, self.materials, dict(self.meta), self.label_atlas)
        with self._lock:
            return self._for_picked(picked)

    def _read_missing(self, picked) -> dict:
        """{name: Scene} of the picked pieces the cache lacks, read on one thread a core (their PNGs decode
        and their arrays load outside the GIL): a freshly opened store's first camera reads dozens."""
        need = [t for t in picked if t["name"] not in self._tiles]
        if len(need) < 2:
            return {}
        from concurrent.futures import ThreadPoolExecutor
        from ..formats.png import default_threads
        with ThreadPoolExecutor(min(default_threads(), len(need))) as ex:
            return {t["name"]: sc for t, sc in zip(need, ex.map(self._read_tile, need))}

    def _for_picked(self, picked) -> Scene:
        read = self._read_missing(picked)
        parts = [self._tile_locked(t, read) for t in picked]
        sc, place = _merged(parts, dict(self.meta), stack=self.atlas is None)
        if place is not None:
            sc._cache["pyramid_parts"] = parts     # texture pyramids: each piece's, made once, kept with it
            for p, (x, y, _, _) in zip(parts, place):
                h, w = p.atlas.shape[:2]
                p.atlas = sc.atlas[y:y + h, x:x + w]
                if p.label_atlas is not None:
                    p.label_atlas = sc.label_atlas[y:y + h, x:x + w]
            seen = {t["name"] for t in picked}
            for name in [n for n in self._tiles if n not in seen and self._tiles[n].atlas is not self.atlas]:
                del self._tiles[name]
                self._lru.remove(name)
            release_freed_memory()
        return sc

    def load_all(self) -> Scene:
        return merge_scenes([self._tile(t) for t in self.tiles], dict(self.meta))


def open_scene(folder):
    """A Scene, or a TiledScene for a tiled store (geometry loaded per camera)."""
    meta = read_scene_meta(Path(folder))
    return TiledScene(folder) if "tiles" in meta else Scene.load(folder)


def merge_scenes(parts: list[Scene], meta: dict | None = None) -> Scene:
    """Concatenate scenes. Parts that share one atlas and material table keep it; parts with atlases of their
    own (imported store pieces) get one atlas of theirs packed side by side, their materials moved with
    them."""
    return _merged(parts, meta)[0]


def _merged(parts: list[Scene], meta: dict | None, stack: bool = False):
    """:func:`merge_scenes`, and where each part's atlas went in the merged one ([(x, y, w, h)] per part), or
    None when the parts share one atlas (``stack``: pack them into a new one even so)."""
    offs = np.cumsum([0] + [len(p.vertices) for p in parts[:-1]])
    shared = not stack and all(p.atlas is parts[0].atlas and p.materials is parts[0].materials for p in parts)
    place = None
    if shared:
        atlas, materials, label_atlas = parts[0].atlas, parts[0].materials, parts[0].label_atlas
        face_material = np.concatenate([p.face_material for p in parts])
    else:
        atlas, materials, label_atlas, face_material, place = _stack_atlases(parts)
    return Scene(
        vertices=np.concatenate([p.vertices for p in parts]),
        faces=np.concatenate([p.faces + o for p, o in zip(parts, offs)]),
        uvs=np.concatenate([p.uvs for p in parts]),
        face_material=face_material,
        face_tint=np.concatenate([p.face_tint for p in parts]),
        atlas=atlas, materials=materials,
        meta=dict(parts[0].meta if meta is None else meta),
        face_class=np.concatenate([p.face_class for p in parts]),
        face_instance=np.concatenate([p.face_instance for p in parts]),
        label_atlas=label_atlas,
        vertex_shade=None if all(p.vertex_shade is None for p in parts) else np.concatenate(
            [np.ones(len(p.vertices), np.float32) if p.vertex_shade is None else p.vertex_shade for p in parts])), place


def _stack_atlases(parts: list[Scene]):
    """(atlas, materials, label atlas or None, face materials, placements) of parts whose atlases are
    shelf-packed into one (taller first, about square), each part's materials moved with its atlas."""
    atlas, rects = pack_images([p.atlas for p in parts])
    labelled = any(p.label_atlas is not None for p in parts)
    label_atlas = np.zeros(atlas.shape[:2], np.uint8) if labelled else None
    mats, fms = [], []
    nm = 0
    for p, (x, y, w, h) in zip(parts, rects):
        if labelled and p.label_atlas is not None:
            label_atlas[y:y + h, x:x + w] = p.label_atlas
        m = p.materials.copy()
        m[:, 0] += x
        m[:, 1] += y
        mats.append(m)
        fms.append(p.face_material + nm)
        nm += len(m)
    return atlas, np.concatenate(mats), label_atlas, np.concatenate(fms), rects


def empty_scene(atlas=None, materials=None, meta=None, label_atlas=None) -> Scene:
    """A scene without faces (what a camera over no tile sees)."""
    if atlas is None:
        atlas, materials, label_atlas = np.full((4, 4, 3), 180, np.uint8), np.array([[0, 0, 4, 4, 0, 0]], np.int32), None
    return Scene(np.zeros((0, 3)), np.zeros((0, 3), np.int32), np.zeros((0, 2)), np.zeros(0, np.int32),
                 np.zeros((0, 3), np.uint8), atlas, materials, dict(meta or {}), label_atlas=label_atlas)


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
