"""`whugen scene export` (#42 item 2): the built-in town, an OSGB store (real osgconv) and a 3D Tiles scene
exported as GLB (and OBJ) and imported again render the same depth (1/64 m) and colours (3 DN) with the
default area filter; classes go with the faces; PLY holds them as face properties; other tools (trimesh)
open every format; careless use ends in one line."""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.render import render_frame
from whugen.scene.core import open_scene
from whugen.steps.scene_export import export_scene
from whugen.steps.imports import import_scene


def _cams(centre, size_m):
    cx, cy = centre
    return [Camera.nadir([cx + 3.0, cy - 2.0, 2.2 * size_m], 1800.0, 420, 320),
            Camera.look_at([cx - size_m, cy - 0.8 * size_m, 1.1 * size_m], [cx, cy, 0.0], 1400.0, 420, 320)]


def _same(a_dir, b_dir, centre, size_m, classes=True):
    """Both scenes rendered from a nadir and an oblique camera agree in depth, colour and class."""
    A, B = open_scene(a_dir), open_scene(b_dir)
    assert np.allclose(A.meta["origin"], B.meta["origin"])
    for cam in _cams(centre, size_m):
        fa, fb = (render_frame(S.for_camera(cam) if hasattr(S, "for_camera") else S, cam, layers=("semantic",))
                  for S in (A, B))
        both = fa.valid & fb.valid
        assert fa.valid.mean() > 0.2 and (fa.valid == fb.valid).mean() >= 0.999
        assert (np.abs(fa.depth_m - fb.depth_m)[both] <= 1 / 64).mean() >= 0.999
        diff = np.abs(fa.rgb.astype(int) - fb.rgb).max(axis=-1)[both]
        assert (diff <= 3).mean() >= 0.99, (diff <= 3).mean()
        if classes:
            assert (fa.layers["semantic"] == fb.layers["semantic"])[both].mean() >= 0.999


