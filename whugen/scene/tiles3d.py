"""OGC 3D Tiles 1.0 and 1.1 (Cesium; what ContextCapture / iTwin Capture, DJI Terra, Pix4D, RealityCapture
and Metashape export) read for ``whugen scene import tileset.json``.

* The tree: ``tileset.json`` (``asset.version`` 1.x), tile ``transform`` s (4 x 4, column-major) composed from
  the root down, ``refine`` REPLACE or ADD (inherited), content as ``content.uri`` (1.0's ``url`` too) or 1.1's
  ``contents``, external tilesets (content that is itself a ``.json`` tileset) followed with the transform
  of the tile that names them (their root stands for that tile's content, at its level). The level: the leaves by default; ``lod`` N levels below the root; or
  ``max_error``: the coarsest tiles whose ``geometricError`` is at most that (so a user can match the GSD).
  Below a REPLACE tile only its children's content is kept; an ADD tile keeps its own beside its children's.
* Implicit tiling (1.1 ``implicitTiling``): quadtrees and octrees, binary or JSON subtrees, availability as
  bitstreams (Morton order) or constants, child subtrees, URI templates; volumes and errors halved a level.
* The content: ``b3dm`` (its feature table's ``RTC_CENTER`` and the binary glTF inside), ``glb`` and ``gltf``
  (with buffers and images in files or data URIs); node matrices and TRS; ``CESIUM_RTC``;
  ``KHR_draco_mesh_compression`` (DracoPy); ``EXT_``/``KHR_meshopt_compression`` (meshopt);
  ``KHR_mesh_quantization``; ``KHR_texture_transform``; ``KHR_texture_basisu`` (KTX2, alktx2);
  ``EXT_mesh_gpu_instancing``; sparse accessors; ``COLOR_0``. A content requiring any other extension is
  refused. glTF is y-up: its positions go to the tile's z-up frame by (x, y, z) -> (x, -z, y), as the 3D
  Tiles spec states, then the RTC centre is added and the tile's transform applied. glTF's colour factors
  and vertex colours are linear light (:func:`scene_of` encodes them; images are sRGB).
* The frame: tilesets are in ECEF (EPSG:4978) metres; vertices go, in float64, to the CRS the user names or
  else to the UTM zone of the tileset's centre (easting, northing, ellipsoidal height). A tileset whose
  coordinates are not ECEF needs ``--crs``: they are then taken as that system's metres, z up.
* A :class:`Region` prunes the walk to the tiles whose bounding volumes meet it.
* What cannot be rendered (point clouds, i3dm instanced models, composite tiles, primitives that are not
  triangles) fails that content with one line naming it; the import names it and goes on.
"""
from __future__ import annotations

import base64
import json
import math
import re
import struct
from pathlib import Path
from typing import NamedTuple
from urllib.parse import unquote

import numpy as np

from .. import WhugenError
from ..formats.glb import gltf_json_head
from ..formats.glb import MESHOPT_EXTENSIONS as _MESHOPT
from ..formats.glb import read_glb

#: glTF's y-up frame to the tile's z-up frame (3D Tiles 1.0, "glTF transforms")
Y_UP_TO_Z_UP = np.array([[1, 0, 0, 0], [0, 0, -1, 0], [0, 1, 0, 0], [0, 0, 0, 1]], np.float64)
#: content kinds that hold no triangle mesh whugen can render
UNRENDERABLE = {b"pnts": "a point cloud (pnts)", b"i3dm": "instanced models (i3dm)",
                b"cmpt": "a composite tile (cmpt)", b"vctr": "vector data (vctr)", b"geom": "geometry data (geom)"}
#: a point this far from the Earth's centre is on (or near) its surface: the tileset is in ECEF
ECEF_RADIUS_M = (6.2e6, 6.5e6)
_COMPONENTS = {5120: np.int8, 5121: np.uint8, 5122: np.int16, 5123: np.uint16, 5125: np.uint32, 5126: np.float32}
_SIZES = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT4": 16}


class Unrenderable(WhugenError):
    """Content that holds nothing whugen can render (named in the import's list of skipped tiles)."""


# ------------------------------------------------------------------------------------------- the tree
def _read_json(path: Path, what: str):
    from ..formats.atomic import read_text
    text = read_text(path, what)
    try:
        return json.loads(text)
    except ValueError as e:
        raise WhugenError(f"{path}: not a {what} (not JSON: {str(e)[:80]})") from None


def _finite_numbers(v, n: int) -> bool:
    return (isinstance(v, list) and len(v) == n and
            all(isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v))


def _matrix(tile: dict, where) -> np.ndarray:
    t = tile.get("transform")
    if t is None:
        return np.eye(4)
    if not _finite_numbers(t, 16):
        raise WhugenError(f"{where}: a tile's transform must be a 4 x 4 of 16 finite numbers, got {str(t)[:60]}")
    return np.array(t, np.float64).reshape(4, 4).T          # stored column by column


def _content_uris(tile: dict, where) -> list[str]:
    items = []
    if tile.get("content") is not None:
        items.append(tile["content"])
    if tile.get("contents") is not None:
        if not isinstance(tile["contents"], list):
            raise WhugenError(f"{where}: a tile's contents must be a list")
        items += tile["contents"]
    uris = []
    for c in items:
        u = c.get("uri", c.get("url")) if isinstance(c, dict) else None
        if not isinstance(u, str) or not u:
            raise WhugenError(f"{where}: a tile's content has no uri")
        uris.append(u)
    return uris


def _open_tileset(path: Path) -> dict:
    doc = _read_json(path, "3D Tiles tileset")
    if not isinstance(doc, dict) or not isinstance(doc.get("asset"), dict) or not isinstance(doc.get("root"), dict):
        raise WhugenError(f"{path}: not a 3D Tiles tileset (it needs an asset and a root tile)")
    version = str(doc["asset"].get("version", ""))
    if not re.match(r"^1(\.\d+)?$", version):
        raise WhugenError(f"{path}: 3D Tiles version {version!r}; whugen reads 1.0 and 1.1")
    return doc


