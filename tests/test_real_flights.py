"""Flights like real ones: serpentine strips (return strips turned 180 degrees), crab, seeded position and
attitude noise; names and view pairs unchanged; renders that check passes; WHU units, which need ideal
strips, refused in one line (stereo pairs are rectified: tests/test_rectify.py)."""
import math

import numpy as np
import pytest

from whugen import WhugenError
from whugen.flight import FlightConfig, FlightPlan, plan_flight

AREA = (-300.0, -300.0, 300.0, 300.0)


def test_serpentine_turns_return_strips_and_keeps_names_and_pairs():
    from whugen.flight import format_viewpair
    straight = plan_flight(FlightConfig(strips=3, images_per_strip=4), AREA, 0.0)
    serp = plan_flight(FlightConfig(strips=3, images_per_strip=4, serpentine=True), AREA, 0.0)
    assert [im.name for im in serp.images] == [im.name for im in straight.images]
    assert format_viewpair(serp) == format_viewpair(straight)
    east = np.array([[serp.images[5].C_world[0] + 20.0, serp.images[5].C_world[1], 0.0]])
    for im in serp.images:
        cam = serp.camera(im)
        u, v, d = cam.project(east + np.array([[im.C_world[0] - serp.images[5].C_world[0], 0.0, 0.0]]))
        # by hand: 20 m east of the centre is f * 20 / 550 px right of the principal point, left when turned
        du = 5500.0 * 20.0 / 550.0
        want = cam.x0_px - du if im.strip % 2 == 0 else cam.x0_px + du
        assert u[0] == pytest.approx(want, abs=1e-6) and d[0] == pytest.approx(550.0)
    plain = plan_flight(FlightConfig(strips=3, images_per_strip=4, serpentine=True, turn_kappa=False), AREA, 0.0)
    assert all(im.angles_rad is None for im in plain.images)
    assert "serpentine" not in straight.to_dict()["config"]            # the straight plan is written as before


def test_crab_and_seeded_noise():
    cfg = dict(strips=2, images_per_strip=3, crab_deg=2.0, position_noise_m=0.5, attitude_noise_deg=0.2)
    a = plan_flight(FlightConfig(**cfg, noise_seed=4), AREA, 0.0)
    b = plan_flight(FlightConfig(**cfg, noise_seed=4), AREA, 0.0)
    c = plan_flight(FlightConfig(**cfg, noise_seed=5), AREA, 0.0)
    ideal = plan_flight(FlightConfig(strips=2, images_per_strip=3), AREA, 0.0)
    assert a.sha256() == b.sha256() != c.sha256()
    dk = [im.angles_rad[2] - math.radians(2.0) for im in a.images]
    assert max(abs(x) for x in dk) < math.radians(1.0) and np.std(dk) > 0
    dc = np.array([np.subtract(im.C_world, i0.C_world) for im, i0 in zip(a.images, ideal.images)])
    assert 0 < np.abs(dc).max() < 3.0
    back = FlightPlan.load_dict(a.to_dict())
    assert back.sha256() == a.sha256()
    for im in a.images:
        np.testing.assert_allclose(back.camera(im.name).Rwc, a.camera(im).Rwc, atol=1e-15)


@pytest.mark.parametrize("kw,needle", [
    (dict(crab_deg=90.0), "crab deg must be a number"),
    (dict(attitude_noise_deg=float("nan")), "attitude noise deg must be a number"),
    (dict(position_noise_m=-1.0), "position noise m must be a number"),
    (dict(rig="oblique5", serpentine=True), "a rig flies straight strips"),
])
def test_bad_flight_options_are_refused(kw, needle):
    with pytest.raises(WhugenError, match=needle):
        plan_flight(FlightConfig(strips=2, images_per_strip=2, **kw), AREA, 0.0)


def test_a_perturbed_flight_renders_checks_and_is_refused_by_crop(tmp_path, small_town):
    """(its stereo pairs are rectified: tests/test_rectify.py)"""
    from whugen.dataset.check import check
    from whugen.steps.crop import CropConfig, crop
    from whugen.steps.render import render_flight
    from conftest import SMALL_FLIGHT
    plan = plan_flight(FlightConfig(**SMALL_FLIGHT, serpentine=True, crab_deg=1.0, position_noise_m=0.3,
                                    attitude_noise_deg=0.05, noise_seed=2), small_town.bounds_xy, small_town.ground_z_m)
    render_flight(small_town, plan, tmp_path / "fs")
    rep = check(tmp_path / "fs")
    assert rep.ok, rep.failures()
    assert rep.metrics["fullsize"]["agreement"] > 0.95
    with pytest.raises(WhugenError, match="WHU units need unrotated nadir frames"):
        crop(tmp_path / "fs", tmp_path / "mvs", CropConfig(tile_w=256, tile_h=128))
    assert not (tmp_path / "mvs" / "train").exists()
