"""Pixels a camera would record: textures integrated over the pixel footprint, edges mixed by coverage.

References are independent of the filter: the brute-force box integral (``antialias=16``: 256 point samples a
pixel), a texture's known mean, the texture itself at one texel a pixel, and the other renderer."""
import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.render import render_frame
from whugen.render.filtering import build_pyramid, face_charts, scene_pyramid
from whugen.scene.core import Scene

from conftest import plane_scene


def _wrapped_plane(texture, tile_m, half_m=300.0):
    """A plane at z = 0 whose texture (a wrapped material) repeats every ``tile_m`` metres."""
    sc = plane_scene(0.0, half_m, texture, uv_repeat=2 * half_m / tile_m)
    sc.materials[0, 5] = 1
    return sc


def _checker(n=256):
    y, x = np.mgrid[0:n, 0:n]
    return np.repeat((((x + y) % 2) * 255).astype(np.uint8)[..., None], 3, axis=2)


@pytest.mark.parametrize("tilt_deg", [0.0, 60.0])
def test_a_checkerboard_finer_than_the_pixel_renders_to_its_mean_grey(tilt_deg):
    # 5 mm squares under a 0.1 m pixel (20 texels across it): half the light of white, which sRGB encodes as
    # 188 (a camera integrates light; the mean of the encoded values, 127.5, is what whugen made before #39)
    sc = _wrapped_plane(_checker(), 1.28)
    if tilt_deg == 0:           # a GSD that the squares do not divide (0.1038 m)
        cam = Camera.nadir([0.3, 0.2, 550.0], 5300.0, 320, 240)
    else:
        t = np.radians(tilt_deg)
        cam = Camera.look_at([0.0, -300.0 * np.sin(t), 300.0 * np.cos(t)], [0.0, 0.0, 0.0], 3000.0, 320, 240)
    fr = render_frame(sc, cam)
    assert np.abs(fr.rgb.astype(float) - 188.0).max() <= 2.0
    assert np.abs(fr.linear - 0.5).max() < 0.01
    point = render_frame(sc, cam, texture_filter="point").rgb.astype(float)
    assert np.abs(point - 127.5).max() > 100        # point samples alias: black or white


def test_a_texture_at_one_texel_a_pixel_is_its_box_over_the_bilinear_texture():
    """A random texture, one 0.1 m texel a pixel, texel centres on pixel centres. The surface is the bilinear
    interpolant of its texels (as in the reference and in Cycles), so the pixel's box weighs each texel's
    tent: 3/4 for its own texel and 1/8 for each neighbour along each axis, in light. The frame is that
    convolution of the decoded texels, encoded, computed here by numpy."""
    from whugen.radiometry import SRGB8_TO_LINEAR, srgb8_from_linear
    rng = np.random.default_rng(3)
    tex = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    sc = plane_scene(0.0, 3.2, tex)                 # 6.4 m across, 64 texels
    cam = Camera.nadir([0.0, 0.0, 550.0], 5500.0, 64, 64)
    area = render_frame(sc, cam).rgb.astype(int)
    lin = SRGB8_TO_LINEAR[tex].astype(float)
    k = np.array([1 / 8, 3 / 4, 1 / 8])
    rows = k[0] * lin[:-2] + k[1] * lin[1:-1] + k[2] * lin[2:]
    box = k[0] * rows[:, :-2] + k[1] * rows[:, 1:-1] + k[2] * rows[:, 2:]
    want = srgb8_from_linear(box).astype(int)
    inner = (slice(1, -1), slice(1, -1))            # the border pixels are on the plane's edge
    assert np.abs(area[inner] - want).max() <= 1
    ref = render_frame(sc, cam, antialias=16).rgb.astype(int)   # the brute-force box agrees
    assert np.abs(ref[inner] - want).mean() < 0.5


