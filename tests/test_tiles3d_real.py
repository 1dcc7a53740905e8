"""3D Tiles content as real tilers write it (#41 items 1-4, 6, 7): one source scene (tests/tilesets.py
source_parts: a textured height field, a square of linear vertex colours, one box mesh placed four times
with a linear base colour) packed by gltfpack 1.3 (tests/data/gltfpack, made by
tests/fixtures/make_gltfpack.py): quantized with texture transforms, meshopt-compressed (EXT and KHR),
with KTX2 textures, with GPU instancing. Each imports and renders with the source's depth (1/64 m) and the
colours worked out by hand in the right colour space (3 DN): the texture's sRGB values, the box's linear
factor encoded, the square's linear vertex colours blended in light and encoded."""
from __future__ import annotations

import json
import shutil
import struct
from pathlib import Path

import cv2
import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.radiometry import srgb8_from_linear
from whugen.render import render_frame
from whugen.scene.core import open_scene
from whugen.steps.imports import import_scene

from tilesets import BOX_AT, BOX_FACTOR, ORIGIN_UTM, enu_tileset, source_in_utm, source_parts

DATA = Path(__file__).parent / "data" / "gltfpack"
VARIANTS = ["quantized", "meshopt", "meshopt_khr", "ktx2", "instanced"]
#: the camera: 250 m above the local origin, nadir, 0.2 m pixels
HEIGHT_M, F_PX, SIZE = 250.0, 1250.0, (400, 300)


def _camera(origin_local):
    return Camera.nadir(np.array([0.0, 0.0, HEIGHT_M]) - np.asarray(origin_local), F_PX, *SIZE)


def _render(store):
    sc = open_scene(store)
    cam = _camera(np.asarray(sc.meta["origin"]) - np.asarray(ORIGIN_UTM))
    sc = sc.for_camera(cam) if hasattr(sc, "for_camera") else sc
    return render_frame(sc, cam), cam, np.asarray(sc.meta["origin"]) - np.asarray(ORIGIN_UTM)


def _reference_obj(folder: Path, texture=None) -> Path:
    """The source scene in local UTM metres as one OBJ: the field with its texture (or ``texture``), the square
    and boxes magenta (their colours are checked by hand)."""
    folder.mkdir(parents=True, exist_ok=True)
    lines, mtl, nv, nt = ["mtllib ref.mtl"], ["newmtl grey\nKd 1 0 1\n"], 0, 0
    for name, V, F, UV, img, _f, _c, at in source_parts():
        for x, y in at:
            W = source_in_utm(V + [x, y, 0.0]) + np.asarray(ORIGIN_UTM)
            lines.append("usemtl " + ("tex" if img is not None else "grey"))
            lines += [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in W]
            if img is not None:
                cv2.imwrite(str(folder / "ref.png"), (img if texture is None else texture)[..., ::-1])
                mtl.append("newmtl tex\nKd 1 1 1\nmap_Kd ref.png\n")
                lines += [f"vt {u:.7f} {1.0 - v:.7f}" for u, v in UV]
                lines += [f"f {a}/{a - nv + nt} {b}/{b - nv + nt} {c}/{c - nv + nt}" for a, b, c in (F + 1 + nv).tolist()]
                nt += len(UV)
            else:
                lines += [f"f {a} {b} {c}" for a, b, c in (F + 1 + nv).tolist()]
            nv += len(W)
    (folder / "ref.mtl").write_text("\n".join(mtl))
    (folder / "ref.obj").write_text("\n".join(lines) + "\n")
    return folder / "ref.obj"


def _ktx2_texture():
    """The field's texture as Basis Universal itself decodes the KTX2 fixture's (UASTC is lossy: 2-4 DN on this
    texture; what the tiler lost is not the reader's to restore)."""
    import alktx2
    glb = (DATA / "ktx2.glb").read_bytes()
    doc, blob = _doc(glb)
    im = next(i for i in doc["images"] if i.get("mimeType") == "image/ktx2")
    v = doc["bufferViews"][im["bufferView"]]
    png, _ = alktx2.decode_ktx2_to_bytes(blob[v.get("byteOffset", 0):v.get("byteOffset", 0) + v["byteLength"]],
                                         format="png", lossless=True)
    return cv2.imdecode(np.frombuffer(png, np.uint8), cv2.IMREAD_COLOR)[..., ::-1]


