"""Meshes (OBJ with MTL and textures, PLY with vertex colours or textures, GLB/glTF, OFF) through trimesh,
into a whugen Scene: georeferenced, recentred, textures packed into one atlas.

* ``up="y"`` turns a Y-up model into whugen's Z-up frame: (x, y, z) -> (x, -z, y).
* Coordinates are float64 until recentred: ``origin`` (the CRS coordinates of the local origin) is kept in
  the scene's metadata and subtracted before anything becomes float32, so a model at UTM coordinates
  renders exactly like the same model at the origin.
* Each texture becomes one material of the atlas (repeated: uv outside [0, 1] tiles, as in OpenGL);
  trimesh's uv have v up from the bottom row, whugen's v down from the top row: v' = 1 - v. Colours without
  a texture become a per-face tint on a white material: a material's own colour (OBJ ``Kd``, glTF
  ``baseColorFactor``), face colours, or the mean of the face's vertex colours. Faces with none of them get
  a neutral grey. Vertex colours (PLY) are baked into a texture of 2 x 2 texels per face (its three colours
  and the fourth corner that makes the bilinear filter linear on the triangle), so they blend across each
  face as the vertices' colours do; such faces get vertices of their own. The blend is exact where the
  fourth corner c1 + c2 - c0 stays within 0-255 (smooth colour fields); where it is clamped (say pure red,
  green and blue corners) a point is off by u v times the clamped amount (at most a quarter of it).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..formats.glb import gltf_json_head
from .core import Scene
from .parts import BAKE_FACES, assemble_scene, bake_vertex_colours, split_multipliers

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".off", ".stl")


def _geometries(path: Path):
    import trimesh

    if path.suffix.lower() == ".glb":       # the container's lengths first: trimesh reads past a wrong one
        from ..formats.glb import check_glb_file
        check_glb_file(path)
    try:
        loaded = trimesh.load(str(path), force="scene", process=False)
    except Exception as e:  # noqa: BLE001 - trimesh raises many kinds for a bad file
        raise WhugenError(f"{path}: cannot read mesh: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    out = []
    for node in loaded.graph.nodes_geometry:
        transform, name = loaded.graph[node]
        geom = loaded.geometry[name]
        if not isinstance(geom, trimesh.Trimesh) or len(geom.faces) == 0:
            continue
        out.append((geom, np.asarray(transform, np.float64), str(node)))
    return out


def _material_colour(mat):
    """A material's own RGB colour (0-255; OBJ Kd, glTF baseColorFactor), or None."""
    for attr in ("main_color", "diffuse", "baseColorFactor"):
        c = getattr(mat, attr, None)
        if c is not None:
            c = np.asarray(c, np.float64).ravel()[:3]
            if c.size == 3 and np.isfinite(c).all():
                return c * 255.0 if c.max() <= 1.0 and attr == "baseColorFactor" else c
    return None


def _texture_of(geom, path: Path):
    """(rgb uint8 image or None, uv (N, 2) or None, per-face colours (F, 3) 0-255 or None, per-vertex colours
    (N, 3) or None): a texture, else the colours of the material, the faces or the vertices."""
    vis = geom.visual
    kind = getattr(vis, "kind", None)
    nf = len(geom.faces)
    if kind == "texture":
        uv = getattr(vis, "uv", None)
        mat = getattr(vis, "material", None)
        img = None
        if mat is not None:
            img = getattr(mat, "image", None)
            if img is None:
                img = getattr(mat, "baseColorTexture", None)
        if uv is not None and img is None:
            raise WhugenError(f"{path}: a material has texture coordinates but its texture image is missing")
        if img is not None:
            arr = np.asarray(img.convert("RGB"))
            return arr, np.asarray(uv, np.float64), None, None
        c = _material_colour(mat) if mat is not None else None
        return None, None, None if c is None else np.tile(c, (nf, 1)), None
    if kind == "vertex":
        return None, None, None, np.asarray(vis.vertex_colors)[:, :3].astype(np.uint8)
    if kind == "face":
        return None, None, np.asarray(vis.face_colors)[:, :3].astype(np.float64), None
    return None, None, None, None