@pytest.mark.parametrize("tilt_deg", [0.0, 45.0])
def test_a_noise_texture_finer_than_the_pixel_renders_as_its_box_integral(tilt_deg):
    """Texels of 3.1 cm, random at every scale (a drone-made store's): about 3 x 3 of them under a nadir pixel,
    3 x 4.5 under a tilted one. Every frequency shows whether the taps' kernel is the pixel's box: a square
    tap as wide as the footprint's long side gave 30.7 dB tilted, trilinear taps 34.1 dB nadir."""
    rng = np.random.default_rng(5)
    sc = plane_scene(0.0, 8.0, rng.integers(0, 256, (512, 512, 3), dtype=np.uint8))
    if tilt_deg == 0:
        cam = Camera.nadir([0.05, 0.03, 550.0], 5500.0, 128, 128)
    else:
        t = np.radians(tilt_deg)
        cam = Camera.look_at([0.0, -200.0 * np.sin(t), 200.0 * np.cos(t)], [0.0, 0.0, 0.0], 2000.0, 128, 128)
    ref = render_frame(sc, cam, antialias=16).rgb.astype(float)
    inner = (slice(2, -2), slice(2, -2))        # the plane's own edge stays out
    def psnr(img):
        return 10 * np.log10(255.0 ** 2 / ((img.astype(float) - ref)[inner] ** 2).mean())
    assert psnr(render_frame(sc, cam).rgb) >= 35.5
    assert psnr(render_frame(sc, cam, texture_filter="point").rgb) < 20.0


def _rotated_box(angle_rad, half=8.0, height_m=20.0):
    """A green ground plane and a blue-roofed, red-walled box turned by ``angle_rad`` about z."""
    c, s = np.cos(angle_rad), np.sin(angle_rad)
    rot = np.array([[c, -s], [s, c]])
    g = 200.0
    V = [[-g, -g, 0], [g, -g, 0], [g, g, 0], [-g, g, 0]]
    F = [[0, 1, 2], [0, 2, 3]]
    M = [0, 0]
    corners = [tuple(rot @ p) for p in [(-half, -half), (half, -half), (half, half), (-half, half)]]
    for k in range(4):
        (ax, ay), (bx, by) = corners[k], corners[(k + 1) % 4]
        n = len(V)
        V += [[ax, ay, 0], [bx, by, 0], [bx, by, height_m], [ax, ay, height_m]]
        F += [[n, n + 1, n + 2], [n, n + 2, n + 3]]
        M += [1, 1]
    n = len(V)
    V += [[x, y, height_m] for x, y in corners]
    F += [[n, n + 1, n + 2], [n, n + 2, n + 3]]
    M += [2, 2]
    atlas = np.zeros((4, 12, 3), np.uint8)
    atlas[:, 0:4] = (40, 200, 40)
    atlas[:, 4:8] = (200, 40, 40)
    atlas[:, 8:12] = (40, 40, 220)
    mats = np.array([[0, 0, 4, 4, 0, 1], [4, 0, 4, 4, 0, 1], [8, 0, 4, 4, 0, 1]], np.int32)
    V = np.array(V, float)
    return Scene(V, np.array(F), np.zeros((len(V), 2)), np.array(M), np.full((len(F), 3), 128), atlas, mats, {})


def test_a_pixel_on_a_depth_edge_is_the_coverage_weighted_mix():
    sc = _rotated_box(0.37)
    cam = Camera.nadir([0.4, 0.1, 550.0], 5500.0, 240, 240)
    fr = render_frame(sc, cam)
    ref = render_frame(sc, cam, antialias=16).rgb.astype(float)
    area = fr.rgb.astype(float)
    # the pixels the roof's outline crosses: neither pure roof nor pure ground in the reference
    mixed = (np.abs(ref - ref[120, 120]).max(2) > 6) & (np.abs(ref - ref[5, 5]).max(2) > 6)
    assert mixed.sum() > 100
    err = np.abs(area - ref).max(2)[mixed]
    assert np.percentile(err, 95) <= 3.0 and err.mean() <= 1.5
    point = render_frame(sc, cam, texture_filter="point").rgb.astype(float)
    assert np.abs(point - ref).max(2)[mixed].mean() > 10      # the point-sampled outline stair-steps
    # depth stays point-sampled: roof or ground, never between
    d = fr.depth_m[fr.valid]
    assert (np.isclose(d, 530.0, atol=1 / 64) | np.isclose(d, 550.0, atol=1 / 64)).all()


