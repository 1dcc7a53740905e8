"""Camera sources (#14): the Brown-Conrady lens, COLMAP and BlocksExchange readers and writers, rendering
given cameras, and real photos undistorted to the set's pinholes."""
import shutil

import cv2
import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.camsource import plan_from_cameras, split_strips
from whugen.cli import main
from whugen.flight import FlightConfig, plan_flight
from whugen.formats.blocks import read_blocks, write_blocks
from whugen.formats.colmap import from_lens_camera, read_model, write_model
from whugen.formats.exr import read_exr
from whugen.lens import BrownLens, LensCamera

LENS = BrownLens(-0.08, 0.02, 0.0005, -0.0003, 0.001)
STRONG = BrownLens(-0.4, 0.1, 0.001, -0.0008, 0.0)      # 3-4 px at the small flight's corners


def run(args, capsys):
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    out, err = capsys.readouterr()
    return e.value.code, out + err
ORIGIN = np.array([500000.0, 3400000.0, 20.0])      # the scene's origin in its CRS: kilometres away


def _cameras(n=6, w=576, h=384):
    """Tilted, crabbed cameras with a lens, fx != fy and an off-centre principal point, in the local frame."""
    rng = np.random.default_rng(3)
    out = []
    for k in range(n):
        c = Camera.from_angles(*rng.normal(0, 0.02, 3), (k * 20.0 - 50.0, rng.normal(0, 5), 300.0), 1100.0,
                               (w - 1) / 2 + 4.3, (h - 1) / 2 - 2.1, w, h, f"IMG_{k:04d}.jpg")
        out.append(LensCamera(Camera(c.Rwc, c.C_world, c.f_px, c.x0_px, c.y0_px, w, h, c.name, fy_px=1101.5), LENS))
    return out


def test_the_lens_is_opencvs_and_undistorts_back():
    rng = np.random.default_rng(0)
    x, y = rng.uniform(-0.6, 0.6, (2, 2000))
    xd, yd = LENS.distort(x, y)
    ref, _ = cv2.projectPoints(np.stack([x, y, np.ones_like(x)], 1), np.zeros(3), np.zeros(3), np.eye(3), LENS.coeffs())
    assert np.abs(ref[:, 0, 0] - xd).max() < 1e-12 and np.abs(ref[:, 0, 1] - yd).max() < 1e-12
    xu, yu = LENS.undistort(xd, yd)
    assert np.abs(xu - x).max() < 1e-12 and np.abs(yu - y).max() < 1e-12
    # a photo pixel back through the lens lands on the same pixel
    lc = _cameras(1)[0]
    u, v = rng.uniform(0, 575, 500), rng.uniform(0, 383, 500)
    xn, yn = lc.pixel_to_normalised(u, v)
    pts = lc.camera.C_world + (np.stack([xn, -yn, -np.ones_like(xn)], 1) @ lc.camera.Rwc.T) * 250.0
    pu, pv, d = lc.project(pts)
    assert np.abs(pu - u).max() < 1e-8 and np.abs(pv - v).max() < 1e-8 and np.allclose(d, 250.0)


def test_the_pinhole_sees_only_photo_pixels_and_is_the_camera_without_a_lens():
    lc = _cameras(1)[0]
    pin = lc.pinhole()
    assert pin.f_px == pin.fy_px and pin.x0_px == lc.camera.x0_px and (pin.width, pin.height) == (576, 384)
    mu, mv = lc.to_pinhole_maps(pin)                  # OpenCV's map, against the model evaluated in numpy
    nu, nv = lc.to_pinhole_maps_numpy(pin)
    assert np.abs(mu - nu).max() < 2e-3 and np.abs(mv - nv).max() < 2e-3
    assert mu.min() >= -0.5 and mu.max() <= 575.5 and mv.min() >= -0.5 and mv.max() <= 383.5
    from whugen.lens import border_pixels        # and no wider: the frame's edge touches the photo's edge
    u, v = border_pixels(576, 384)
    xd, yd = LENS.distort((u - pin.x0_px) / pin.f_px, (v - pin.y0_px) / pin.f_px)
    pu, pv = lc.camera.f_px * xd + lc.camera.x0_px, lc.camera.fy_px * yd + lc.camera.y0_px
    assert -1e-6 < max(-0.5 - pu.min(), pu.max() - 575.5, -0.5 - pv.min(), pv.max() - 383.5) <= 0
    plain = LensCamera(Camera.nadir((0, 0, 100), 900.0, 64, 48))
    assert plain.pinhole() == plain.camera
    with pytest.raises(WhugenError, match="not a Brown-Conrady frame lens"):
        LensCamera(lc.camera, BrownLens(k1=40.0)).pinhole()


