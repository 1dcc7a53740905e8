"""Pixels in light (#39): textures decoded from sRGB, integrated, lit and mixed as linear light, then the
camera's response. The references are independent of the renderer: sRGB's own formula (half the light of white
is 188), the lighting formula on a plane at known height, a response table written by hand."""
import json

import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.radiometry import SRGB8_TO_LINEAR, Response, linear_from_srgb, srgb8_from_linear
from whugen.render import render_frame

from conftest import box_on_plane, plane_scene


def _one_texel_checker(n=200):
    y, x = np.mgrid[0:n, 0:n]
    return np.repeat((((x + y) % 2) * 255).astype(np.uint8)[..., None], 3, axis=2)


@pytest.mark.parametrize("tilt_deg", [0.0, 60.0])
def test_a_one_texel_checker_renders_to_half_the_light_of_white(tilt_deg):
    """3 cm texels under a 0.1 m pixel, black and white: a camera integrates half of white's light, which sRGB
    encodes as 188 (the mean of the encoded values, 128, is what whugen made before), nadir and at 60 degrees;
    the brute-force reference (``--antialias``, now point samples in light) agrees."""
    sc = plane_scene(0.0, 3.0, _one_texel_checker())            # 6 m across, 200 texels
    if tilt_deg == 0:
        cam = Camera.nadir([0.013, 0.007, 100.0], 1000.0, 48, 48)
    else:
        t = np.radians(tilt_deg)
        cam = Camera.look_at([0.0, -50.0 * np.sin(t), 50.0 * np.cos(t)], [0.0, 0.0, 0.0], 500.0, 48, 48)
    fr = render_frame(sc, cam)
    v = fr.depth_m > 0
    # pixels wholly on the plane (its border pixels mix with the background by their coverage)
    inner = v & np.roll(v, 1, 0) & np.roll(v, -1, 0) & np.roll(v, 1, 1) & np.roll(v, -1, 1)
    assert inner.mean() > 0.4
    assert int(srgb8_from_linear(0.5)) == 188
    assert np.abs(fr.rgb[inner].astype(int) - 188).max() <= 2
    ref = render_frame(sc, cam, antialias=8)
    assert abs(float(ref.rgb[inner].mean()) - 188) <= 2
    point = render_frame(sc, cam, texture_filter="point")        # point samples: black, white and ramps
    assert np.abs(point.rgb[inner].astype(int) - 188).max() > 60


def test_the_lit_factor_of_a_horizontal_surface_is_a_factor_on_its_light():
    """docs/conventions.md: a lit horizontal surface keeps its texture's light (factor 1), one in a cast
    shadow keeps ambient / (ambient + (1 - ambient) sin(elevation)) of it, in light: the frame's linear light
    is the decoded texel times that, and the bytes its sRGB encoding."""
    from whugen.render.lighting import LightingConfig
    sc = box_on_plane()                             # ground green (50, 200, 50), a 30 m box
    sun = LightingConfig(sun_azimuth_deg=90.0, sun_elevation_deg=45.0, ambient=0.35)
    cam = Camera.nadir([-50.0, 0.0, 400.0], 2000.0, 400, 240)     # x from -90 m to -10 m
    fr = render_frame(sc, cam, lighting=sun)
    gnd = SRGB8_TO_LINEAR[[50, 200, 50]].astype(float)
    norm = 0.35 + 0.65 * np.sin(np.radians(45.0))
    k_dark = round(0.35 / norm * 256) / 256         # the factor's 1/256 steps
    # ground pixels (every channel near the green) far west of the box: lit; just west of it: its shadow
    u_of = lambda x: int(round(cam.x0_px + (x - cam.C_world[0]) / 0.2))
    v = int(round(cam.y0_px))
    lit = fr.linear[v, u_of(-85.0)].astype(float)
    dark = fr.linear[v, u_of(-25.0)].astype(float)
    assert lit == pytest.approx(gnd, abs=1e-4)              # (the frame's light is 16-bit: steps of 6e-5)
    assert dark == pytest.approx(gnd * k_dark, abs=1e-4)
    assert np.abs(fr.rgb[v, u_of(-25.0)].astype(int) - srgb8_from_linear(gnd * k_dark)).max() <= 1
    # the shadow is a factor on light: far brighter, encoded, than the same factor on the encoded bytes
    assert fr.rgb[v, u_of(-25.0), 1] > 200 * k_dark + 30