def _two_charts():
    """One clamped 64 x 64 texture holding two charts side by side (red | blue), each mapped onto its own
    quad (no vertex shared), the two quads side by side on the ground."""
    tex = np.zeros((64, 64, 3), np.uint8)
    tex[:, :32] = (220, 30, 30)
    tex[:, 32:] = (30, 30, 220)
    V, F, UV = [], [], []
    for k, (x0, u0, u1) in enumerate([(-40.0, 0.0, 0.5), (0.0, 0.5, 1.0)]):
        n = len(V)
        V += [[x0, -20, 0], [x0 + 40, -20, 0], [x0 + 40, 20, 0], [x0, 20, 0]]
        UV += [[u0, 1], [u1, 1], [u1, 0], [u0, 0]]
        F += [[n, n + 1, n + 2], [n, n + 2, n + 3]]
    from whugen.scene.core import single_texture_scene
    return single_texture_scene(np.array(V, float), np.array(F), np.array(UV, float), tex)


def test_charts_never_bleed_into_each_other_at_any_level():
    sc = _two_charts()
    fchart, cmap, multi = face_charts(sc)
    assert multi[0] == 1 and len(set(fchart[:2])) == 1 and fchart[0] != fchart[2]
    p = build_pyramid(sc.atlas, sc.materials, cmap, fchart, multi)
    red = fchart[0]
    from whugen.radiometry import SRGB8_TO_LINEAR
    in_light = {c: np.rint(SRGB8_TO_LINEAR[c] * np.float32(65535)) for c in (220, 30)}
    for lvl in range(1, p.nlev[0]):     # (index 0 is the atlas itself)
        x, y, w, h = p.rect[0, lvl]
        cx, cy = p.crect[0, lvl]
        tex, ch = p.tex[y:y + h, x:x + w].astype(float), p.chart[cy:cy + h, cx:cx + w]
        # every texel averaged over one chart holds that chart's colour alone, in light
        assert (tex[ch == red] == (in_light[220], in_light[30], in_light[30])).all()
        assert (tex[(ch >= 0) & (ch != red)] == (in_light[30], in_light[30], in_light[220])).all()
    # rendered from ever farther (footprints of 1 to 64 texels), the red quad's pixels stay red
    for f_px in [5500.0, 1500.0, 400.0, 100.0]:
        cam = Camera.nadir([0.0, 0.0, 550.0], f_px, 64, 64)
        fr = render_frame(sc, cam, face_layers=False)
        hit = fr.face_id >= 0
        on_red = hit & (fr.face_id < 2)
        rgb = fr.rgb.astype(int)
        # pixels wholly on one quad (no edge pixel, where the two quads' colours mix by coverage)
        inner = on_red & np.roll(on_red, 1, 1) & np.roll(on_red, -1, 1) & np.roll(on_red, 1, 0) & np.roll(on_red, -1, 0)
        if inner.any():
            assert (rgb[inner][:, 2] <= 31).all(), f_px


def test_raster_and_raycast_agree(small_town):
    cam = Camera.nadir([5.0, -3.0, small_town.ground_z_m + 550.0], 5500.0, 400, 300)
    a = render_frame(small_town, cam, "raster")
    b = render_frame(small_town, cam, "raycast")
    same = (a.face_id == b.face_id) & (a.face_id >= 0)
    assert same.mean() > 0.99
    d = np.abs(a.rgb.astype(int) - b.rgb.astype(int)).max(2)
    assert (d[same] <= 1).mean() > 0.999
    assert d.mean() < 0.2