@pytest.mark.parametrize("binary", [False, True])
def test_colmap_models_round_trip_and_project_as_pycolmap_does(tmp_path, binary):
    pycolmap = pytest.importorskip("pycolmap")
    lcs = _cameras()
    cams, imgs = zip(*(from_lens_camera(lc, k + 1, k + 1, ORIGIN) for k, lc in enumerate(lcs)))
    write_model(tmp_path / "m", list(cams), list(imgs), binary=binary)
    rec = pycolmap.Reconstruction(str(tmp_path / "m"))
    rng = np.random.default_rng(5)
    pts_local = np.column_stack([rng.uniform(-80, 80, 50), rng.uniform(-60, 60, 50), rng.uniform(0, 30, 50)])
    cams2, imgs2, _ = read_model(tmp_path / "m")
    from whugen.formats.colmap import lens_camera
    for lc, im2 in zip(lcs, imgs2):
        back = lens_camera(cams2[im2.camera_id], im2, ORIGIN)
        assert np.allclose(back.camera.Rwc, lc.camera.Rwc, atol=1e-14)
        assert np.abs(back.camera.C_world - lc.camera.C_world).max() < 1e-6     # float64 kilometres away
        assert back.lens == lc.lens and back.camera.fy_px == lc.camera.fy_px
        pim = rec.find_image_with_name(lc.name)
        u, v, d = lc.project(pts_local)
        for k in range(len(pts_local)):
            if d[k] <= 0:
                continue
            xy = pim.project_point(pts_local[k] + ORIGIN)
            assert xy is not None
            assert abs(xy[0] - (u[k] + 0.5)) < 1e-6 and abs(xy[1] - (v[k] + 0.5)) < 1e-6


def test_a_hand_made_colmap_model_projects_a_point_by_hand(tmp_path):
    (tmp_path / "cameras.txt").write_text("# c\n7 SIMPLE_RADIAL 200 100 500 100.5 50.5 -0.1\n")
    # identity rotation: OpenCV camera axes = world axes (looking along +Z world), centre (1, 2, -50)
    (tmp_path / "images.txt").write_text("# i\n3 1 0 0 0 -1 -2 50 7 a.jpg\n\n")
    cams, imgs, _ = read_model(tmp_path)
    from whugen.formats.colmap import lens_camera
    lc = lens_camera(cams[7], imgs[0])
    X = np.array([[11.0, -3.0, 50.0]])             # 100 m in front: x = 10/100, y = -5/100
    x, y = 0.1, -0.05
    g = 1 - 0.1 * (x * x + y * y)
    u, v, d = lc.project(X)
    assert d[0] == pytest.approx(100.0)
    assert u[0] == pytest.approx(500 * x * g + 100.0, abs=1e-9)       # cx 100.5 is pixel centre 100.0
    assert v[0] == pytest.approx(500 * y * g + 50.0, abs=1e-9)


@pytest.mark.parametrize("text, needle", [
    ("1 OPENCV_FISHEYE 10 10 1 1 5 5 0 0 0 0\n", "unsupported camera model OPENCV_FISHEYE"),
    ("1 PINHOLE 10 10 1 1 5\n", "PINHOLE takes 4 parameters"),
    ("1 PINHOLE 10 10 -1 1 5 5\n", "focal lengths must be > 0"),
    ("1 FULL_OPENCV 10 10 9 9 5 5 0 0 0 0 0 0.1 0 0\n", "do not reduce"),
])
def test_bad_colmap_cameras_are_refused_in_one_line(tmp_path, text, needle):
    (tmp_path / "cameras.txt").write_text(text)
    (tmp_path / "images.txt").write_text("1 1 0 0 0 0 0 0 1 a.jpg\n\n")
    with pytest.raises(WhugenError, match=needle) as e:
        plan_from_cameras(tmp_path, (-10, -10, 10, 10), 0.0)
    assert "\n" not in str(e.value) and ("cameras.txt" in str(e.value) or "a.jpg" in str(e.value))


