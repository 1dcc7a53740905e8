"""The sensor model and haze (#15, items 3 and 4): each effect against its formula on real renders, the ground
truth untouched, seeded determinism, one exposure per strip, and the refusals."""
import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.flight import FlightConfig, plan_flight
from whugen.render import render_frame
from whugen.radiometry import SRGB8_TO_LINEAR
from whugen.render.sensor import HazeConfig, SensorConfig, apply_haze, apply_sensor, slant_m
from whugen.steps.render import RenderSettings, render_flight

from conftest import plane_scene


def _grey_frame(z=0.0):
    sc = plane_scene(z_m=z, texture=np.full((8, 8, 3), 128, np.uint8))
    cam = Camera.nadir([0.0, 0.0, 500.0], 2000.0, 300, 200, "002_3")
    return sc, cam, render_frame(sc, cam)


def _dn(img8):
    """Linear DN (1/255 of full-scale light) of an sRGB frame."""
    return SRGB8_TO_LINEAR[img8].astype(float) * 255.0


def test_vignetting_exposure_and_noise_follow_their_formulas():
    """Each effect acts on linear light (the frame's ``linear``), then the sRGB response encodes it: the
    formulas hold on the decoded result, to the 8-bit step (about 0.9 linear DN at this grey)."""
    _, cam, fr = _grey_frame()
    assert np.ptp(fr.rgb) == 0                                    # a flat grey plane: one value everywhere
    lin = fr.linear
    base = lin.astype(float) * 255.0
    assert base[0, 0, 0] == pytest.approx(SRGB8_TO_LINEAR[128] * 255.0, abs=0.01)     # (16-bit light)
    v = _dn(apply_sensor(lin, fr.depth_m, cam, "002_3", SensorConfig(vignetting=0.4)))
    assert v[100, 150, 0] == pytest.approx(base[100, 150, 0], abs=1)             # the principal point keeps it
    assert v[0, 0, 0] == pytest.approx(base[0, 0, 0] * 0.6, abs=1)               # a corner keeps 1 - 0.4 of its light
    e1 = apply_sensor(lin, fr.depth_m, cam, "002_3", SensorConfig(exposure_sigma_stops=0.5, seed=3))
    e2 = apply_sensor(lin, fr.depth_m, cam, "002_5", SensorConfig(exposure_sigma_stops=0.5, seed=3))
    e3 = apply_sensor(lin, fr.depth_m, cam, "003_3", SensorConfig(exposure_sigma_stops=0.5, seed=3))
    assert np.array_equal(e1, e2) and not np.array_equal(e1, e3)      # one gain per strip
    n8 = apply_sensor(lin, fr.depth_m, cam, "002_3", SensorConfig(read_noise_dn=4.0, seed=1))
    n = _dn(n8)
    assert np.std(n - base) == pytest.approx(4.0, rel=0.05) and abs(np.mean(n - base)) < 0.15
    s = _dn(apply_sensor(lin, fr.depth_m, cam, "002_3", SensorConfig(shot_noise=2.0, seed=1)))
    assert np.var(s - base) == pytest.approx(2.0 * base[0, 0, 0], rel=0.06)       # variance = k x signal
    again = apply_sensor(lin, fr.depth_m, cam, "002_3", SensorConfig(read_noise_dn=4.0, seed=1))
    assert np.array_equal(again, n8)
    other = apply_sensor(lin, fr.depth_m, cam, "002_3", SensorConfig(read_noise_dn=4.0, seed=2))
    assert not np.array_equal(other, again)
    # a point-sampled frame's sRGB bytes are decoded first: the same light (to the 16-bit light's step), the
    # same draws, so the same bytes but where a value sits on a byte's edge
    d = apply_sensor(fr.rgb, fr.depth_m, cam, "002_3", SensorConfig(read_noise_dn=4.0, seed=1)).astype(int) - n8
    assert np.abs(d).max() <= 1 and (d != 0).mean() < 0.01


def test_blurs_spread_an_edge_as_far_as_they_should():
    from whugen.scene.core import Scene
    g = 400.0                                                   # two quads, black west of x = 0, white east
    V = np.array([[-g, -g, 0], [0, -g, 0], [0, g, 0], [-g, g, 0], [g, -g, 0], [g, g, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]])
    atlas = np.zeros((4, 8, 3), np.uint8)
    atlas[:, 4:] = 255
    mats = np.array([[0, 0, 4, 4, 0, 1], [4, 0, 4, 4, 0, 1]], np.int32)
    sc = Scene(V, F, np.zeros((6, 2)), np.array([0, 0, 1, 1]), np.full((4, 3), 128), atlas, mats, {})
    cam = Camera.nadir([0.0, 0.0, 500.0], 2000.0, 301, 201, "001_1")      # 0.25 m a pixel, edge at u = 150
    fr = render_frame(sc, cam)
    row = fr.rgb[100, :, 0].astype(float)
    assert row[140] == 0 and row[160] == 255
    gsd = 500.0 / 2000.0
    m = apply_sensor(fr.linear, fr.depth_m, cam, "001_1", SensorConfig(speed_mps=60.0, exposure_s=1 / 24))
    ramp = m[100, :, 0].astype(float)                           # 60 m/s x 1/24 s = 2.5 m = 10 px of smear
    width = int(((ramp > 5) & (ramp < 250)).sum())
    assert 8 <= width <= 11, width
    col = m[:, 145, 0]
    assert np.ptp(col) <= 1                                     # along the columns nothing moves
    g = apply_sensor(fr.linear, fr.depth_m, cam, "001_1", SensorConfig(psf_sigma_px=2.0))[100, :, 0]
    g = _dn(g) / 255.0
    # a Gaussian edge of light: the 16 % and 84 % points lie one sigma either side of the edge
    lo, hi = np.interp([0.16, 0.84], g[130:170], np.arange(130, 170))
    assert hi - lo == pytest.approx(4.0, abs=0.6)
    j = apply_sensor(fr.linear, fr.depth_m, cam, "001_1", SensorConfig(jpeg_quality=60))
    assert not np.array_equal(j, fr.rgb) and np.abs(j.astype(float) - fr.rgb).mean() < 6


