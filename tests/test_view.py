"""`whugen view`: an off-screen screenshot whose drawn frustum corners sit where whugen's own projection puts
them, the CLI's screenshot of a scene, a flight and a set's depths, and the missing-extra message."""
import numpy as np
import pytest

pv = pytest.importorskip("pyvista")

from whugen.camera import Camera  # noqa: E402
from whugen.flight import FlightConfig, plan_flight  # noqa: E402
from whugen.view import build, ground_corners  # noqa: E402

from conftest import plane_scene  # noqa: E402


def test_screenshot_puts_frustum_corners_where_whugen_projects_them():
    import cv2
    plan = plan_flight(FlightConfig(strips=2, images_per_strip=2, width_px=400, height_px=300, gsd_m=0.5,
                                    height_agl_m=120.0), (-200, -200, 200, 200), 0.0)
    corners = np.concatenate([ground_corners(plan.camera(im), 0.0) for im in (plan.images[0], plan.images[3])])
    W, H = 640, 480
    eye = Camera.look_at((-260.0, -330.0, 420.0), (0.0, 0.0, 0.0), 520.0, W, H)
    p = build(window_size=(W, H), off_screen=True, from_camera=eye, markers=corners)     # markers alone: no
    # frustum line may cut a marker in two
    img = p.screenshot(return_img=True)[:, :, :3]
    p.close()
    assert img.shape == (H, W, 3)
    magenta = (img[:, :, 0] > 200) & (img[:, :, 1] < 80) & (img[:, :, 2] > 200)
    n, lab, stats, cent = cv2.connectedComponentsWithStats(magenta.astype(np.uint8))
    found = cent[1:][stats[1:, cv2.CC_STAT_AREA] > 20]
    u, v, z = eye.project(corners)
    want = np.column_stack([u, v])
    assert (z > 0).all() and len(found) == len(want), (found, want)
    for w in want:              # every corner drawn within a pixel and a half of its projection
        assert np.min(np.linalg.norm(found - w, axis=1)) < 1.5, (w, found)


def test_view_command_screenshot_of_scene_flight_and_depths(tmp_path, capsys, small_town_dir, small_fullsize,
                                                            small_mvs):
    from test_cli import run
    code, _, err = run(["view", small_town_dir, "--set", small_fullsize, "--screenshot", tmp_path / "v.png",
                        "--size", 320, 240], capsys)
    assert code == 0, err
    from whugen.formats.images import read_rgb_png
    img = read_rgb_png(tmp_path / "v.png")
    assert img.shape == (240, 320, 3) and (img != 255).any(axis=2).mean() > 0.05
    code, _, err = run(["view", "--mvs", small_mvs[0], "--unit", "002_3", "--screenshot", tmp_path / "u.png",
                        "--size", 320, 240], capsys)
    assert code == 0, err
    u = read_rgb_png(tmp_path / "u.png")
    colours = {tuple(c) for c in u.reshape(-1, 3)[::7]}
    assert sum(c in colours for c in [(230, 25, 75), (60, 180, 75), (0, 130, 200)]) >= 2     # views' colours
    code, _, err = run(["view", small_town_dir, "--plan", small_fullsize / "plan.yaml", "--from", "002_3",
                        "--screenshot", tmp_path / "w.png", "--size", 288, 192], capsys)
    assert code == 0, err


def test_a_scene_seen_through_a_planned_camera_looks_like_its_render(tmp_path):
    """Looking through a nadir camera, the viewer's ground plane fills the frame as the render does."""
    sc = plane_scene(z_m=0.0, half_m=30.0)
    cam = Camera.nadir(np.array([0.0, 0.0, 100.0]), 400.0, 200, 150)
    p = build(scene=sc, window_size=(200, 150), off_screen=True, from_camera=cam)
    img = p.screenshot(return_img=True)[:, :, :3]
    p.close()
    from whugen.render import render_frame
    fr = render_frame(sc, cam)
    seen = (img != 255).any(axis=2)
    assert (seen == fr.valid).mean() > 0.98


def test_a_window_without_a_display_is_one_line(monkeypatch, capsys, small_town_dir):
    from test_cli import _assert_one_line_error, run
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    code, _, err = run(["view", small_town_dir], capsys)
    _assert_one_line_error(code, err, "use --screenshot FILE")