def test_a_pose_that_is_not_a_rotation_is_refused(tmp_path):
    (tmp_path / "cameras.txt").write_text("1 PINHOLE 10 10 9 9 5 5\n")
    (tmp_path / "images.txt").write_text("1 1 0.5 0 0 0 0 0 1 a.jpg\n\n")
    with pytest.raises(WhugenError, match="a.jpg.*not a unit quaternion"):
        plan_from_cameras(tmp_path, (-10, -10, 10, 10), 0.0)


def test_blocks_exchange_round_trips_and_a_hand_made_block_projects_by_hand(tmp_path):
    lcs = _cameras(3)
    write_blocks(tmp_path / "b.xml", lcs, ORIGIN, "EPSG:32650")
    back, paths, srs = read_blocks(tmp_path / "b.xml", ORIGIN)
    assert srs == "EPSG:32650" and paths == [lc.name for lc in lcs]
    for a, b in zip(lcs, back):
        assert np.allclose(a.camera.Rwc, b.camera.Rwc, atol=1e-15) and np.abs(a.camera.C_world - b.camera.C_world).max() < 1e-6
        assert a.lens == b.lens and a.camera.x0_px == b.camera.x0_px and a.camera.fy_px == pytest.approx(b.camera.fy_px)
    # a nadir photo by hand: rows of M are the camera's x (east), y (south: image down) and z (down) axes
    (tmp_path / "h.xml").write_text("""<?xml version="1.0"?><BlocksExchange version="2.1"><Block><Photogroups>
      <Photogroup><ImageDimensions><Width>100</Width><Height>80</Height></ImageDimensions>
      <FocalLength>10</FocalLength><SensorSize>5</SensorSize><PrincipalPoint><x>50</x><y>40</y></PrincipalPoint>
      <Photo><Id>0</Id><ImagePath>D:\\\\f\\\\p0.jpg</ImagePath><Pose><Rotation>
        <M_00>1</M_00><M_01>0</M_01><M_02>0</M_02><M_10>0</M_10><M_11>-1</M_11><M_12>0</M_12>
        <M_20>0</M_20><M_21>0</M_21><M_22>-1</M_22></Rotation><Center><x>10</x><y>20</y><z>120</z></Center></Pose></Photo>
      </Photogroup></Photogroups></Block></BlocksExchange>""")
    (lc,), _, _ = read_blocks(tmp_path / "h.xml", (0.0, 0.0, 20.0))
    assert lc.name == "p0.jpg" and lc.camera.f_px == pytest.approx(200.0)      # 10 mm / (5 mm / 100 px)
    u, v, d = lc.project(np.array([[15.0, 18.0, 0.0]]))       # 100 m below the centre (z 120 - 20 origin)
    assert d[0] == pytest.approx(100.0)
    assert u[0] == pytest.approx(49.5 + 200 * 5 / 100) and v[0] == pytest.approx(39.5 + 200 * 2 / 100)


def test_strips_are_found_in_a_serpentine_flight():
    plan = plan_flight(FlightConfig(strips=3, images_per_strip=5, width_px=600, height_px=400, gsd_m=0.25,
                                    serpentine=True), (-100, -100, 100, 100), 0.0)
    order = sorted(plan.images, key=lambda im: (im.strip, im.index if im.strip % 2 else -im.index))
    assert split_strips(np.array([im.C_world for im in order])) == [im.strip for im in order]


def _origin(scene):
    return np.asarray(scene.meta["origin"], np.float64)       # the town's UTM origin: cameras come in the CRS


def _colmap_of_flight(tmp_path, small_town, lens, n_strips=2, n_images=3):
    plan = plan_flight(FlightConfig(strips=n_strips, images_per_strip=n_images, width_px=576, height_px=384,
                                    gsd_m=0.25, crab_deg=2.0, attitude_noise_deg=0.05, noise_seed=1),
                       small_town.bounds_xy, small_town.ground_z_m)
    cams, imgs = [], []
    for k, im in enumerate(plan.images, 1):
        c = plan.camera(im)
        lc = LensCamera(Camera(c.Rwc, c.C_world, c.f_px, c.x0_px + 2.5, c.y0_px - 1.5, c.width, c.height, c.name,
                               fy_px=c.f_px * 1.002), lens)
        cc, ci = from_lens_camera(lc, k, k, _origin(small_town), name=f"IMG_{k:04d}.jpg")
        cams.append(cc)
        imgs.append(ci)
    write_model(tmp_path / "model", cams, imgs)
    return plan