def test_the_response_gamma_table_and_exposure(tmp_path):
    """The response encodes linear light: sRGB by default, a gamma, or a table read from a CSV file; one
    exposure shifts the light in stops before it. Each encodes every byte's own light back to that byte."""
    b = np.arange(256)
    srgb = Response()
    assert np.array_equal(srgb.encode8(SRGB8_TO_LINEAR), b)
    g = Response("gamma:2.2")
    lin = ((b / 255.0) ** 2.2).astype(np.float32)
    assert np.array_equal(g.encode8(lin), b) and np.array_equal(g.encode8(g.linear_of8(b.astype(np.uint8))), b)
    table = tmp_path / "resp.csv"                   # a knee: the lower half of the light gets 3/4 of the codes
    table.write_text("# linear,encoded\n0,0\n0.5,0.75\n1,1\n")
    t = Response(str(table))
    assert t.encode8(np.array([0.25, 0.5, 0.75, 1.0], np.float32)).tolist() == [96, 191, 223, 255]
    up = Response(exposure_stops=1.0)               # twice the light
    assert up.encode8(np.array([0.25], np.float32))[0] == srgb.encode8(np.array([0.5], np.float32))[0]
    # nothing odd gets through: NaN and below zero are black, above full scale white
    assert srgb.encode8(np.array([np.nan, -1.0, np.inf, 7.0], np.float32)).tolist() == [0, 0, 255, 255]
    for text, msg in (("0,0\n1,0.5\n0.9,1\n", "must rise"), ("0,0\n1,0.9\n", "from 0,0 to 1,1"), ("x", "not a response")):
        bad = tmp_path / "bad.csv"
        bad.write_text(text)
        with pytest.raises(WhugenError, match=msg) as e:
            Response(str(bad))
        assert str(bad) in str(e.value) and "\n" not in str(e.value)
    for spec in ("gamma:0", "gamma:x", "gamma:nan"):
        with pytest.raises(WhugenError, match="a gamma must be"):
            Response(spec)
    with pytest.raises(WhugenError, match="exposure"):
        Response(exposure_stops=float("nan"))


def test_a_render_with_another_response_is_recorded_and_refused_when_mixed(tmp_path, small_town):
    """--response and --exposure are a render's settings: recorded where not the default (a table by its
    content), the bytes they make differ, and a folder made with one is refused for another. A folder made
    before the radiometry was recorded (encoded values throughout) is refused too, its frames kept."""
    from whugen.flight import FlightConfig, plan_flight
    from whugen.steps.render import RenderSettings, render_flight
    plan = plan_flight(FlightConfig(strips=1, images_per_strip=2, width_px=160, height_px=120, gsd_m=0.5),
                       small_town.bounds_xy, small_town.ground_z_m)
    render_flight(small_town, plan, tmp_path / "srgb")
    render_flight(small_town, plan, tmp_path / "gamma", RenderSettings(response="gamma:1.8", exposure_stops=0.5))
    info = json.loads((tmp_path / "gamma" / "render.json").read_text())["settings"]
    assert info["response"] == "gamma:1.8" and info["exposure_stops"] == 0.5 and info["radiometry"] == 1
    assert "response" not in json.loads((tmp_path / "srgb" / "render.json").read_text())["settings"]
    name = plan.images[0].name
    a = (tmp_path / "srgb" / "Images" / f"{name}.png").read_bytes()
    assert a != (tmp_path / "gamma" / "Images" / f"{name}.png").read_bytes()
    with pytest.raises(WhugenError, match=r"other settings \(--exposure, --response\)"):
        render_flight(small_town, plan, tmp_path / "gamma")
    out = tmp_path / "srgb"
    rec = json.loads((out / "render.json").read_text())
    for key in ("radiometry", "area_filter"):       # as a render before linear light recorded it
        rec["settings"].pop(key)
    (out / "render.json").write_text(json.dumps(rec))
    (out / "Images" / f"{name}.png").unlink()
    kept = (out / "Images" / f"{plan.images[1].name}.png").read_bytes()
    with pytest.raises(WhugenError, match="the radiometry"):
        render_flight(small_town, plan, out)
    assert (out / "Images" / f"{plan.images[1].name}.png").read_bytes() == kept
    assert not (out / "Images" / f"{name}.png").exists()


