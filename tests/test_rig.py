"""Rigs and tilted cameras: the oblique5 rig's rotations by hand, tilted renders of a plane at known height
against the ray equation, a point projected by hand with fx != fy, the two renderers against each other,
oblique and nadir views agreeing through their depths, and the rig's files (EXR depth, OMVS camera files)."""
import math

import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.flight import FlightConfig, FlightPlan, plan_flight
from whugen.render import render_frame
from whugen.rig import parse_rig

from conftest import plane_scene


def test_oblique5_looks_where_the_rig_says():
    rig = parse_rig("oblique5")
    t = math.radians(40)
    # the view direction -z_cam of each camera, by hand: tilted 40 degrees from straight down
    want = {1: (math.sin(t), 0, -math.cos(t)), 5: (-math.sin(t), 0, -math.cos(t)), 2: (0, -math.sin(t), -math.cos(t)),
            4: (0, math.sin(t), -math.cos(t)), 3: (0, 0, -1)}
    for cid, d in want.items():
        R = rig.camera(cid).Rwc
        np.testing.assert_allclose(-R[:, 2], d, atol=1e-12)
        np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
        assert abs(R[2, 0]) < 1e-12          # image rows stay horizontal
    np.testing.assert_array_equal(rig.camera(3).Rwc, np.eye(3))     # the nadir camera of a plain flight
    r2 = parse_rig({"name": "oblique5", "tilt_deg": 30, "cameras": {1: {"fy_px": 900.0, "width_px": 640}}})
    assert r2.camera(1).tilt_deg == 30 and r2.camera(1).fy_px == 900 and r2.camera(3).tilt_deg == 0


@pytest.mark.parametrize("spec,needle", [
    ("hexa7", "unknown rig 'hexa7'"),
    ({"name": "oblique5", "tilt": 40}, "unknown key 'tilt'"),
    ({"cameras": {9: {}}}, "has no camera 9"),
    ({"cameras": {1: {"focal": 3}}}, "camera 1: unknown key 'focal'"),
    ({"tilt_deg": 95}, "tilt_deg must be a number of degrees"),
    ({"cameras": {2: {"width_px": 0}}}, "width_px must be an integer"),
    ({"f_px": float("nan")}, "f_px must be a positive number"),
])
def test_bad_rigs_are_refused_in_one_line(spec, needle):
    with pytest.raises(WhugenError, match=needle.replace("(", r"\(")):
        parse_rig(spec)


def _tilted(fx=1000.0, fy=1100.0, tilt_deg=35.0, W=200, H=150, C=(0.0, 0.0, 300.0)):
    R = parse_rig({"name": "oblique5", "tilt_deg": tilt_deg}).camera(1).Rwc
    return Camera(R, np.array(C), fx, 97.3, 80.6, W, H, "t", fy_px=fy)


def test_a_tilted_camera_sees_a_plane_at_the_depth_the_ray_equation_gives():
    cam = _tilted()
    sc = plane_scene(z_m=12.5, half_m=2000.0)
    vv, uu = np.mgrid[0:cam.height, 0:cam.width].astype(np.float64)
    # by hand: the ray through (u, v) in camera coordinates, ((u - x0) / fx, -(v - y0) / fy, -1)
    d_cam = np.stack([(uu - 97.3) / 1000.0, -(vv - 80.6) / 1100.0, -np.ones_like(uu)], -1)
    d_world = d_cam @ cam.Rwc.T
    t = (12.5 - 300.0) / d_world[..., 2]          # z-depth along the camera's own axis: d_cam.z = -1
    for renderer in ("raster", "raycast"):
        fr = render_frame(sc, cam, renderer)
        assert fr.valid.all()
        np.testing.assert_allclose(fr.depth_m, t, rtol=2e-6, atol=1e-4)


def test_a_point_projects_by_hand_with_fx_not_fy():
    cam = _tilted()
    X = np.array([[150.0, 20.0, 5.0]])
    xc = cam.Rwc.T @ (X[0] - cam.C_world)
    u, v, z = cam.project(X)
    assert u[0] == pytest.approx(97.3 - 1000.0 * xc[0] / xc[2]) and v[0] == pytest.approx(80.6 + 1100.0 * xc[1] / xc[2])
    assert z[0] == pytest.approx(-xc[2])
    back = cam.backproject(u, v, z)
    np.testing.assert_allclose(back, X, atol=1e-9)
    K, R_cw, t_cw = cam.to_opencv()
    p = K @ (R_cw @ X[0] + t_cw)
    assert p[0] / p[2] == pytest.approx(u[0]) and p[1] / p[2] == pytest.approx(v[0])
    back = Camera.from_opencv(K, R_cw, t_cw, cam.width, cam.height, "t")
    np.testing.assert_allclose(back.Rwc, cam.Rwc, atol=1e-15)
    np.testing.assert_allclose(back.C_world, cam.C_world, atol=1e-12)
    assert (back.f_px, back.fy_px, back.x0_px, back.y0_px) == (cam.f_px, cam.fy_px, cam.x0_px, cam.y0_px)


