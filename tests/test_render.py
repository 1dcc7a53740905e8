"""Renders of real scenes checked against independent math, and the two renderers against each other."""
import cv2
import numpy as np
import pytest

from conftest import box_on_plane, plane_scene
from whugen.camera import Camera
from whugen.formats.images import write_depth_png
from whugen.render import render_frame


@pytest.mark.parametrize("renderer", ["raster", "raycast"])
def test_plane_at_known_height_gives_flying_height_everywhere(tmp_path, renderer):
    z_plane, H = 12.3, 550.004          # depth 550.004 m -> 35200.256 -> stored 35200
    sc = plane_scene(z_plane, 2000.0)
    cam = Camera.nadir([3.7, -8.1, z_plane + H], 5500.0, 640, 480)
    fr = render_frame(sc, cam, renderer)
    assert fr.valid.all()
    assert np.abs(fr.depth_m - H).max() <= 1 / 64
    p = write_depth_png(tmp_path / "d.png", fr.depth_m)
    raw = cv2.imread(str(p), cv2.IMREAD_UNCHANGED)
    assert raw.dtype == np.uint16 and np.all(raw == round(H * 64))


def test_tilted_camera_plane_depth_matches_analytic():
    sc = plane_scene(0.0, 3000.0)
    cam = Camera.from_angles(0.04, -0.03, 0.2, [10.0, 20.0, 550.0], 5500.0, 300.0, 200.0, 600, 400)
    fr = render_frame(sc, cam)
    v, u = np.mgrid[0:400, 0:600]
    d = cam.rays(u.ravel().astype(float), v.ravel().astype(float))
    t = (0.0 - cam.C_world[2]) / d[:, 2]     # ray parameter = z-depth by construction of rays()
    assert np.abs(fr.depth_m.ravel() - t).max() < 2e-4


def _square_centroids(rgb, boxes):
    g = rgb[..., 0].astype(float)
    out = []
    for (u0, v0, u1, v1) in boxes:
        win = g[v0:v1, u0:u1]
        vv, uu = np.mgrid[v0:v1, u0:u1]
        w = win.sum()
        out.append(((uu * win).sum() / w, (vv * win).sum() / w))
    return np.array(out)


@pytest.mark.parametrize("angles", [(0.0, 0.0, 0.0), (0.02, -0.015, 0.3)])
def test_checkerboard_lands_where_hand_projection_says(angles):
    # a board of 6 m cells, each with a white 2 m square at its centre, on black; 8 x 8 cells (48 m)
    n, cell, px_per_cell = 8, 6.0, 30
    tex = np.zeros((n * px_per_cell, n * px_per_cell, 3), np.uint8)
    for i in range(n):
        for j in range(n):
            tex[i * 30 + 10:i * 30 + 20, j * 30 + 10:j * 30 + 20] = 255
    half = n * cell / 2
    sc = plane_scene(0.0, half, tex)
    cam = Camera.from_angles(*angles, [0.7, -0.4, 550.0], 5500.0, 500.0, 480.0, 1000, 960)
    fr = render_frame(sc, cam, antialias=8)       # area-sampled RGB: centroids are sub-pixel exact
    boxes, centres = [], []
    for i in range(n):          # texture row i runs from north to south
        for j in range(n):
            X = np.array([-half + (j + 0.5) * cell, half - (i + 0.5) * cell, 0.0])
            Xc = cam.Rwc.T @ (X - cam.C_world)          # the projection written out by hand
            u = cam.x0_px - cam.f_px * Xc[0] / Xc[2]
            v = cam.y0_px + cam.f_px * Xc[1] / Xc[2]
            centres.append((u, v))
            r = 24   # the square is ~20 px wide, its neighbours ~60 px away
            assert r < u < cam.width - r and r < v < cam.height - r
            boxes.append((int(u) - r, int(v) - r, int(u) + r + 1, int(v) + r + 1))
    got = _square_centroids(fr.rgb, boxes)
    assert np.abs(got - np.array(centres)).max() <= 0.1


def _analytic_box_depth(cam, box_xy, h):
    """Ray/box/plane intersection in numpy: z-depth and which surface (0 ground, 1 wall, 2 roof)."""
    v, u = np.mgrid[0:cam.height, 0:cam.width]
    d = cam.rays(u.ravel().astype(float), v.ravel().astype(float))
    o = cam.C_world
    lo = np.array([box_xy[0], box_xy[1], 0.0])
    hi = np.array([box_xy[2], box_xy[3], h])
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (lo - o) / d
        t2 = (hi - o) / d
    tmin = np.minimum(t1, t2)
    tmax = np.maximum(t1, t2)
    tn = tmin.max(axis=1)
    tf = tmax.min(axis=1)
    hit_box = (tn <= tf) & (tf > 0)
    axis = tmin.argmax(axis=1)
    t_ground = (0.0 - o[2]) / d[:, 2]
    depth = np.where(hit_box, tn, t_ground)
    surf = np.where(hit_box, np.where(axis == 2, 2, 1), 0)
    return depth.reshape(cam.height, cam.width), surf.reshape(cam.height, cam.width)