def test_filtering_leaves_depth_and_layers_exact(small_town):
    cam = Camera.look_at([0.0, -250.0, small_town.ground_z_m + 300.0], [0.0, 0.0, small_town.ground_z_m],
                         3000.0, 320, 240)
    layers = ("semantic", "instance", "normals")
    a = render_frame(small_town, cam, layers=layers)
    b = render_frame(small_town, cam, layers=layers, texture_filter="point")
    assert np.array_equal(a.depth_m, b.depth_m)
    for k in layers:
        assert np.array_equal(np.asarray(a.layers[k]), np.asarray(b.layers[k])), k
    assert not np.array_equal(a.rgb, b.rgb)


def test_lit_frames_take_antialias_and_the_filter(small_town):
    cam = Camera.nadir([0.0, 0.0, small_town.ground_z_m + 550.0], 5500.0, 256, 192)
    sun = {"sun_azimuth_deg": 135.0, "sun_elevation_deg": 45.0}
    lit = render_frame(small_town, cam, lighting=sun)
    ref = render_frame(small_town, cam, lighting=sun, antialias=4)
    flat = render_frame(small_town, cam)
    assert np.array_equal(lit.depth_m, ref.depth_m)
    e_lit = np.abs(lit.rgb.astype(float) - ref.rgb).mean()
    assert e_lit < np.abs(flat.rgb.astype(float) - ref.rgb).mean() / 3    # lit like the reference
    assert e_lit < np.abs(render_frame(small_town, cam, lighting=sun, texture_filter="point").rgb.astype(float)
                          - ref.rgb).mean()


def test_the_pyramid_is_made_once_per_scene(small_town):
    assert scene_pyramid(small_town) is scene_pyramid(small_town)


def test_bad_filter_settings_are_one_line():
    sc = plane_scene()
    cam = Camera.nadir([0.0, 0.0, 550.0], 5500.0, 16, 16)
    with pytest.raises(WhugenError, match="the texture filter must be 'area' or 'point', got 'box'"):
        render_frame(sc, cam, texture_filter="box")
    for bad in (0, 17, 2.5, True):
        with pytest.raises(WhugenError, match="antialias must be an integer"):
            render_frame(sc, cam, antialias=bad)
    from whugen.steps.render import RenderSettings
    with pytest.raises(WhugenError, match="the texture filter must be"):
        RenderSettings(texture_filter="bilinear").validate()


def _islands(n, seed=0):
    """``n`` separate triangles (each its own chart) on one clamped 256 x 256 texture of noise."""
    rng = np.random.default_rng(seed)
    tex = rng.integers(0, 256, (256, 256, 3), np.uint8)
    c = rng.uniform(0.05, 0.95, (n, 2))
    uv = np.concatenate([c, c + [0.01, 0.0], c + [0.0, 0.01]], axis=1).reshape(-1, 2)
    xy = rng.uniform(-50, 50, (n, 2))
    V = np.concatenate([xy, xy + [0.5, 0.0], xy + [0.0, 0.5]], axis=1).reshape(-1, 2)
    V = np.column_stack([V, np.zeros(len(V))])
    from whugen.scene.core import single_texture_scene
    return single_texture_scene(V, np.arange(3 * n).reshape(-1, 3), uv, tex)


