"""3D Tiles tilesets made here from a known textured mesh, as exporters write them: ECEF coordinates, b3dm
with RTC_CENTER, glb under a tile transform, an external tileset, a Draco-compressed tile. Shared by
tests/test_tiles3d.py and bench/import.py."""
from __future__ import annotations

import json
import struct
from pathlib import Path

import cv2
import numpy as np

from productions import height, texture

#: where the mesh lies: UTM 50N metres (easting, northing, ellipsoidal height) of its local origin
ORIGIN_UTM = (512345.0, 3312345.0, 20.0)


def height_field(x0, y0, sx, sy, n, seed, tex_px=128, lift=0.0):
    """(V local metres (n, 3), F, UV (glTF's: v down), texture RGB) of a textured height field."""
    gx, gy = np.meshgrid(x0 + np.linspace(0, sx, n + 1), y0 + np.linspace(0, sy, n + 1))
    gz = height(gx, gy) + lift
    gu, gv = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    V = np.column_stack([gx.ravel(), gy.ravel(), gz.ravel()])
    UV = np.column_stack([gu.ravel(), 1.0 - gv.ravel()])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]).astype(np.uint32)
    return V, F, UV, texture(seed, tex_px)


def write_obj(path: Path, V, F, UV, img):
    """The part as a textured OBJ (PNG texture, lossless) in local metres."""
    cv2.imwrite(str(path.with_suffix(".png")), img[..., ::-1])
    path.with_suffix(".mtl").write_text(f"newmtl m\nKd 1 1 1\nmap_Kd {path.stem}.png\n")
    lines = [f"mtllib {path.stem}.mtl", "usemtl m"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in V]
    lines += [f"vt {u:.6f} {1.0 - v:.6f}" for u, v in UV]
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in (F.astype(np.int64) + 1).tolist()]
    path.write_text("\n".join(lines) + "\n")


def to_ecef(V_local):
    from pyproj import CRS, Transformer
    utm = V_local + np.asarray(ORIGIN_UTM)
    tr = Transformer.from_crs(CRS("EPSG:32650").to_3d(), CRS("EPSG:4978"), always_xy=True)
    return np.column_stack(tr.transform(utm[:, 0], utm[:, 1], utm[:, 2]))


def enu_frame(ecef_point):
    """The 4 x 4 from a local east-north-up frame at ``ecef_point`` to ECEF."""
    from pyproj import Transformer
    lon, lat, _ = Transformer.from_crs("EPSG:4978", "EPSG:4979", always_xy=True).transform(*ecef_point)
    lo, la = np.radians(lon), np.radians(lat)
    e = np.array([-np.sin(lo), np.cos(lo), 0.0])
    n = np.array([-np.sin(la) * np.cos(lo), -np.sin(la) * np.sin(lo), np.cos(la)])
    u = np.array([np.cos(la) * np.cos(lo), np.cos(la) * np.sin(lo), np.sin(la)])
    T = np.eye(4)
    T[:3, :3] = np.column_stack([e, n, u])
    T[:3, 3] = ecef_point
    return T


def _yup(V_zup):
    return np.column_stack([V_zup[:, 0], V_zup[:, 2], -V_zup[:, 1]])


def _pad(b: bytes, fill=b"\x00") -> bytes:
    return b + fill * ((4 - len(b) % 4) % 4)