@pytest.mark.parametrize("renderer", ["raster", "raycast"])
def test_box_roof_depth_exact_and_facades_where_geometry_says(renderer):
    box, h = (-10.0, -10.0, 10.0, 10.0), 30.0
    sc = box_on_plane(box, h)
    # camera 120 m east of the box: its west wall faces away, its east wall faces the camera
    cam = Camera.nadir([120.0, 5.0, 550.0], 5500.0, 1024, 640)
    cam = cam.crop(-1400, 0, 1024 + 1400, 640)   # widen the view westwards so the box is in it
    fr = render_frame(sc, cam, renderer, texture_filter="point")   # each pixel centre's own surface colour
    exp_depth, exp_surf = _analytic_box_depth(cam, box, h)
    colour = fr.rgb[..., :]
    surf = np.select([colour[..., 1] == 200, colour[..., 0] == 200, colour[..., 2] == 200], [0, 1, 2], -1)
    assert (surf >= 0).all()
    same = surf == exp_surf
    assert same.mean() >= 0.9999, f"{(~same).sum()} pixels see another surface than the geometry says"
    roof = exp_surf == 2
    assert roof.sum() > 1000
    assert np.abs(fr.depth_m[roof & same] - (550.0 - h)).max() <= 1 / 64
    assert np.abs(fr.depth_m[same] - exp_depth[same]).max() <= 1 / 64
    walls = exp_surf == 1
    assert walls.sum() > 500                          # the east façade is seen obliquely
    # which wall: every wall pixel is on the east face (x = 10), none on the west face
    pts = cam.backproject(*np.nonzero(walls)[::-1], fr.depth_m[walls])
    assert np.allclose(pts[:, 0], 10.0, atol=0.02)


def test_point_by_hand_agrees_with_depth_backprojected_into_second_view():
    box, h = (-10.0, -10.0, 10.0, 10.0), 30.0
    sc = box_on_plane(box, h)
    X = np.array([2.0, -3.0, h])                       # a roof point
    # camera A puts X exactly at pixel (300, 200): choose its centre from the hand formula
    f, W, Hh = 5500.0, 640, 400
    x0, y0 = (W - 1) / 2, (Hh - 1) / 2
    Zs = 550.0
    Xs = X[0] - (300 - x0) * (Zs - X[2]) / f
    Ys = X[1] + (200 - y0) * (Zs - X[2]) / f
    A = Camera.nadir([Xs, Ys, Zs], f, W, Hh)
    B = Camera.nadir([Xs + 53.76, Ys, Zs], f, W, Hh)
    fa = render_frame(sc, A)
    d = float(fa.depth_m[200, 300])
    assert d == pytest.approx(Zs - X[2], abs=1e-6)
    Xback = A.backproject(np.array([300.0]), np.array([200.0]), np.array([d]))[0]
    ub, vb, db = B.project(Xback[None])
    # by hand, in B
    assert ub[0] == pytest.approx(x0 + f * (X[0] - B.C_world[0]) / (Zs - X[2]), abs=1e-6)
    assert vb[0] == pytest.approx(y0 - f * (X[1] - B.C_world[1]) / (Zs - X[2]), abs=1e-6)
    assert db[0] == pytest.approx(Zs - X[2], abs=1e-6)


def test_two_views_of_the_town_agree(small_town):
    sc = small_town
    z = sc.ground_z_m + 550.0
    A = Camera.nadir([-20.0, 10.0, z], 5500.0, 900, 700)
    B = Camera.nadir([33.76, 10.0, z], 5500.0, 900, 700)
    fa, fb = render_frame(sc, A), render_frame(sc, B)
    pts, valid = A.backproject_depth(fa.depth_m)
    u, v, d = B.project(pts)
    ui, vi = np.round(u).astype(int), np.round(v).astype(int)
    inside = (ui >= 0) & (ui < B.width) & (vi >= 0) & (vi < B.height)
    dB = fb.depth_m[vi[inside], ui[inside]]
    err = np.abs(dB - d[inside])
    visible = err < 1.0          # occluded in B when B sees something nearer
    assert visible.mean() > 0.9
    assert (err[visible] <= 0.2).mean() > 0.97   # nearest-pixel lookup on sloped roofs and façades
    assert np.median(err[visible]) < 0.02