def test_given_cameras_render_the_planned_depth_and_real_photos_are_undistorted(tmp_path, small_town):
    from whugen.dataset.check import check
    from whugen.dataset.fullset import FullSet
    from whugen.render import render_frame
    from whugen.steps.render import RenderSettings, render_flight
    _colmap_of_flight(tmp_path, small_town, BrownLens())
    p0 = plan_from_cameras(tmp_path / "model", small_town.bounds_xy, small_town.ground_z_m, _origin(small_town))
    assert [im.name for im in p0.images] == ["001_1", "001_2", "001_3", "002_1", "002_2", "002_3"]
    # no lens and square pixels... but fy != fx: the pinhole takes the narrower view, with one f
    cam = p0.camera("001_2")
    assert cam.f_px == cam.fy_px >= 0.999 * p0.lens_camera("001_2").camera.fy_px
    # with a lens: render, photos made through the lens from a larger pinhole render, undistorted back
    shutil.rmtree(tmp_path / "model")
    _colmap_of_flight(tmp_path, small_town, STRONG)
    p = plan_from_cameras(tmp_path / "model", small_town.bounds_xy, small_town.ground_z_m, _origin(small_town))
    render_flight(small_town, p, tmp_path / "fs")
    photos = tmp_path / "photos"
    photos.mkdir()
    for im in p.images:
        lc = p.lens_camera(im)
        big = lc.render_frame_for_distorted()
        mu, mv = lc.from_pinhole_maps(big)
        shot = cv2.remap(render_frame(small_town, big).rgb, mu, mv, cv2.INTER_CUBIC)
        cv2.imwrite(str(photos / im.given["source"]), shot[:, :, ::-1], [cv2.IMWRITE_JPEG_QUALITY, 97])
    render_flight(small_town, p, tmp_path / "fsp", RenderSettings(photos=str(photos)))
    a, b = FullSet.open(tmp_path / "fs"), FullSet.open(tmp_path / "fsp")
    grey = lambda x: cv2.cvtColor(x, cv2.COLOR_RGB2GRAY).astype(np.float32)   # noqa: E731
    win = cv2.createHanningWindow((128, 128), cv2.CV_32F)
    fixed, raw = [], []
    for n in a.names:
        assert np.array_equal(a.depth_u16(n), b.depth_u16(n))
        x, y = grey(a.image(n)), grey(b.image(n))
        r = grey(cv2.imread(str(photos / p.by_name(n).given["source"]))[:, :, ::-1])
        for (i, j) in ((6, 6), (6, 442), (250, 6), (250, 442)):        # the corners, where the lens moves most
            fixed.append(np.hypot(*cv2.phaseCorrelate(x[i:i + 128, j:j + 128], y[i:i + 128, j:j + 128], win)[0]))
            raw.append(np.hypot(*cv2.phaseCorrelate(x[i:i + 128, j:j + 128], r[i:i + 128, j:j + 128], win)[0]))
    assert np.median(fixed) < 0.3 and np.median(raw) > 1.0, (np.median(fixed), np.median(raw))
    rep = check(tmp_path / "fsp")
    assert rep.ok, rep.failures()