def test_chart_ids_are_numbered_within_each_material_and_never_truncated():
    """Chart ids count from 0 in each material, in the order of the faces that first hold them, in 16 bits;
    a material of more charts than 16 bits hold gets 32-bit ids, and a stack of both keeps every id."""
    from whugen.render.filtering import CHART_DTYPE, stack_parts
    from whugen.scene.core import merge_scenes
    two = merge_scenes([_two_charts(), _two_charts()])
    fchart, cmap, multi = face_charts(two)
    assert fchart.tolist() == [0, 0, 1, 1, 0, 0, 1, 1] and multi.tolist() == [1, 1]
    assert cmap.dtype == CHART_DTYPE == np.int16
    many = _islands(40_000)
    fc, cm, mu = face_charts(many)
    assert cm.dtype == np.int32 and np.array_equal(fc, np.arange(40_000)) and mu[0] == 1
    # the chart map holds ids above 32,767 (a 16-bit map would have wrapped them negative)
    assert cm.max() > 32_767 and set(np.unique(cm[cm >= 0])) <= set(range(40_000))
    own = build_pyramid(many.atlas, many.materials, cm, fc, mu)
    small = _two_charts()
    st = stack_parts([small, many])
    assert st.chart.dtype == np.int32
    for q in (small, many):       # each part's pyramid is now its window of the stack, ids as they were
        p = q._cache["texture_pyramid"]
        assert p.chart.base is st.chart or p.chart.base is st.chart.base
    h = own.tex.shape[0]
    y0 = st.tex.shape[0] - h
    assert np.array_equal(st.chart[y0:, :own.chart.shape[1]], own.chart)
    assert np.array_equal(st.tex[y0:, :own.tex.shape[1]], own.tex)
    assert np.array_equal(st.face_chart, np.concatenate([[0, 0, 1, 1], np.arange(40_000)]))


def test_a_store_view_stacks_its_pieces_pyramids_with_the_same_bytes(tmp_path):
    """An imported store's view of a camera reads each piece's pyramid (made once when the piece loads and
    kept with it): the same pyramid and the same image as the merged scene's own, and a second camera over
    the same pieces makes none again."""
    from productions import build_production

    from whugen.render.filtering import scene_pyramid
    from whugen.scene.core import merge_scenes, open_scene
    from whugen.steps.imports import import_scene

    build_production(tmp_path / "prod", tmp_path / "src", 2, 2, tile_m=60.0, quads=8, tex_px=128)
    import_scene([tmp_path / "prod"], tmp_path / "store")
    store = open_scene(tmp_path / "store")
    b = store.bounds_xy
    cam = Camera.nadir([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2, store.ground_z_m + 400.0], 2000.0, 320, 320)
    view = store.for_camera(cam)
    parts = view._cache["pyramid_parts"]
    assert len(parts) >= 2
    stacked = scene_pyramid(view)
    alone = merge_scenes(parts, dict(view.meta))            # the same scene, its pyramid made whole
    assert "pyramid_parts" not in alone._cache
    whole = scene_pyramid(alone)
    # the same texels at every level of every material, the same charts and flags
    for k in range(len(view.materials)):
        for lv in range(int(whole.nlev[k])):
            x, y, w, h = whole.rect[k, lv]
            xs, ys, ws, hs = stacked.rect[k, lv]
            assert (w, h) == (ws, hs)
            if lv == 0:         # the texture itself, read from the scene's atlas
                assert (x, y) == (xs, ys) and tuple(view.materials[k, :2]) == (x, y)
                assert np.array_equal(alone.atlas[y:y + h, x:x + w], view.atlas[ys:ys + h, xs:xs + w])
            else:
                assert np.array_equal(whole.tex[y:y + h, x:x + w], stacked.tex[ys:ys + h, xs:xs + w])
            (cx, cy), (cxs, cys) = whole.crect[k, lv], stacked.crect[k, lv]
            assert np.array_equal(whole.chart[cy:cy + h, cx:cx + w], stacked.chart[cys:cys + h, cxs:cxs + w])
    assert np.array_equal(whole.nlev, stacked.nlev) and np.array_equal(whole.multi, stacked.multi)
    assert np.array_equal(whole.face_chart, stacked.face_chart)
    assert np.array_equal(render_frame(view, cam).rgb, render_frame(alone, cam).rgb)
    # a second camera over the same pieces: their pyramids are reused, not made again
    made = [id(q._cache["texture_pyramid"]) for q in parts]
    view2 = store.for_camera(Camera.nadir(cam.C_world + [3.0, -2.0, 0.0], 2000.0, 320, 320))
    scene_pyramid(view2)
    kept = {id(q._cache.get("texture_pyramid")) for q in view2._cache["pyramid_parts"]}
    assert set(made) & kept


