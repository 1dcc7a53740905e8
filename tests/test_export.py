"""Exports read back by readers written here from the formats' documentation, and COLMAP itself
triangulating the exported images with the known poses."""
import os

import numpy as np
import pytest

from whugen import WhugenError
from whugen.steps.export import export, rotation_to_quaternion
from whugen.formats.camfile import read_camfile
from whugen.formats.images import read_depth_png, read_pfm


def read_mvsnet_cam(path):
    """The MVSNet cam.txt grammar: 'extrinsic', 4 rows, blank, 'intrinsic', 3 rows, blank, depth line."""
    lines = path.read_text().splitlines()
    assert lines[0] == "extrinsic" and lines[6] == "intrinsic"
    E = np.array([[float(t) for t in lines[1 + i].split()] for i in range(4)])
    K = np.array([[float(t) for t in lines[7 + i].split()] for i in range(3)])
    dmin, dint, dnum, dmax = lines[11].split()
    return E, K, float(dmin), float(dint), int(dnum), float(dmax)


def quat_to_rot(q):
    w, x, y, z = q
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def world_points(n=200, seed=0):
    rng = np.random.default_rng(seed)
    return np.column_stack([rng.uniform(-60, 60, n), rng.uniform(-60, 60, n), rng.uniform(-5, 40, n)])


def test_mvsnet_export_projects_like_the_whu_cams(tmp_path, small_fullsize):
    res = export(small_fullsize, tmp_path / "m", "mvsnet")
    names = [ln.split()[1] for ln in (tmp_path / "m" / "cams" / "names.txt").read_text().splitlines()]
    assert res["views"] == len(names) == 15
    X = world_points()
    for i, nm in enumerate(names):
        E, K, dmin, dint, dnum, dmax = read_mvsnet_cam(tmp_path / "m" / "cams" / f"{i:08d}_cam.txt")
        xc = (E[:3, :3] @ X.T).T + E[:3, 3]
        uv = (K @ xc.T).T
        cf = read_camfile(small_fullsize / "Cams" / f"{nm}.txt")
        u, v, d = cf.camera.project(X)
        assert np.abs(uv[:, 0] / uv[:, 2] - u).max() <= 1e-6 and np.abs(uv[:, 1] / uv[:, 2] - v).max() <= 1e-6
        assert np.abs(xc[:, 2] - d).max() <= 1e-6
        assert dmin == cf.depth_min_m and dint == cf.depth_interval_m
        assert dmax == pytest.approx(dmin + (dnum - 1) * dint) and dmax >= cf.depth_max_m - 1e-9
        pfm = read_pfm(tmp_path / "m" / "rendered_depth_maps" / f"{i:08d}.pfm")
        assert np.array_equal(pfm, read_depth_png(small_fullsize / "Depths" / f"{nm}.png"))
    pair = (tmp_path / "m" / "cams" / "pair.txt").read_text().split()
    assert int(pair[0]) == 15 and pair[1] == "0"


def test_mvsnet_export_of_a_multiview_set(tmp_path, small_mvs):
    mvs, res = small_mvs
    out = export(mvs, tmp_path / "m", "mvsnet")
    assert out["scans"] == res["tiles"]
    scan = sorted((tmp_path / "m").iterdir())[0]
    assert len(list((scan / "blended_images").glob("*.jpg"))) == 5


def test_colmap_model_read_back_two_ways(tmp_path, small_fullsize):
    export(small_fullsize, tmp_path / "c", "colmap")
    sparse = tmp_path / "c" / "sparse"
    cams = {}
    for ln in (sparse / "cameras.txt").read_text().splitlines():
        if ln and not ln.startswith("#"):
            t = ln.split()
            assert t[1] == "PINHOLE"
            cams[int(t[0])] = [float(x) for x in t[4:8]]
    lines = [ln for ln in (sparse / "images.txt").read_text().splitlines() if not ln.startswith("#")]
    X = world_points()
    for ln in lines[::2]:
        t = ln.split()
        q, tv = np.array([float(x) for x in t[1:5]]), np.array([float(x) for x in t[5:8]])
        fx, fy, cx, cy = cams[int(t[8])]
        xc = (quat_to_rot(q) @ X.T).T + tv
        # COLMAP's pixel centres are at +0.5 of whugen's
        u_c, v_c = fx * xc[:, 0] / xc[:, 2] + cx - 0.5, fy * xc[:, 1] / xc[:, 2] + cy - 0.5
        u, v, d = read_camfile(small_fullsize / "Cams" / t[9].replace(".png", ".txt")).camera.project(X)
        assert np.abs(u_c - u).max() <= 1e-6 and np.abs(v_c - v).max() <= 1e-6
        assert (tmp_path / "c" / "images" / t[9]).is_file()
    pycolmap = pytest.importorskip("pycolmap")
    rec = pycolmap.Reconstruction(str(sparse))
    assert rec.num_images() == 15 and rec.num_points3D() == 0
    for im in rec.images.values():
        cam = rec.cameras[im.camera_id]
        pose = im.cam_from_world() if callable(im.cam_from_world) else im.cam_from_world
        uv = np.array([cam.img_from_cam(pose * x) for x in X])
        u, v, _ = read_camfile(small_fullsize / "Cams" / im.name.replace(".png", ".txt")).camera.project(X)
        assert np.abs(uv[:, 0] - 0.5 - u).max() <= 1e-6 and np.abs(uv[:, 1] - 0.5 - v).max() <= 1e-6