@pytest.mark.parametrize("cam_kind", ["nadir_centre", "nadir_corner", "tilted"])
def test_rasteriser_and_ray_caster_agree_on_the_town(small_town, cam_kind):
    sc = small_town
    z = sc.ground_z_m + 550.0
    full = Camera.nadir([0.0, 0.0, z], 5500.0, 5376, 5376)
    if cam_kind == "nadir_centre":
        cam = full.crop(2400, 2400, 640, 640)
    elif cam_kind == "nadir_corner":           # image corner: façades seen at the steepest angle
        cam = Camera.nadir([150.0, -150.0, z], 5500.0, 5376, 5376).crop(0, 0, 640, 640)
    else:
        cam = Camera.from_angles(0.05, 0.04, 0.5, [10.0, -15.0, z], 5500.0, 319.5, 319.5, 640, 640)
    a = render_frame(sc, cam, "raster")
    b = render_frame(sc, cam, "raycast")
    both = a.valid & b.valid
    assert both.mean() > 0.99
    dd = np.abs(a.depth_m - b.depth_m)[both]
    assert (dd <= 1 / 64).mean() >= 0.999
    same_rgb = (a.rgb == b.rgb).all(axis=-1)[both]
    assert same_rgb.mean() >= 0.99


def test_background_and_no_flying_pixels():
    box, h = (-10.0, -10.0, 10.0, 10.0), 30.0
    sc = box_on_plane(box, h, ground_half_m=40.0)
    cam = Camera.nadir([0.0, 0.0, 550.0], 5500.0, 1200, 1200)
    fr = render_frame(sc, cam, background_rgb=(7, 8, 9))
    empty = ~fr.valid
    assert empty.any()
    assert (fr.depth_m[empty] == 0).all() and (fr.rgb[empty] == (7, 8, 9)).all()
    # every valid depth is one of the two surfaces: no blended depths between roof and ground
    vals = fr.depth_m[fr.valid]
    on_roof = np.abs(vals - (550 - h)) <= 1 / 64
    on_ground = np.abs(vals - 550) <= 1 / 64
    assert (on_roof | on_ground).all()


def test_antialias_changes_rgb_only():
    tex = np.zeros((64, 64, 3), np.uint8)
    tex[::2] = 255
    sc = plane_scene(0.0, 100.0, tex)
    cam = Camera.nadir([0.3, 0.2, 550.0], 5500.0, 200, 150)
    a, b = render_frame(sc, cam), render_frame(sc, cam, antialias=3)
    p = render_frame(sc, cam, texture_filter="point")
    assert np.array_equal(a.depth_m, b.depth_m) and np.array_equal(p.depth_m, b.depth_m)
    assert not np.array_equal(p.rgb, b.rgb)                 # in light, not the encoded texels' ramps
    assert np.abs(a.rgb.astype(int) - b.rgb).max() <= 1     # the area filter: the box exactly
    # both in light: the brute-force box agrees with the area filter's mean (the stripes' bilinear ramps
    # average in light, brighter than the encoded values' mean, 127.5)
    assert abs(float(b.rgb.mean()) - float(a.rgb.mean())) < 2
    assert abs(float(b.linear.mean()) - float(a.linear.mean())) < 0.005


def test_rasteriser_is_deterministic_across_thread_counts(small_town):
    import numba
    cam = Camera.nadir([0.0, 0.0, small_town.ground_z_m + 550.0], 5500.0, 700, 500)
    n0 = numba.get_num_threads()
    a = render_frame(small_town, cam)
    numba.set_num_threads(1)
    try:
        b = render_frame(small_town, cam)
    finally:
        numba.set_num_threads(n0)
    assert np.array_equal(a.rgb, b.rgb) and np.array_equal(a.depth_m, b.depth_m)


@pytest.mark.parametrize("jitter", [0.0, 0.37])
def test_tessellated_plane_has_no_cracks(jitter):
    """A plane cut into many triangles (vertices on pixel centres, or jittered) is covered exactly once."""
    from whugen.scene.core import single_texture_scene
    rng = np.random.default_rng(5)
    n = 41                                           # grid nodes every 1 m = 10 px at 0.1 m GSD
    xs, ys = np.meshgrid(np.arange(n) - 20.0, np.arange(n) - 20.0)
    V = np.column_stack([xs.ravel(), ys.ravel(), np.zeros(n * n)])
    inner = (np.abs(xs.ravel()) < 20) & (np.abs(ys.ravel()) < 20)
    V[inner, :2] += rng.uniform(-jitter, jitter, (inner.sum(), 2))
    F = []
    for j in range(n - 1):
        for i in range(n - 1):
            a, b, c, d = j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i
            F += [[a, b, c], [a, c, d]] if (i + j) % 2 else [[a, b, d], [b, c, d]]
    sc = single_texture_scene(V, np.array(F), np.zeros((len(V), 2)), np.full((2, 2, 3), 200, np.uint8))
    cam = Camera.nadir([0.0, 0.0, 55.0], 550.0, 380, 380)     # 0.1 m per pixel, pixel centres on the 1 m grid
    fr = render_frame(sc, cam)
    assert fr.valid.all()
    assert np.abs(fr.depth_m - 55.0).max() <= 1e-9 + 1 / 64
