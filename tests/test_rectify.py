"""Stereo for any pair: epipolar rectification of turned cameras against independent math, the disparity of a
plane at known height, a perturbed flight's rectified stereo set read back through its rectification files,
pairs of every overlap, and the refusals."""
import json

import numpy as np
import pytest

from whugen import WhugenError
from whugen import rectify as rect
from whugen.camera import Camera, rotation_from_angles
from whugen.dataset.check import check
from whugen.dataset.fullset import FullSet
from whugen.flight import FlightConfig, plan_flight
from whugen.formats.images import read_u16_png
from whugen.steps.render import RenderSettings, render_flight
from whugen.steps.stereo import StereoConfig, stereo

from conftest import SMALL_FLIGHT, plane_scene


def _cams():
    a = Camera(rotation_from_angles(0.02, -0.01, 0.3), [0, 0, 550], 2000, 300.3, 200.2, 600, 400, name="001_1")
    b = Camera(rotation_from_angles(-0.01, 0.03, 0.33), [60, 8, 553], 2100, 299, 201, 600, 400, name="001_2")
    return a, b


def test_rectified_cameras_put_a_point_on_one_row_at_f_b_over_depth():
    a, b = _cams()
    r = rect.rectify(a, b)
    assert not r.swapped and r.baseline_m == pytest.approx(np.linalg.norm([60, 8, 3]))
    R = r.rect_left.Rwc
    assert np.allclose(R.T @ R, np.eye(3), atol=1e-12) and np.linalg.det(R) == pytest.approx(1.0)
    assert np.allclose(R[:, 0], (b.C_world - a.C_world) / r.baseline_m)       # x along the baseline
    for cam in (a, b):                                       # the rectifying rotation, written both ways
        Rr = r.R_rect_from_cam(cam)
        Xc = np.array([1.5, -2.0, -7.0])
        assert np.allclose(Rr @ Xc, R.T @ (cam.Rwc @ Xc))
    rng = np.random.default_rng(3)
    X = np.column_stack([rng.uniform(-40, 80, 50), rng.uniform(-40, 40, 50), rng.uniform(0, 30, 50)])
    ul, vl, zl = r.rect_left.project(X)
    ur, vr, zr = r.rect_right.project(X)
    assert np.allclose(vl, vr, atol=1e-9) and np.allclose(zl, zr, atol=1e-9)
    assert np.allclose(ul - ur, r.rect_left.f_px * r.baseline_m / zl, atol=1e-9)
    # the left camera's principal point keeps its pixel
    P = a.backproject(np.array([a.x0_px]), np.array([a.y0_px]), np.array([100.0]))
    u, v, _ = r.rect_left.project(P)
    assert (u[0], v[0]) == pytest.approx((a.x0_px, a.y0_px), abs=1e-9)
    # the pair given the other way round comes back in the same roles
    s = rect.rectify(b, a)
    assert s.swapped and s.left.name == a.name and np.allclose(s.rect_left.Rwc, R)
    # the maps send a rectified pixel to where the original camera sees the same ray
    mu, mv, wz = rect.maps(a, r.rect_left)
    for i, j in ((10, 20), (390, 590), (200, 300)):
        Y = r.rect_left.backproject(np.array([j]), np.array([i]), np.array([20.0]))
        u, v, z = a.project(Y)
        assert (mu[i, j], mv[i, j], wz[i, j]) == pytest.approx((u[0], v[0], z[0] / 20.0), abs=2e-4)


def test_a_plane_at_known_height_gives_the_disparity_by_hand():
    from whugen.render import render_frame
    tex = np.random.default_rng(0).integers(0, 255, (256, 256, 3), np.uint8)
    scene = plane_scene(z_m=12.0, half_m=600.0, texture=tex)
    a, b = _cams()
    depth = render_frame(scene, a).depth_m
    r = rect.rectify(a, b)
    disp = rect.disparity(depth, a, r.rect_left, r.baseline_m)
    vv, uu = np.mgrid[0:400, 0:600]
    d = r.rect_left.rays(uu.ravel(), vv.ravel())
    t = (12.0 - a.C_world[2]) / d[:, 2]                       # z-depth of the rectified ray on the plane
    want = (r.rect_left.f_px * r.baseline_m / t).reshape(400, 600)
    mu, mv, _ = rect.maps(a, r.rect_left)
    inside = (mu >= -0.5) & (mv >= -0.5) & (mu < a.width - 0.5) & (mv < a.height - 0.5)    # in the image
    assert inside.mean() > 0.8 and (disp[~inside] == 0).all()
    # the nearest original pixel's depth: off by its distance along the plane's slope, well under 0.01 px
    assert np.abs(disp[inside] - want[inside]).max() < 0.01


@pytest.fixture(scope="module")
def perturbed(tmp_path_factory, small_town):
    plan = plan_flight(FlightConfig(**SMALL_FLIGHT, serpentine=True, crab_deg=1.0, position_noise_m=0.3,
                                    attitude_noise_deg=0.05, noise_seed=2), small_town.bounds_xy, small_town.ground_z_m)
    out = tmp_path_factory.mktemp("perturbed")
    render_flight(small_town, plan, out / "fs")
    res = stereo(out / "fs", out / "st", StereoConfig(tile_w=256, tile_h=128))
    return out, res