def test_quaternion_round_trip():
    from whugen.camera import rotation_from_angles
    rng = np.random.default_rng(3)
    for _ in range(50):
        R = rotation_from_angles(*rng.uniform(-3, 3, 3))
        assert np.allclose(quat_to_rot(rotation_to_quaternion(R)), R, atol=1e-12)


def test_colmap_triangulates_on_the_surface(tmp_path, small_town):
    pycolmap = pytest.importorskip("pycolmap")
    from whugen.flight import FlightConfig, plan_flight
    from whugen.steps.render import render_flight
    plan = plan_flight(FlightConfig(height_agl_m=150, strips=1, images_per_strip=3, width_px=1000, height_px=750,
                                    gsd_m=0.05, forward_overlap=0.6), small_town.bounds_xy, small_town.ground_z_m)
    render_flight(small_town, plan, tmp_path / "fs")
    export(tmp_path / "fs", tmp_path / "c", "colmap")
    model = pycolmap.Reconstruction(str(tmp_path / "c" / "sparse"))
    db = str(tmp_path / "db.db")
    cam0 = next(iter(model.cameras.values()))
    ro = pycolmap.ImageReaderOptions()
    ro.camera_model = "PINHOLE"
    ro.camera_params = ",".join(repr(float(p)) for p in cam0.params)
    pycolmap.extract_features(db, str(tmp_path / "c" / "images"), camera_mode=pycolmap.CameraMode.PER_IMAGE,
                              reader_options=ro, device=pycolmap.Device.cpu)
    pycolmap.match_exhaustive(db)
    # the known poses, keyed by name onto the database's image ids
    by_name = {im.name: im for im in model.images.values()}
    database = pycolmap.Database.open(db)
    rec = pycolmap.Reconstruction()
    for c in database.read_all_cameras():
        rec.add_camera_with_trivial_rig(c)
    for im in database.read_all_images():
        src = by_name[im.name]
        pose = src.cam_from_world() if callable(src.cam_from_world) else src.cam_from_world
        rec.add_image_with_trivial_frame(pycolmap.Image(name=im.name, camera_id=im.camera_id, image_id=im.image_id),
                                         pose)
    database.close()
    os.makedirs(tmp_path / "tri")
    out = pycolmap.triangulate_points(rec, db, str(tmp_path / "c" / "images"), str(tmp_path / "tri"))
    P = np.array([p.xyz for p in out.points3D.values()])
    assert len(P) > 100
    cam = read_camfile(tmp_path / "fs" / "Cams" / "001_2.txt").camera
    depth = read_depth_png(tmp_path / "fs" / "Depths" / "001_2.png")
    u, v, z = cam.project(P)
    ui, vi = np.round(u).astype(int), np.round(v).astype(int)
    ok = (ui >= 0) & (ui < cam.width) & (vi >= 0) & (vi < cam.height) & (z > 0)
    assert ok.mean() > 0.9
    assert np.median(np.abs(depth[vi[ok], ui[ok]] - z[ok])) <= 0.2


def test_bad_export_input(tmp_path, small_fullsize):
    with pytest.raises(WhugenError, match="unknown export format"):
        export(small_fullsize, tmp_path / "x", "openmvs")
    (tmp_path / "empty").mkdir()
    with pytest.raises(WhugenError, match="not a whugen full-size or multi-view set"):
        export(tmp_path / "empty", tmp_path / "x", "mvsnet")