def glb(V_yup, F, UV, img, *, draco=False, node_matrix=None, rtc_ext=None) -> bytes:
    """A binary glTF of one textured primitive (positions in glTF's y-up frame)."""
    png = cv2.imencode(".png", img[..., ::-1])[1].tobytes()
    views, accessors, blob = [], [], b""

    def add(data: bytes):
        nonlocal blob
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data)})
        blob += _pad(data)
        return len(views) - 1

    prim = {"attributes": {"POSITION": 0, "TEXCOORD_0": 1}, "indices": 2, "material": 0, "mode": 4}
    lo, hi = V_yup.min(0).tolist(), V_yup.max(0).tolist()
    if draco:
        import DracoPy
        comp = DracoPy.encode(np.asarray(V_yup, np.float32), np.asarray(F, np.uint32), quantization_bits=20,
                              tex_coord=np.asarray(UV, np.float64), preserve_order=True)
        dv = add(comp)
        accessors += [{"componentType": 5126, "count": len(V_yup), "type": "VEC3", "min": lo, "max": hi},
                      {"componentType": 5126, "count": len(UV), "type": "VEC2"},
                      {"componentType": 5125, "count": int(F.size), "type": "SCALAR"}]
        prim["extensions"] = {"KHR_draco_mesh_compression": {"bufferView": dv,
                                                              "attributes": {"POSITION": 0, "TEXCOORD_0": 1}}}
    else:
        accessors += [{"bufferView": add(np.asarray(V_yup, np.float32).tobytes()), "componentType": 5126,
                       "count": len(V_yup), "type": "VEC3", "min": lo, "max": hi},
                      {"bufferView": add(np.asarray(UV, np.float32).tobytes()), "componentType": 5126,
                       "count": len(UV), "type": "VEC2"},
                      {"bufferView": add(np.asarray(F, np.uint32).tobytes()), "componentType": 5125,
                       "count": int(F.size), "type": "SCALAR"}]
    iv = add(png)
    node = {"mesh": 0}
    if node_matrix is not None:
        node["matrix"] = np.asarray(node_matrix, np.float64).T.reshape(-1).tolist()
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": [0]}], "nodes": [node],
           "meshes": [{"primitives": [prim]}], "accessors": accessors, "bufferViews": views,
           "buffers": [{"byteLength": len(blob)}], "images": [{"bufferView": iv, "mimeType": "image/png"}],
           "textures": [{"source": 0}], "materials": [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]}
    if draco:
        doc["extensionsUsed"] = doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    if rtc_ext is not None:
        doc["extensions"] = {"CESIUM_RTC": {"center": list(map(float, rtc_ext))}}
        doc["extensionsUsed"] = doc.get("extensionsUsed", []) + ["CESIUM_RTC"]
    js = _pad(json.dumps(doc).encode(), b" ")
    body = struct.pack("<I4s", len(js), b"JSON") + js + struct.pack("<I4s", len(blob), b"BIN\x00") + blob
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def b3dm(glb_bytes: bytes, rtc_center=None) -> bytes:
    ft = _pad(json.dumps({"BATCH_LENGTH": 0, **({"RTC_CENTER": list(map(float, rtc_center))}
                                                 if rtc_center is not None else {})}).encode(), b" ")
    head = 28 + len(ft)
    pad = (8 - head % 8) % 8
    ft += b" " * pad
    return struct.pack("<4s6I", b"b3dm", 1, 28 + len(ft) + len(glb_bytes), len(ft), 0, 0, 0) + ft + glb_bytes


def _tile(uri, geometric_error, transform=None, children=None, refine=None):
    t = {"boundingVolume": {"sphere": [0, 0, 0, 1e9]}, "geometricError": geometric_error,
         "content": {"uri": uri}} if uri else {"boundingVolume": {"sphere": [0, 0, 0, 1e9]},
                                               "geometricError": geometric_error}
    if transform is not None:
        t["transform"] = np.asarray(transform, np.float64).T.reshape(-1).tolist()
    if children:
        t["children"] = children
    if refine:
        t["refine"] = refine
    return t


PARTS = {"a": (-45.0, -20.0, 30.0, 40.0, 1), "b": (-15.0, -20.0, 30.0, 40.0, 2), "c": (15.0, -20.0, 30.0, 40.0, 3)}