def test_raster_and_ray_caster_agree_on_an_oblique_view_of_the_town(small_town):
    plan = plan_flight(FlightConfig(strips=1, images_per_strip=1, width_px=640, height_px=480, gsd_m=0.2,
                                    height_agl_m=120.0, rig="oblique5"), small_town.bounds_xy, small_town.ground_z_m)
    for cid in (1, 2):
        cam = plan.camera(f"001_1-{cid}")
        a, b = render_frame(small_town, cam, "raster"), render_frame(small_town, cam, "raycast")
        both = a.valid & b.valid
        assert both.mean() > 0.5
        assert (np.abs(a.depth_m - b.depth_m)[both] <= 1 / 64).mean() > 0.999
        assert (a.valid == b.valid).mean() > 0.999


def test_oblique_and_nadir_views_agree_through_their_depths(small_town):
    from whugen.depthgeom import reproject
    plan = plan_flight(FlightConfig(strips=1, images_per_strip=2, width_px=640, height_px=480, gsd_m=0.2,
                                    height_agl_m=120.0, rig="oblique5", forward_overlap=0.5),
                       small_town.bounds_xy, small_town.ground_z_m)
    nadir, fwd = plan.camera("001_2-3"), plan.camera("001_1-1")      # the forward camera looks at the next nadir
    dn = render_frame(small_town, nadir).depth_m
    df = render_frame(small_town, fwd).depth_m
    agree, dis, occl, landed, *_ = reproject(fwd, df, nadir, dn, 0.2)
    assert landed > 20000 and agree / landed > 0.9


def test_far_limit_makes_distant_surfaces_sky(tmp_path, small_town):
    from whugen.steps.render import RenderSettings, render_flight
    from whugen.formats.exr import read_exr
    plan = plan_flight(FlightConfig(strips=1, images_per_strip=1, width_px=320, height_px=240, gsd_m=0.4,
                                    height_agl_m=120.0, rig="oblique5"), small_town.bounds_xy, small_town.ground_z_m)
    render_flight(small_town, plan, tmp_path / "a", RenderSettings())
    render_flight(small_town, plan, tmp_path / "b", RenderSettings(far_m=180.0))
    a, b = read_exr(tmp_path / "a" / "Depths" / "001_1-1.exr"), read_exr(tmp_path / "b" / "Depths" / "001_1-1.exr")
    assert (a > 180).any() and not (b > 180).any()
    assert ((b == a) | ((a > 180) & (b == 0))).all()


def test_a_rig_flight_writes_exr_depths_and_omvs_camera_files(tmp_path, small_town):
    import cv2
    from whugen.formats.exr import read_exr
    from whugen.formats.omvscam import read_omvs_camfile
    from whugen.steps.render import render_flight
    plan = plan_flight(FlightConfig(strips=1, images_per_strip=2, width_px=320, height_px=240, gsd_m=0.4,
                                    height_agl_m=120.0, rig={"name": "oblique5", "cameras": {2: {"fy_px": 330.0}}}),
                       small_town.bounds_xy, small_town.ground_z_m)
    assert [im.name for im in plan.images[:5]] == [f"001_1-{i}" for i in range(1, 6)]
    out = tmp_path / "fs"
    render_flight(small_town, plan, out)
    assert FlightPlan.load(out / "plan.yaml").sha256() == plan.sha256()
    for im in plan.images:
        oc = read_omvs_camfile(out / "Cams" / f"{im.name}.txt")
        assert oc.camera == plan.camera(im)
        d = read_exr(out / "Depths" / f"{im.name}.exr")
        assert d.dtype == np.float32 and d.shape == (240, 320)
        v = d[d > 0]
        assert oc.depth_min_m < v.min() and v.max() < oc.depth_max_m
        assert (out / "Normals" / f"{im.name}.exr").is_file()
        img = cv2.imread(str(out / "Images" / f"{im.name}.png"))
        assert img.shape == (240, 320, 3)
    words = (out / "Cams" / "001_1-2.txt").read_text().split()
    assert float(words[18 + 4]) == 330.0 and float(words[18]) == 300.0     # K: fx, fy


def test_nadir_flights_are_unchanged_by_rigs():
    p = plan_flight(FlightConfig(strips=2, images_per_strip=2), (-300, -300, 300, 300), 0.0)
    d = p.to_dict()
    assert "rig" not in d["config"] and all("camera" not in im for im in d["images"])
    assert [im.name for im in p.images] == ["001_1", "001_2", "002_1", "002_2"]
