"""Flight planning: the paper's numbers, names, layout, files and refusals."""
import numpy as np
import pytest

from whugen import WhugenError
from whugen.flight import FlightConfig, FlightPlan, plan_flight, plot_plan


def test_paper_defaults():
    c = FlightConfig()
    assert c.f_px == 5500.0
    assert c.base_px == pytest.approx(537.6) and c.spacing_px == pytest.approx(1075.2)
    assert c.base_m == pytest.approx(53.76) and c.spacing_m == pytest.approx(107.52)


def test_strips_along_x_named_from_1():
    p = plan_flight(FlightConfig(strips=3, images_per_strip=5), (-400, -400, 400, 400), 2.0)
    assert [im.name for im in p.images[:6]] == ["001_1", "001_2", "001_3", "001_4", "001_5", "002_1"]
    assert len(p.images) == 15 and p.n_strips == 3
    c = {im.name: np.array(im.C_world) for im in p.images}
    assert c["001_2"][0] - c["001_1"][0] == pytest.approx(53.76)          # along X
    assert c["001_2"][1] == c["001_1"][1]
    assert c["002_1"][1] - c["001_1"][1] == pytest.approx(107.52)         # strips step north
    assert all(im.C_world[2] == 552.0 for im in p.images)                 # 550 m above ground 2 m
    assert np.mean([im.C_world[0] for im in p.images]) == pytest.approx(0.0)   # centred on the area
    cam = p.camera("002_3")
    assert np.array_equal(cam.Rwc, np.eye(3)) and cam.f_px == 5500 and cam.x0_px == 2687.5


def test_automatic_block_covers_the_area():
    area = (-1000.0, -300.0, 1000.0, 300.0)
    p = plan_flight(FlightConfig(), area, 0.0)
    xs = [im.C_world[0] for im in p.images]
    ys = [im.C_world[1] for im in p.images]
    half = 268.8
    assert min(xs) - half <= area[0] and max(xs) + half >= area[2]
    assert min(ys) - half <= area[1] and max(ys) + half >= area[3]


def test_view_selection_prefers_overlap():
    p = plan_flight(FlightConfig(strips=3, images_per_strip=5), (-400, -400, 400, 400), 0.0)
    sel = p.view_selection("002_3", 4)
    names = [n for n, _ in sel]
    assert set(names[:2]) == {"002_2", "002_4"}          # 90 % forward overlap first
    assert set(names[2:]) == {"001_3", "003_3"}          # then 80 % side overlap
    assert sel[0][1] == pytest.approx(0.9) and sel[2][1] == pytest.approx(0.8)


def test_plan_file_round_trip_and_plot(tmp_path):
    p = plan_flight(FlightConfig(strips=2, images_per_strip=3, gsd_m=0.2), (-300, -300, 300, 300), 1.5)
    f = p.save(tmp_path / "plan.yaml")
    text = f.read_text()
    assert "f_px: 2750.0" in text and "001_1" in text
    q = FlightPlan.load(f)
    assert q.to_dict() == p.to_dict()
    assert q.camera("002_3") == p.camera("002_3")
    hm = np.random.default_rng(0).random((30, 30))
    png = plot_plan(p, tmp_path / "plan.png", hm, (-300, 300, -300, 300))
    import cv2
    img = cv2.imread(str(png))
    assert img is not None and img.shape[0] > 200 and img.shape[1] > 200


@pytest.mark.parametrize("kw,msg", [
    ({"forward_overlap": 1.0}, "forward overlap must be a number in"),
    ({"side_overlap": 0.0}, "side overlap must be a number in"),
    ({"gsd_m": 0.0}, r"GSD must be a number in \[0.001, 100\] m"),
    ({"gsd_m": float("nan")}, r"GSD must be a number in"),
    ({"gsd_m": 1e-9}, r"GSD must be a number in"),
    ({"height_agl_m": -5.0}, r"flying height must be a number in \[1, 20000\] m"),
    ({"height_agl_m": float("inf")}, r"flying height must be a number in"),
    ({"strips": 0}, r"strips must be an integer in \[1, 100000\]"),
    ({"strips": 100_000, "images_per_strip": 5}, r"100000 strips of 5 images \(500,000\), more than the 100,000"),
    ({"width_px": 100_000, "height_px": 100_000}, r"width_px must be an integer in \[1, 32768\]"),
    ({"width_px": 20_000, "height_px": 20_000}, r"400 MP, more than the 200 MP"),
    ({"forward_overlap": float("nan")}, "forward overlap must be a number in"),
    ({"area_xy": (0.0, 0.0, float("inf"), 10.0)}, "area must be finite XMIN"),
])
def test_bad_flight_values_are_refused(kw, msg):
    with pytest.raises(WhugenError, match=msg):
        plan_flight(FlightConfig(**kw), (-100, -100, 100, 100), 0.0)


def test_flight_that_sees_none_of_the_scene_is_refused():
    with pytest.raises(WhugenError, match="sees none of the scene"):
        plan_flight(FlightConfig(area_xy=(5000.0, 5000.0, 5100.0, 5100.0)), (-400, -400, 400, 400), 0.0)