def build_tileset(root: Path, n: int = 16, broken: bool = False, version: str = "1.0"):
    """A tileset of the three parts (a: b3dm with RTC_CENTER; b: glb under an ENU tile transform; c: a
    Draco glb in an external tileset, under a translation and a node matrix) below a root whose coarse
    content, 5 m higher, REPLACE refinement drops; with ``broken`` a b3dm with a wrong length and a point
    cloud beside them. Returns the parts' local meshes {name: (V, F, UV, img)}."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "sub").mkdir(exist_ok=True)
    parts = {k: height_field(x0, y0, sx, sy, n, seed) for k, (x0, y0, sx, sy, seed) in PARTS.items()}
    centre = to_ecef(np.array([[0.0, 0.0, 0.0]]))[0]
    # a: RTC_CENTER, positions ECEF less it, y-up
    V, F, UV, img = parts["a"]
    E = to_ecef(V)
    rtc = np.round(E.mean(0))
    (root / "a.b3dm").write_bytes(b3dm(glb(_yup(E - rtc), F, UV, img), rtc))
    # b: a tile transform from its ENU frame, positions ENU, y-up
    V, F, UV, img = parts["b"]
    E = to_ecef(V)
    T = enu_frame(np.round(E.mean(0)))
    local = (np.linalg.inv(T) @ np.column_stack([E, np.ones(len(E))]).T).T[:, :3]
    (root / "b.glb").write_bytes(glb(_yup(local), F, UV, img))
    # c: external tileset, its root translated; a node matrix (a 2 m shift along glTF y, undone in positions)
    V, F, UV, img = parts["c"]
    E = to_ecef(V)
    shift = np.round(E.mean(0))
    node = np.eye(4)
    node[1, 3] = 2.0
    pos = _yup(E - shift) - [0.0, 2.0, 0.0]
    (root / "sub" / "c.glb").write_bytes(glb(pos, F, UV, img, draco=True, node_matrix=node))
    tr = np.eye(4)
    tr[:3, 3] = shift
    (root / "sub" / "tileset.json").write_text(json.dumps({"asset": {"version": version}, "geometricError": 1.0,
                                                           "root": _tile("c.glb", 0.0, tr)}))
    # the root's coarse content: all three, 5 m higher, one b3dm with CESIUM_RTC
    coarse = [height_field(x0, y0, sx, sy, 4, seed, 32, lift=5.0) for x0, y0, sx, sy, seed in PARTS.values()]
    Vc = np.concatenate([c[0] for c in coarse])
    Fc = np.concatenate([c[1] + sum(len(p[0]) for p in coarse[:i]) for i, c in enumerate(coarse)])
    UVc = np.concatenate([c[2] for c in coarse])
    Ec = to_ecef(Vc)
    (root / "coarse.b3dm").write_bytes(b3dm(glb(_yup(Ec - centre), Fc, UVc, coarse[0][3], rtc_ext=centre)))
    kids = [_tile("a.b3dm", 0.0), _tile("b.glb", 0.0, T), _tile("sub/tileset.json", 0.5)]
    if broken:
        good = (root / "a.b3dm").read_bytes()
        (root / "bad.b3dm").write_bytes(good[:8] + struct.pack("<I", len(good) + 7) + good[12:])
        (root / "cloud.pnts").write_bytes(b"pnts" + struct.pack("<6I", 1, 28, 0, 0, 0, 0))
        kids += [_tile("bad.b3dm", 0.0), _tile("cloud.pnts", 0.0)]
    box = [float(v) for v in centre] + [100.0, 0, 0, 0, 100.0, 0, 0, 0, 100.0]
    ts = {"asset": {"version": version}, "geometricError": 50.0,
          "root": {**_tile("coarse.b3dm", 10.0, None, kids, "REPLACE"), "boundingVolume": {"box": box}}}
    (root / "tileset.json").write_text(json.dumps(ts))
    return parts


def build_grid_tileset(root: Path, nx: int, ny: int, tile_m: float = 100.0, quads: int = 48, tex_px: int = 512):
    """An nx x ny tileset of b3dm leaves (each a textured height field with RTC_CENTER, a texture of its own)
    under one root: what bench/import.py imports at growing sizes."""
    root.mkdir(parents=True, exist_ok=True)
    kids = []
    for j in range(ny):
        for i in range(nx):
            V, F, UV, img = height_field((i - nx / 2) * tile_m, (j - ny / 2) * tile_m, tile_m, tile_m, quads,
                                         j * nx + i + 7, tex_px)
            E = to_ecef(V)
            rtc = np.round(E.mean(0))
            name = f"t{i:03d}_{j:03d}.b3dm"
            (root / name).write_bytes(b3dm(glb(_yup(E - rtc), F, UV, img), rtc))
            kids.append(_tile(name, 0.0))
    centre = to_ecef(np.array([[0.0, 0.0, 0.0]]))[0]
    box = [float(v) for v in centre] + [tile_m * nx, 0, 0, 0, tile_m * ny, 0, 0, 0, 100.0]
    ts = {"asset": {"version": "1.0"}, "geometricError": 50.0,
          "root": {"boundingVolume": {"box": box}, "geometricError": 10.0, "refine": "REPLACE", "children": kids}}
    (root / "tileset.json").write_text(json.dumps(ts))


# ------------------------------------------------------------------- what real tilers write (gltfpack)
#: the linear base colour of the source's boxes (glTF factors are linear: it is about sRGB (122, 173, 158))
BOX_FACTOR = (0.195, 0.42, 0.343)
#: where the boxes stand (local east, north of the tile's ENU frame), one mesh instanced four times
BOX_AT = ((-20.0, 12.0), (-8.0, 12.0), (4.0, 12.0), (16.0, 12.0))


def box(sx, sy, sz):
    """(V, F) of an axis-aligned box over [0, sx] x [0, sy] x [0, sz], z up, faces outward."""
    V = np.array([[x, y, z] for z in (0, sz) for y in (0, sy) for x in (0, sx)], np.float64)
    F = np.array([[0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6], [0, 1, 4], [1, 5, 4],
                  [2, 6, 3], [3, 6, 7], [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5]], np.int64)
    return V, F


def source_parts():
    """The source scene of the gltfpack fixtures, in a local ENU frame (z up, metres): a textured height
    field (a smooth texture, so that a block codec keeps it within a DN or two), a flat square coloured by
    its vertices (linear COLOR_0, a smooth field) and four instances of one box with a linear base colour
    factor. [(kind, V, F, UV or None, img or None, factor, vcol (linear) or None, placements)]."""
    V, F, UV, img = height_field(-30.0, -30.0, 60.0, 36.0, 16, 5, 128)
    img = cv2.GaussianBlur(img, (0, 0), 4.0)
    out = [("field", V, F.astype(np.int64), UV, img, (1.0, 1.0, 1.0), None, [(0.0, 0.0)])]
    g = np.linspace(0.0, 1.0, 9)
    gx, gy = np.meshgrid(g, g)
    Vq = np.column_stack([-30.0 + 24.0 * gx.ravel(), 20.0 + 10.0 * gy.ravel(), np.full(gx.size, 3.0)])
    idx = np.arange(81).reshape(9, 9)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    Fq = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])])
    vcol = np.column_stack([0.05 + 0.9 * gx.ravel(), 0.2 + 0.6 * gy.ravel(), np.full(gx.size, 0.3)])
    out.append(("square", Vq, Fq, None, None, (1.0, 1.0, 1.0), vcol, [(0.0, 0.0)]))
    Vb, Fb = box(6.0, 5.0, 8.0)
    out.append(("box", Vb + [0.0, 0.0, 6.0], Fb, None, None, BOX_FACTOR, None, list(BOX_AT)))
    return out


def multi_glb(parts) -> bytes:
    """A binary glTF of ``parts`` (as :func:`source_parts` gives them, positions z up: written y up), one
    mesh per part and a node per placement (a translation), no extensions: what a tiler packs."""
    views, accessors, blob, images, textures, materials, meshes, nodes = [], [], b"", [], [], [], [], []

    def add(data: bytes, target=None):
        nonlocal blob
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(data),
                      **({"target": target} if target else {})})
        blob += _pad(data)
        return len(views) - 1

    def acc(arr, ctype, kind, target=34962):
        a = {"bufferView": add(arr.tobytes(), target), "componentType": ctype, "count": len(arr), "type": kind}
        if kind == "VEC3" and ctype == 5126:
            a.update(min=arr.min(0).tolist(), max=arr.max(0).tolist())
        accessors.append(a)
        return len(accessors) - 1

    for name, V, F, UV, img, factor, vcol, at in parts:
        prim = {"attributes": {"POSITION": acc(np.asarray(_yup(V), np.float32), 5126, "VEC3")},
                "indices": acc(np.asarray(F, np.uint32).reshape(-1), 5125, "SCALAR", 34963), "mode": 4}
        pbr = {"baseColorFactor": [*map(float, factor), 1.0], "metallicFactor": 0.0}
        if img is not None:
            prim["attributes"]["TEXCOORD_0"] = acc(np.asarray(UV, np.float32), 5126, "VEC2")
            images.append({"bufferView": add(cv2.imencode(".png", img[..., ::-1])[1].tobytes()),
                           "mimeType": "image/png"})
            textures.append({"source": len(images) - 1})
            pbr["baseColorTexture"] = {"index": len(textures) - 1}
        if vcol is not None:
            prim["attributes"]["COLOR_0"] = acc(np.asarray(vcol, np.float32), 5126, "VEC3")
        materials.append({"name": name, "pbrMetallicRoughness": pbr})
        prim["material"] = len(materials) - 1
        meshes.append({"name": name, "primitives": [prim]})
        for x, y in at:
            nodes.append({"name": f"{name}{len(nodes)}", "mesh": len(meshes) - 1, "translation": [x, 0.0, -y]})
    doc = {"asset": {"version": "2.0"}, "scene": 0, "scenes": [{"nodes": list(range(len(nodes)))}],
           "nodes": nodes, "meshes": meshes, "accessors": accessors, "bufferViews": views,
           "buffers": [{"byteLength": len(blob)}], "images": images, "textures": textures,
           "samplers": [], "materials": materials}
    js = _pad(json.dumps(doc).encode(), b" ")
    body = struct.pack("<I4s", len(js), b"JSON") + js + struct.pack("<I4s", len(blob), b"BIN\x00") + blob
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def enu_tileset(root: Path, content: str, version: str = "1.1"):
    """A one-tile tileset whose content ``content`` sits in the ENU frame at ORIGIN_UTM's local origin."""
    T = enu_frame(to_ecef(np.zeros((1, 3)))[0])
    doc = {"asset": {"version": version}, "geometricError": 10.0,
           "root": {"boundingVolume": {"box": [0, 0, 0, 60, 0, 0, 0, 60, 0, 0, 0, 30]}, "geometricError": 0.0,
                    "refine": "REPLACE", "transform": T.T.reshape(-1).tolist(), "content": {"uri": content}}}
    (root / "tileset.json").write_text(json.dumps(doc))
    return root / "tileset.json"