def test_haze_by_slant_distance():
    _, cam, fr = _grey_frame(z=-1500.0)                         # 2 km below the camera
    h = HazeConfig.of({"beta_per_km": 0.3, "rgb": [220, 230, 240]})
    out = apply_haze(fr.linear, fr.depth_m, cam, h).astype(float)
    d = slant_m(fr.depth_m.astype(float), cam)
    assert d[100, 150] == pytest.approx(2000.0, abs=1) and d[0, 0] > d[100, 150]
    for i, j in ((100, 150), (0, 0)):           # in light: the haze's colour decoded, mixed with the surface's
        t = np.exp(-0.3 * d[i, j] / 1000.0)
        want = SRGB8_TO_LINEAR[128] * t + SRGB8_TO_LINEAR[[220, 230, 240]] * (1 - t)
        assert out[i, j] == pytest.approx(want, abs=1e-4)       # (the frame's light is 16-bit)


def test_a_flight_with_a_sensor_keeps_its_ground_truth_and_is_reproducible(tmp_path, small_town):
    plan = plan_flight(FlightConfig(strips=2, images_per_strip=2, width_px=320, height_px=240, gsd_m=0.5),
                       small_town.bounds_xy, small_town.ground_z_m)
    sensor = {"vignetting": 0.3, "psf_sigma_px": 0.7, "read_noise_dn": 2.0, "shot_noise": 0.5,
              "exposure_sigma_stops": 0.2, "jpeg_quality": 90, "seed": 5}
    render_flight(small_town, plan, tmp_path / "exact")
    render_flight(small_town, plan, tmp_path / "a", RenderSettings(sensor=sensor, haze={"beta_per_km": 0.2}))
    render_flight(small_town, plan, tmp_path / "b", RenderSettings(sensor=sensor, haze={"beta_per_km": 0.2}))
    for im in plan.images:
        for sub in ("Depths", "Cams"):
            ext = ".png" if sub == "Depths" else ".txt"
            assert (tmp_path / "exact" / sub / f"{im.name}{ext}").read_bytes() == \
                (tmp_path / "a" / sub / f"{im.name}{ext}").read_bytes()
        a = (tmp_path / "a" / "Images" / f"{im.name}.png").read_bytes()
        assert a == (tmp_path / "b" / "Images" / f"{im.name}.png").read_bytes()
        assert a != (tmp_path / "exact" / "Images" / f"{im.name}.png").read_bytes()
    with pytest.raises(WhugenError, match="already holds a render made with other settings"):
        render_flight(small_town, plan, tmp_path / "a", RenderSettings(sensor={**sensor, "seed": 6}))


@pytest.mark.parametrize("settings,msg", [
    ({"sensor": {"vignetting": 2.0}}, r"sensor.vignetting must be a number in \[0, 0.9\]"),
    ({"sensor": {"read_noise_dn": float("nan")}}, "sensor.read_noise_dn must be a number"),
    ({"sensor": {"jpeg_quality": 0}}, r"jpeg_quality must be an integer in \[1, 100\]"),
    ({"sensor": {"iso": 100}}, "sensor.iso: unknown key"),
    ({"haze": {"beta_per_km": -1}}, "haze.beta_per_km must be a number"),
    ({"haze": {"rgb": [300, 0, 0]}}, "haze.rgb must be three integers"),
    ({"sensor": {"vignetting": 0.1}, "photos": "/tmp"}, "not with --photos"),
])
def test_bad_sensor_settings_are_refused_in_one_line(settings, msg):
    with pytest.raises(WhugenError, match=msg) as e:
        RenderSettings(**settings).validate()
    assert "\n" not in str(e.value)


def test_a_recipes_sensor_block_is_seeded_by_the_recipe():
    from whugen.recipe import parse_recipe
    r = parse_recipe({"seed": 7, "sensor": {"vignetting": 0.2}}, "r.yaml")
    assert r.render.sensor == {"seed": 7, "vignetting": 0.2}
    assert SensorConfig.of(r.render.sensor) == SensorConfig(vignetting=0.2, seed=7)
    with pytest.raises(WhugenError, match="r.yaml: sensor: given both at the top level and in render"):
        parse_recipe({"sensor": {"vignetting": 0.2}, "render": {"sensor": {"vignetting": 0.1}}}, "r.yaml")
    with pytest.raises(WhugenError, match="gain: unknown key"):
        parse_recipe({"sensor": {"gain": 2}}, "r.yaml")