def _ridge(shared: bool):
    """A gable roof seen from above: two 45 degree slopes meeting at a ridge along y = 0, one flat-grey texture; the
    slopes share the ridge's vertices (one mesh) or each has its own copy of them."""
    V = [[-30, -20, 0], [30, -20, 0], [30, 0, 20], [-30, 0, 20], [-30, 20, 0], [30, 20, 0]]
    F = [[0, 1, 2], [0, 2, 3], [3, 2, 5], [3, 5, 4]]
    if not shared:
        V += [[30, 0, 20], [-30, 0, 20]]
        F[2:] = [[7, 6, 5], [7, 5, 4]]
    UV = [[(x + 30) / 60, (y + 20) / 40] for x, y, _ in V]
    from whugen.scene.core import single_texture_scene
    return single_texture_scene(np.array(V, float), np.array(F), np.array(UV, float),
                                np.full((8, 8, 3), 140, np.uint8))


def test_a_crease_of_one_mesh_is_no_edge_and_a_gap_is():
    """Unlit, two faces of one material that share an edge are one surface: no pixel along the ridge is an
    edge pixel. The same roof with the ridge's vertices doubled is two surfaces off each other's planes: the
    ridge's pixels are resolved by coverage (and the unchanged grey comes out all the same)."""
    cam = Camera.nadir([0.3, 0.2, 300.0], 3000.0, 160, 160)
    one = render_frame(_ridge(True), cam)
    two = render_frame(_ridge(False), cam)
    n_one, n_two = (fr.stats["edge_share"] * 160 * 160 for fr in (one, two))
    assert n_one < 0.5
    assert 100 <= n_two <= 2 * 160 + 8     # the rows either side of the ridge
    assert np.array_equal(one.depth_m, two.depth_m)
    assert np.abs(one.rgb.astype(int) - two.rgb).max() <= 1


def test_an_edge_pixel_the_boundary_passes_by_keeps_its_colour():
    """Both pixels either side of a boundary between two surfaces are flagged; the one whose square the
    boundary does not cross keeps the colour its centre rendered (the coverage test would give all its
    samples to its face), and only the crossed one is a mix."""
    tex = np.zeros((8, 16, 3), np.uint8)
    tex[:, :8] = (200, 60, 40)
    tex[:, 8:] = (40, 90, 200)
    V = np.array([[-50, -50, 0], [0, -50, 0], [0, 50, 0], [-50, 50, 0], [0, -50, 0.0], [50, -50, 0], [50, 50, 0],
                  [0, 50, 0]], float)
    F = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]])
    UV = np.array([[0.05, 0.5], [0.45, 0.5], [0.45, 0.5], [0.05, 0.5], [0.55, 0.5], [0.95, 0.5], [0.95, 0.5],
                   [0.55, 0.5]])
    from whugen.scene.core import single_texture_scene
    # two painted surfaces (tints one step apart), not one surface whose texture runs on across a seam
    tint = np.array([[128] * 3, [128] * 3, [127] * 3, [127] * 3], np.uint8)
    sc = single_texture_scene(V, F, UV, tex, face_tint=tint)
    # the boundary x = 0 a quarter pixel left of the border of columns 39 and 40: 39 is crossed, 40 is not
    cam = Camera.nadir([0.5 * 0.1 - 0.25 * 0.1, 0.0, 300.0], 3000.0, 80, 40)
    fr = render_frame(sc, cam)
    pt = render_frame(sc, cam, texture_filter="point")
    col = fr.rgb[20, :, 0].astype(int)
    crossed = [u for u in range(80) if 1 < abs(col[u] - 200) and 1 < abs(col[u] - 40)]
    assert fr.stats["edge_share"] * 80 * 40 >= 2 * 40          # two columns flagged
    assert len(crossed) == 1                            # only the pixel the boundary crosses is a mix
    u = crossed[0]
    # the boundary at image x = x0 - C_x / gsd = 39.25: three quarters of pixel 39 ([38.5, 39.5]) are red,
    # mixed in light (the far side's tint 127/128 in light too)
    from whugen.radiometry import SRGB8_TO_LINEAR, linear_from_srgb, srgb8_from_linear
    mix = 0.75 * SRGB8_TO_LINEAR[200] + 0.25 * SRGB8_TO_LINEAR[40] * linear_from_srgb(127 / 128)
    assert u == 39 and abs(col[u] - int(srgb8_from_linear(mix))) <= 1
    for side, inner in ((u - 1, u - 5), (u + 1, u + 5)):    # flagged, but not crossed: as the centre rendered
        assert np.array_equal(fr.rgb[20, side], fr.rgb[20, inner])
        assert np.abs(fr.rgb[20, side].astype(int) - pt.rgb[20, side]).max() <= 1