def test_a_perturbed_flight_gives_rectified_pairs_that_agree_with_the_depth(perturbed):
    out, res = perturbed
    fs = FullSet.open(out / "fs")
    assert fs.has_float_depth                          # the render wrote float depths for this flight
    assert res["pairs"] == 12 and res["tiles"] > 0 and "too_little_overlap" not in res
    units = sorted(p.stem for p in (out / "st" / "rectified").glob("*.json"))
    assert len(units) == 12 and all("-" in u for u in units)
    rep = check(out / "st")
    assert rep.ok, rep.failures()
    agree = total = 0
    for unit in units[:4]:
        doc = json.loads((out / "st" / "rectified" / f"{unit}.json").read_text())
        cam = lambda d: Camera(np.array(d["Rwc"]), d["C_world_m"], d["f_px"], d["x0_px"], d["y0_px"],
                               d["width"], d["height"], d["name"])
        rl, rr = cam(doc["rectified"]["left"]), cam(doc["rectified"]["right"])
        L, R = fs.camera(doc["left"]), fs.camera(doc["right"])
        assert np.allclose(np.array(doc["R_rect_from_left"]), rl.Rwc.T @ L.Rwc)
        udir = next(p for p in (out / "st").glob(f"*/{unit}") if p.is_dir())
        shifts = {}
        for ln in (udir / "shifts.txt").read_text().splitlines()[1:]:
            t, s, x, y = ln.split()
            shifts[t] = (int(s), int(x), int(y))
        dR = fs.depth_float(R.name)
        for t, (s, x, y) in list(shifts.items())[:3]:
            stored = read_u16_png(udir / "Disparity" / f"{t}.png")
            i, j = np.nonzero(stored)
            d = stored[i, j] / 256.0 + s
            X = rl.backproject(j + x, i + y, rl.f_px * doc["baseline_m"] / d)     # the left pixel's surface point
            u, v, z = rr.project(X)                          # lands on the right rectified pixel d to the left
            assert np.allclose(v, i + y, atol=1e-6) and np.allclose(u, j + x - d, atol=1e-6)
            u, v, z = R.project(X)                           # and where the right view sees it, at its depth
            c, r_ = np.rint(u).astype(int), np.rint(v).astype(int)
            ok = (c >= 0) & (r_ >= 0) & (c < R.width) & (r_ < R.height)
            err = np.abs(dR[r_[ok], c[ok]] - z[ok])
            agree += int((err < 0.1).sum())
            total += int(ok.sum())
    assert total > 10000 and agree / total > 0.9


def test_rectified_stereo_resumes_and_reports_small_overlaps(perturbed, tmp_path):
    out, _ = perturbed
    res = stereo(out / "fs", out / "st", StereoConfig(tile_w=256, tile_h=128))
    assert res["made"] == 0 and res["skipped"] == 12
    with pytest.raises(WhugenError, match=r"no pair of images to make \(12 pairs overlap less than 0.99\)"):
        stereo(out / "fs", tmp_path / "none", StereoConfig(tile_w=256, tile_h=128, min_overlap=0.99))
    assert not (tmp_path / "none").exists()


def test_overlap_pairs_of_a_straight_flight_include_other_strips(tmp_path, small_town):
    plan = plan_flight(FlightConfig(**SMALL_FLIGHT), small_town.bounds_xy, small_town.ground_z_m)
    render_flight(small_town, plan, tmp_path / "fs", RenderSettings(float_depth=True))
    res = stereo(tmp_path / "fs", tmp_path / "st", StereoConfig(tile_w=256, tile_h=128, pairs="overlap",
                                                                min_overlap=0.5))
    units = [p.stem for p in (tmp_path / "st" / "rectified").glob("*.json")]
    assert len(units) == res["pairs"] > 12
    assert any(u.split("-")[0][:3] != u.split("-")[1][:3] for u in units)      # pairs across strips
    small = res["too_little_overlap"]
    assert small and all(0 < p["overlap"] < 0.5 for p in small)
    rep = check(tmp_path / "st")
    assert rep.ok, rep.failures()


def test_rectified_pairs_need_float_depths(tmp_path, small_town):
    plan = plan_flight(FlightConfig(strips=1, images_per_strip=2, width_px=400, height_px=300, gsd_m=0.5,
                                    crab_deg=2.0), small_town.bounds_xy, small_town.ground_z_m)
    render_flight(small_town, plan, tmp_path / "fs", RenderSettings(float_depth=False))
    assert not (tmp_path / "fs" / "DepthsFloat").exists()
    with pytest.raises(WhugenError, match="needs the render's float depths"):
        stereo(tmp_path / "fs", tmp_path / "st", StereoConfig(tile_w=128, tile_h=64))
    with pytest.raises(WhugenError, match="the pair selection must be"):
        stereo(tmp_path / "fs", tmp_path / "st", StereoConfig(pairs="every"))
    with pytest.raises(WhugenError, match="least overlap"):
        stereo(tmp_path / "fs", tmp_path / "st", StereoConfig(min_overlap=float("nan")))


def test_check_holds_the_float_depths_to_the_depth_maps(perturbed, tmp_path):
    import shutil
    from whugen.formats.exr import read_exr, write_exr
    out, _ = perturbed
    fs = tmp_path / "fs"
    shutil.copytree(out / "fs", fs)
    names = sorted(p.stem for p in (fs / "DepthsFloat").glob("*.exr"))
    d = read_exr(fs / "DepthsFloat" / f"{names[0]}.exr")
    d[10:20, 10:20] += 0.5                          # a stale float depth: 100 pixels half a metre off
    write_exr(fs / "DepthsFloat" / f"{names[0]}.exr", d)
    rep = check(fs)
    assert not rep.ok and "100 pixels differ" in str(rep.failures())
    (fs / "DepthsFloat" / f"{names[1]}.exr").unlink()
    rep = check(fs)
    assert "1 missing" in str(rep.failures()) and "100 pixels differ" in str(rep.failures())