def source_in_utm(V_enu):
    """Vertices of the ENU frame at ORIGIN_UTM's local origin in local UTM metres (through ECEF: pyproj)."""
    from pyproj import CRS, Transformer
    T = enu_frame(to_ecef(np.zeros((1, 3)))[0])
    E = V_enu @ T[:3, :3].T + T[:3, 3]
    tr = Transformer.from_crs(CRS("EPSG:4978"), CRS("EPSG:32650").to_3d(), always_xy=True)
    return np.column_stack(tr.transform(E[:, 0], E[:, 1], E[:, 2])) - np.asarray(ORIGIN_UTM)


# ------------------------------------------------------------------------- implicit tiling (3D Tiles 1.1)
def _subtree_bytes(tile_bits, content_bits, child_bits) -> bytes:
    """A binary subtree (``subt``) of availability bitstreams (lists of 0/1 in Morton order), or constants
    where a list is all one value."""
    blob, views, doc = b"", [], {"buffers": [], "bufferViews": []}

    def spec(bits):
        nonlocal blob
        if len(set(bits)) == 1:
            return {"constant": int(bits[0])}
        packed = np.packbits(np.asarray(bits, np.uint8), bitorder="little").tobytes()
        views.append({"buffer": 0, "byteOffset": len(blob), "byteLength": len(packed)})
        blob += packed + b"\0" * ((8 - len(packed) % 8) % 8)
        return {"bitstream": len(views) - 1, "availableCount": int(sum(bits))}
    doc["tileAvailability"] = spec(tile_bits)
    doc["contentAvailability"] = [spec(content_bits)]
    doc["childSubtreeAvailability"] = spec(child_bits)
    if views:
        doc["buffers"] = [{"byteLength": len(blob)}]
        doc["bufferViews"] = views
    else:
        del doc["buffers"], doc["bufferViews"]
    js = json.dumps(doc).encode()
    js += b" " * ((8 - len(js) % 8) % 8)
    return struct.pack("<4sIQQ", b"subt", 1, len(js), len(blob)) + js + blob