def _names_of(geom, node_name: str | None, path: Path) -> list[str]:
    """The names a class table can match for a geometry: its material's, its own, its file's stem."""
    mat = getattr(getattr(geom, "visual", None), "material", None)
    names = [getattr(mat, "name", None), node_name, getattr(geom, "metadata", {}).get("name"), path.stem]
    return [str(n) for n in names if n]


#: glTF files: read by whugen's own glTF reader (whugen.scene.tiles3d), y up as the glTF spec states
GLTF_SUFFIXES = (".glb", ".gltf")


def up_of(path: Path, up: str | None) -> str:
    """The up axis a mesh file is read with: ``up`` where given, else y for glTF (its spec) and z otherwise."""
    if up in ("y", "z"):
        return up
    return "y" if Path(path).suffix.lower() in GLTF_SUFFIXES else "z"


def recorded_up(files, up: str | None) -> str:
    """``up`` as a record names it: y or z as given; unset, z for files without glTF (as before glTF was read
    y up) and "auto" (z, glTF y) with them."""
    if up in ("y", "z"):
        return up
    return "auto" if any(Path(f).suffix.lower() in GLTF_SUFFIXES for f in files) else "z"


def check_mesh_options(up: str | None, scale: float) -> None:
    """One-line errors for an up axis other than y or z and a scale that is not a positive number."""
    if up not in ("y", "z", None, "auto"):
        raise WhugenError(f"--up must be y or z, got {up!r}")
    if not (scale > 0) or not math.isfinite(scale):
        raise WhugenError(f"--scale must be > 0, got {scale}")


def mesh_files(paths) -> list[Path]:
    """The mesh files of files and folders (a folder stands for the mesh files in it, in name order)."""
    files = []
    for p in map(Path, paths):
        if p.is_dir():
            files += sorted(q for q in p.iterdir() if q.suffix.lower() in MESH_SUFFIXES)
        elif p.is_file():
            files.append(p)
        else:
            raise WhugenError(f"{p}: no such mesh file or folder")
    if not files:
        raise WhugenError(f"{', '.join(map(str, paths))}: no mesh files ({', '.join(MESH_SUFFIXES)})")
    return files


#: no coordinate of a mesh vertex (after its transforms, up axis and scale) may be larger: geocentric and
#: projected coordinates on Earth are below 2e7 m
MAX_COORD_M = 1e8


def _gltf_parts(f: Path, up: str, scale: float, class_table, textures, clamped) -> list[tuple]:
    """A glTF file's parts (:func:`whugen.scene.tiles3d.prim_parts`): its node transforms, extensions and
    linear colours as the 3D Tiles reader reads them, y up unless ``up`` is z."""
    from .tiles3d import Y_UP_TO_Z_UP, prim_parts, read_content
    prims = read_content(f)                         # z up: (x, y, z) -> (x, -z, y) applied
    info = export_info(f)
    # a whugen export in its local frame: the origin it records makes its vertices CRS coordinates again
    shift = np.asarray(info["origin"], np.float64) if info and info.get("frame") == "local" else 0.0
    out = []
    for p in prims:
        V = p.V if up == "y" else p.V @ Y_UP_TO_Z_UP[:3, :3]       # undone: the file's own z is up
        V = V * scale + shift
        _check_coords(V, f)
        out.append(p._replace(V=V))
    return prim_parts(out, [f.stem], class_table, textures, clamped)


def _check_coords(V, f):
    if not np.isfinite(V).all():
        raise WhugenError(f"{f}: the mesh has NaN or infinite vertices")
    if len(V) and np.abs(V).max() > MAX_COORD_M:
        raise WhugenError(f"{f}: vertex coordinates reach {np.abs(V).max():.3g} m, more than any coordinate "
                          f"system holds ({MAX_COORD_M:.0e} m): a damaged mesh, or --scale in the wrong units")