@pytest.fixture(scope="module")
def references(tmp_path_factory):
    root = tmp_path_factory.mktemp("ref")
    made = {}

    def get(variant):
        key = "ktx2" if variant == "ktx2" else "png"
        if key not in made:
            obj = _reference_obj(root / f"obj-{key}", _ktx2_texture() if key == "ktx2" else None)
            import_scene([obj], root / f"store-{key}", origin=list(ORIGIN_UTM))
            made[key] = _render(root / f"store-{key}")[0]
        return made[key]
    return get


def _import(variant: str, tmp: Path) -> Path:
    ts = tmp / variant
    ts.mkdir()
    shutil.copy(DATA / f"{variant}.glb", ts / "content.glb")
    store = tmp / f"{variant}-store"
    res = import_scene([enu_tileset(ts, "content.glb")], store, crs="EPSG:32650")
    assert res["failed_tiles"] == [] and res["tiles"] == 1
    return store


@pytest.mark.parametrize("variant", VARIANTS)
def test_a_packed_tile_renders_like_its_source(variant, references, tmp_path):
    got, cam, origin = _render(_import(variant, tmp_path))
    ref = references(variant)
    both = got.valid & ref.valid
    assert ref.valid.mean() > 0.3 and (got.valid == ref.valid).mean() >= 0.999
    assert (np.abs(got.depth_m - ref.depth_m)[both] <= 1 / 64).mean() >= 0.999
    # where the surface is the field (3 DN of its texture)
    vv, uu = np.mgrid[0:SIZE[1], 0:SIZE[0]]
    P = cam.backproject(uu, vv, got.depth_m) + origin        # (h, w, 3) local UTM metres, as pixel centres are
    x, y, z = P[..., 0], P[..., 1], P[..., 2]
    on_square = both & (np.abs(z - source_in_utm(np.array([[-18.0, 25.0, 3.0]]))[0, 2]) < 0.05) & \
        (x > -29.0) & (x < -7.0) & (y > 21.0) & (y < 29.0)
    on_box = both & (z > 12.0)
    magenta = (ref.rgb[..., 1].astype(int) < 40) & (ref.rgb[..., 0] > 200) & (ref.rgb[..., 2] > 200)
    field = both & ~magenta & (np.abs(got.depth_m - ref.depth_m) < 0.05)
    inner = cv2.erode(field.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    diff = np.abs(got.rgb.astype(int) - ref.rgb).max(axis=-1)
    assert inner.sum() > 20000 and (diff[inner] <= 3).mean() >= 0.999, (diff[inner] > 3).mean()
    # the boxes' tops: the linear factor, encoded (about (122, 173, 158), not (50, 108, 88))
    top = cv2.erode(on_box.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert top.sum() > 4 * 200
    want = srgb8_from_linear(np.array(BOX_FACTOR)).astype(int)
    assert np.abs(got.rgb[top].astype(int) - want).max() <= 3, (want, got.rgb[top][:3])
    # the square: the vertex colours blended in light at each point, then encoded
    sq = cv2.erode(on_square.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert sq.sum() > 3000
    gx = (x[sq] + 30.0) / 24.0
    gy = (y[sq] - 20.0) / 10.0
    lin = np.column_stack([0.05 + 0.9 * gx, 0.2 + 0.6 * gy, np.full(gx.size, 0.3)])
    err = np.abs(got.rgb[sq].astype(int) - srgb8_from_linear(lin).astype(int)).max(axis=-1)
    assert (err <= 3).mean() >= 0.999, np.percentile(err, [50, 99, 100])


def test_instancing_places_every_box(tmp_path):
    """EXT_mesh_gpu_instancing: the four boxes of the instanced fixture, each where the source put it (its
    top's centre within 2 cm)."""
    from whugen.scene.tiles3d import read_content
    prims = read_content(DATA / "instanced.glb")
    doc_nodes = json.loads((lambda d: d[20:20 + struct.unpack_from("<I", d, 12)[0]])((DATA / "instanced.glb").read_bytes()))["nodes"]
    assert any("EXT_mesh_gpu_instancing" in (n.get("extensions") or {}) for n in doc_nodes)
    boxes = [p for p in prims if np.allclose(p.rgb, BOX_FACTOR, atol=1e-3)]
    assert len(boxes) == 4
    tops = sorted((p.V[:, 0].min(), p.V[:, 1].min(), p.V[:, 2].max()) for p in boxes)
    for (x, y, z), (wx, wy) in zip(tops, sorted(BOX_AT)):
        assert abs(x - wx) < 0.02 and abs(y - wy) < 0.02 and abs(z - 14.0) < 0.02


def _doc(glb: bytes):
    n = struct.unpack_from("<I", glb, 12)[0]
    return json.loads(glb[20:20 + n]), glb[20 + n + 8:]


def _glb(doc, blob) -> bytes:
    js = json.dumps(doc).encode()
    js += b" " * ((4 - len(js) % 4) % 4)
    body = struct.pack("<I4s", len(js), b"JSON") + js + struct.pack("<I4s", len(blob), b"BIN\x00") + blob
    return struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body


def test_a_required_extension_whugen_does_not_read_is_refused(tmp_path):
    """#41 item 4: content requiring an extension whugen does not implement: one line naming the file and the
    extension, exit non-zero, nothing written."""
    import subprocess
    import sys
    doc, blob = _doc((DATA / "quantized.glb").read_bytes())
    doc["extensionsUsed"].append("KHR_materials_pbrSpecularGlossiness")
    doc["extensionsRequired"].append("KHR_materials_pbrSpecularGlossiness")
    (tmp_path / "ts").mkdir()
    (tmp_path / "ts" / "content.glb").write_bytes(_glb(doc, blob))
    ts = enu_tileset(tmp_path / "ts", "content.glb")
    r = subprocess.run([sys.executable, "-m", "whugen", "scene", "import", str(ts), "-o", str(tmp_path / "store")],
                       capture_output=True, text=True)
    err = r.stderr.strip().splitlines()
    assert r.returncode != 0 and len(err) == 1, r.stderr
    assert "content.glb" in err[0] and "KHR_materials_pbrSpecularGlossiness" in err[0]
    assert not (tmp_path / "store").exists()


def test_sparse_accessors_and_colour_0_are_read(tmp_path):
    """#41 item 4: a sparse accessor replaces its base's values at its indices (a base of zeros without a
    bufferView), and COLOR_0 (normalized bytes, VEC4) is read as linear colours."""
    from whugen.scene.tiles3d import read_content
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 0, -1], [1, 0, -1]], np.float32)
    moved = np.array([[5, 0, 0], [5, 0, -5]], np.float32)
    idx = np.array([1, 3], np.uint16)
    col = np.array([[255, 0, 0, 255], [0, 255, 0, 255], [0, 0, 255, 255], [128, 128, 128, 255]], np.uint8)
    F = np.array([0, 1, 2, 1, 3, 2], np.uint16)
    blob = V.tobytes() + moved.tobytes() + idx.tobytes() + col.tobytes() + F.tobytes()
    offs = np.cumsum([0, V.nbytes, moved.nbytes, idx.nbytes, col.nbytes])
    views = [{"buffer": 0, "byteOffset": int(o), "byteLength": int(n)}
             for o, n in zip(offs, [V.nbytes, moved.nbytes, idx.nbytes, col.nbytes, F.nbytes])]
    sparse = {"count": 2, "indices": {"bufferView": 2, "componentType": 5123}, "values": {"bufferView": 1}}
    doc = {"asset": {"version": "2.0"}, "buffers": [{"byteLength": len(blob)}], "bufferViews": views,
           "accessors": [{"bufferView": 0, "componentType": 5126, "count": 4, "type": "VEC3", "sparse": sparse},
                         {"componentType": 5126, "count": 4, "type": "VEC3", "sparse": sparse},
                         {"bufferView": 3, "componentType": 5121, "normalized": True, "count": 4, "type": "VEC4"},
                         {"bufferView": 4, "componentType": 5123, "count": 6, "type": "SCALAR"}],
           "meshes": [{"primitives": [{"attributes": {"POSITION": 0, "COLOR_0": 2}, "indices": 3},
                                      {"attributes": {"POSITION": 1}, "indices": 3}]}],
           "nodes": [{"mesh": 0}], "scenes": [{"nodes": [0]}], "scene": 0}
    pad = b"\0" * ((4 - len(blob) % 4) % 4)
    (tmp_path / "s.glb").write_bytes(_glb(doc, blob + pad))
    a, b = read_content(tmp_path / "s.glb")
    want = V.astype(np.float64)
    want[idx] = moved
    zeros = np.zeros((4, 3))
    zeros[idx] = moved
    z_up = lambda P: np.column_stack([P[:, 0], -P[:, 2], P[:, 1]])      # noqa: E731
    assert np.array_equal(a.V, z_up(want)) and np.array_equal(b.V, z_up(zeros))
    assert np.allclose(a.vcol, col[:, :3] / 255.0) and b.vcol is None
    bad = json.loads(json.dumps(doc))
    bad["accessors"][0]["sparse"]["count"] = 3
    (tmp_path / "bad.glb").write_bytes(_glb(bad, blob + pad))
    with pytest.raises(WhugenError, match=r"bad.glb: accessor 0's sparse"):
        read_content(tmp_path / "bad.glb")