@pytest.fixture(scope="module")
def town(tmp_path_factory):
    root = tmp_path_factory.mktemp("town")
    r = subprocess.run([sys.executable, "-m", "whugen", "scene", "synth", "-o", str(root / "town"), "--size", "160",
                        "--detail", "0.3", "-q"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    return root / "town"


@pytest.mark.parametrize("fmt", ["glb", "obj"])
def test_the_town_exported_and_imported_renders_the_same(town, tmp_path, fmt):
    out = tmp_path / f"town.{fmt}"
    r = subprocess.run([sys.executable, "-m", "whugen", "scene", "export", str(town), "-o", str(out)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    res = import_scene([out], tmp_path / "back")          # the origin and CRS the export recorded
    meta = json.loads((tmp_path / "back" / "scene.json").read_text())
    assert meta["crs"] == open_scene(town).meta["crs"]
    assert res["triangles"] == open_scene(town).n_faces
    _same(town, tmp_path / "back", (0.0, 0.0), 80.0, classes=False)   # (the town's texel labels stay behind)
    a, b = open_scene(town), open_scene(tmp_path / "back")
    b = b.load_all() if hasattr(b, "load_all") else b
    assert np.array_equal(np.bincount(a.face_class, minlength=256), np.bincount(b.face_class, minlength=256))


def test_an_osgb_store_and_a_3d_tiles_scene_round_trip(tmp_path):
    from productions import build_production
    from tilesets import build_tileset
    build_production(tmp_path / "prod", tmp_path / "src", 2, 2, tile_m=60.0, quads=8, tex_px=128)
    build_tileset(tmp_path / "ts", n=8)
    for name, src in (("osgb", tmp_path / "prod"), ("tiles", tmp_path / "ts" / "tileset.json")):
        store = tmp_path / f"{name}-store"
        import_scene([src], store)
        sc = open_scene(store)
        lo, hi = sc.bounds[0], sc.bounds[1]
        export_scene(store, tmp_path / f"{name}.glb")
        import_scene([tmp_path / f"{name}.glb"], tmp_path / f"{name}-back")
        _same(store, tmp_path / f"{name}-back", ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2),
              float(max(hi[0] - lo[0], hi[1] - lo[1])) / 2, classes=False)


def test_the_crs_frame_places_the_scene_in_its_crs(town, tmp_path):
    """--frame crs: the GLB's root node carries the origin (glTF y up: E, H, -N), so trimesh's world
    coordinates are the CRS's; OBJ and PLY hold the CRS coordinates themselves."""
    import trimesh
    sc = open_scene(town)
    E, N, H = sc.meta["origin"]
    for fmt in ("glb", "obj", "ply"):
        export_scene(town, tmp_path / f"c.{fmt}", frame="crs")
    g = trimesh.load(tmp_path / "c.glb", force="scene", process=False).to_geometry()
    lo = g.vertices.min(axis=0)
    assert abs(lo[0] - (E + sc.bounds[0, 0])) < 0.01 and abs(lo[1] - (H + sc.bounds[0, 2])) < 0.01
    o = trimesh.load(tmp_path / "c.obj", force="scene", process=False).to_geometry()
    assert abs(o.vertices[:, 1].min() - (N + sc.bounds[0, 1])) < 0.01
    p = trimesh.load(tmp_path / "c.ply", process=False)
    assert abs(p.vertices[:, 0].max() - (E + sc.bounds[1, 0])) < 0.01


def test_ply_holds_classes_and_instances_and_opens_in_trimesh(town, tmp_path):
    import trimesh
    sc = open_scene(town)
    res = export_scene(town, tmp_path / "t.ply")
    m = trimesh.load(tmp_path / "t.ply", process=False)
    assert len(m.faces) == sc.n_faces == res["faces"]
    face = m.metadata["_ply_raw"]["face"]["data"]
    assert np.array_equal(np.bincount(face["class"], minlength=256), np.bincount(sc.face_class, minlength=256))
    assert np.array_equal(np.sort(face["instance"]), np.sort(sc.face_instance))
    # each face's vertices are where the scene's are (faces written per material, in the scene's order)
    order = np.concatenate([np.flatnonzero(sc.face_material == k) for k in np.unique(sc.face_material)])
    assert np.allclose(m.vertices[m.faces], sc.vertices[sc.faces[order]], atol=1e-4)


def test_an_area_and_a_level(town, tmp_path):
    """--area keeps the faces whose centroids lie in it; --level halves the textures."""
    sc = open_scene(town)
    c = sc.vertices[sc.faces].astype(np.float64).mean(axis=1)
    inside = ((c[:, 0] >= -30) & (c[:, 0] < 20) & (c[:, 1] >= -10) & (c[:, 1] < 40)).sum()
    res = export_scene(town, tmp_path / "a.glb", area_xy=(-30, -10, 20, 40), level=2)
    assert res["faces"] == inside and 0 < inside < sc.n_faces
    from whugen.scene.tiles3d import read_content
    full = {p.material: p.img.shape for p in read_content(export_scene(town, tmp_path / "f.glb")["out"])}
    for p in read_content(tmp_path / "a.glb"):
        h, w = full[p.material][:2]
        assert p.img.shape[:2] == (max(1, h // 4), max(1, w // 4))


@pytest.mark.parametrize("args, msg", [
    (["-o", "{t}/x.stl"], "export writes .glb, .obj, .ply"),
    (["-o", "{t}/x.glb", "--area", "nan,0,1,1"], "--area must be four finite numbers"),
    (["-o", "{t}/x.glb", "--area", "5000,5000,5001,5001"], "no faces to export"),
    (["-o", "{t}/x.glb", "--level", "13"], "--level"),
    (["-o", "{t}/nowhere/x.glb"], "no such folder"),
])
def test_bad_exports_are_one_line_and_write_nothing(town, tmp_path, args, msg):
    r = subprocess.run([sys.executable, "-m", "whugen", "scene", "export", str(town)]
                       + [a.format(t=tmp_path) for a in args], capture_output=True, text=True)
    assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1 and msg in r.stderr, r.stderr
    assert not list(tmp_path.glob("x*"))


def test_an_existing_file_needs_overwrite(town, tmp_path):
    export_scene(town, tmp_path / "t.glb")
    before = (tmp_path / "t.glb").read_bytes()
    with pytest.raises(WhugenError, match=r"t\.glb: exists; use --overwrite"):
        export_scene(town, tmp_path / "t.glb", level=1)
    assert (tmp_path / "t.glb").read_bytes() == before
    export_scene(town, tmp_path / "t.glb", level=1, overwrite=True)
    assert (tmp_path / "t.glb").read_bytes() != before