def test_a_gutter_colour_never_shows_at_any_distance_or_angle():
    """An atlas of grey charts whose gutters are magenta (a real atlas's padding), on a box's walls and roof
    and the ground: from near to far (every pyramid level) and nadir to 45 degrees, no pixel carries any of the
    gutter's colour (red and blue stay with green)."""
    from whugen.scene.core import Scene
    sc = box_on_plane((-6.0, -6.0, 6.0, 6.0), 12.0, 60.0)
    atlas = np.zeros((64, 192, 3), np.uint8)
    atlas[:] = (255, 0, 255)                        # the gutter
    rng = np.random.default_rng(1)
    for k in range(3):                              # one chart per surface, 56 x 56 texels inside 64 x 64
        atlas[4:60, 64 * k + 4:64 * k + 60] = rng.integers(60, 200, (56, 56, 1), dtype=np.uint8)
    F = sc.faces
    mat = sc.face_material
    uv = np.zeros((len(F) * 3, 2))
    quad = np.array([[4.5, 59.5], [59.5, 59.5], [59.5, 4.5], [4.5, 4.5]]) / 64.0
    V = []
    for f, (a, b, c) in enumerate(F):               # each face its own vertices, uv on its chart's square
        V += [sc.vertices[a], sc.vertices[b], sc.vertices[c]]
        tri = quad[[0, 1, 2]] if f % 2 == 0 else quad[[0, 2, 3]]
        uv[3 * f:3 * f + 3] = tri
    mats = np.array([[0, 0, 192, 64, 0, 0]], np.int32)
    uv[:, 0] = (uv[:, 0] * 64 + 64 * np.repeat(mat, 3)) / 192.0
    s2 = Scene(np.array(V), np.arange(3 * len(F)).reshape(-1, 3), uv, np.zeros(len(F), np.int32),
               np.full((len(F), 3), 128, np.uint8), atlas, mats, {})
    for dist, f_px in ((60.0, 1200.0), (200.0, 800.0), (600.0, 400.0), (2000.0, 300.0)):
        for tilt in (0.0, 30.0, 45.0):
            t = np.radians(tilt)
            cam = (Camera.nadir([0.0, 0.0, dist], f_px, 96, 96) if tilt == 0 else
                   Camera.look_at([0.0, -dist * np.sin(t), dist * np.cos(t)], [0.0, 0.0, 4.0], f_px, 96, 96))
            fr = render_frame(s2, cam)
            rgb = fr.rgb[fr.depth_m > 0].astype(int)
            assert np.abs(rgb[:, 0] - rgb[:, 1]).max() <= 2, (dist, tilt)
            assert np.abs(rgb[:, 2] - rgb[:, 1]).max() <= 2, (dist, tilt)


def _planes():
    """The test planes of #39 at 3 cm texels (6 m across, 200 texels): random noise, a one-texel black and
    white checker, one-texel stripes, a two-texel checker, and an atlas whose one chart (the plane) sits in a
    magenta gutter."""
    n = 200
    y, x = np.mgrid[0:n, 0:n]
    grey = lambda a: np.repeat(a.astype(np.uint8)[..., None], 3, axis=2)
    rng = np.random.default_rng(8)
    out = {"noise": rng.integers(0, 256, (n, n, 3), dtype=np.uint8),
           "checker": grey(((x + y) % 2) * 255),
           "stripes": grey((x % 2) * 255),
           "checker2": grey(((x // 2 + y // 2) % 2) * 255)}
    for k, tex in out.items():
        out[k] = plane_scene(0.0, 3.0, tex)
    atlas = np.zeros((n + 16, n + 16, 3), np.uint8)
    atlas[:] = (255, 0, 255)
    atlas[8:-8, 8:-8] = rng.integers(40, 220, (n, n, 1), dtype=np.uint8)
    sc = plane_scene(0.0, 3.0, atlas)
    sc.uvs[:] = (sc.uvs * n + 8) / (n + 16)         # the plane's uv on the chart inside the gutter
    out["atlas"] = sc
    return out


def _psnr(a, b):
    mse = np.mean((a.astype(float) - b.astype(float)) ** 2)
    return np.inf if mse == 0 else 10 * np.log10(255.0 ** 2 / mse)


@pytest.mark.parametrize("tilt_deg,yaw_deg", [(0.0, 0.0), (45.0, 0.0)])
def test_the_test_planes_render_as_their_box_integral_in_light(tilt_deg, yaw_deg):
    """#39's figures, as a test: each plane at 0.1 m GSD against the brute-force box in light (``antialias``
    16: 256 point samples in light a pixel), >= 40 dB, the mean within 1 DN, nadir and tilted about a
    texture axis; one-texel stripes keep the beat their box has (about 10 DN either side of the mean: no flat
    grey)."""
    if tilt_deg == 0:
        cam = Camera.nadir([0.011, 0.017, 100.0], 1000.0, 40, 40)
    else:
        t, y = np.radians(tilt_deg), np.radians(yaw_deg)
        cam = Camera.look_at([-100.0 * np.sin(t) * np.sin(y), -100.0 * np.sin(t) * np.cos(y), 100.0 * np.cos(t)],
                             [0.0, 0.0, 0.0], 1000.0, 40, 40)
    for name, sc in _planes().items():
        area = render_frame(sc, cam)
        ref = render_frame(sc, cam, antialias=16)
        v = area.depth_m > 0
        for k in range(3):              # pixels wholly on the plane, off the frame's border
            v = v & np.roll(v, 1, 0) & np.roll(v, -1, 0) & np.roll(v, 1, 1) & np.roll(v, -1, 1)
        v[:2], v[-2:], v[:, :2], v[:, -2:] = False, False, False, False
        assert v.mean() > 0.5
        a, r = area.rgb[v], ref.rgb[v]
        assert _psnr(a, r) >= 40.0, (name, tilt_deg, _psnr(a, r))
        assert abs(a.astype(float).mean() - r.astype(float).mean()) <= 1.0, name
        if name == "stripes" and yaw_deg == 0:      # (turned, the box's own beat is weaker)
            assert np.ptp(a[:, 0].astype(int)) >= 15 and np.ptp(r[:, 0].astype(int)) >= 15
        if name == "atlas":
            assert np.abs(a[..., 0].astype(int) - a[..., 1]).max() <= 2      # no magenta