def test_the_cli_renders_cameras_and_refuses_bad_photos(tmp_path, small_town, small_town_dir, capsys):
    _colmap_of_flight(tmp_path, small_town, BrownLens(), n_strips=1, n_images=2)
    photos = tmp_path / "photos"
    photos.mkdir()
    cv2.imwrite(str(photos / "IMG_0001.jpg"), np.zeros((384, 576, 3), np.uint8))
    cv2.imwrite(str(photos / "stray.jpg"), np.zeros((384, 576, 3), np.uint8))
    code, out = run(["render", "--scene", str(small_town_dir), "--cameras", str(tmp_path / "model"),
                                  "--photos", str(photos), "-o", str(tmp_path / "out"), "-q"], capsys)
    assert code == 2
    assert "1 photos missing (IMG_0002.jpg)" in out and "stray.jpg" in out
    assert not (tmp_path / "out" / "Images").exists() or not any((tmp_path / "out" / "Images").iterdir())
    (photos / "stray.jpg").unlink()
    cv2.imwrite(str(photos / "IMG_0002.jpg"), np.zeros((100, 100, 3), np.uint8))
    code, out = run(["render", "--scene", str(small_town_dir), "--cameras", str(tmp_path / "model"),
                                  "--photos", str(photos), "-o", str(tmp_path / "out"), "-q"], capsys)
    assert code == 2 and "IMG_0002.jpg: 100 x 100 px, but its camera" in out
    code, out = run(["render", "--scene", str(small_town_dir), "--cameras", str(tmp_path / "model"),
                                  "--strips", "3", "-o", str(tmp_path / "out"), "-q"], capsys)
    assert code == 2 and "cannot be combined with --cameras" in out
    code, out = run(["render", "--scene", str(small_town_dir), "--cameras", str(tmp_path / "model"),
                                  "-o", str(tmp_path / "out"), "-q"], capsys)
    assert code in (0, None), out
    assert sorted(p.name for p in (tmp_path / "out" / "Images").iterdir()) == ["001_1.png", "001_2.png"]


def test_a_camera_that_sees_nothing_is_refused(tmp_path, small_town, small_town_dir, capsys):
    far = LensCamera(Camera.nadir((5000.0, 0.0, 300.0), 800.0, 64, 48, "away.jpg"))
    cams, imgs = zip(*(from_lens_camera(far, 1, 1, _origin(small_town)),))
    write_model(tmp_path / "m", list(cams), list(imgs))
    code, out = run(["render", "--scene", str(small_town_dir), "--cameras", str(tmp_path / "m"),
                                  "-o", str(tmp_path / "out"), "-q"], capsys)
    assert code == 2 and "camera away.jpg sees nothing of the scene" in out and "\n" not in out.strip()
    assert not (tmp_path / "out").exists()


def test_a_sets_camera_files_are_a_source_that_keeps_names_and_cameras(small_fullsize, small_town):
    from whugen.dataset.fullset import FullSet
    fs = FullSet.open(small_fullsize)
    p = plan_from_cameras(small_fullsize / "Cams", small_town.bounds_xy, small_town.ground_z_m)
    assert [im.name for im in p.images] == fs.names
    for n in fs.names:
        assert p.camera(n) == fs.camera(n) and p.by_name(n).given["source"] == n


def test_the_inverse_lens_map_is_the_newton_undistortion():
    lc = _cameras(1)[0]
    big = lc.render_frame_for_distorted()
    mu, mv = lc.from_pinhole_maps(big)                   # OpenCV's inverse map
    nu, nv = lc.from_pinhole_maps_numpy(big)              # our Newton undistortion in float64
    assert np.abs(mu - nu).max() < 2e-3 and np.abs(mv - nv).max() < 2e-3
    assert mu.min() >= 2 and mv.min() >= 2 and mu.max() <= big.width - 3 and mv.max() <= big.height - 3


