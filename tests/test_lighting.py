"""Sun, sky and cast shadows: the shadow of a box on a plane where the geometry puts it (by hand), the
factors by the formula, every view of a point lit alike, the same bytes on every executor, refusals."""
import math
import subprocess
import sys

import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.flight import FlightConfig, plan_flight
from whugen.parallel import ExecutorConfig
from whugen.render import render_frame
from whugen.render import raster
from whugen.render.lighting import (LightingConfig, ShadowMapCache, apply_lighting, flight_shadow_map,
                                    make_shadow_map, parse_sun, view_points)
from whugen.steps.render import RenderSettings, render_flight

from conftest import SMALL_FLIGHT, box_on_plane

BOX = (-10.0, -10.0, 10.0, 10.0)
HEIGHT = 30.0


def _in_box_shadow(P, s):
    """By hand: the ray from each point toward the sun meets the box [-10, 10]^2 x [0, 30] (slab test)."""
    t0 = np.full(len(P), 1e-9)
    t1 = np.full(len(P), np.inf)
    for k, (lo, hi) in enumerate([(BOX[0], BOX[2]), (BOX[1], BOX[3]), (0.0, HEIGHT)]):
        with np.errstate(divide="ignore", invalid="ignore"):
            a, b = (lo - P[:, k]) / s[k], (hi - P[:, k]) / s[k]
        t0 = np.maximum(t0, np.minimum(a, b))
        t1 = np.minimum(t1, np.maximum(a, b))
    return t1 > t0


@pytest.mark.parametrize("az,el", [(120.0, 35.0), (300.0, 60.0), (45.0, 20.0), (47.0, 20.0), (200.0, 4.0)])
def test_the_shadow_of_a_box_falls_where_the_geometry_says(az, el):
    sc = box_on_plane(BOX, HEIGHT, 300.0 if el > 10 else 600.0)
    cfg = LightingConfig(sun_azimuth_deg=az, sun_elevation_deg=el, ambient=0.3)
    cam = Camera.nadir(np.array([0.0, 0.0, 400.0]), 2000.0, 800, 800)
    _assert_box_shadow(sc, cam, cfg, render_frame(sc, cam, lighting=cfg, texture_filter="point"))


def test_a_strip_of_views_shares_one_shadow_map():
    """A shadow map made once for three views along a strip lights each as the geometry says; a view it
    does not cover gets its own map (the same image as with none given)."""
    sc = box_on_plane(BOX, HEIGHT, 300.0)
    cfg = LightingConfig(sun_azimuth_deg=120.0, sun_elevation_deg=35.0, ambient=0.3)
    cams = [Camera.nadir(np.array([x, 5.0, 400.0]), 2000.0, 800, 800) for x in (-40.0, 0.0, 40.0)]
    shared = flight_shadow_map(sc, cams, cfg.sun_dir, 2 * 400.0 / 2000.0)
    assert shared is not None and shared.face.shape[1] > shared.face.shape[0]     # wider along the strip
    for cam in cams:
        fr = render_frame(sc, cam, lighting=cfg, shadow_map=shared, texture_filter="point")
        _assert_box_shadow(sc, cam, cfg, fr)
    away = Camera.nadir(np.array([150.0, 150.0, 400.0]), 2000.0, 800, 800)
    depth_a, face_a = raster.rasterize(sc, away, False, want_face_id=True)[1:3]
    assert not shared.covers(view_points(away, depth_a, face_a)[0])
    assert np.array_equal(render_frame(sc, away, lighting=cfg, shadow_map=shared).rgb,
                          render_frame(sc, away, lighting=cfg).rgb)
    # a view that looks too far sideways for its footprint to be bounded gets no shared map
    side = Camera.look_at(np.array([0.0, -3000.0, 300.0]), np.zeros(3), 2000.0, 800, 800)
    assert flight_shadow_map(sc, [side], cfg.sun_dir, 0.4) is None


