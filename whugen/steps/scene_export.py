"""`whugen scene export SCENE -o town.glb|.obj|.ply`: a scene (the built-in town or any imported store) as a
textured mesh other tools open (Blender, MeshLab, CloudCompare, trimesh), and the ground-truth mesh MVS
evaluation wants.

* **The frame**: local metres (the scene's own, small enough for float32 viewers) with the origin and CRS
  recorded, or ``frame="crs"``: the CRS's coordinates (glTF: the origin as the root node's translation;
  OBJ and PLY: the coordinates themselves, in float64 text or doubles).
* **The colours**: each material's texture as an sRGB PNG (repeating or clamped as the scene samples it);
  the face tint times the per-vertex brightness (the materials' noise and any ``vertex_shade``) as vertex
  colours: glTF ``COLOR_0`` in linear light (so a viewer's texture x colour in light is the scene's
  texture x multiplier in sRGB values; a multiplier above 1 gives a colour above 1, which whugen reads back
  exactly and viewers may clip), OBJ ``v x y z r g b`` (the multiplier itself, in sRGB values: above 1
  where it brightens; whugen reads it back exactly, viewers clip it or show the texture alone), PLY
  per-vertex ``red green blue`` (the texture's mean colour times the multiplier: PLY holds one texture at most).
* **The labels**: glTF a ``_CLASS`` vertex attribute (unsigned byte; each face's vertices its own where
  classes meet), OBJ a group and a material per texture and class (``g m3_c5``, ``usemtl m3_c5``), PLY face properties ``class`` and
  ``instance``. Texel labels (a label atlas) are not exported.
* **Only part**: ``area_xy`` (local metres: the faces whose centroids lie in it, loading only the store
  pieces that meet it) and ``level`` (textures halved that many times).
* **The round trip**: `whugen scene import town.glb` reads the origin and CRS a whugen GLB records and
  renders what the scene renders (tests/test_export_scene.py: the town, an OSGB store and a 3D Tiles scene,
  depth within 1/64 m and colours within 3 DN).

Every file is written under a temporary name and renamed; the mesh file itself comes last.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .. import WhugenError

EXPORT_SUFFIXES = (".glb", ".obj", ".ply")
#: glTF sampler wrap modes
_REPEAT, _CLAMP = 10497, 33071


def _load(scene_dir, area_xy):
    from ..scene.core import TiledScene, open_scene
    sc = open_scene(scene_dir)
    if isinstance(sc, TiledScene):
        sc = sc.for_area(area_xy) if area_xy is not None else sc.load_all()
    if area_xy is not None and sc.n_faces:
        x0, y0, x1, y1 = area_xy
        c = sc.vertices[sc.faces].astype(np.float64).mean(axis=1)
        keep = np.flatnonzero((c[:, 0] >= x0) & (c[:, 0] < x1) & (c[:, 1] >= y0) & (c[:, 1] < y1))
        sc = _subset(sc, keep)
    return sc


def _subset(sc, keep):
    from ..scene.core import Scene
    used, inv = np.unique(sc.faces[keep].ravel(), return_inverse=True)
    return Scene(sc.vertices[used], inv.reshape(-1, 3), sc.uvs[used], sc.face_material[keep], sc.face_tint[keep],
                 sc.atlas, sc.materials, sc.meta, face_class=sc.face_class[keep],
                 face_instance=sc.face_instance[keep], label_atlas=sc.label_atlas,
                 vertex_shade=None if sc.vertex_shade is None else sc.vertex_shade[used])


def _check_area(area_xy):
    if area_xy is None:
        return None
    a = tuple(float(v) for v in area_xy)
    if len(a) != 4 or not all(math.isfinite(v) for v in a) or not (a[0] < a[2] and a[1] < a[3]):
        raise WhugenError(f"--area must be four finite numbers xmin,ymin,xmax,ymax with min < max, got {area_xy}")
    return a


class _Group:
    """The faces of one material, their corners made vertices of their own where the tint, class or texture
    coordinates a vertex carries differ between its faces."""

    def __init__(self, sc, gain, m: int, fidx: np.ndarray, with_class: bool = True):
        F = sc.faces[fidx]
        tint = sc.face_tint[fidx].astype(np.int64)
        cls = sc.face_class[fidx].astype(np.int64)
        keys = np.column_stack([F.ravel(), np.repeat(tint, 3, axis=0), np.repeat(cls if with_class else 0 * cls, 3)])
        ukeys, inv = np.unique(keys, axis=0, return_inverse=True)
        vid = ukeys[:, 0]
        self.material = m
        self.faces_idx = fidx
        self.F = inv.reshape(-1, 3).astype(np.uint32)
        self.V = sc.vertices[vid].astype(np.float64)
        self.uv = sc.uvs[vid].astype(np.float64)
        self.mult = ukeys[:, 1:4] / 128.0 * gain[vid][:, None]          # sRGB-value multiplier per vertex
        self.cls = ukeys[:, 4].astype(np.uint8)


def _groups(sc, gain) -> list[_Group]:
    out = []
    for m in np.unique(sc.face_material):
        out.append(_Group(sc, gain, int(m), np.flatnonzero(sc.face_material == m)))
    return out


def _texture(sc, m: int, level: int) -> np.ndarray:
    import cv2
    x, y, w, h = (int(v) for v in sc.materials[m, :4])
    img = sc.atlas[y:y + h, x:x + w]
    if level:
        s = 2 ** level
        img = cv2.resize(img, (max(1, w // s), max(1, h // s)), interpolation=cv2.INTER_AREA)
    return np.ascontiguousarray(img)


def _png(img) -> bytes:
    from ..formats.images import encode_rgb_png
    return encode_rgb_png(img)


def export_scene(scene_dir, out, frame: str = "local", area_xy=None, level: int = 0,
                 overwrite: bool = False) -> dict:
    """Write the scene at ``scene_dir`` as ``out`` (.glb, .obj or .ply); returns {out, faces, vertices,
    materials, files, bytes, origin, crs, frame}."""
    from ..formats.atomic import atomic_write_bytes, atomic_write_text
    from ..render.shading import vertex_gain
    out = Path(out)
    kind = out.suffix.lower()
    if kind not in EXPORT_SUFFIXES:
        raise WhugenError(f"{out}: export writes {', '.join(EXPORT_SUFFIXES)}; not {out.suffix or 'a file without a suffix'}")
    if frame not in ("local", "crs"):
        raise WhugenError(f"--frame must be local or crs, got {frame!r}")
    if not (isinstance(level, int) and 0 <= level <= 12):
        raise WhugenError(f"--level must be a whole number of halvings from 0 to 12, got {level!r}")
    area = _check_area(area_xy)
    if out.exists() and not overwrite:
        raise WhugenError(f"{out}: exists; use --overwrite to replace it, or another file name")
    if not out.parent.is_dir():
        raise WhugenError(f"{out.parent}: no such folder")
    sc = _load(scene_dir, area)
    if sc.n_faces == 0:
        raise WhugenError(f"{scene_dir}: no faces to export" + (f" in the area {area}" if area else ""))
    gain = vertex_gain(sc)
    groups = _groups(sc, gain)
    origin = [float(v) for v in sc.meta.get("origin", [0.0, 0.0, 0.0])]
    info = {"whugen_export": 1, "frame": frame, "origin": origin, "crs": sc.meta.get("crs"),
            "scene": str(Path(scene_dir).resolve()), "area_xy": list(area) if area else None, "level": level,
            "axes": "x east, y north, z up (glTF: y up, as its spec states: glTF (x, y, z) = (x, z, -y))"}
    files = []
    if kind == ".glb":
        files.append(atomic_write_bytes(out, _glb(sc, groups, level, info)))
    else:
        side = out.with_name(out.name + ".json")
        files.append(atomic_write_text(side, json.dumps(info, indent=1, sort_keys=True) + "\n"))
        if kind == ".obj":
            files = _obj(sc, groups, level, info, out) + files
        else:
            files.append(atomic_write_bytes(out, _ply(sc, groups, level, info)))
    return {"out": str(out), "faces": int(sc.n_faces), "vertices": int(sum(len(g.V) for g in groups)),
            "materials": len(groups), "files": [str(f) for f in files],
            "bytes": int(sum(Path(f).stat().st_size for f in files)), "origin": origin, "crs": info["crs"],
            "frame": frame}


# ------------------------------------------------------------------------------------------------- glTF
def _glb(sc, groups, level, info) -> bytes:
    from ..formats.glb import write_glb_bytes
    from ..radiometry import linear_from_srgb
    blob = bytearray()
    views, accessors, images, textures, materials, prims = [], [], [], [], [], []

    def add(data: bytes, target=None) -> int:
        while len(blob) % 4:
            blob.append(0)
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data),
                      **({"target": target} if target else {})})
        blob.extend(data)
        return len(views) - 1

    def acc(arr: np.ndarray, ctype: int, kind: str, target=34962, minmax=False) -> int:
        a = {"bufferView": add(np.ascontiguousarray(arr).tobytes(), target), "componentType": ctype,
             "count": int(len(arr)), "type": kind}
        if minmax:
            a.update(min=arr.min(axis=0).tolist(), max=arr.max(axis=0).tolist())
        accessors.append(a)
        return len(accessors) - 1

    for g in groups:
        img = _texture(sc, g.material, level)
        images.append({"bufferView": add(_png(img)), "mimeType": "image/png"})
        wrap = _REPEAT if sc.materials[g.material, 5] else _CLAMP
        textures.append({"source": len(images) - 1, "sampler": 0 if wrap == _REPEAT else 1})
        materials.append({"name": f"m{g.material}", "doubleSided": True,
                          "pbrMetallicRoughness": {"baseColorTexture": {"index": len(textures) - 1},
                                                   "metallicFactor": 0.0, "roughnessFactor": 1.0},
                          "extensions": {"KHR_materials_unlit": {}}})
        pos = np.column_stack([g.V[:, 0], g.V[:, 2], -g.V[:, 1]]).astype(np.float32)   # z up -> glTF y up
        col = linear_from_srgb(g.mult, extended=True).astype(np.float32)
        attrs = {"POSITION": acc(pos, 5126, "VEC3", minmax=True),
                 "TEXCOORD_0": acc(g.uv.astype(np.float32), 5126, "VEC2"),
                 "COLOR_0": acc(col, 5126, "VEC3"),
                 "_CLASS": acc(g.cls, 5121, "SCALAR")}
        prims.append({"attributes": attrs, "indices": acc(g.F.reshape(-1), 5125, "SCALAR", 34963),
                      "material": len(materials) - 1, "mode": 4})
    node = {"name": "scene", "mesh": 0}
    if info["frame"] == "crs":
        E, N, H = info["origin"]
        node["translation"] = [E, H, -N]
    doc = {"asset": {"version": "2.0", "generator": "whugen scene export", "extras": {"whugen": info}},
           "extensionsUsed": ["KHR_materials_unlit"], "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [node],
           "meshes": [{"name": "scene", "primitives": prims}], "materials": materials, "textures": textures,
           "images": images, "samplers": [{"wrapS": _REPEAT, "wrapT": _REPEAT, "magFilter": 9729, "minFilter": 9987},
                                          {"wrapS": _CLAMP, "wrapT": _CLAMP, "magFilter": 9729, "minFilter": 9987}],
           "accessors": accessors, "bufferViews": views, "buffers": [{"byteLength": len(blob)}]}
    return write_glb_bytes(doc, bytes(blob))


# -------------------------------------------------------------------------------------------------- OBJ
def _obj(sc, groups, level, info, out: Path) -> list[Path]:
    """OBJ + MTL + a PNG per material; returns the files (the OBJ last, written last)."""
    import io

    from ..formats.atomic import atomic_write_bytes, atomic_write_text
    files, mtl = [], []
    shift = np.asarray(info["origin"]) if info["frame"] == "crs" else np.zeros(3)
    fmt = "%.4f" if info["frame"] == "crs" else "%.6f"
    body = io.StringIO()
    body.write(f"# whugen scene export: {info['frame']} frame, origin {info['origin']} ({info['crs']}); "
               f"see {out.name}.json\nmtllib {out.stem}.mtl\n")
    nv = 0
    for g in groups:
        name = f"m{g.material}"
        tex = f"{out.stem}_{name}.png"
        files.append(atomic_write_bytes(out.with_name(tex), _png(_texture(sc, g.material, level))))
        W = g.V + shift
        np.savetxt(body, np.column_stack([W, g.mult]), fmt=["v " + fmt, fmt, fmt, "%.5f", "%.5f", "%.5f"])
        np.savetxt(body, np.column_stack([g.uv[:, 0], 1.0 - g.uv[:, 1]]), fmt=["vt %.7f", "%.7f"])
        for c in np.unique(g.cls):
            sel = g.F[g.cls[g.F[:, 0]] == c].astype(np.int64) + 1 + nv
            mtl.append(f"newmtl {name}_c{int(c)}\nKa 1 1 1\nKd 1 1 1\nKs 0 0 0\nillum 1\nmap_Kd {tex}\n")
            body.write(f"g {name}_c{int(c)}\nusemtl {name}_c{int(c)}\n")
            np.savetxt(body, np.column_stack([sel[:, 0], sel[:, 0], sel[:, 1], sel[:, 1], sel[:, 2], sel[:, 2]]),
                       fmt="f %d/%d %d/%d %d/%d")
        nv += len(g.V)
    files.append(atomic_write_text(out.with_suffix(".mtl"), "\n".join(mtl)))
    files.append(atomic_write_text(out, body.getvalue()))
    return files


# -------------------------------------------------------------------------------------------------- PLY
def _ply(sc, groups, level, info) -> bytes:
    """Binary PLY: vertices (float32 local or float64 CRS), their colour (the material's mean texel times the
    multiplier, sRGB bytes), faces with class and instance."""
    crs = info["frame"] == "crs"
    V, C, F, K, I = [], [], [], [], []
    nv = 0
    for g in groups:
        mean = _texture(sc, g.material, 0).reshape(-1, 3).astype(np.float64).mean(axis=0)
        V.append(g.V + (np.asarray(info["origin"]) if crs else 0.0))
        C.append(np.clip(np.round(mean[None, :] * g.mult), 0, 255).astype(np.uint8))
        F.append(g.F.astype(np.int32) + nv)
        K.append(sc.face_class[g.faces_idx])
        I.append(sc.face_instance[g.faces_idx])
        nv += len(g.V)
    V, C, F, K, I = (np.concatenate(a) for a in (V, C, F, K, I))
    t = "double" if crs else "float"
    head = ["ply", "format binary_little_endian 1.0", "comment whugen scene export " + json.dumps(info),
            f"element vertex {len(V)}", f"property {t} x", f"property {t} y", f"property {t} z",
            "property uchar red", "property uchar green", "property uchar blue",
            f"element face {len(F)}", "property list uchar int vertex_indices", "property uchar class",
            "property uint instance", "end_header"]
    vdt = np.dtype([("x", "<f8" if crs else "<f4"), ("y", "<f8" if crs else "<f4"), ("z", "<f8" if crs else "<f4"),
                    ("r", "u1"), ("g", "u1"), ("b", "u1")])
    va = np.empty(len(V), vdt)
    va["x"], va["y"], va["z"] = V[:, 0], V[:, 1], V[:, 2]
    va["r"], va["g"], va["b"] = C[:, 0], C[:, 1], C[:, 2]
    fdt = np.dtype([("n", "u1"), ("i", "<i4", (3,)), ("c", "u1"), ("k", "<u4")])
    fa = np.empty(len(F), fdt)
    fa["n"], fa["i"], fa["c"], fa["k"] = 3, F, K, I
    return ("\n".join(head) + "\n").encode("ascii") + va.tobytes() + fa.tobytes()
