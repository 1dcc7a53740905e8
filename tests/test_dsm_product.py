"""`whugen dsm`: the highest surface per cell and the true orthophoto as GeoTIFFs, against scenes of known
heights, in the scene's CRS, the same from a tiled store, refusing bad input in one line."""
from pathlib import Path

import numpy as np
import pytest
import rasterio

from whugen import WhugenError
from whugen.steps.dsm import NODATA_M, DsmSettings, grid_of, make_dsm

from conftest import box_on_plane, plane_scene
from test_cli import _assert_one_line_error, run


def _read(path):
    with rasterio.open(path) as ds:
        return ds.read(), ds.transform, ds.crs, ds.nodata


def test_dsm_of_a_box_on_a_plane_is_its_heights_in_the_crs(tmp_path):
    sc = box_on_plane(box_xy=(-10.0, -10.0, 10.0, 10.0), height_m=30.0, ground_half_m=50.0)
    sc.meta.update(crs="EPSG:32650", origin=[500000.0, 3300000.0, 20.0])
    res = make_dsm(sc, tmp_path / "dsm.tif", DsmSettings(gsd_m=0.5, area_xy=(-60, -60, 60, 60)), tmp_path / "o.tif")
    (h,), T, crs, nodata = _read(tmp_path / "dsm.tif")
    assert crs.to_epsg() == 32650 and nodata == NODATA_M
    assert h.shape == (240, 240) and (T.a, T.e, T.c, T.f) == (0.5, -0.5, 500000.0 - 60, 3300000.0 + 60)
    # cell centres by hand: x = c0 + (col + 0.5) gsd
    xs = -60 + (np.arange(240) + 0.5) * 0.5
    ys = 60 - (np.arange(240) + 0.5) * 0.5
    X, Y = np.meshgrid(xs, ys)
    box = (np.abs(X) < 10) & (np.abs(Y) < 10)
    ground = (np.abs(X) < 50) & (np.abs(Y) < 50) & ~((np.abs(X) <= 10.25) & (np.abs(Y) <= 10.25))
    outside = (np.abs(X) > 50) | (np.abs(Y) > 50)
    np.testing.assert_allclose(h[box], 20.0 + 30.0, atol=1e-4)
    np.testing.assert_allclose(h[ground], 20.0, atol=1e-4)
    assert (h[outside] == NODATA_M).all()
    assert res["valid_share"] == pytest.approx((~outside).mean(), abs=0.01)
    (rgba), T2, _, _ = _read(tmp_path / "o.tif")
    assert T2 == T and rgba.shape == (4, 240, 240)
    assert (rgba[3][outside] == 0).all() and (rgba[3][~outside] == 255).all()
    roof, walls = rgba[:3, box].mean(1), rgba[:3, ground].mean(1)
    assert roof[2] > roof[0] + 50 and abs(float(walls[0]) - walls[2]) < 30      # blue roof, grey ground


def test_same_command_is_up_to_date_other_settings_are_refused(tmp_path):
    sc = plane_scene(z_m=12.5, half_m=40.0)
    s = DsmSettings(gsd_m=1.0)
    make_dsm(sc, tmp_path / "d.tif", s)
    t0 = (tmp_path / "d.tif").stat().st_mtime_ns
    assert make_dsm(sc, tmp_path / "d.tif", DsmSettings(gsd_m=1.0))["up_to_date"]
    assert (tmp_path / "d.tif").stat().st_mtime_ns == t0
    with pytest.raises(WhugenError, match="other settings"):
        make_dsm(sc, tmp_path / "d.tif", DsmSettings(gsd_m=2.0))
    make_dsm(sc, tmp_path / "d.tif", DsmSettings(gsd_m=2.0), overwrite=True)
    (h,), T, _, _ = _read(tmp_path / "d.tif")
    assert h.shape == (40, 40) and np.allclose(h, 12.5)
    (tmp_path / "foreign.tif").write_bytes(b"not a tiff")
    with pytest.raises(WhugenError, match="not written by whugen dsm"):
        make_dsm(sc, tmp_path / "foreign.tif", s)
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_a_tiled_store_gives_the_same_dsm(tmp_path, small_town):
    from whugen.scene.core import open_scene
    small_town.save(tmp_path / "whole")
    small_town.save(tmp_path / "tiled", tile_m=100.0)
    area = (-120.0, -90.0, 60.0, 70.0)
    for name in ("whole", "tiled"):
        make_dsm(open_scene(tmp_path / name), tmp_path / f"{name}.tif", DsmSettings(gsd_m=0.5, area_xy=area),
                 tmp_path / f"{name}-o.tif")
    a, b = _read(tmp_path / "whole.tif")[0], _read(tmp_path / "tiled.tif")[0]
    # a ray through a shared tile edge meets the same faces from both tiles: the same cells
    assert (a == b).mean() > 0.9999
    oa, ob = _read(tmp_path / "whole-o.tif")[0], _read(tmp_path / "tiled-o.tif")[0]
    assert (oa == ob).all(axis=0).mean() > 0.999


