"""Meshes from files (OBJ + MTL + texture, GLB, PLY with vertex colours) rendered like the source geometry,
and the same model at UTM-like coordinates rendered exactly like it at the origin."""
import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.radiometry import linear_from_srgb, srgb8_from_linear
from whugen.render import render_frame
from whugen.scene.core import single_texture_scene
from whugen.scene.mesh import load_meshes


def checker(n=64, k=8):
    t = np.zeros((n, n, 3), np.uint8)
    t[(np.add.outer(np.arange(n) // k, np.arange(n) // k) % 2) == 1] = (230, 200, 40)
    t[(np.add.outer(np.arange(n) // k, np.arange(n) // k) % 2) == 0] = (20, 60, 160)
    return t


def write_obj(folder, offset=(0.0, 0.0, 0.0), texture=True):
    """Two planes (ground and a raised roof), written by hand: OBJ, MTL and a PNG texture."""
    import cv2
    ox, oy, oz = offset
    V = [(-50, -50, 0), (50, -50, 0), (50, 50, 0), (-50, 50, 0), (-10, -10, 12.5), (10, -10, 12.5), (10, 10, 12.5),
         (-10, 10, 12.5)]
    VT = [(0, 0), (1, 0), (1, 1), (0, 1)]
    lines = ["mtllib m.mtl", "usemtl tex"] if texture else []
    lines += [f"v {x + ox:.6f} {y + oy:.6f} {z + oz:.6f}" for x, y, z in V]
    lines += [f"vt {u} {v}" for u, v in VT]
    lines += ["f 1/1 2/2 3/3", "f 1/1 3/3 4/4", "f 5/1 6/2 7/3", "f 5/1 7/3 8/4"]
    (folder / "m.obj").write_text("\n".join(lines) + "\n")
    if texture:
        (folder / "m.mtl").write_text("newmtl tex\nKd 1 1 1\nmap_Kd tex.png\n")
        cv2.imwrite(str(folder / "tex.png"), checker()[:, :, ::-1])
    F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    UV = np.array([[0, 1], [1, 1], [1, 0], [0, 0]] * 2, float)     # v flipped: image rows from the top
    return np.array(V, float), F, UV


def test_obj_with_texture_renders_like_the_source(tmp_path):
    V, F, UV = write_obj(tmp_path)
    sc = load_meshes([tmp_path / "m.obj"])
    assert sc.meta["origin"] == [0.0, 0.0, 0.0] and sc.n_faces == 4
    ref = single_texture_scene(V, F, UV, checker())
    ref.materials[0, 5] = 1
    cam = Camera.nadir([3.3, -2.1, 500.0], 5000.0, 480, 360)
    a, b = render_frame(sc, cam), render_frame(ref, cam)
    assert np.array_equal(a.depth_m, b.depth_m)
    assert (np.abs(a.rgb.astype(int) - b.rgb).max(axis=-1) <= 1).mean() > 0.999
    roof = np.abs(a.depth_m - (500.0 - 12.5)) <= 1 / 64
    assert roof.sum() > 1000
    # the roof shows the texture's two colours (blends only along the checker edges)
    yellow = (np.abs(a.rgb[roof].astype(int) - (230, 200, 40)).max(axis=-1) <= 2).mean()
    blue = (np.abs(a.rgb[roof].astype(int) - (20, 60, 160)).max(axis=-1) <= 2).mean()
    assert yellow > 0.3 and blue > 0.3


def test_utm_coordinates_render_identically_after_recentring(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    write_obj(tmp_path / "a")
    write_obj(tmp_path / "b", offset=(500000.0, 3300000.0, 0.0))
    at0 = load_meshes([tmp_path / "a" / "m.obj"], origin=(0.0, 0.0, 0.0))
    utm = load_meshes([tmp_path / "b" / "m.obj"], crs="EPSG:32650")
    assert utm.meta["origin"] == [500000.0, 3300000.0, 0.0] and utm.meta["crs"] == "EPSG:32650"
    assert np.abs(utm.vertices).max() < 100          # float32 only after recentring
    cam = Camera.nadir([1.7, 2.9, 550.0], 5500.0, 400, 400)
    a, b = render_frame(at0, cam), render_frame(utm, cam)
    assert a.valid.all() and np.abs(a.depth_m - b.depth_m).max() <= 1 / 64
    assert np.array_equal(a.rgb, b.rgb)


def test_glb_and_vertex_coloured_ply(tmp_path):
    import trimesh
    from PIL import Image
    V, F, UV = write_obj(tmp_path)
    tex = Image.fromarray(checker())
    uv_gl = np.column_stack([UV[:, 0], 1 - UV[:, 1]])
    # (a SimpleMaterial would be written with baseColorFactor 0.4, which glTF multiplies the texture by)
    mat = trimesh.visual.material.PBRMaterial(baseColorTexture=tex, baseColorFactor=[1.0, 1.0, 1.0, 1.0])
    m = trimesh.Trimesh(V, F, visual=trimesh.visual.TextureVisuals(uv=uv_gl, material=mat), process=False)
    m.export(tmp_path / "m.glb")           # trimesh writes the coordinates as they are: a z-up glTF
    glb = load_meshes([tmp_path / "m.glb"], origin=(0, 0, 0), up="z")
    obj = load_meshes([tmp_path / "m.obj"], origin=(0, 0, 0))
    cam = Camera.nadir([0.0, 0.0, 500.0], 5000.0, 300, 300)
    a, b = render_frame(glb, cam), render_frame(obj, cam)
    assert np.array_equal(a.depth_m, b.depth_m)
    assert (np.abs(a.rgb.astype(int) - b.rgb).max(axis=-1) <= 2).mean() > 0.99
    cols = np.tile([[200, 40, 40, 255]], (len(V), 1)).astype(np.uint8)
    trimesh.Trimesh(V, F, vertex_colors=cols, process=False).export(tmp_path / "c.ply")
    ply = load_meshes([tmp_path / "c.ply"], origin=(0, 0, 0))
    c = render_frame(ply, cam)
    assert np.array_equal(c.depth_m, b.depth_m)
    assert np.abs(c.rgb[150, 150].astype(int) - [200, 40, 40]).max() <= 2


def test_y_up_and_scale(tmp_path):
    write_obj(tmp_path, texture=False)
    text = (tmp_path / "m.obj").read_text().splitlines()
    out = []
    for ln in text:       # rewrite as Y-up, in centimetres
        if ln.startswith("v "):
            x, y, z = map(float, ln.split()[1:])
            ln = f"v {x * 100} {z * 100} {-y * 100}"
        out.append(ln)
    (tmp_path / "y.obj").write_text("\n".join(out) + "\n")
    a = load_meshes([tmp_path / "m.obj"], origin=(0, 0, 0))
    b = load_meshes([tmp_path / "y.obj"], up="y", scale=0.01, origin=(0, 0, 0))
    assert np.allclose(np.sort(a.vertices, axis=0), np.sort(b.vertices, axis=0), atol=1e-4)


@pytest.mark.parametrize("content,msg", [
    ("", "empty|cannot read"),
    ("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "NaN"),
])
def test_bad_meshes_are_refused(tmp_path, content, msg):
    p = tmp_path / "bad.obj"
    p.write_text(content)
    with pytest.raises(WhugenError, match=msg) as e:
        load_meshes([p])
    assert str(p) in str(e.value)


def test_missing_texture_is_refused(tmp_path):
    write_obj(tmp_path)
    (tmp_path / "tex.png").unlink()
    with pytest.raises(WhugenError, match="texture") as e:
        load_meshes([tmp_path / "m.obj"])
    assert "m.obj" in str(e.value)


def test_scene_import_command(tmp_path, capsys):
    from whugen.cli import main
    write_obj(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(["scene", "import", str(tmp_path / "m.obj"), "-o", str(tmp_path / "s"), "--crs", "EPSG:4547", "--quiet"])
    assert e.value.code == 0
    from whugen.scene.core import Scene
    sc = Scene.load(tmp_path / "s")
    assert sc.n_faces == 4 and sc.meta["crs"] == "EPSG:4547"
    (tmp_path / "bad.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    with pytest.raises(SystemExit) as e:
        main(["scene", "import", str(tmp_path / "bad.obj"), "-o", str(tmp_path / "s2")])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and "bad.obj" in err[0] and "NaN" in err[0]
    assert not (tmp_path / "s2").exists()


def test_off_file_and_a_folder_of_tiles(tmp_path):
    import trimesh
    V, F, _ = write_obj(tmp_path, texture=False)
    (tmp_path / "tiles").mkdir()
    trimesh.Trimesh(V[:4], F[:2], process=False).export(tmp_path / "tiles" / "ground.off")
    trimesh.Trimesh(V[4:], F[2:] - 4, process=False).export(tmp_path / "tiles" / "roof.off")
    sc = load_meshes([tmp_path / "tiles"], origin=(0, 0, 0))
    assert sc.n_faces == 4 and len(sc.meta["sources"]) == 2
    whole = load_meshes([tmp_path / "m.obj"], origin=(0, 0, 0))
    cam = Camera.nadir([0.0, 0.0, 500.0], 5000.0, 300, 300)
    assert np.array_equal(render_frame(sc, cam).depth_m, render_frame(whole, cam).depth_m)


def test_obj_material_colours_and_face_coloured_ply(tmp_path):
    """Colours without textures: OBJ Kd, glTF base colour, PLY face colours render in their colours."""
    import trimesh
    (tmp_path / "k.mtl").write_text("newmtl red\nKd 0.8 0.1 0.1\nnewmtl blue\nKd 0.1 0.2 0.9\n")
    (tmp_path / "k.obj").write_text("mtllib k.mtl\nv 0 0 0\nv 10 0 0\nv 10 10 0\nv 0 10 0\nv 20 0 0\nv 20 10 0\n"
                                    "usemtl red\nf 1 2 3\nf 1 3 4\nusemtl blue\nf 2 5 6\nf 2 6 3\n")
    sc = load_meshes([tmp_path / "k.obj"], origin=(0, 0, 0))
    fr = render_frame(sc, Camera.nadir([10, 5, 100], 200, 100, 60))
    assert np.abs(fr.rgb[30, 40].astype(int) - [204, 26, 26]).max() <= 2        # x = 5 m: red
    assert np.abs(fr.rgb[30, 60].astype(int) - [26, 51, 230]).max() <= 2        # x = 15 m: blue
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3]])
    trimesh.Trimesh(V, F, face_colors=[[250, 10, 10, 255], [10, 250, 10, 255]], process=False).export(tmp_path / "f.ply")
    fr = render_frame(load_meshes([tmp_path / "f.ply"], origin=(0, 0, 0)), Camera.nadir([0.5, 0.5, 10], 200, 40, 40))
    assert np.abs(fr.rgb[26, 26].astype(int) - [250, 10, 10]).max() <= 2        # (0.8, 0.2): below the diagonal
    assert np.abs(fr.rgb[12, 12].astype(int) - [10, 250, 10]).max() <= 2
    mat = trimesh.visual.material.PBRMaterial(baseColorFactor=[0.2, 0.6, 0.3, 1.0])
    trimesh.Trimesh(V, F, visual=trimesh.visual.TextureVisuals(material=mat), process=False).export(tmp_path / "g.glb")
    fr = render_frame(load_meshes([tmp_path / "g.glb"], origin=(0, 0, 0), up="z"),
                      Camera.nadir([0.5, 0.5, 10], 200, 40, 40))
    # glTF's baseColorFactor is linear light: (0.2, 0.6, 0.3) is sRGB (124, 203, 149), not (51, 153, 77)
    assert np.abs(fr.rgb[20, 20].astype(int) - [124, 203, 149]).max() <= 2


def test_vertex_colours_blend_across_a_face(tmp_path):
    """A triangle whose corners have different colours renders the barycentric blend of them (a smooth colour
    field, as photogrammetric vertex colours are: c1 + c2 - c0 stays in 0-255, so the bake is exact)."""
    import trimesh
    V = np.array([[0, 0, 0], [40, 0, 0], [0, 40, 0]], float)
    cols = np.array([[120, 60, 200, 255], [230, 40, 150, 255], [90, 220, 110, 255]], np.uint8)
    trimesh.Trimesh(V, [[0, 1, 2]], vertex_colors=cols, process=False).export(tmp_path / "v.ply")
    sc = load_meshes([tmp_path / "v.ply"], origin=(0, 0, 0))
    cam = Camera.nadir([20.0, 20.0, 100.0], 400.0, 400, 400)         # 0.25 m a pixel
    fr = render_frame(sc, cam)
    for b in ((0.6, 0.3, 0.1), (1 / 3, 1 / 3, 1 / 3), (0.1, 0.1, 0.8), (0.2, 0.7, 0.1)):
        X = np.asarray(b) @ V
        u, v, _ = cam.project(X[None])
        got = fr.rgb[int(round(v[0])), int(round(u[0]))].astype(float)
        # blended in light, as a camera sees a surface whose colour runs from vertex to vertex
        want = srgb8_from_linear(np.asarray(b) @ linear_from_srgb(cols[:, :3] / 255.0)).astype(float)
        assert np.abs(got - want).max() <= 4, (b, got, want)


def _glb_with_bin_length(src, dst, delta):
    """``src`` GLB written again with buffer 0's byteLength off by ``delta`` bytes (the JSON re-padded)."""
    import json
    import struct
    data = src.read_bytes()
    n = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    doc["buffers"][0]["byteLength"] += delta
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    rest = data[20 + n:]
    body = struct.pack("<I4s", len(js), b"JSON") + js + rest
    dst.write_bytes(struct.pack("<4sII", b"glTF", 2, 12 + len(body)) + body)


@pytest.mark.parametrize("delta", [64, -64])
def test_a_glb_whose_buffer_length_is_not_its_bin_chunk_is_refused(tmp_path, delta):
    """#40 item 8: through the mesh import (trimesh) and the 3D Tiles reader alike."""
    import trimesh
    from whugen.formats.glb import read_glb
    box = trimesh.creation.box((2, 2, 2))
    box.export(tmp_path / "good.glb")
    assert read_glb((tmp_path / "good.glb").read_bytes(), "good.glb")[1] is not None
    bad = tmp_path / "bad.glb"
    _glb_with_bin_length(tmp_path / "good.glb", bad, delta)
    with pytest.raises(WhugenError, match=r"bad\.glb: buffer 0's byteLength is \d+, its BIN chunk \d+ bytes") as e:
        load_meshes([bad], origin=(0, 0, 0))
    assert "\n" not in str(e.value)
    with pytest.raises(WhugenError, match="byteLength"):
        read_glb(bad.read_bytes(), bad)
    load_meshes([tmp_path / "good.glb"], origin=(0, 0, 0))
