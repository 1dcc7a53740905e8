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

import math
from pathlib import Path

import numpy as np

from .. import WhugenError
from .atlas import pack_images
from .core import Scene

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".off", ".stl")
#: a larger texture is scaled down to this many pixels a side (a store's images are at most this size)
MAX_TEXTURE_PX = 8192
#: side of a texture of baked vertex colours
BAKE_PX = 4096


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


#: faces per baked vertex-colour texture (2 x 2 texels each: at most BAKE_PX on a side)
BAKE_FACES = (BAKE_PX // 2) ** 2


def bake_faces(k: int = 1, margin: int = 0) -> int:
    """Faces per baked texture of (k + 1 + 2 margin) texels a side a face."""
    return (BAKE_PX // (k + 1 + 2 * margin)) ** 2


def bake_vertex_colours(V: np.ndarray, F: np.ndarray, vcol: np.ndarray, k: int = 1, to_bytes=None,
                        margin: int = 0):
    """(image, V', F', uv') for faces coloured by their vertices: face i owns a block of n = k + 1 + 2 margin
    texels a side whose texel (margin + a, margin + b) holds c0 + (a / k) (c1 - c0) + (b / k) (c2 - c0)
    (a, b from -margin to k + margin: the margin carries the same field on, so a filter that reaches past
    the triangle's texels reads its colours, not the next face's), and its three corners (vertices of their
    own) sit at the centres of texels (0, 0), (k, 0) and (0, k) of that lattice, so the bilinear filter gives
    the colours' linear blend on the triangle: exactly with k = 1 (unless a clamped texel enters), and with
    k > 1 a blend made in another space (``to_bytes``: float colours to uint8, say linear light to sRGB;
    default: rounded and clamped to 0-255) is followed to within the bilinear filter's error between texels."""
    nf = len(F)
    n = k + 1 + 2 * margin
    cols = int(math.ceil(math.sqrt(nf)))
    rows = int(math.ceil(nf / cols))
    W, H = n * cols, n * rows
    i = np.arange(nf)
    bx, by = n * (i % cols), n * (i // cols)
    c0, c1, c2 = (vcol[F[:, j]].astype(np.float64) for j in range(3))
    to_bytes = to_bytes or (lambda c: np.clip(np.round(c), 0, 255).astype(np.uint8))
    img = np.zeros((H, W, 3), np.uint8)
    for a in range(-margin, k + 1 + margin):
        for b in range(-margin, k + 1 + margin):
            img[by + margin + b, bx + margin + a] = to_bytes(c0 + (a / k) * (c1 - c0) + (b / k) * (c2 - c0))
    uv = np.empty((nf, 3, 2))
    uv[:, :, 0] = (bx[:, None] + margin + np.array([0.5, k + 0.5, 0.5])) / W
    uv[:, :, 1] = (by[:, None] + margin + np.array([0.5, 0.5, k + 0.5])) / H
    return img, V[F].reshape(-1, 3), np.arange(3 * nf).reshape(nf, 3), uv.reshape(-1, 2)


def split_multipliers(V, F, uv, m):
    """Faces whose vertices carry colour multipliers ``m`` (n, 3: sRGB values, 1 = none) over a texture, as
    the Scene holds them: (V', F', uv', tint per face (uint8, 128 = 1), vertex_shade (float32)) with each face's
    vertices its own: a vertex's brightness (its multiplier's largest channel) as its shade, the face's mean
    hue (multiplier over brightness) as its tint. Exact where a face's multipliers differ only in brightness
    (whugen's exports: a face tint times a brightness per vertex)."""
    nf = len(F)
    mc = np.asarray(m, np.float64)[F].reshape(-1, 3)
    shade = np.maximum(mc.max(axis=1), 1e-6)
    hue = (mc / shade[:, None]).reshape(nf, 3, 3).mean(axis=1)
    tint = np.clip(np.round(hue * 128), 0, 255).astype(np.uint8)
    return (V[F].reshape(-1, 3), np.arange(3 * nf).reshape(nf, 3), uv[F].reshape(-1, 2), tint,
            shade.astype(np.float32))


def _pack(images: list[np.ndarray]):
    """Shelf-pack images (:func:`whugen.scene.atlas.pack_images`) into one atlas: (atlas, [(x, y, w, h)])."""
    import cv2

    imgs = []
    for im in images:
        h, w = im.shape[:2]
        s = min(1.0, MAX_TEXTURE_PX / max(h, w))
        if s < 1.0:
            im = cv2.resize(im, (max(1, int(w * s)), max(1, int(h * s))), interpolation=cv2.INTER_AREA)
        imgs.append(im)
    return pack_images(imgs, (8, 1))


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
    from .export import export_info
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
        from .export import export_info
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


def assemble_scene(parts, textures, clamped, origin, meta) -> Scene:
    """One Scene of parts [(V float64 world (n, 3), F (m, 3), uv (n, 2), v down, or None, texture index or -1,
    face tint (m, 3) uint8 (128 = 1.0), face class[, vertex shade (n,) or None])] and their textures (RGB
    uint8; ``clamped``: the indices of those sampled without wrapping), vertices less ``origin`` (None: the
    parts' rounded centre, at their lowest point's metre), packed into one atlas with a white (tinted) and a
    grey material."""
    allV = np.concatenate([p[0] for p in parts])
    if origin is None:
        lo, hi = allV.min(0), allV.max(0)
        origin = np.array([np.round((lo[0] + hi[0]) / 2), np.round((lo[1] + hi[1]) / 2), np.floor(lo[2])])
    origin = np.asarray(origin, np.float64)
    # materials: the textures (baked vertex colours among them), then white (tinted by material and face
    # colours) and grey (nothing)
    white = np.full((4, 4, 3), 255, np.uint8)
    grey = np.full((4, 4, 3), 180, np.uint8)
    atlas, rects = _pack(textures + [white, grey])
    materials = np.array([[x, y, w, h, 0, 0 if k in clamped else 1] for k, (x, y, w, h) in enumerate(rects)],
                         np.int32)
    n_tex = len(textures)
    V_out, F_out, UV_out, M_out, T_out, S_out = [], [], [], [], [], []
    nv = 0
    C_out = []
    shaded = any(len(p) > 6 and p[6] is not None for p in parts)
    for part in parts:
        V, F, uv, tex, tint, cls = part[:6]
        if shaded:
            S_out.append(part[6] if len(part) > 6 and part[6] is not None else np.ones(len(V), np.float32))
        C_out.append(np.broadcast_to(np.asarray(cls, np.uint8), (len(F),)).copy())   # a class, or one a face
        V_out.append(V - origin)
        F_out.append(F + nv)
        UV_out.append(uv if uv is not None else np.zeros((len(V), 2)))
        if tex >= 0:
            mat = tex
        elif (tint != 128).any():
            mat = n_tex
        else:
            mat = n_tex + 1
        M_out.append(np.full(len(F), mat, np.int32))
        T_out.append(tint)
        nv += len(V)
    meta = {**meta, "origin": origin.tolist()}
    return Scene(np.concatenate(V_out).astype(np.float32), np.concatenate(F_out), np.concatenate(UV_out),
                 np.concatenate(M_out), np.concatenate(T_out), atlas, materials, meta,
                 face_class=np.concatenate(C_out), vertex_shade=np.concatenate(S_out) if shaded else None)