def _morton2(x, y):
    return sum((((x >> i) & 1) << (2 * i)) | (((y >> i) & 1) << (2 * i + 1)) for i in range(8))


def build_implicit_tileset(root: Path, octree: bool = False, half_m: float = 40.0, n: int = 8):
    """A 3D Tiles 1.1 implicit quadtree (or octree, its tiles all in the lower half) over an 80 x 80 m square
    in the ENU frame at ORIGIN_UTM's local origin, subtreeLevels 2, availableLevels 3: the root (a coarse
    content 5 m up), its four children with content, and below the first of them (level 1, x 0, y 0) four
    tiles in four child subtrees. REPLACE: the leaves are level 1's tiles (1,1,0), (1,0,1), (1,1,1) and level
    2's (2,0..1,0..1). Returns {(level, x, y): (V local ENU, F, UV, img)} of every content written."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "content").mkdir(exist_ok=True)
    (root / "subtrees").mkdir(exist_ok=True)
    made = {}

    def content(level, x, y, lift=0.0):
        side = 2 * half_m / 2 ** level
        x0, y0 = -half_m + x * side, -half_m + y * side
        V, F, UV, img = height_field(x0, y0, side, side, n, 11 + 7 * level + 3 * x + y, 64, lift)
        made[(level, x, y)] = (V, F, UV, img)
        z = "_0" if octree else ""
        (root / "content" / f"{level}_{x}_{y}{z}.glb").write_bytes(glb(_yup(V), F, UV, img))
    content(0, 0, 0, lift=5.0)
    for y in (0, 1):
        for x in (0, 1):
            content(1, x, y)
            if (x, y) == (0, 0):
                for cy in (0, 1):
                    for cx in (0, 1):
                        content(2, cx, cy)
    per = 8 if octree else 4
    # the root subtree: levels 0 and 1 (octree: only z = 0 children)
    tiles = [0] * (1 + per)
    tiles[0] = 1
    for y in (0, 1):
        for x in (0, 1):
            tiles[1 + (_morton2(x, y) if not octree else (x | (y << 1)))] = 1
    child = [0] * (per * per)
    for cy in (0, 1):
        for cx in (0, 1):
            child[_morton2(cx, cy) if not octree else (cx | (cy << 1) | 0)] = 1
    z = "_0" if octree else ""
    (root / "subtrees" / f"0_0_0{z}.subtree").write_bytes(_subtree_bytes(tiles, tiles, child))
    for cy in (0, 1):
        for cx in (0, 1):
            one = [1] + [0] * per
            (root / "subtrees" / f"2_{cx}_{cy}{z}.subtree").write_bytes(_subtree_bytes(one, one, [0] * (per * per)))
    T = enu_frame(to_ecef(np.zeros((1, 3)))[0])
    tpl = "{level}_{x}_{y}_{z}" if octree else "{level}_{x}_{y}"
    doc = {"asset": {"version": "1.1"}, "geometricError": 20.0,
           "root": {"boundingVolume": {"box": [0, 0, 10, half_m, 0, 0, 0, half_m, 0, 0, 0, 20]},
                    "geometricError": 8.0, "refine": "REPLACE", "transform": T.T.reshape(-1).tolist(),
                    "content": {"uri": f"content/{tpl}.glb"},
                    "implicitTiling": {"subdivisionScheme": "OCTREE" if octree else "QUADTREE",
                                       "subtreeLevels": 2, "availableLevels": 3,
                                       "subtrees": {"uri": f"subtrees/{tpl}.subtree"}}}}
    (root / "tileset.json").write_text(json.dumps(doc))
    return made


# ----------------------------------------------------------------- a quadtree of explicit tiles (a city)
def build_quadtree_tileset(root: Path, size_m: float = 800.0, levels: int = 3, quads: int = 6, tex_px: int = 32):
    """An explicit quadtree tileset over a size_m square centred on ORIGIN_UTM's local origin (ENU frame), as
    photogrammetry tilers write one: every tile has content (inner tiles a coarse grid 3 m higher; REPLACE),
    box volumes in the ENU frame, geometric errors halving from 2^levels m down to 0 at the leaves
    (level ``levels``: 4^levels leaves). Returns {(level, i, j): (x0, y0, side)} of every content."""
    root.mkdir(parents=True, exist_ok=True)
    (root / "t").mkdir(exist_ok=True)
    made = {}

    def tile(level, i, j):
        side = size_m / 2 ** level
        x0, y0 = -size_m / 2 + i * side, -size_m / 2 + j * side
        leaf = level == levels
        V, F, UV, img = height_field(x0, y0, side, side, quads, 100 + level * 1000 + j * 2 ** level + i, tex_px,
                                     0.0 if leaf else 3.0)
        name = f"t/{level}_{i}_{j}.glb"
        (root / name).write_bytes(glb(_yup(V), F, UV, img))
        made[(level, i, j)] = (x0, y0, side)
        t = {"boundingVolume": {"box": [x0 + side / 2, y0 + side / 2, 10.0, side / 2, 0, 0, 0, side / 2, 0, 0, 0, 30.0]},
             "geometricError": 0.0 if leaf else float(2 ** (levels - level)), "content": {"uri": name}}
        if not leaf:
            t["children"] = [tile(level + 1, 2 * i + di, 2 * j + dj) for dj in (0, 1) for di in (0, 1)]
        return t
    r = tile(0, 0, 0)
    T = enu_frame(to_ecef(np.zeros((1, 3)))[0])
    r.update(refine="REPLACE", transform=T.T.reshape(-1).tolist())
    (root / "tileset.json").write_text(json.dumps({"asset": {"version": "1.0"}, "geometricError": 64.0, "root": r}))
    return made