def test_texels_that_cannot_shade_their_face_decide_as_the_tests_would(small_town):
    """The one-read decision (flags bit 1) gives the same bits as testing every candidate, on the town."""
    plan = plan_flight(FlightConfig(**SMALL_FLIGHT), small_town.bounds_xy, small_town.ground_z_m)
    cam = plan.camera(plan.images[7])
    for az, el in ((135.0, 45.0), (250.0, 15.0)):
        cfg = LightingConfig(sun_azimuth_deg=az, sun_elevation_deg=el)
        fr = render_frame(small_town, cam, texture_filter="point")
        rgb, depth, face = raster.rasterize(small_town, cam, True, want_face_id=True)[:3]
        pts, d_med = view_points(cam, depth, face)
        sm = make_shadow_map(small_town, pts, cfg.sun_dir, 2 * d_med / cam.f_px)
        assert (sm.flags & 2).mean() > 0.6 and (sm.flags == 2).mean() > 0.1     # used, beyond uniform texels
        fast, lit_fast = rgb.copy(), None
        lit_fast = apply_lighting(small_town, cam, fast, depth, face, cfg, shadow=sm)
        sm.flags &= 1
        slow = rgb.copy()
        lit_slow = apply_lighting(small_town, cam, slow, depth, face, cfg, shadow=sm)
        assert np.array_equal(lit_fast, lit_slow) and np.array_equal(fast, slow)
        assert 0.05 < (lit_fast == 0).mean() < 0.6 and np.array_equal(fr.rgb, rgb)


def test_the_render_step_lights_each_block_of_frames_from_one_shadow_map(tmp_path, small_town, small_town_dir):
    """Frames are rendered block by block (about two footprints each way), each frame lit from its block's
    shadow map, made once per process."""
    import cv2
    from whugen.steps.render import run_shadow_map, shadow_run_order, shadow_runs
    cfg = dict(SMALL_FLIGHT, images_per_strip=7, forward_overlap=0.8, side_overlap=0.6)    # 5 frames by 2 strips
    plan = plan_flight(FlightConfig(**cfg), small_town.bounds_xy, small_town.ground_z_m)
    light = {"sun_azimuth_deg": 150.0, "sun_elevation_deg": 50.0}
    runs = shadow_runs(plan)
    assert len(set(runs.values())) == 4
    names = [im.name for im in plan.images]
    order = shadow_run_order(plan, names[::-1], light)
    assert order[:12] == [f"{s:03d}_{i}" for s in (1, 2) for i in range(1, 6)] + ["001_6", "001_7"]
    assert shadow_run_order(plan, names[::-1], None) == names[::-1]
    plan.images = [im for im in plan.images if im.strip <= 2 and im.index <= 6]
    render_flight(str(small_town_dir), plan, tmp_path / "lit", RenderSettings(lighting=light))
    ctx = {"scene": small_town, "plan": plan, "settings": RenderSettings(lighting=light),
           "shadow_maps": ShadowMapCache()}
    maps = {im.name: run_shadow_map(ctx, im.name) for im in plan.images}
    assert maps["001_1"] is maps["002_5"] is not maps["001_6"] and maps["001_6"] is maps["002_6"]
    for name in ("001_2", "002_6"):
        want = render_frame(small_town, plan.camera(name), lighting=light, shadow_map=maps[name]).rgb
        got = cv2.cvtColor(cv2.imread(str(tmp_path / "lit" / "Images" / f"{name}.png")), cv2.COLOR_BGR2RGB)
        assert np.array_equal(got, want)