def _box2_reference(img, cid, cnt, wrap: bool):
    """The numpy statement of a pyramid level's box (what filtering._box2_kernel computes in one pass): the
    2 x 2 box of every texel and its right and lower neighbours (they wrap round, or the edge repeats
    and stands for no texels), over the texels of the box's main chart only (the chart holding most level-0
    texels; ties: the lowest id), weighted by the level-0 texels each stands for. ``img`` float64 (h, w, 3),
    ``cid`` int32 (h, w), ``cnt`` float64 (h, w). Returns (box image, its charts, its counts), all (h, w):
    texel (i, j) is centred on the corner its four texels share."""
    mode = "wrap" if wrap else "edge"
    img_p = np.pad(img, ((0, 1), (0, 1), (0, 0)), mode=mode)
    cid_p = np.pad(cid, ((0, 1), (0, 1)), mode=mode)
    cnt_p = np.pad(cnt, ((0, 1), (0, 1)), mode=mode)
    if not wrap:
        cnt_p[-1, :] = 0
        cnt_p[:, -1] = 0
    h, w = cid.shape
    q = [(0, 0), (0, 1), (1, 0), (1, 1)]
    ids = np.stack([cid_p[a:a + h, b:b + w] for a, b in q])            # (4, h, w)
    cn = np.stack([cnt_p[a:a + h, b:b + w] for a, b in q])
    px = np.stack([img_p[a:a + h, b:b + w] for a, b in q])             # (4, h, w, 3)
    valid = (ids >= 0) & (cn > 0)
    score = np.empty_like(cn)
    for i in range(4):
        same = (ids == ids[i][None]) & valid
        score[i] = np.where(valid[i], (same * cn).sum(0), -1.0)
    key = score * 4.0e9 - np.where(valid, ids, 0).astype(np.float64)
    best = np.take_along_axis(ids, np.argmax(key, axis=0)[None], 0)[0]
    best = np.where(valid.any(0), best, -1)
    wsel = np.where(valid & (ids == best[None]), cn, 0.0)
    tot = wsel.sum(0)
    out = (px * wsel[..., None]).sum(0) / np.maximum(tot, 1e-30)[..., None]
    out = np.where((tot > 0)[..., None], out, px.mean(0))     # no chart's texel: the plain mean
    return out, best.astype(np.int32), tot


