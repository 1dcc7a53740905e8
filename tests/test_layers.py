"""Layers: semantic and instance labels, normals, visibility, occlusion, each against independent geometry
(a tilted plane's normal by hand, the ray caster, the depth of other views), in full-size, multi-view and
stereo sets whose WHU files stay byte-identical, and a check that fails when a layer is wrong."""
import json
import shutil

import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.dataset.check import check
from whugen.formats.exr import read_exr
from whugen.formats.images import read_grey8_png, read_rgb16_png, read_u16_png, write_grey8_png
from whugen.render import render_frame
from whugen.render.layers import parse_layers
from whugen.scene.labels import CLASS_ID, CLASSES

from conftest import SMALL_FLIGHT, plane_scene


def test_layer_names_are_parsed_and_unknown_ones_refused():
    assert parse_layers("all") == ("semantic", "instance", "normals", "visibility")
    assert parse_layers("normals, semantic") == ("semantic", "normals")
    assert parse_layers(None) == ()
    with pytest.raises(WhugenError, match="unknown layer 'depth'"):
        parse_layers("semantic,depth")


def test_normals_of_a_tilted_plane_are_the_plane_normal_in_the_camera_frame():
    sc = plane_scene(z_m=0.0, half_m=300.0)
    a = np.radians(25.0)                # tilt the plane about the X axis: normal (0, -sin a, cos a)
    R = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    sc.vertices = (sc.vertices.astype(np.float64) @ R.T).astype(np.float32)
    sc._cache.clear()
    cam = Camera.nadir(np.array([0.0, 0.0, 400.0]), 2000.0, 160, 120)
    for renderer in ("raster", "raycast"):
        fr = render_frame(sc, cam, renderer, layers=("semantic", "instance", "normals"))
        n = fr.layers["normals"].astype(np.float64)
        hit = fr.depth_m > 0
        assert hit.all()
        # a nadir camera's XrightYup axes are east, north, up: the world normal, facing up to the camera
        np.testing.assert_allclose(n[hit], np.broadcast_to([0.0, -np.sin(a), np.cos(a)], n[hit].shape), atol=1e-3)
        assert (fr.layers["semantic"] == 0).all() and (fr.layers["instance"] == 0).all()   # no table: unknown