def test_the_shadow_map_cache_makes_each_map_once_for_all_threads():
    import threading
    import time
    cache, made = ShadowMapCache(keep=2), []

    def make(key):
        def f():
            made.append(key)
            time.sleep(0.05)
            if key == "bad" and made.count("bad") == 1:
                raise RuntimeError("first try fails")
            return {"map": key}
        return f
    got = []
    threads = [threading.Thread(target=lambda: got.append(cache.get("a", make("a")))) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert made == ["a"] and all(g is got[0] for g in got)
    with pytest.raises(RuntimeError):
        cache.get("bad", make("bad"))
    assert cache.get("bad", make("bad")) == {"map": "bad"}          # a failed make is made again
    cache.get("c", make("c"))
    assert cache.get("a", make("a")) == {"map": "a"} and made.count("a") == 2   # the least recent left


def _assert_box_shadow(sc, cam, cfg, fr):
    """The lit frame of the box on its plane against the shadow computed by hand."""
    el = cfg.sun_elevation_deg
    plain = render_frame(sc, cam, texture_filter="point")      # the shadow decided at each pixel centre
    s = cfg.sun_dir
    X, valid = cam.backproject_depth(fr.depth_m)
    rows, cols = np.nonzero(valid)
    ground = np.abs(X[:, 2]) < 1e-3
    hand = _in_box_shadow(X[ground], s)
    assert 0.01 < hand.mean() < 0.5
    norm = 0.3 + 0.7 * math.sin(math.radians(el))
    k_dark, k_lit = round(0.3 / norm * 256), round((0.3 + 0.7 * s[2]) / norm * 256)
    base = plain.rgb[rows[ground], cols[ground]].astype(np.int64)
    want = np.where(hand[:, None], (base * k_dark + 128) >> 8, (base * k_lit + 128) >> 8).clip(0, 255)
    got = fr.rgb[rows[ground], cols[ground]].astype(np.int64)
    bad = np.flatnonzero((got != want).any(axis=1))
    # exact but at the outline: rays that graze the box's edges (at 45 degrees a whole row of pixel centres
    # does), and the outline's corners (an occluder's tip narrower than a shadow-map texel)
    assert len(bad) <= (0.01 if cfg.sun_azimuth_deg % 45 == 0 else 0.001) * hand.sum()
    gsd = 400.0 / 2000.0
    for i in bad:            # each within two shadow-map texels (four pixels) of where the hand-computed shadow changes
        P = X[ground][i]
        ring = P + gsd * np.array([[dx, dy, 0.0] for dx in range(-4, 5) for dy in range(-4, 5)])
        assert len(set(_in_box_shadow(ring, s).tolist())) == 2
    # the roof (horizontal, lit) keeps its texture colour; the walls follow |n . s|
    roof = np.abs(X[:, 2] - HEIGHT) < 1e-3
    assert np.array_equal(fr.rgb[rows[roof], cols[roof]], plain.rgb[rows[roof], cols[roof]])


def test_a_shadow_outline_is_mixed_over_the_pixel():
    """The box's shadow on the ground, against the brute-force box integral (256 lit point samples a pixel):
    where the outline crosses a pixel, its light is the share of it the sun reaches; point-sampled, the
    outline keeps the pixel grid's steps."""
    sc = box_on_plane(BOX, HEIGHT, 300.0)
    cfg = LightingConfig(sun_azimuth_deg=120.0, sun_elevation_deg=35.0, ambient=0.3)
    cam = Camera.nadir(np.array([0.3, 0.2, 400.0]), 2000.0, 400, 400)
    ref = render_frame(sc, cam, lighting=cfg, antialias=16).rgb.astype(int)
    X, valid = cam.backproject_depth(render_frame(sc, cam, texture_filter="point").depth_m)
    ground = np.zeros(valid.shape, bool)
    ground[valid] = np.abs(X[:, 2]) < 1e-3
    g = ref[..., 1]
    outline = ground & (g > g[ground].min() + 3) & (g < g[ground].max() - 3)   # neither lit nor dark
    assert outline.sum() > 300
    err = np.abs(render_frame(sc, cam, lighting=cfg).rgb.astype(int) - ref).max(2)[outline]
    # 8 sun tests a pixel: steps of 1/8 of the 115 DN between lit and shadowed ground (14 DN)
    assert err.mean() <= 6.0 and np.percentile(err, 95) <= 14 and err.max() <= 20
    point = render_frame(sc, cam, lighting=cfg, texture_filter="point").rgb.astype(int)
    assert np.abs(point - ref).max(2)[outline].mean() > 25


def test_every_view_of_a_point_is_lit_alike():
    sc = box_on_plane(BOX, HEIGHT, 300.0)
    cfg = LightingConfig(sun_azimuth_deg=200.0, sun_elevation_deg=40.0)
    a_cam = Camera.nadir(np.array([0.0, 0.0, 400.0]), 2000.0, 700, 700)
    b_cam = Camera.look_at(np.array([150.0, -120.0, 300.0]), np.array([0.0, 0.0, 0.0]), 2200.0, 700, 700)
    a, b = render_frame(sc, a_cam, lighting=cfg), render_frame(sc, b_cam, lighting=cfg)
    pa, pb = render_frame(sc, a_cam), render_frame(sc, b_cam)
    X, valid = a_cam.backproject_depth(a.depth_m)
    rows, cols = np.nonzero(valid)
    u, v, d = b_cam.project(X)
    ui, vi = np.rint(u).astype(int), np.rint(v).astype(int)
    inside = (ui >= 0) & (ui < 700) & (vi >= 0) & (vi < 700) & (d > 0)
    seen = inside.copy()
    seen[inside] = np.abs(b.depth_m[vi[inside], ui[inside]] - d[inside]) < 0.05       # not occluded in b
    assert seen.mean() > 0.5
    # the lighting factor (lit / unlit colour ratio) of a point is the same in both views
    fa = a.rgb[rows[seen], cols[seen]].astype(float) / np.maximum(pa.rgb[rows[seen], cols[seen]], 1)
    fb = b.rgb[vi[seen], ui[seen]].astype(float) / np.maximum(pb.rgb[vi[seen], ui[seen]], 1)
    agree = (np.abs(fa - fb) < 0.02).all(axis=1)
    assert agree.mean() > 0.995          # the rest: pixels at shadow edges sampled at other points


def test_lit_renders_are_the_same_bytes_on_every_executor(tmp_path, small_town, small_town_dir):
    import hashlib
    plan = plan_flight(FlightConfig(**SMALL_FLIGHT), small_town.bounds_xy, small_town.ground_z_m)
    plan.images = plan.images[:4]
    st = RenderSettings(lighting={"sun_azimuth_deg": 150.0, "sun_elevation_deg": 50.0})
    render_flight(str(small_town_dir), plan, tmp_path / "one", st)
    render_flight(str(small_town_dir), plan, tmp_path / "two", st, executor=ExecutorConfig(jobs=2))
    plain = tmp_path / "plain"
    render_flight(str(small_town_dir), plan, plain)

    def files(d):
        return {p.relative_to(d).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
                for p in sorted(d.rglob("*.png"))}
    one = files(tmp_path / "one")
    assert one == files(tmp_path / "two")
    base = files(plain)
    # the images change, the depth maps do not
    assert all(one[k] != base[k] for k in one if k.startswith("Images/"))
    assert all(one[k] == base[k] for k in one if k.startswith("Depths/"))
    # changed lighting on the finished folder is refused
    with pytest.raises(WhugenError, match="--overwrite"):
        render_flight(str(small_town_dir), plan, tmp_path / "one",
                      RenderSettings(lighting={"sun_azimuth_deg": 10.0, "sun_elevation_deg": 50.0}))


@pytest.mark.parametrize("bad,msg", [
    ({"sun_elevation_deg": -5.0}, r"in \(0, 90\] \(degrees above the horizon\), got"),
    ({"sun_elevation_deg": 0.0}, r"in \(0, 90\] \(degrees above the horizon\), got"),
    ({"sun_elevation_deg": 95.0}, r"in \(0, 90\]"),
    ({"ambient": 1.5}, r"ambient must be a number in \[0, 1\]"),
    ({"sun_azimuth_deg": float("nan")}, "sun_azimuth_deg must be a number"),
    ({"sun_azimuth_deg": 400.0}, r"sun_azimuth_deg must be a number in \[-360, 360\]"),
    ({"sun": 3}, "unknown key"),
])
def test_impossible_suns_are_refused(bad, msg):
    with pytest.raises(WhugenError, match=msg):
        LightingConfig.of(bad)


def test_the_sun_on_the_command_line_and_in_a_recipe(tmp_path):
    assert parse_sun("120,35") == {"sun_azimuth_deg": 120.0, "sun_elevation_deg": 35.0}
    assert parse_sun("none") is None
    r = subprocess.run([sys.executable, "-m", "whugen", "render", "--strips", "1", "-o", str(tmp_path / "x"),
                        "--sun", "120,-3"], capture_output=True, text=True)
    errs = [ln for ln in r.stderr.splitlines() if ln.startswith("whugen: error:")]
    assert r.returncode == 2 and len(errs) == 1 and "degrees above the horizon" in errs[0]
    from whugen.recipe import load_recipe
    rp = tmp_path / "r.yaml"
    rp.write_text("seed: 1\nscene: {synth: {size_x_m: 150, size_y_m: 150}}\nlighting: {sun_elevation_deg: 30}\n")
    assert load_recipe(rp).render.lighting["sun_elevation_deg"] == 30
    rp.write_text("seed: 1\nscene: {synth: {size_x_m: 150, size_y_m: 150}}\nlighting: none\n")
    assert load_recipe(rp).render.lighting is None
    rp.write_text("seed: 1\nscene: {synth: {size_x_m: 150, size_y_m: 150}}\nlighting: {sun_elevation_deg: -1}\n")
    with pytest.raises(WhugenError, match="degrees above the horizon"):
        load_recipe(rp)


def test_a_tiled_store_loads_the_tiles_whose_shadows_reach_the_view(tmp_path):
    from whugen.scene.core import open_scene
    from whugen.steps.render import shadow_margin_m
    sc = box_on_plane(BOX, HEIGHT, 150.0)
    sc.save(tmp_path / "tiled", tile_m=20.0)
    ts = open_scene(tmp_path / "tiled")
    light = {"sun_azimuth_deg": 90.0, "sun_elevation_deg": 25.0}      # the box's shadow runs 64 m west
    cam = Camera.nadir(np.array([-50.0, 0.0, 200.0]), 2000.0, 300, 300)   # sees the shadow, not the box
    whole = render_frame(sc, cam, lighting=light)
    assert (whole.rgb != render_frame(sc, cam).rgb).any() and whole.stats["lit_share"] < 0.95
    near = render_frame(ts.for_camera(cam, 1.0), cam, lighting=light)
    far = render_frame(ts.for_camera(cam, shadow_margin_m(ts, light)), cam, lighting=light)
    assert not np.array_equal(near.rgb, whole.rgb)          # the box's tiles were not loaded: no shadow
    assert np.array_equal(far.rgb, whole.rgb) and np.array_equal(far.depth_m, whole.depth_m)


def test_the_sun_of_a_date_and_time_over_the_scene():
    import datetime as dt
    from pyproj import Transformer
    from whugen.render.lighting import resolve_sun, solar_position
    utc = dt.timezone.utc
    # local solar noon (12:00 plus the equation of time) at the equinox: due south, 90 - latitude high
    az, el = solar_position(dt.datetime(2026, 3, 20, 12, 7, tzinfo=utc), 30.0, 0.0)
    assert abs(az - 180.0) < 1.0 and abs(el - 60.0) < 0.6
    # the June solstice's noon on the tropic of Cancer: overhead; six hours later: on the horizon, in the west
    assert solar_position(dt.datetime(2026, 6, 21, 12, 2, tzinfo=utc), 23.44, 0.0)[1] > 89.5
    az, el = solar_position(dt.datetime(2026, 3, 20, 18, 7, tzinfo=utc), 0.0, 0.0)
    assert abs(el) < 1.0 and abs(az - 270.0) < 1.0
    # 15 degrees of longitude east is an hour earlier
    a = solar_position(dt.datetime(2026, 5, 1, 9, 0, tzinfo=utc), 40.0, 15.0)
    b = solar_position(dt.datetime(2026, 5, 1, 10, 0, tzinfo=utc), 40.0, 0.0)
    assert abs(a[0] - b[0]) < 0.3 and abs(a[1] - b[1]) < 0.3
    # over the scene: its origin on the globe through its CRS
    meta = {"crs": "EPSG:32648", "origin": [450000.0, 3075000.0, 600.0]}
    d = resolve_sun({"datetime_utc": "2026-06-21T04:00:00Z"}, meta)
    lon, lat = Transformer.from_crs("EPSG:32648", "EPSG:4326", always_xy=True).transform(450000.0, 3075000.0)
    assert abs(d["lat_deg"] - lat) < 1e-9 and abs(d["lon_deg"] - lon) < 1e-9
    assert (d["sun_azimuth_deg"], d["sun_elevation_deg"]) == pytest.approx(
        solar_position(dt.datetime(2026, 6, 21, 4, tzinfo=utc), lat, lon), abs=1e-5)
    with pytest.raises(WhugenError, match="below the horizon"):
        resolve_sun({"datetime_utc": "2026-06-21T16:00:00Z"}, meta)          # midnight there
    with pytest.raises(WhugenError, match="no time zone"):
        resolve_sun({"datetime_utc": "2026-06-21T04:00:00"}, meta)
    with pytest.raises(WhugenError, match="no CRS"):
        resolve_sun({"datetime_utc": "2026-06-21T04:00:00Z"}, {})
    assert parse_sun("2026-06-21T04:00:00Z") == {"datetime_utc": "2026-06-21T04:00:00Z"}


def test_a_render_by_date_records_the_sun_it_used(tmp_path, small_town, small_town_dir):
    import json
    plan = plan_flight(FlightConfig(**SMALL_FLIGHT), small_town.bounds_xy, small_town.ground_z_m)
    plan.images = plan.images[:1]
    render_flight(str(small_town_dir), plan, tmp_path / "o",
                  RenderSettings(lighting={"datetime_utc": "2026-06-21T04:00:00+00:00"}))
    light = json.loads((tmp_path / "o" / "render.json").read_text())["settings"]["lighting"]
    assert 70 < light["sun_elevation_deg"] < 80 and light["datetime_utc"] == "2026-06-21T04:00:00+00:00"


@pytest.mark.parametrize("sun,needle", [("135,95", "--sun's elevation must be a number in (0, 90]"),
                                        ("2026-13-01T00:00:00Z", "--sun's time must be an ISO 8601 time"),
                                        ("2026-06-21T04:00:00", "--sun's time '2026-06-21T04:00:00' has no time zone"),
                                        ("2026-06-21T04:00:00Z", "--sun's time needs the scene's latitude"),
                                        ("0,30,2", "--sun's ambient share must be")])
def test_sun_option_errors_are_said_as_the_option(tmp_path, capsys, sun, needle):
    """#40 item 9: what the user typed is --sun; the recipe's keys (lighting.*) are not named."""
    from conftest import plane_scene
    from test_cli import _assert_one_line_error, run
    plane_scene(0.0, half_m=50.0).save(tmp_path / "plane")          # no CRS: no place on the globe
    code, _, err = run(["render", "--scene", tmp_path / "plane", "--sun", sun, "--strips", 1, "--images-per-strip",
                        1, "--image-size", 64, 64, "-o", tmp_path / "o"], capsys)
    _assert_one_line_error(code, err, needle)
    assert "lighting." not in err and not (tmp_path / "o" / "Images").exists()