def _local_path(uri: str, base: Path, where) -> Path:
    """The file a content or tileset URI names: relative to the tileset naming it, or a ``file://`` URI; a
    remote one (http, https) is refused in one line, since whugen reads tilesets from disk."""
    from urllib.parse import urlparse
    from urllib.request import url2pathname
    u = urlparse(uri)
    scheme = u.scheme.lower()
    if scheme == "file":
        return Path(url2pathname(unquote(u.path)))
    if scheme in ("http", "https", "ftp"):
        raise WhugenError(f"{where}: content {uri} is remote; whugen reads tilesets from disk and fetches "
                          "nothing: download the tileset (its tileset.json and every file it names) and import "
                          "the local tileset.json")
    if len(scheme) > 1:         # a drive letter ("C:") is not a scheme
        raise WhugenError(f"{where}: content {uri}: the URI scheme {u.scheme!r} is not one whugen reads")
    return base / unquote(uri.split("?")[0].split("#")[0])


# ------------------------------------------------------------------------------------- implicit tiling
def _morton(x: int, y: int, z: int | None) -> int:
    """The Morton (Z-order) index of a tile's coordinates within its level: x's bits, then y's (then z's),
    interleaved from the lowest."""
    out, bit = 0, 0
    for i in range(32):
        out |= ((x >> i) & 1) << bit
        out |= ((y >> i) & 1) << (bit + 1)
        if z is None:
            bit += 2
        else:
            out |= ((z >> i) & 1) << (bit + 2)
            bit += 3
    return out


