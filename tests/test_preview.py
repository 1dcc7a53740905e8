"""Preview pictures made off-screen: frustums drawn where the projection says, sheets for every dataset."""
import cv2
import numpy as np
import pytest

from whugen import WhugenError
from whugen.flight import FlightConfig, plan_flight
from whugen.preview import FRUSTUM_RGB, overview_camera, preview, scene_view


def test_frustums_are_drawn_at_the_planned_positions(small_town):
    plan = plan_flight(FlightConfig(strips=2, images_per_strip=3, width_px=1152, height_px=768, gsd_m=0.25),
                       small_town.bounds_xy, small_town.ground_z_m)
    img, apexes = scene_view(small_town, plan, 800, 600)
    assert img.shape == (600, 800, 3) and len(apexes) == 6
    view = overview_camera(small_town, 800, 600, extra_points=[c.C_world for c in plan.cameras()])
    u, v, d = view.project(np.array([c.C_world for c in plan.cameras()]))
    assert np.allclose(np.column_stack([u, v]), apexes)
    for a, b in zip(u, v):
        assert 0 <= a < 800 and 0 <= b < 600
        assert tuple(img[int(round(b)), int(round(a))]) == FRUSTUM_RGB
    # a footprint corner on the ground is on a frustum line too
    cam = plan.cameras()[0]
    corner = np.append(cam.footprint(plan.ground_z_m)[0], plan.ground_z_m)
    cu, cv_, _ = view.project(corner[None])
    win = img[int(round(cv_[0])) - 1:int(round(cv_[0])) + 2, int(round(cu[0])) - 1:int(round(cu[0])) + 2]
    assert (win == FRUSTUM_RGB).all(axis=-1).any()
    # without a flight there is no frustum colour in the picture
    bare, none = scene_view(small_town, None, 400, 300)
    assert none == [] and not (bare == FRUSTUM_RGB).all(axis=-1).any()


def test_preview_of_each_kind_writes_pngs(tmp_path, small_town_dir, small_fullsize, small_mvs):
    plan_file = small_fullsize / "plan.yaml"
    out = preview(small_town_dir, tmp_path / "scene.png", plan_file=plan_file)
    out += preview(plan_file, tmp_path / "plan.png", scene_dir=small_town_dir)
    out += preview(small_fullsize, tmp_path / "fs.png", scene_dir=small_town_dir)
    out += preview(small_mvs[0], tmp_path / "mvs.png")
    names = sorted(p.name for p in out)
    assert names == sorted(["scene.png", "plan.png", "fs.png", "fs_frames.png", "mvs.png", "mvs_depth_hist.png"])
    for p in out:
        img = cv2.imread(str(p))
        assert img is not None and img.shape[0] > 100 and img.shape[1] > 100


def test_preview_of_a_stereo_set(tmp_path, small_fullsize):
    from whugen.steps.stereo import StereoConfig, stereo
    stereo(small_fullsize, tmp_path / "st", StereoConfig(tile_w=256, tile_h=128))
    out = preview(tmp_path / "st", tmp_path / "st.png")
    assert sorted(p.name for p in out) == ["st.png", "st_disparity_hist.png"]


def test_preview_refuses_what_it_cannot_show(tmp_path):
    (tmp_path / "x").mkdir()
    with pytest.raises(WhugenError, match="not a whugen scene, plan or dataset"):
        preview(tmp_path / "x", tmp_path / "o.png")
    (tmp_path / "plan.yaml").write_text("whugen_flight_plan: 1\n")
    with pytest.raises(WhugenError, match="needs --scene"):
        preview(tmp_path / "plan.yaml", tmp_path / "o.png")