def test_lens_distorted_writes_the_photo_grid_and_its_lens(tmp_path, small_town, small_town_dir, capsys):
    from whugen.dataset.check import check
    from whugen.dataset.fullset import FullSet
    from whugen.formats.camfile import read_camfile
    from whugen.lens import read_lens_file
    from whugen.steps.render import RenderSettings, render_flight
    from whugen.steps.stereo import stereo
    _colmap_of_flight(tmp_path, small_town, STRONG)
    p = plan_from_cameras(tmp_path / "model", small_town.bounds_xy, small_town.ground_z_m, _origin(small_town))
    render_flight(small_town, p, tmp_path / "pin", RenderSettings(float_depth=True))
    render_flight(small_town, p, tmp_path / "dist", RenderSettings(lens="distorted", float_depth=True,
                                                                   layers=("semantic", "normals")))
    pin = FullSet.open(tmp_path / "pin")
    agree, total, shifts, raw = 0, 0, [], []
    for im in p.images:
        lc = p.lens_camera(im)
        cf = read_camfile(tmp_path / "dist" / "Cams" / f"{im.name}.txt")
        back = read_lens_file(tmp_path / "dist" / "Cams" / f"{im.name}.lens.json", cf.camera)
        assert back.lens == lc.lens and back.camera.fy_px == lc.camera.fy_px          # the lens, written beside
        assert (cf.camera.width, cf.camera.height, cf.camera.f_px) == (576, 384, lc.camera.f_px)
        depth = read_exr(tmp_path / "dist" / "DepthsFloat" / f"{im.name}.exr")
        assert depth.shape == (384, 576) and (depth > 0).all()                         # no empty border
        # every distorted pixel's ray, through the lens by hand (Newton), meets the pinhole render's surface
        vv, uu = np.mgrid[0:384:3, 0:576:3]
        x, y = lc.pixel_to_normalised(uu.astype(float), vv.astype(float))
        ph = p.camera(im)
        pu, pv = ph.f_px * x + ph.x0_px, ph.f_px * y + ph.y0_px
        ok = (pu > 0) & (pv > 0) & (pu < 575) & (pv < 383)
        dp = pin.depth_float(im.name)[np.rint(pv[ok]).astype(int), np.rint(pu[ok]).astype(int)]
        err = np.abs(depth[vv[ok], uu[ok]] - dp)
        assert np.median(err) < 0.01
        agree += int((err < 0.05).sum())           # (the rest: building edges, sampled by two different grids)
        total += int(ok.sum())
        # the image too: the pinhole render warped through the lens (numpy maps) lines up with it
        grey = lambda a: cv2.cvtColor(a, cv2.COLOR_RGB2GRAY).astype(np.float32)  # noqa: E731
        d_img = grey(cv2.imread(str(tmp_path / "dist" / "Images" / f"{im.name}.png"))[:, :, ::-1])
        ref = pin.image(im.name)
        mu, mv = lc.from_pinhole_maps_numpy(ph)
        warped = grey(cv2.remap(ref, mu, mv, cv2.INTER_CUBIC))
        win = cv2.createHanningWindow((128, 128), cv2.CV_32F)
        for i, j in ((6, 6), (6, 442), (250, 6), (250, 442)):      # the corners, where the lens moves most
            a, b, c = (z[i:i + 128, j:j + 128] for z in (d_img, warped, grey(ref)))
            shifts.append(np.hypot(*cv2.phaseCorrelate(a, b, win)[0]))
            raw.append(np.hypot(*cv2.phaseCorrelate(a, c, win)[0]))
    assert agree / total > 0.95, agree / total
    assert np.median(shifts) < 0.3 and np.median(raw) > 1.0, (np.median(shifts), np.median(raw))
    rep = check(tmp_path / "dist")                       # check compares views on their pinholes
    assert rep.ok, rep.failures()
    with pytest.raises(WhugenError, match="distorted pixel grids"):
        stereo(tmp_path / "dist", tmp_path / "st")
    (tmp_path / "dist" / "Cams" / "001_2.lens.json").unlink()
    rep = check(tmp_path / "dist")
    assert not rep.ok and "001_2.lens.json is missing" in str(rep.failures())
    # the CLI: a planned flight has no lens; a finished folder keeps its lens setting
    code, out = run(["render", "--scene", str(small_town_dir), "--strips", "1", "--lens", "distorted",
                     "-o", str(tmp_path / "planned"), "-q"], capsys)
    assert code == 2 and "--lens distorted needs the cameras of a camera source" in out
    assert not (tmp_path / "planned").exists()
    code, out = run(["render", "--scene", str(small_town_dir), "--cameras", str(tmp_path / "model"),
                     "-o", str(tmp_path / "pin"), "--lens", "distorted", "-q"], capsys)
    assert code == 2 and "already holds a render made with other settings" in out
    # real photos in the distorted grid are the photos themselves, pixel for pixel
    photos = tmp_path / "photos"
    photos.mkdir()
    rng = np.random.default_rng(5)
    for im in p.images:
        cv2.imwrite(str(photos / im.given["source"]), rng.integers(0, 255, (384, 576, 3), np.uint8))
    render_flight(small_town, p, tmp_path / "distp", RenderSettings(lens="distorted", photos=str(photos)))
    for im in p.images:
        got = cv2.imread(str(tmp_path / "distp" / "Images" / f"{im.name}.png"))
        assert np.array_equal(got, cv2.imread(str(photos / im.given["source"])))