class _Availability:
    """One availability of a subtree (tiles, a content, child subtrees): a constant or a bitstream."""

    def __init__(self, spec, bits: bytes | None, where, what: str):
        self.constant, self.bits = None, bits
        if not isinstance(spec, dict):
            raise WhugenError(f"{where}: the subtree's {what} availability must be an object")
        if "constant" in spec:
            self.constant = bool(spec["constant"])
        elif bits is None:
            raise WhugenError(f"{where}: the subtree's {what} availability has neither a constant nor a bitstream")

    def __call__(self, i: int) -> bool:
        if self.constant is not None:
            return self.constant
        if i // 8 >= len(self.bits):
            return False
        return bool((self.bits[i // 8] >> (i % 8)) & 1)


class _Subtree:
    """A subtree file (binary ``subt`` or JSON): its tile, content and child subtree availabilities."""

    def __init__(self, path: Path, where):
        self.path = path
        try:
            data = path.read_bytes()
        except OSError as e:
            raise WhugenError(f"{where}: its subtree {path} cannot be read ({e.strerror or e})") from None
        binary = None
        if data[:4] == b"subt":
            if len(data) < 24:
                raise WhugenError(f"{path}: a subtree shorter than its 24-byte header")
            _m, version, nj, nb = struct.unpack_from("<4sIQQ", data)
            if version != 1:
                raise WhugenError(f"{path}: subtree version {version} (whugen reads version 1)")
            if 24 + nj + nb > len(data):
                raise WhugenError(f"{path}: the subtree's JSON and binary run past its end")
            text, binary = data[24:24 + nj], data[24 + nj:24 + nj + nb]
        else:
            text = data
        try:
            doc = json.loads(text.decode("utf-8").rstrip(" \x00"))
        except (ValueError, UnicodeDecodeError):
            raise WhugenError(f"{path}: not a subtree (neither a binary subtree nor JSON)") from None
        if not isinstance(doc, dict):
            raise WhugenError(f"{path}: not a subtree (its JSON is not an object)")
        self.doc, self.binary, self._buffers = doc, binary, {}

        def avail(spec, what):
            if not isinstance(spec, dict):
                raise WhugenError(f"{path}: the subtree has no {what} availability")
            bv = spec.get("bitstream", spec.get("bufferView"))
            return _Availability(spec, None if bv is None else self._view(int(bv)), path, what)
        self.tiles = avail(doc.get("tileAvailability"), "tile")
        content = doc.get("contentAvailability") or []
        if isinstance(content, dict):           # the 1.0 extension's single object
            content = [content]
        self.contents = [avail(c, "content") for c in content]
        self.children = avail(doc.get("childSubtreeAvailability"), "child subtree")

    def _view(self, i: int) -> bytes:
        try:
            v = self.doc["bufferViews"][i]
            b = int(v["buffer"])
            spec = self.doc["buffers"][b]
        except (KeyError, IndexError, TypeError, ValueError):
            raise WhugenError(f"{self.path}: the subtree names bufferView {i}, which it does not hold") from None
        if b not in self._buffers:
            if "uri" in spec:
                self._buffers[b] = _local_path(spec["uri"], self.path.parent, self.path).read_bytes()
            elif self.binary is None:
                raise WhugenError(f"{self.path}: buffer {b} has no uri and the subtree no binary body")
            else:
                self._buffers[b] = self.binary
        buf = self._buffers[b]
        off, n = int(v.get("byteOffset", 0)), int(v["byteLength"])
        if off + n > len(buf):
            raise WhugenError(f"{self.path}: bufferView {i} runs past the end of its buffer")
        return buf[off:off + n]


def _fill(template: str, level: int, x: int, y: int, z: int) -> str:
    return template.replace("{level}", str(level)).replace("{x}", str(x)).replace("{y}", str(y)).replace("{z}", str(z))


class _Implicit:
    """A tile with ``implicitTiling`` (3D Tiles 1.1): a quadtree or octree whose tiles, contents and bounding
    volumes follow from its subtrees' availability, its URI templates and its root's volume halved per level."""

    def __init__(self, tile: dict, base: Path, where):
        it = tile["implicitTiling"]
        self.where, self.base = where, base
        scheme = str(it.get("subdivisionScheme", "")).upper()
        if scheme not in ("QUADTREE", "OCTREE"):
            raise WhugenError(f"{where}: implicitTiling's subdivisionScheme must be QUADTREE or OCTREE, got "
                              f"{it.get('subdivisionScheme')!r}")
        self.octree = scheme == "OCTREE"
        try:
            self.sub_levels, self.levels = int(it["subtreeLevels"]), int(it["availableLevels"])
            self.sub_uri = str((it.get("subtrees") or {})["uri"])
        except (KeyError, TypeError, ValueError):
            raise WhugenError(f"{where}: implicitTiling needs subtreeLevels, availableLevels and subtrees.uri") from None
        if self.sub_levels < 1 or self.levels < 1:
            raise WhugenError(f"{where}: implicitTiling's subtreeLevels and availableLevels must be at least 1")
        self.templates = _content_uris(tile, where)
        self.bv = tile.get("boundingVolume") or {}
        self.ge = tile.get("geometricError")
        self._subtrees: dict[tuple, _Subtree] = {}

    def subtree(self, level, x, y, z) -> _Subtree:
        key = (level, x, y, z)
        if key not in self._subtrees:
            self._subtrees[key] = _Subtree(_local_path(_fill(self.sub_uri, *key), self.base, self.where), self.where)
        return self._subtrees[key]

    def _locate(self, level, x, y, z):
        """(the subtree holding a tile, the tile's bit index in it)."""
        root_level = (level // self.sub_levels) * self.sub_levels
        d = level - root_level
        sub = self.subtree(root_level, x >> d, y >> d, (z >> d) if self.octree else 0)
        lx, ly, lz = x - ((x >> d) << d), y - ((y >> d) << d), z - ((z >> d) << d)
        per = 8 if self.octree else 4
        return sub, (per ** d - 1) // (per - 1) + _morton(lx, ly, lz if self.octree else None)

    def available(self, level, x, y, z) -> bool:
        if level >= self.levels:
            return False
        if level % self.sub_levels == 0 and level > 0:     # a child subtree's root: its parent subtree says
            parent_root = level - self.sub_levels
            d = self.sub_levels
            psub = self.subtree(parent_root, x >> d, y >> d, (z >> d) if self.octree else 0)
            lx, ly, lz = x - ((x >> d) << d), y - ((y >> d) << d), z - ((z >> d) << d)
            if not psub.children(_morton(lx, ly, lz if self.octree else None)):
                return False
        sub, i = self._locate(level, x, y, z)
        return sub.tiles(i)

    def tile(self, level, x, y, z) -> dict:
        """The tile at (level, x, y, z) as an explicit tile: its volume, error, the contents available."""
        sub, i = self._locate(level, x, y, z)
        uris = [_fill(t, level, x, y, z) for k, t in enumerate(self.templates)
                if (sub.contents[k](i) if k < len(sub.contents) else False)]
        t = {"boundingVolume": self._volume(level, x, y, z), "_implicit": (self, level, x, y, z)}
        if isinstance(self.ge, (int, float)):
            t["geometricError"] = self.ge / 2 ** level
        if uris:
            t["contents"] = [{"uri": u} for u in uris]
        return t

    def children(self, level, x, y, z) -> list[dict]:
        out = []
        for dz in ((0, 1) if self.octree else (0,)):
            for dy in (0, 1):
                for dx in (0, 1):
                    c = (level + 1, 2 * x + dx, 2 * y + dy, 2 * z + dz)
                    if self.available(*c):
                        out.append(self.tile(*c))
        return out

    def _volume(self, level, x, y, z) -> dict:
        n = 2 ** level
        if _finite_numbers(self.bv.get("box"), 12):
            b = np.asarray(self.bv["box"], np.float64)
            c, axes = b[:3].copy(), b[3:].reshape(3, 3).copy()
            for k, idx in enumerate((x, y, z) if self.octree else (x, y)):
                c += axes[k] * (-1.0 + (2 * idx + 1) / n)
                axes[k] /= n
            return {"box": c.tolist() + axes.reshape(-1).tolist()}
        if _finite_numbers(self.bv.get("region"), 6):
            w, s, e, nn, lo, hi = self.bv["region"]
            dl, dp = (e - w) / n, (nn - s) / n
            r = [w + x * dl, s + y * dp, w + (x + 1) * dl, s + (y + 1) * dp, lo, hi]
            if self.octree:
                dh = (hi - lo) / n
                r[4], r[5] = lo + z * dh, lo + (z + 1) * dh
            return {"region": r}
        return dict(self.bv)


# ----------------------------------------------------------------------------------- region of interest
#: a bounding volume wider than this (metres) is walked into without a test: its corners cannot be taken to a
#: projected CRS faithfully (a root around the planet)
REGION_TEST_MAX_M = 200e3


class Region:
    """An XY box in the scene's CRS (``box_xy``: xmin, ymin, xmax, ymax metres) whose tiles an import takes: a
    tile whose bounding volume, taken to the CRS, misses it is not walked (nor its content, children,
    external tilesets or subtrees read). ``to_crs``: the tileset frame (ECEF) to the CRS (None: the tileset
    is in the CRS already); regions (lon, lat in radians) go to the CRS by ``lonlat_to_crs``."""

    def __init__(self, box_xy, to_crs=None, lonlat_to_crs=None):
        self.box = tuple(float(v) for v in box_xy)
        self.to_crs, self.lonlat_to_crs = to_crs, lonlat_to_crs
        self.pruned = 0

    def _xy(self, P) -> np.ndarray | None:
        if self.to_crs is None:
            return P[:, :2]
        x, y, _ = self.to_crs.transform(P[:, 0], P[:, 1], P[:, 2])
        return np.column_stack([x, y])

    def meets(self, bv, T) -> bool:
        if not isinstance(bv, dict):
            return True
        if _finite_numbers(bv.get("box"), 12):
            b = np.asarray(bv["box"], np.float64)
            c, A = b[:3], b[3:].reshape(3, 3)
            signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], np.float64)
            P = c + signs @ A
            P = P @ T[:3, :3].T + T[:3, 3]
        elif _finite_numbers(bv.get("sphere"), 4):
            c = T[:3, :3] @ np.asarray(bv["sphere"][:3], np.float64) + T[:3, 3]
            r = float(bv["sphere"][3]) * float(np.abs(np.linalg.svd(T[:3, :3], compute_uv=False)).max())
            signs = np.array([[i, j, k] for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], np.float64)
            P = c + r * signs
        elif _finite_numbers(bv.get("region"), 6) and self.lonlat_to_crs is not None:
            w, s_, e, n, lo, hi = bv["region"]
            if (e - w) * 6.4e6 > REGION_TEST_MAX_M or (n - s_) * 6.4e6 > REGION_TEST_MAX_M:
                return True
            lon = np.degrees(np.array([w, (w + e) / 2, e] * 3 * 2))
            lat = np.degrees(np.repeat([s_, (s_ + n) / 2, n], 3).tolist() * 2)
            h = np.repeat([lo, hi], 9)
            x, y, _ = self.lonlat_to_crs.transform(lon, lat, h)
            return self._overlaps(np.column_stack([x, y]))
        else:
            return True
        if np.ptp(P, axis=0).max() > REGION_TEST_MAX_M:
            return True
        return self._overlaps(self._xy(P))

    def _overlaps(self, xy) -> bool:
        if xy is None or not np.isfinite(xy).all():
            return True
        x0, y0, x1, y1 = self.box
        return bool(xy[:, 0].min() <= x1 and xy[:, 0].max() >= x0 and xy[:, 1].min() <= y1 and xy[:, 1].max() >= y0)


def select_contents(tileset, lod: int | None = None, max_error: float | None = None,
                    region: Region | None = None) -> list[dict]:
    """The contents to import, in tree order: {key, path, transform (16 numbers, row by row: the composed
    tile transforms)}. ``lod``: the level below the root (default: the leaves); ``max_error``: stop at the
    first tiles whose geometric error is at most this; ``region``: only the tiles whose bounding volume
    meets it (:class:`Region`; it counts those it cut off with everything below them). The tree is walked with a stack of its own, so a
    chain of external tilesets or of children as deep as a file system allows is read, not overflowed.
    Content that is named but missing is refused in one line naming the files (a scene silently missing a
    building is no ground truth)."""
    root = Path(tileset)
    out: list[dict] = []
    # the stack holds ("tile", tile, base, T, depth, refine, where, seen) and ("tileset", path, T, depth,
    # refine, seen), last in first out: pushed in reverse so the tree is read in order
    stack: list[tuple] = [("tileset", root, np.eye(4), 0, "REPLACE", frozenset({root.resolve()}))]
    while stack:
        item = stack.pop()
        if item[0] == "tileset":
            _, path, T, depth, refine, seen = item
            doc = _open_tileset(path)
            stack.append(("tile", doc["root"], path.parent, T, depth, refine, path, seen))
            continue
        _, tile, base, T, depth, refine, where, seen = item
        if not isinstance(tile, dict):
            raise WhugenError(f"{where}: a tile must be a JSON object")
        T = T @ _matrix(tile, where)
        if region is not None and not region.meets(tile.get("boundingVolume"), T):
            region.pruned += 1
            continue
        refine = str(tile.get("refine", refine)).upper()
        if refine not in ("ADD", "REPLACE"):
            raise WhugenError(f"{where}: refine must be ADD or REPLACE, got {tile.get('refine')!r}")
        imp = tile.get("_implicit")
        if imp is None and "implicitTiling" in tile:          # the root of an implicit tree stands for it
            root_imp = _Implicit(tile, base, where)
            if not root_imp.available(0, 0, 0, 0):
                continue
            tile = {**root_imp.tile(0, 0, 0, 0), "refine": refine}
            imp = tile["_implicit"]
        if imp is not None:
            kids = imp[0].children(*imp[1:])
        else:
            kids = tile.get("children") or []
        if not isinstance(kids, list):
            raise WhugenError(f"{where}: a tile's children must be a list")
        uris = _content_uris(tile, where)
        external = [u for u in uris if u.split("?")[0].split("#")[0].lower().endswith(".json")]
        own = [u for u in uris if u not in external]
        ge = tile.get("geometricError")
        finer = bool(kids) and (lod is None or depth < lod) and \
            (max_error is None or not (isinstance(ge, (int, float)) and ge <= max_error))
        if not finer or refine == "ADD":
            for u in own:
                out.append({"path": str(_local_path(u, base, where)), "transform": T.reshape(-1).tolist()})
        later = []
        for u in external:          # an external tileset's root stands for this tile's content, at its level
            p = _local_path(u, base, where).resolve()
            if p in seen:
                raise WhugenError(f"{where}: external tilesets name each other in a circle ({p})")
            later.append(("tileset", p, T, depth, refine, seen | {p}))
        if finer:
            later += [("tile", k, base, T, depth + 1, refine, where, seen) for k in kids]
        stack.extend(reversed(later))
    missing = [c["path"] for c in out if not Path(c["path"]).is_file()]
    if missing:
        raise WhugenError(f"{root}: {len(missing)} of its {len(out)} content files are missing: "
                          + ", ".join(missing[:3]) + (f" and {len(missing) - 3} more" if len(missing) > 3 else "")
                          + " (a scene without them would lack what they hold)")
    seen_keys: dict[str, int] = {}
    for c in out:
        rel = Path(c["path"]).resolve()
        try:
            rel = rel.relative_to(root.resolve().parent)
        except ValueError:
            pass
        key = re.sub(r"[^A-Za-z0-9_.+=-]", "_", str(rel))
        seen_keys[key] = seen_keys.get(key, 0) + 1
        c["key"] = key if seen_keys[key] == 1 else f"{key}.{seen_keys[key]}"
    return out


def tileset_centre(tileset) -> np.ndarray:
    """The root's bounding-volume centre in the tileset's frame (ECEF for a georeferenced tileset)."""
    path = Path(tileset)
    root = _open_tileset(path)["root"]
    T = _matrix(root, path)
    bv = root.get("boundingVolume") or {}
    if _finite_numbers(bv.get("region"), 6):
        w, s, e, n, lo, hi = bv["region"]
        from pyproj import Transformer
        x, y, z = Transformer.from_crs("EPSG:4979", "EPSG:4978", always_xy=True).transform(
            math.degrees((w + e) / 2), math.degrees((s + n) / 2), (lo + hi) / 2)
        return np.array([x, y, z])
    if _finite_numbers(bv.get("box"), 12):
        c = np.array(bv["box"][:3], np.float64)
    elif _finite_numbers(bv.get("sphere"), 4):
        c = np.array(bv["sphere"][:3], np.float64)
    else:
        raise WhugenError(f"{path}: the root tile has no boundingVolume (box, region or sphere)")
    return (T @ np.append(c, 1.0))[:3]


def is_ecef(point) -> bool:
    return ECEF_RADIUS_M[0] < float(np.linalg.norm(point)) < ECEF_RADIUS_M[1]


def utm_of(point_ecef) -> str:
    """The UTM zone (WGS 84) of an ECEF point: EPSG:326zz north, 327zz south."""
    from pyproj import Transformer
    lon, lat, _ = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(*map(float, point_ecef))
    zone = min(60, int((lon + 180.0) // 6.0) + 1)
    return f"EPSG:{32600 + zone if lat >= 0 else 32700 + zone}"


# ---------------------------------------------------------------------------------------- the content
def _b3dm(data: bytes, where) -> tuple[bytes, np.ndarray | None]:
    if len(data) < 28:
        raise WhugenError(f"{where}: a b3dm shorter than its 28-byte header")
    _magic, version, length, ftj, ftb, btj, btb = struct.unpack_from("<4s6I", data)
    if version != 1:
        raise WhugenError(f"{where}: b3dm version {version} (whugen reads version 1)")
    if length != len(data):
        raise WhugenError(f"{where}: the b3dm says it is {length} bytes long, the file has {len(data)}")
    if 28 + ftj + ftb + btj + btb > len(data):
        raise WhugenError(f"{where}: the b3dm's tables run past its end")
    rtc = None
    if ftj:
        try:
            ft = json.loads(data[28:28 + ftj].decode("utf-8").rstrip(" \x00"))
        except (ValueError, UnicodeDecodeError):
            raise WhugenError(f"{where}: the b3dm's feature table is not JSON") from None
        c = ft.get("RTC_CENTER") if isinstance(ft, dict) else None
        if isinstance(c, dict) and "byteOffset" in c:
            off = 28 + ftj + int(c["byteOffset"])
            c = list(struct.unpack_from("<3f", data, off))
        if c is not None:
            if not _finite_numbers(c, 3):
                raise WhugenError(f"{where}: RTC_CENTER must be three finite numbers, got {c!r}")
            rtc = np.array(c, np.float64)
    return data[28 + ftj + ftb + btj + btb:], rtc


def check_contents_required(paths) -> None:
    """Refuse, before anything is written, content that requires a glTF extension whugen does not read:
    one line naming the first such file, the extension and how many files need it."""
    bad: dict[str, list[str]] = {}
    for p in paths:
        doc = gltf_json_head(Path(p))
        if isinstance(doc, dict):
            try:
                check_required(doc, p)
            except WhugenError as e:
                bad.setdefault(str(e).split(": requires ", 1)[-1], []).append(str(p))
    if bad:
        what, files = next(iter(bad.items()))
        more = f" (and {len(files) - 1} more files)" if len(files) > 1 else ""
        raise WhugenError(f"{files[0]}{more}: requires {what}")


def _quaternion_matrix(q) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def _node_matrix(node: dict, where) -> np.ndarray:
    if "matrix" in node:
        if not _finite_numbers(node["matrix"], 16):
            raise WhugenError(f"{where}: a node's matrix must be 16 finite numbers")
        return np.array(node["matrix"], np.float64).reshape(4, 4).T
    M = np.eye(4)
    t, r, s = node.get("translation"), node.get("rotation"), node.get("scale")
    if r is not None:
        M[:3, :3] = _quaternion_matrix(r)
    if s is not None:
        M[:3, :3] = M[:3, :3] * np.asarray(s, np.float64)[None, :]
    if t is not None:
        M[:3, 3] = np.asarray(t, np.float64)
    return M


class Prim(NamedTuple):
    """One triangle primitive of a content: vertices (n, 3) float64, faces (m, 3), uv (n, 2), glTF's (v down,
    its texture transform applied) or None, the base colour texture (RGB uint8, sRGB) or None, the base
    colour factor (3,) and the vertex colours (n, 3) or None, both linear as glTF has them; the material's
    name."""
    V: np.ndarray
    F: np.ndarray
    uv: np.ndarray | None
    img: np.ndarray | None
    rgb: np.ndarray
    vcol: np.ndarray | None
    material: str = ""
    vclass: np.ndarray | None = None        # a whugen export's _CLASS per vertex (uint8), or None


#: extensions whugen reads (or may pass over: metadata that changes no surface); a content that requires
#: any other is refused
READ_EXTENSIONS = frozenset({
    "KHR_draco_mesh_compression", "KHR_mesh_quantization", "KHR_texture_transform", "KHR_texture_basisu",
    "EXT_texture_webp", "EXT_meshopt_compression", "KHR_meshopt_compression", "EXT_mesh_gpu_instancing",
    "CESIUM_RTC", "KHR_materials_unlit", "EXT_mesh_features", "EXT_structural_metadata",
    "EXT_instance_features"})


def check_required(doc: dict, where) -> None:
    """Refuse, in one line, a glTF that requires an extension whugen does not read."""
    req = doc.get("extensionsRequired") or []
    if not isinstance(req, list):
        raise WhugenError(f"{where}: extensionsRequired must be a list")
    missing = [str(e) for e in req if e not in READ_EXTENSIONS]
    if missing:
        raise WhugenError(f"{where}: requires the glTF extension{'s' if len(missing) > 1 else ''} "
                          f"{', '.join(missing)}, which whugen does not read (it reads "
                          f"{', '.join(sorted(READ_EXTENSIONS - {'EXT_mesh_features', 'EXT_structural_metadata', 'EXT_instance_features'}))})")


def _texture_transform(uv: np.ndarray, tt: dict, where) -> np.ndarray:
    """KHR_texture_transform: uv' = translation(offset) rotation(rotation) scale(scale) uv, as the extension
    defines them (its rotation turns counter-clockwise in uv, whose v runs down)."""
    off = tt.get("offset", [0.0, 0.0])
    sc = tt.get("scale", [1.0, 1.0])
    rot = tt.get("rotation", 0.0)
    if not (_finite_numbers(off, 2) and _finite_numbers(sc, 2) and isinstance(rot, (int, float))
            and math.isfinite(rot)):
        raise WhugenError(f"{where}: KHR_texture_transform needs a finite offset, rotation and scale")
    c, s = math.cos(rot), math.sin(rot)
    M = np.array([[c, s], [-s, c]]) @ np.diag(sc)
    return uv @ M.T + np.asarray(off, np.float64)


class _Gltf:
    """A glTF 2.0 document with its buffers, read for its triangles, texture coordinates and base colours."""

    def __init__(self, doc: dict, binary: bytes | None, base: Path, where):
        self.doc, self.binary, self.base, self.where = doc, binary, base, where
        self._buffers: dict[int, bytes] = {}
        self._views: dict[int, bytes] = {}

    def _uri_bytes(self, uri: str) -> bytes:
        if uri.startswith("data:"):
            return base64.b64decode(uri.split(",", 1)[1])
        p = _local_path(uri, self.base, self.where)
        try:
            return p.read_bytes()
        except OSError as e:
            raise WhugenError(f"{self.where}: its buffer or image {p} cannot be read ({e.strerror or e})") from None

    def buffer(self, i: int) -> bytes:
        if i not in self._buffers:
            b = self.doc.get("buffers", [])[i]
            if "uri" in b:
                self._buffers[i] = self._uri_bytes(b["uri"])
            elif any((b.get("extensions") or {}).get(m, {}).get("fallback") for m in _MESHOPT):
                raise WhugenError(f"{self.where}: buffer {i} is a meshopt fallback buffer with no data, read "
                                  "directly (a bufferView without its compression extension)")
            elif self.binary is None:
                raise WhugenError(f"{self.where}: buffer {i} has no uri and the file no binary chunk")
            else:
                self._buffers[i] = self.binary
        return self._buffers[i]

    def _slice(self, spec: dict, what: str) -> bytes:
        buf = self.buffer(int(spec["buffer"]))
        off, n = int(spec.get("byteOffset", 0)), int(spec["byteLength"])
        if off < 0 or n < 0 or off + n > len(buf):
            raise WhugenError(f"{self.where}: {what} runs past the end of its buffer")
        return buf[off:off + n]

    def view(self, i: int) -> tuple[bytes, int, int | None]:
        """(bytes, offset into them, byteStride) of bufferView ``i``; meshopt-compressed views decoded."""
        v = self.doc["bufferViews"][i]
        ext = v.get("extensions") or {}
        mo = next((ext[m] for m in _MESHOPT if m in ext), None)
        if mo is None:
            buf = self.buffer(int(v["buffer"]))
            off, n = int(v.get("byteOffset", 0)), int(v["byteLength"])
            if off + n > len(buf):
                raise WhugenError(f"{self.where}: bufferView {i} runs past the end of its buffer")
            return buf, off, v.get("byteStride")
        if i not in self._views:
            import meshopt
            count, size = int(mo["count"]), int(mo["byteStride"])
            mode, filt = str(mo.get("mode", "ATTRIBUTES")), str(mo.get("filter", "NONE"))
            data = self._slice(mo, f"the meshopt data of bufferView {i}")
            try:
                out = np.asarray(meshopt.decode_gltf_buffer(data, count, size, mode, filt))
            except Exception as e:  # noqa: BLE001 - the decoder's own error kinds
                raise WhugenError(f"{self.where}: bufferView {i} (meshopt, {mode}, {filt}) does not decode "
                                  f"({e})") from None
            if mode != "ATTRIBUTES":        # indices come back as integers; the accessor reads `size` bytes each
                out = out.astype({1: np.uint8, 2: np.uint16, 4: np.uint32}[size])
            self._views[i] = np.ascontiguousarray(out).tobytes()
        return self._views[i], 0, mo.get("byteStride") if mo.get("mode", "ATTRIBUTES") == "ATTRIBUTES" else None

    def _read(self, view: int, offset: int, dtype, k: int, count: int, what: str) -> np.ndarray:
        buf, off, stride = self.view(view)
        off += offset
        item = dtype.itemsize * k
        stride = stride or item
        if count and off + stride * (count - 1) + item > len(buf):
            raise WhugenError(f"{self.where}: {what} runs past the end of its buffer")
        if not count:
            return np.zeros((0, k), dtype)
        raw = np.lib.stride_tricks.as_strided(np.frombuffer(buf, np.uint8, offset=off), (count, item), (stride, 1))
        return np.ascontiguousarray(raw).view(dtype).reshape(count, k)

    def accessor(self, i: int) -> np.ndarray:
        a = self.doc["accessors"][i]
        dtype = np.dtype(_COMPONENTS[int(a["componentType"])]).newbyteorder("<")
        k = _SIZES[a["type"]]
        count = int(a["count"])
        what = f"accessor {i}"
        out = (self._read(int(a["bufferView"]), int(a.get("byteOffset", 0)), dtype, k, count, what)
               if "bufferView" in a else np.zeros((count, k), dtype))
        sp = a.get("sparse")
        if sp is not None:          # the values at the listed indices replace the base's (zeros without one)
            n = int(sp["count"])
            ix, vals = sp["indices"], sp["values"]
            idx = self._read(int(ix["bufferView"]), int(ix.get("byteOffset", 0)),
                             np.dtype(_COMPONENTS[int(ix["componentType"])]).newbyteorder("<"), 1, n,
                             f"{what}'s sparse indices")[:, 0].astype(np.int64)
            if n and (idx.min() < 0 or idx.max() >= count):
                raise WhugenError(f"{self.where}: {what}'s sparse indices point past its {count} elements")
            out = out.copy()
            out[idx] = self._read(int(vals["bufferView"]), int(vals.get("byteOffset", 0)), dtype, k, n,
                                  f"{what}'s sparse values")
        out = out.astype(np.float64)
        if a.get("normalized") and dtype.kind in "iu":
            out /= float(np.iinfo(dtype).max)
            if dtype.kind == "i":
                out = np.maximum(out, -1.0)
        return out

    def image(self, texture_index: int):
        tex = self.doc.get("textures", [])[texture_index]
        ext = tex.get("extensions") or {}
        src = next((e.get("source") for e in ext.values() if isinstance(e, dict) and "source" in e), None)
        if src is None:
            src = tex.get("source")
        if src is None:
            return None
        im = self.doc["images"][src]
        if "bufferView" in im:
            buf, off, _ = self.view(int(im["bufferView"]))
            data = buf[off:off + int(self.doc["bufferViews"][im["bufferView"]]["byteLength"])]
        elif "uri" in im:
            data = self._uri_bytes(im["uri"])
        else:
            return None
        import cv2
        if im.get("mimeType") == "image/ktx2" or data[:12] == b"\xabKTX 20\xbb\r\n\x1a\n":
            import alktx2
            try:
                data, _ = alktx2.decode_ktx2_to_bytes(bytes(data), format="png", lossless=True)
            except Exception as e:  # noqa: BLE001 - Basis Universal's own error kinds
                raise WhugenError(f"{self.where}: a KTX2 texture (KHR_texture_basisu) does not decode ({e})") from None
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
        if img is None:
            raise WhugenError(f"{self.where}: a texture image does not decode")
        return img[..., ::-1].copy()

    def _instances(self, node: dict) -> list[np.ndarray]:
        """EXT_mesh_gpu_instancing: the instances' matrices (TRS per instance), or [identity]."""
        inst = (node.get("extensions") or {}).get("EXT_mesh_gpu_instancing")
        if inst is None:
            return [np.eye(4)]
        attrs = inst.get("attributes") or {}
        got = {k: self.accessor(int(attrs[k])) for k in ("TRANSLATION", "ROTATION", "SCALE") if k in attrs}
        if not got:
            raise WhugenError(f"{self.where}: EXT_mesh_gpu_instancing without TRANSLATION, ROTATION or SCALE")
        n = {len(v) for v in got.values()}
        if len(n) != 1:
            raise WhugenError(f"{self.where}: EXT_mesh_gpu_instancing's attributes differ in count")
        out = []
        for j in range(n.pop()):
            M = np.eye(4)
            if "ROTATION" in got:
                M[:3, :3] = _quaternion_matrix(got["ROTATION"][j])
            if "SCALE" in got:
                M[:3, :3] = M[:3, :3] * got["SCALE"][j][None, :]
            if "TRANSLATION" in got:
                M[:3, 3] = got["TRANSLATION"][j]
            out.append(M)
        return out

    def primitives(self) -> list[Prim]:
        """Every triangle primitive of the default scene, its vertices through the node transforms (and each
        instance's, for EXT_mesh_gpu_instancing), in the glTF frame."""
        doc = self.doc
        nodes = doc.get("nodes", [])
        scenes = doc.get("scenes")
        if scenes:
            roots = scenes[int(doc.get("scene", 0))].get("nodes", [])
        else:
            children = {c for n in nodes for c in n.get("children", [])}
            roots = [i for i in range(len(nodes)) if i not in children]
        out = []
        stack = [(i, np.eye(4)) for i in roots]
        while stack:
            i, M = stack.pop()
            node = nodes[i]
            M = M @ _node_matrix(node, self.where)
            if "mesh" in node:
                prims = [p for p in (self._primitive(q) for q in doc["meshes"][node["mesh"]].get("primitives", []))
                         if p is not None]
                for I in self._instances(node):
                    MI = M @ I
                    for p in prims:
                        F = p.F[:, ::-1] if np.linalg.det(MI[:3, :3]) < 0 else p.F
                        out.append(p._replace(V=p.V @ MI[:3, :3].T + MI[:3, 3], F=F))
            stack += [(c, M) for c in node.get("children", [])]
        return out

    def _primitive(self, prim) -> Prim | None:
        mode = prim.get("mode", 4)
        if mode != 4:
            raise Unrenderable(f"{self.where}: a primitive of mode {mode} (points, lines or strips), not triangles")
        mat = self.doc.get("materials", [])[prim["material"]] if "material" in prim else {}
        pbr = mat.get("pbrMetallicRoughness", {})
        rgb = np.asarray(pbr.get("baseColorFactor", [1, 1, 1, 1])[:3], np.float64)
        tex = pbr.get("baseColorTexture")
        tt = ((tex or {}).get("extensions") or {}).get("KHR_texture_transform")
        tc = (tt or {}).get("texCoord", (tex or {}).get("texCoord", 0))
        uv_set = f"TEXCOORD_{int(tc)}"
        draco = (prim.get("extensions") or {}).get("KHR_draco_mesh_compression")
        attrs = prim.get("attributes", {})
        vcol = None
        if draco is not None:
            import DracoPy
            buf, off, _ = self.view(int(draco["bufferView"]))
            n = int(self.doc["bufferViews"][draco["bufferView"]]["byteLength"])
            try:
                m = DracoPy.decode(bytes(buf[off:off + n]))
            except Exception as e:  # noqa: BLE001 - DracoPy raises its own error types
                raise WhugenError(f"{self.where}: a Draco-compressed primitive does not decode ({e})") from None
            V = np.asarray(m.points, np.float64).reshape(-1, 3)
            F = np.asarray(m.faces, np.int64).reshape(-1, 3)
            uv = getattr(m, "tex_coord", None)
            uv = np.asarray(uv, np.float64).reshape(-1, 2) if uv is not None and len(uv) else None
            col = getattr(m, "colors", None)
            if col is not None and len(col) == len(V):
                col = np.asarray(col, np.float64).reshape(len(V), -1)
                vcol = col[:, :3] / (255.0 if col.max() > 1.0 else 1.0)
        else:
            if "POSITION" not in attrs:
                return None
            V = self.accessor(attrs["POSITION"])
            F = (self.accessor(prim["indices"]).astype(np.int64).reshape(-1, 3) if "indices" in prim
                 else np.arange(len(V), dtype=np.int64).reshape(-1, 3))
            uv = self.accessor(attrs[uv_set]) if uv_set in attrs else None
            if "COLOR_0" in attrs:
                vcol = self.accessor(attrs["COLOR_0"])[:, :3]
                if len(vcol) != len(V):
                    raise WhugenError(f"{self.where}: COLOR_0 has {len(vcol)} colours for {len(V)} vertices")
        if len(F) and (F.min() < 0 or F.max() >= len(V)):
            raise WhugenError(f"{self.where}: a primitive's indices point past its vertices")
        if vcol is not None and not np.isfinite(vcol).all():
            raise WhugenError(f"{self.where}: NaN or infinite vertex colours (COLOR_0)")
        img = self.image(int(tex["index"])) if tex else None
        if img is not None and uv is not None and tt is not None:
            uv = _texture_transform(uv, tt, self.where)
        vclass = None
        if "_CLASS" in attrs and draco is None:     # whugen's exports: each face's class on its vertices
            vclass = np.clip(np.round(self.accessor(attrs["_CLASS"])[:, 0]), 0, 255).astype(np.uint8)
            if len(vclass) != len(V):
                vclass = None
        return Prim(V, F, uv if img is not None else None, img, rgb, vcol, str(mat.get("name") or ""), vclass)


def read_gltf_doc(path) -> tuple[bytes, dict, bytes | None, np.ndarray | None]:
    """(the file's bytes, its glTF JSON, the GLB binary chunk or None, the b3dm RTC centre or None)."""
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as e:
        raise WhugenError(f"{path}: the tile's content cannot be read ({e.strerror or e})") from None
    magic = data[:4]
    if magic in UNRENDERABLE:
        raise Unrenderable(f"{path}: {UNRENDERABLE[magic]}, which whugen cannot render")
    rtc = None
    if magic == b"b3dm":
        data, rtc = _b3dm(data, path)
    if data[:4] == b"glTF":
        doc, binary = read_glb(data, path)
    elif path.suffix.lower() == ".gltf":
        try:
            doc, binary = json.loads(data.decode("utf-8")), None
        except (ValueError, UnicodeDecodeError):
            raise WhugenError(f"{path}: not a glTF (not JSON)") from None
    else:
        raise WhugenError(f"{path}: not tile content whugen reads (magic {magic!r}; b3dm, glb or gltf)")
    if not isinstance(doc, dict):
        raise WhugenError(f"{path}: not a glTF (its JSON is not an object)")
    return data, doc, binary, rtc


def read_content(path) -> list[Prim]:
    """The triangles of one content file in its tile's frame before the tile transform (z up, the RTC
    centre added)."""
    path = Path(path)
    _, doc, binary, rtc = read_gltf_doc(path)
    check_required(doc, path)
    g = _Gltf(doc, binary, path.parent, path)
    ext_rtc = (doc.get("extensions") or {}).get("CESIUM_RTC", {}).get("center")
    if rtc is None and ext_rtc is not None:
        if not _finite_numbers(ext_rtc, 3):
            raise WhugenError(f"{path}: CESIUM_RTC's center must be three finite numbers")
        rtc = np.array(ext_rtc, np.float64)
    out = []
    for p in g.primitives():
        V = p.V @ Y_UP_TO_Z_UP[:3, :3].T
        if rtc is not None:
            V = V + rtc
        if not np.isfinite(V).all():
            raise WhugenError(f"{path}: NaN or infinite vertices")
        out.append(p._replace(V=V))
    if not out:
        raise WhugenError(f"{path}: no triangles")
    return out


def to_crs(V, transformer) -> np.ndarray:
    """Vertices (n, 3) of the tileset's frame in the target CRS (``transformer``: None keeps them)."""
    if transformer is None:
        return V
    x, y, z = transformer.transform(V[:, 0], V[:, 1], V[:, 2])
    out = np.column_stack([x, y, z])
    if not np.isfinite(out).all():
        raise WhugenError("vertices could not be taken to the target CRS (a vertical datum without its grid?)")
    return out


def ecef_transformer(crs_wkt: str):
    """ECEF (EPSG:4978) to ``crs_wkt`` (its 3D form: easting, northing, height)."""
    from pyproj import CRS, Transformer
    target = CRS.from_wkt(crs_wkt)
    if not target.is_compound:
        target = target.to_3d()
    return Transformer.from_crs(CRS("EPSG:4978"), target, always_xy=True)


#: a face of vertex colours is baked at (k + 1) x (k + 1) texels: blended in light, encoded to sRGB bytes per
#: texel, the bilinear filter between them is within a DN of the blend in light
VCOL_BAKE_K = 7
#: and a margin of 2 texels that carries each face's colours on past its edges, for the area filter
VCOL_BAKE_MARGIN = 2


def prim_parts(prims: list[Prim], names=(), class_table=None, textures=None, clamped=None) -> list[tuple]:
    """The primitives as parts for :func:`whugen.scene.parts.assemble_scene` (textures appended to
    ``textures``, the baked ones' indices to ``clamped``), their colours in the sRGB values whugen's textures
    hold (glTF's factors and vertex colours are linear light):

    * a texture times its base colour factor, multiplied in light and encoded again;
    * vertex colours over a texture: each vertex's colour encoded (as a multiplier: values above 1
      brighten, on the sRGB curve carried on past 1), split into a brightness per vertex (the encoded
      colour's largest channel: ``vertex_shade``) and a hue per face (the mean of its vertices' colours over
      their brightness: the tint). Exact where a face's vertex colours differ only in brightness (whugen's
      own exports), the face's mean hue otherwise; a face's vertices get vertices of their own;
    * vertex colours alone (times the factor) blended in light and baked
      (:func:`whugen.scene.parts.bake_vertex_colours`);
    * a factor alone as the tint of a white material.

    ``names``: further names (the content file's) a class table may match after a primitive's material."""
    from ..radiometry import scale_srgb8, srgb8_from_linear, srgb_from_linear
    from .labels import class_of_names
    from .parts import bake_faces, bake_vertex_colours, split_multipliers
    textures = [] if textures is None else textures
    clamped = set() if clamped is None else clamped
    parts = []
    for p in prims:
        cls = class_of_names(class_table, [n for n in (p.material, *names) if n])
        if p.vclass is not None and class_table is None:
            cls = p.vclass[p.F[:, 0]]               # a class a face
        nf = len(p.F)
        if p.img is not None:
            textures.append(p.img if np.all(p.rgb == 1.0) else scale_srgb8(p.img, p.rgb))
            if p.vcol is None:
                parts.append((p.V, p.F, p.uv, len(textures) - 1, np.full((nf, 3), 128, np.uint8), cls))
                continue
            V2, F2, uv2, tint, shade = split_multipliers(p.V, p.F, p.uv, srgb_from_linear(p.vcol, extended=True))
            parts.append((V2, F2, uv2, len(textures) - 1, tint, cls, shade))
        elif p.vcol is not None:        # blended in light, encoded at 8 x 8 texels a face
            vc = p.vcol * p.rgb
            step = bake_faces(VCOL_BAKE_K, VCOL_BAKE_MARGIN)
            for k in range(0, nf, step):
                bimg, bV, bF, buv = bake_vertex_colours(p.V, p.F[k:k + step], vc, VCOL_BAKE_K, srgb8_from_linear,
                                                        VCOL_BAKE_MARGIN)
                textures.append(bimg)
                clamped.add(len(textures) - 1)
                parts.append((bV, bF, buv, len(textures) - 1, np.full((len(bF), 3), 128, np.uint8),
                              cls if np.ndim(cls) == 0 else cls[k:k + step]))
        else:
            tint = np.clip(np.round(srgb_from_linear(p.rgb) * 128), 0, 255).astype(np.uint8)
            parts.append((p.V, p.F, None, -1, np.tile(tint, (nf, 1)), cls))
    return parts


def scene_of(prims: list[Prim], origin, meta: dict, names=(), class_table=None):
    """The primitives (vertices in the scene's CRS metres) as one Scene about ``origin``
    (:func:`prim_parts`)."""
    from .parts import assemble_scene
    textures, clamped = [], set()
    parts = prim_parts(prims, names, class_table, textures, clamped)
    return assemble_scene(parts, textures, clamped, origin, meta)