def test_raster_and_ray_caster_layers_agree_on_the_town(small_town):
    from whugen.flight import FlightConfig, plan_flight
    plan = plan_flight(FlightConfig(**SMALL_FLIGHT), small_town.bounds_xy, small_town.ground_z_m)
    cam = plan.camera(plan.images[len(plan.images) // 2])
    a = render_frame(small_town, cam, "raster", layers=("semantic", "instance", "normals"))
    b = render_frame(small_town, cam, "raycast", layers=("semantic", "instance", "normals"))
    both = (a.depth_m > 0) & (b.depth_m > 0)
    for k in ("semantic", "instance"):
        assert (a.layers[k] == b.layers[k])[both].mean() > 0.9995, k
    ang = np.einsum("ijk,ijk->ij", a.layers["normals"].astype(np.float64), b.layers["normals"].astype(np.float64))
    assert (ang[both] > 0.999).mean() > 0.9995
    sem = a.layers["semantic"][a.depth_m > 0]
    seen = {CLASSES[c] for c in np.unique(sem)}
    assert {"ground", "road", "road marking", "building roof", "tree", "car"} <= seen, seen
    # instances: buildings, trees and cars have ids; ground and roads have none
    inst = a.layers["instance"]
    assert (inst[np.isin(a.layers["semantic"], [CLASS_ID["road"], CLASS_ID["ground"]])] == 0).all()
    assert (inst[a.layers["semantic"] == CLASS_ID["building roof"]] > 0).all()


@pytest.fixture(scope="module")
def layered(tmp_path_factory, small_town):
    """The small town rendered with all layers and without, each cut into MVS units and stereo pairs."""
    from whugen.flight import FlightConfig, plan_flight
    from whugen.steps.crop import CropConfig, crop
    from whugen.steps.render import RenderSettings, render_flight
    from whugen.steps.stereo import StereoConfig, stereo
    root = tmp_path_factory.mktemp("layers")
    plan = plan_flight(FlightConfig(**SMALL_FLIGHT), small_town.bounds_xy, small_town.ground_z_m)
    out = {}
    for key, layers in (("plain", ()), ("all", "all")):
        fs = root / key / "fs"
        render_flight(small_town, plan, fs, RenderSettings(layers=layers))
        crop(fs, root / key / "mvs", CropConfig(tile_w=256, tile_h=128))
        stereo(fs, root / key / "st", StereoConfig(tile_w=256, tile_h=128))
        out[key] = root / key
    return out


def _files(root, subs):
    return sorted(p.relative_to(root) for sub in subs for p in (root.glob(sub)) if p.is_file())


def test_whu_files_stay_byte_identical_with_layers(layered):
    plain, lay = layered["plain"], layered["all"]
    pats = {"fs": ["Images/*", "Depths/*", "Cams/*", "viewpair.txt", "orientations.txt"],
            "mvs": ["*/Images/*/*/*", "*/Depths/*/*/*", "*/Cams/*/*/*", "*/pair.txt", "*/index.txt"],
            "st": ["*/*/Left/*", "*/*/Right/*", "*/*/Disparity/*", "*_list.txt", "*_files.txt", "*/*/shifts.txt"]}
    for sub, globs in pats.items():
        a, b = _files(plain / sub, globs), _files(lay / sub, globs)
        assert a == b and len(a) > 10, sub
        for rel in a:
            assert (plain / sub / rel).read_bytes() == (lay / sub / rel).read_bytes(), rel
    assert not (plain / "fs" / "Semantic").exists() and not (plain / "mvs" / "test" / "Visibility").exists()


def test_layer_files_and_their_encodings(layered):
    fs = layered["all"] / "fs"
    info = json.loads((fs / "render.json").read_text())
    assert info["settings"]["layers"] == ["semantic", "instance", "normals", "visibility"]
    name = sorted(p.stem for p in (fs / "Images").iterdir())[3]
    sem = read_u16_png(fs / "Semantic" / f"{name}.png")
    ins = read_rgb16_png(fs / "Instances" / f"{name}.png")
    nrm = read_exr(fs / "Normals" / f"{name}.exr")
    dep = read_u16_png(fs / "Depths" / f"{name}.png")
    assert sem.shape == dep.shape == ins.shape[:2] == nrm.shape[:2] and nrm.dtype == np.float16
    assert (ins[..., 0] == sem).all()                       # R = class
    ids = (ins[..., 1].astype(np.uint32) << 16) | ins[..., 2]
    assert (ids[dep == 0] == 0).all() and len(np.unique(ids)) > 20
    ln = np.linalg.norm(nrm.astype(np.float64), axis=-1)
    assert np.allclose(ln[dep > 0], 1.0, atol=2e-3) and (ln[dep == 0] == 0).all()
    from whugen.formats.camfile import read_camfile
    cam = read_camfile(fs / "Cams" / f"{name}.txt").camera
    v, u = np.mgrid[0:dep.shape[0], 0:dep.shape[1]]
    d = dep / 64.0
    P = np.stack([d * (u - cam.x0_px) / cam.fx_px, -d * (v - cam.y0_px) / cam.fy_px, -d], -1)
    facing = -np.einsum("ijk,ijk->ij", P, nrm.astype(np.float64))      # n . (C - X), C at the origin
    assert (facing[dep > 0] > -1e-3 * d[dep > 0]).all()


def test_the_layered_sets_pass_check(layered):
    for sub, keys in (("fs", ["labels agree", "instances agree", "normals within"]),
                      ("mvs", ["labels agree", "normals within", "visibility masks equal"]),
                      ("st", ["marks seen are left-right consistent", "consistent pixels are marked seen"])):
        rep = check(layered["all"] / sub)
        assert rep.ok, rep.failures()
        names = [c["check"] for c in rep.checks]
        for k in keys:
            assert any(k in n for n in names), (sub, k, names)


def _one_failed(rep, needle):
    fails = [f for f in rep.failures() if needle in str(f)]
    assert fails, rep.failures()


def test_check_fails_wrong_labels_normals_and_masks(layered, tmp_path):
    mvs = tmp_path / "mvs"
    shutil.copytree(layered["all"] / "mvs", mvs)
    split = mvs / "test"
    unit = sorted(p.name for p in (split / "Semantic").iterdir())[0]
    # labels of view 0 replaced by another class
    for p in (split / "Semantic" / unit / "0").iterdir():
        from whugen.formats.images import write_u16_png
        write_u16_png(p, np.where(read_u16_png(p) > 0, CLASS_ID["water"], 0).astype(np.uint16))
    _one_failed(check(mvs), "labels agree")
    shutil.rmtree(mvs)
    shutil.copytree(layered["all"] / "mvs", mvs)
    # normals turned away from the camera
    from whugen.formats.exr import write_exr
    for p in (split / "Normals" / unit / "1").iterdir():
        write_exr(p, -read_exr(p))
    _one_failed(check(mvs), "normals within")
    shutil.rmtree(mvs)
    shutil.copytree(layered["all"] / "mvs", mvs)
    # every view marked as seeing every pixel
    for p in (split / "Visibility" / unit / "1").iterdir():
        write_grey8_png(p, np.full_like(read_grey8_png(p), 0x1F))
    _one_failed(check(mvs), "visibility masks")
    st = tmp_path / "st"
    shutil.copytree(layered["all"] / "st", st)
    for p in st.glob("*/*/Occlusion/*.png"):
        write_grey8_png(p, np.full_like(read_grey8_png(p), 255))
    _one_failed(check(st), "marks seen are left-right consistent")
    st2 = tmp_path / "st2"
    shutil.copytree(layered["all"] / "st", st2)
    next(st2.glob("*/*/RightDisparity/*.png")).unlink()
    _one_failed(check(st2), "missing")


def test_visibility_bits_are_the_depth_test_on_the_tiles(layered):
    """Independently of crop: bit k of a mask is set where view k's tile sees the reference pixel."""
    from whugen.depthgeom import visible_mask
    from whugen.formats.camfile import read_camfile
    split = layered["all"] / "mvs" / "test"
    unit = sorted(p.name for p in (split / "Visibility").iterdir())[0]
    tile = sorted(p.stem for p in (split / "Visibility" / unit / "1").iterdir())[0]
    cams = [read_camfile(split / "Cams" / unit / str(v) / f"{tile}.txt") for v in range(5)]
    deps = [read_u16_png(split / "Depths" / unit / str(v) / f"{tile}.png") for v in range(5)]
    mask = read_grey8_png(split / "Visibility" / unit / "1" / f"{tile}.png")
    assert (((mask >> 1) & 1) == (deps[1] > 0)).all()
    n_seen = 0
    for s in (0, 2, 3, 4):
        vis = visible_mask(cams[1].camera, deps[1], cams[s].camera, deps[s], 2 * cams[1].depth_interval_m)
        assert (((mask >> s) & 1).astype(bool) == vis).all()
        n_seen += int(vis.sum())
    assert n_seen > 0.3 * 4 * deps[1].size


def test_render_resumes_a_lost_layer_file(layered, tmp_path, small_town):
    from whugen.flight import FlightPlan
    from whugen.steps.render import RenderSettings, render_flight
    fs = tmp_path / "fs"
    shutil.copytree(layered["all"] / "fs", fs)
    victim = sorted((fs / "Normals").iterdir())[2]
    before = victim.read_bytes()
    victim.unlink()
    res = render_flight(small_town, FlightPlan.load(fs / "plan.yaml"), fs, RenderSettings(layers="all"))
    assert victim.read_bytes() == before
    assert res["rendered"] == 1
    with pytest.raises(WhugenError, match="settings"):
        render_flight(small_town, FlightPlan.load(fs / "plan.yaml"), fs, RenderSettings(layers="semantic"))


def test_layers_need_a_mesh_renderer():
    from whugen.steps.render import RenderSettings
    with pytest.raises(WhugenError, match="layers need a mesh renderer"):
        RenderSettings(renderer="points", layers="semantic").validate()


def test_class_table_labels_an_imported_mesh(tmp_path):
    from whugen.steps.imports import import_scene
    from whugen.scene.core import Scene
    (tmp_path / "m.obj").write_text("mtllib m.mtl\n" + "".join(
        f"v {x} {y} {z}\n" for x, y, z in [(-50, -50, 0), (50, -50, 0), (50, 50, 0), (-50, 50, 0), (-10, -10, 12.5),
                                           (10, -10, 12.5), (10, 10, 12.5), (-10, 10, 12.5)])
        + "usemtl Ground_Asphalt\nf 1 2 3\nf 1 3 4\nusemtl roof_tiles\nf 5 6 7\nf 5 7 8\n")
    (tmp_path / "m.mtl").write_text("newmtl Ground_Asphalt\nKd 0.3 0.3 0.3\nnewmtl roof_tiles\nKd 0.8 0.2 0.1\n")
    (tmp_path / "classes.yaml").write_text("'roof*': building roof\nground_*: road\n")
    import_scene([tmp_path / "m.obj"], tmp_path / "sc", class_table=tmp_path / "classes.yaml")
    sc = Scene.load(tmp_path / "sc")
    cam = Camera.nadir(np.array([0.0, 0.0, 300.0]), 1000.0, 200, 200)
    fr = render_frame(sc, cam, layers=("semantic",))
    sem, z = fr.layers["semantic"], fr.depth_m
    roof = np.abs(z - 287.5) < 0.01
    assert roof.sum() > 100 and (sem[roof] == CLASS_ID["building roof"]).all()
    assert (sem[np.abs(z - 300.0) < 0.01] == CLASS_ID["road"]).all()
    (tmp_path / "bad.yaml").write_text("roof*: skyscraper\n")
    with pytest.raises(WhugenError, match="unknown class 'skyscraper'"):
        import_scene([tmp_path / "m.obj"], tmp_path / "sc2", class_table=tmp_path / "bad.yaml")
    assert not (tmp_path / "sc2").exists()


def test_bad_layer_names_on_the_command_line_are_one_line(tmp_path, capsys, small_town_dir):
    from test_cli import _assert_one_line_error, run
    code, _, err = run(["render", "--scene", small_town_dir, "-o", tmp_path / "o", "--image-size", 100, 100,
                        "--layers", "semantic,depth"], capsys)
    _assert_one_line_error(code, err, "unknown layer 'depth'")
    assert not (tmp_path / "o").exists()