@pytest.mark.parametrize("wrap", [False, True])
def test_the_box_kernel_is_the_numpy_box(wrap):
    """The pyramid's levels come from one numba pass; on random texels, charts (some none) and counts (some
    empty) it gives the numpy statement's boxes to the bit, its charts and its counts."""
    from whugen.radiometry import SRGB8_TO_LINEAR
    from whugen.render.filtering import _box2_kernel
    rng = np.random.default_rng(4)
    lut = SRGB8_TO_LINEAR * np.float32(65535.0)
    no_lut = np.zeros(0, np.float32)
    for h, w in ((1, 1), (2, 9), (7, 5), (64, 33)):
        srgb = rng.integers(0, 256, (h + 3, w + 4, 3)).astype(np.uint8)
        level0 = srgb[1:h + 1, 2:w + 2]                 # a window of an atlas, as a material's texture is
        for img, tab, light in ((rng.integers(0, 65536, (h, w, 3)).astype(np.uint16), no_lut, None),  # 16-bit
                                (level0, lut, lut[level0])):        # sRGB bytes decoded as they are read
            light = img if light is None else light
            cid = rng.integers(-1, 3, (h, w)).astype(np.int32)
            for cnt in (rng.choice([0.0, 1.0, 2.0, 3.0], (h, w)), None):    # None: level 0, one texel each
                box, bid, bcnt = _box2_reference(light.astype(np.float64), cid,
                                                 np.ones((h, w)) if cnt is None else cnt, wrap)
                out, oid, ocnt = np.empty((h, w, 3), np.uint16), np.empty((h, w), np.int32), np.empty((h, w))
                _box2_kernel(img, tab, cid, np.zeros((0, 0)) if cnt is None else cnt, wrap, out, oid, ocnt)
                assert np.array_equal(out, np.clip(np.rint(box), 0, 65535).astype(np.uint16))
                assert np.array_equal(oid, bid) and np.array_equal(ocnt, bcnt)


def test_a_folder_rendered_by_another_area_method_is_refused_not_mixed(tmp_path, small_town):
    """render.json records the area filter's method; a half-rendered folder of an earlier one (whose record
    has none) is refused on a re-run, its frames kept, not finished with other pixels. Point-sampled sets do
    not record it: their bytes have not changed."""
    import json
    from whugen.flight import FlightConfig, plan_flight
    from whugen.render.filtering import AREA_FILTER_VERSION
    from whugen.steps.render import RenderSettings, render_flight
    plan = plan_flight(FlightConfig(strips=1, images_per_strip=2, width_px=192, height_px=128, gsd_m=0.5),
                       small_town.bounds_xy, small_town.ground_z_m)
    out = tmp_path / "area"
    render_flight(small_town, plan, out)
    info = json.loads((out / "render.json").read_text())
    assert info["settings"]["area_filter"] == AREA_FILTER_VERSION
    del info["settings"]["area_filter"]                 # as the earlier method wrote it
    (out / "render.json").write_text(json.dumps(info))
    first = plan.images[0].name
    (out / "Images" / f"{first}.png").unlink()          # half done
    kept = (out / "Images" / f"{plan.images[1].name}.png").read_bytes()
    with pytest.raises(WhugenError, match=r"already holds a render made with other settings \(--filter area's method, from "
                       r"another whugen version\)"):
        render_flight(small_town, plan, out)
    assert not (out / "Images" / f"{first}.png").exists()
    assert (out / "Images" / f"{plan.images[1].name}.png").read_bytes() == kept
    render_flight(small_town, plan, tmp_path / "point", RenderSettings(texture_filter="point"))
    assert "area_filter" not in json.loads((tmp_path / "point" / "render.json").read_text())["settings"]
    # a finished default render asked again with --antialias 2: the option changed is named, not the method
    render_flight(small_town, plan, tmp_path / "default")
    with pytest.raises(WhugenError, match=r"made with other settings \(--antialias\);") as e:
        render_flight(small_town, plan, tmp_path / "default", RenderSettings(antialias=2))
    assert "whugen version" not in str(e.value)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf, 1e300])
def test_a_footprint_of_nan_inf_or_absurd_size_reads_inside_the_texture(bad):
    """A Jacobian the footprint cannot come from (NaN, inf; or a ray along the face) gives a plan whose reads
    are finite and inside the material: its coarsest level, one read (or a spread that is finite)."""
    from whugen.render.filtering import footprint_plan
    for jac in [(bad, 0.0, 0.0, 1e-3), (1e-3, bad, bad, 1e-3), (bad, bad, bad, bad)]:
        lod, lvl, n, ax, ay, px, py, qx, qy = footprint_plan(256.0, 256.0, *jac, 8)
        assert 0 <= lvl <= 8 and 1 <= n <= 16
        assert np.isfinite([lod, ax, ay, px, py, qx, qy]).all(), (jac, ax, ay, px, py, qx, qy)