def load_meshes(paths, up: str | None = None, scale: float = 1.0, origin=None, crs: str | None = None,
                class_table=None) -> Scene:
    """One Scene from mesh files (a folder stands for the mesh files in it). ``up``: the files' up axis (y or
    z; None: z, and y for glTF as its spec states). ``class_table``
    (:func:`whugen.scene.labels.load_class_table`) gives each face the class of its material (or geometry, or
    file) name; without one, every face is ``unknown``."""
    from .labels import class_of_names
    check_mesh_options(up, scale)
    files = mesh_files(paths)
    parts = []          # (V float64 world, F, uv or None, texture index or -1, face tint)
    textures = []
    clamped = set()     # textures sampled without wrapping (baked vertex colours)
    for f in files:
        if f.suffix.lower() in GLTF_SUFFIXES:
            parts += _gltf_parts(f, up_of(f, up), scale, class_table, textures, clamped)
            continue
        geoms = _geometries(f)
        if not geoms:
            raise WhugenError(f"{f}: the mesh is empty (no triangles)")
        info = export_info(f)       # a whugen export in its local frame: its origin makes CRS coordinates
        shift = np.asarray(info["origin"], np.float64) if info and info.get("frame") == "local" else 0.0
        for geom, T, node in geoms:
            V = np.asarray(geom.vertices, np.float64)
            V = V @ T[:3, :3].T + T[:3, 3]
            if up_of(f, up) == "y":
                V = np.column_stack([V[:, 0], -V[:, 2], V[:, 1]])
            V = V * scale + shift
            _check_coords(V, f)
            F = np.asarray(geom.faces, np.int64)
            img, uv, fcol, vcol = _texture_of(geom, f)
            cls = class_of_names(class_table, _names_of(geom, node, f))
            if info and class_table is None:        # a whugen OBJ: the class in its material's name (m3_c5)
                import re
                hit = re.search(r"_c(\d+)$", str(getattr(getattr(geom.visual, "material", None), "name", "") or ""))
                cls = int(hit.group(1)) if hit and int(hit.group(1)) < 256 else cls
            if vcol is not None:        # baked, a texture per BAKE_FACES faces
                for k in range(0, len(F), BAKE_FACES):
                    bimg, bV, bF, buv = bake_vertex_colours(V, F[k:k + BAKE_FACES], vcol)
                    textures.append(bimg)
                    clamped.add(len(textures) - 1)
                    parts.append((bV, bF, buv, len(textures) - 1, np.full((len(bF), 3), 128, np.uint8), cls))
                continue
            tint = np.full((len(F), 3), 128, np.uint8)
            tex = -1
            if img is not None:
                textures.append(img)
                tex = len(textures) - 1
                uv = np.column_stack([uv[:, 0], 1.0 - uv[:, 1]])
                col = geom.vertex_attributes.get("color") if info else None
                if col is not None and len(col) == len(V):      # a whugen OBJ's tint x brightness per vertex
                    V2, F2, uv2, tint2, shade = split_multipliers(V, F, uv, np.asarray(col, np.float64)[:, :3])
                    parts.append((V2, F2, uv2, tex, tint2, cls, shade))
                    continue
            elif fcol is not None:
                tint = np.clip(np.round(fcol * (128.0 / 255.0)), 0, 255).astype(np.uint8)
            parts.append((V, F, uv, tex, tint, cls))
    meta = {"generator": "whugen.scene.mesh", "sources": [str(f) for f in files], "crs": crs,
            "up": recorded_up(files, up),
            "scale": scale}
    if class_table:
        meta["class_table"] = [[pat, cid] for pat, cid in class_table]
    return assemble_scene(parts, textures, clamped, origin, meta)


def export_info(path) -> dict | None:
    """What a whugen export recorded (frame, origin, crs): a glTF's asset extras, or the JSON beside an OBJ or
    PLY (``town.obj.json``); None for a file no whugen export wrote."""
    path = Path(path)
    if path.suffix.lower() in (".glb", ".gltf"):
        doc = gltf_json_head(path)
        info = (((doc or {}).get("asset") or {}).get("extras") or {}).get("whugen") if isinstance(doc, dict) else None
    else:
        side = path.with_name(path.name + ".json")
        try:
            info = json.loads(side.read_text()) if side.is_file() else None
        except (OSError, ValueError):
            info = None
    ok = (isinstance(info, dict) and info.get("whugen_export") == 1 and isinstance(info.get("origin"), list)
          and len(info["origin"]) == 3 and all(isinstance(v, (int, float)) and math.isfinite(v) for v in info["origin"]))
    return info if ok else None