def test_grid_snaps_to_whole_cells():
    x0, y1, cols, rows = grid_of((0.3, -0.2, 10.1, 5.05), 0.5)
    assert (x0, y1, cols, rows) == (0.0, 5.5, 21, 12)


@pytest.mark.parametrize("extra,needle", [
    (["--gsd", "0"], "--gsd must be a number of metres"),
    (["--gsd", "-1"], "--gsd must be a number of metres"),
    (["--gsd", "nan"], "--gsd must be a number of metres"),
    (["--gsd", "0.001"], "cell raster"),
    (["--gsd", "1", "--area", "5,5,1,1"], "XMAX > XMIN"),
])
def test_bad_dsm_input_is_one_line_exit_2(tmp_path, capsys, small_town_dir, extra, needle):
    code, _, err = run(["dsm", small_town_dir, "-o", tmp_path / "d.tif"] + extra, capsys)
    _assert_one_line_error(code, err, needle)
    assert list(tmp_path.iterdir()) == []


def test_dsm_command_over_a_flight_plan(tmp_path, capsys, small_town_dir):
    code, _, err = run(["plan", "--scene", small_town_dir, "-o", tmp_path / "plan.yaml", "--strips", 2,
                        "--images-per-strip", 2, "--image-size", 200, 160, "--gsd", 0.5], capsys)
    assert code == 0, err
    code, _, err = run(["-q", "dsm", small_town_dir, "-o", tmp_path / "d.tif", "--gsd", 1, "--plan",
                        tmp_path / "plan.yaml", "--ortho", tmp_path / "o.tif"], capsys)
    assert code == 0, err
    from whugen.flight import FlightPlan
    from whugen.steps.dsm import plan_area
    a = plan_area(FlightPlan.load(tmp_path / "plan.yaml"))
    with rasterio.open(tmp_path / "d.tif") as ds:
        b = ds.bounds
        assert ds.width == int(np.ceil((a[2] - np.floor(a[0])) - 1e-9))
    from whugen.scene.core import read_scene_meta
    ox, oy, _ = read_scene_meta(small_town_dir)["origin"]
    assert b.left <= a[0] + ox and b.right >= a[2] + ox and b.bottom <= a[1] + oy and b.top >= a[3] + oy
    code, _, err = run(["dsm", small_town_dir, "-o", tmp_path / "d.tif", "--gsd", 1, "--area", "0,0,10,10",
                        "--plan", tmp_path / "plan.yaml"], capsys)
    _assert_one_line_error(code, err, "give one")


def test_a_killed_run_leaves_no_file_under_the_name_and_its_temporary_is_swept(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time
    code = ("import sys; sys.path.insert(0, %r)\n"
            "from conftest import plane_scene\n"
            "from whugen.steps.dsm import DsmSettings, make_dsm\n"
            "import whugen.steps.dsm as d\n"
            "d.BLOCK_PX = 16\n"
            "def slow(p):\n"
            "    import time; time.sleep(0.05)\n"
            "make_dsm(plane_scene(3.0, 40.0), sys.argv[1], DsmSettings(gsd_m=0.5), progress=lambda *a: slow(a))\n"
            % str(Path(__file__).parent))
    p = subprocess.Popen([sys.executable, "-c", code, str(tmp_path / "d.tif")])
    for _ in range(200):
        if any(q.name.startswith(".d.tif") for q in tmp_path.iterdir()):
            break
        time.sleep(0.05)
    time.sleep(0.3)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    assert not (tmp_path / "d.tif").exists()
    assert any(q.name.startswith(".d.tif") for q in tmp_path.iterdir())      # the killed writer's temporary
    make_dsm(plane_scene(3.0, 40.0), tmp_path / "d.tif", DsmSettings(gsd_m=0.5))
    assert [q.name for q in tmp_path.iterdir()] == ["d.tif"]
