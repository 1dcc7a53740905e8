"""Fusion: ground-truth depths fused across views into a point cloud (Open3D) and a DSM that agrees with the
scene's own DSM; a broken view rejected by the consistency check; predictions fused and compared with the
scene's DSM; point grids through Open3D; the one-line errors."""
from pathlib import Path

import numpy as np
import pytest


o3d = pytest.importorskip("open3d")


def test_fused_ground_truth_matches_the_scene_dsm(tmp_path, small_fullsize, small_town_dir):
    import json

    import rasterio
    from whugen.scene.core import open_scene
    from whugen.steps.dsm import DsmSettings, make_dsm
    from whugen.steps.fuse import compare_dsm, fuse
    res = fuse(small_fullsize, tmp_path / "f", dsm_gsd=1.0, stride=4)
    assert res["kept_share"] > 0.97 and res["points"] > 10000
    pc = o3d.io.read_point_cloud(str(tmp_path / "f" / "points.ply"))
    P = np.asarray(pc.points)
    assert len(P) == res["points"] and pc.has_colors()
    make_dsm(open_scene(small_town_dir), tmp_path / "scene.tif", DsmSettings(gsd_m=1.0))
    origin = json.loads((small_fullsize / "render.json").read_text())["scene_meta"]["origin"]
    cmp = compare_dsm(P, tmp_path / "scene.tif", origin=origin)
    assert cmp["within_0.6m"] > 0.9 and cmp["mae_m"] < 0.5 and cmp["completeness"] > 0.9
    with rasterio.open(tmp_path / "f" / "dsm.tif") as ds:       # the fused DSM is georeferenced like the scene's
        with rasterio.open(tmp_path / "scene.tif") as ref:
            assert ds.crs == ref.crs and ds.transform.a == 1.0
            assert (ds.transform.c - ref.transform.c) % 1.0 == 0 and (ds.transform.f - ref.transform.f) % 1.0 == 0


def test_a_view_with_wrong_depth_is_rejected(tmp_path, small_fullsize):
    import shutil
    from whugen.formats.images import read_u16_png, write_u16_png
    from whugen.steps.fuse import fuse_points
    bad = tmp_path / "fs"
    shutil.copytree(small_fullsize, bad)
    victim = sorted((bad / "Depths").iterdir())[7]
    d = read_u16_png(victim)
    write_u16_png(victim, np.where(d > 0, d + 64 * 5, 0).astype(np.uint16))     # 5 m too far
    P_good, _, good = fuse_points(small_fullsize, stride=4, min_views=3)
    P_bad, _, badr = fuse_points(bad, stride=4, min_views=3)
    assert badr["points"] < good["points"] * 0.97


def test_predictions_fuse_and_compare_with_the_dsm(tmp_path, small_mvs, small_town_dir, capsys):
    pytest.importorskip("torch")
    from test_cli import run
    from whugen.scene.core import open_scene
    from whugen.steps.dsm import DsmSettings, make_dsm
    mvs, _ = small_mvs
    make_dsm(open_scene(small_town_dir), tmp_path / "scene.tif", DsmSettings(gsd_m=1.0))
    code, out, err = run(["rednet", "eval", mvs, "--max-tiles", 2, "--max-d", 64, "--dsm", tmp_path / "scene.tif",
                          "--report", tmp_path / "r.json", "-q"], capsys)
    assert code == 0, err
    import json
    rep = json.loads((tmp_path / "r.json").read_text())["dsm"]
    assert rep["compared"] > 100 and 0 <= rep["within_0.6m"] <= 1 and rep["mae_m"] >= 0 and "fused DSM" in out
    # completeness counts the scene DSM's cells over the flight's whole footprint, by hand
    import rasterio
    from whugen.flight import FlightPlan
    from whugen.steps.dsm import plan_area
    x0, y0, x1, y1 = plan_area(FlightPlan.load(Path(json.loads((mvs / "crop.json").read_text())["fullsize"])
                                               / "plan.yaml"))
    meta = json.loads((Path(json.loads((mvs / "crop.json").read_text())["fullsize"]) / "render.json").read_text())
    ox, oy, _ = meta["scene_meta"]["origin"]
    with rasterio.open(tmp_path / "scene.tif") as ds:
        h = ds.read(1)
        T = ds.transform
    cx = T.c + (np.arange(h.shape[1]) + 0.5) * T.a - ox
    cy = T.f + (np.arange(h.shape[0]) + 0.5) * T.e - oy
    inside = ((cx >= x0) & (cx <= x1))[None, :] & ((cy >= y0) & (cy <= y1))[:, None]
    assert rep["cells"] == int((inside & (h != ds.nodata)).sum())
    assert rep["completeness"] == pytest.approx(rep["compared"] / rep["cells"])


def test_fusing_nothing_is_one_line(tmp_path, capsys, small_mvs):
    from test_cli import _assert_one_line_error, run
    mvs, _ = small_mvs
    (tmp_path / "empty").mkdir()
    code, _, err = run(["fuse", mvs, "-o", tmp_path / "o", "--depths", tmp_path / "empty", "--dsm-gsd", 1], capsys)
    _assert_one_line_error(code, err, "nothing to fuse")


@pytest.mark.parametrize("fmt", ["ply", "pcd"])
def test_point_grid_through_open3d(tmp_path, small_town_dir, fmt):
    from whugen.formats.points import PointCloud
    from whugen.scene.core import Scene
    from whugen.steps.sample import sample_scene
    sc = Scene.load(small_town_dir)
    sample_scene(sc, tmp_path / "npy", 1.0, 100.0, "npy", scene_dir=small_town_dir)
    sample_scene(sc, tmp_path / fmt, 1.0, 100.0, fmt, scene_dir=small_town_dir)
    a, b = PointCloud(tmp_path / "npy"), PointCloud(tmp_path / fmt)
    for (xa, ca, na), (xb, cb, nb) in zip(a.tiles(), b.tiles()):
        np.testing.assert_allclose(xa, xb, atol=1e-4)
        assert (ca == cb).all() and (na == nb).all()
    f = next((tmp_path / fmt / "tiles").glob(f"*.{fmt}"))
    pc = o3d.io.read_point_cloud(str(f))
    assert pc.has_normals() and pc.has_colors() and len(pc.points) > 100


def test_view_without_pyvista_names_the_extra(monkeypatch, capsys, small_town_dir):
    import sys
    from test_cli import _assert_one_line_error, run
    monkeypatch.setitem(sys.modules, "pyvista", None)       # as if the extra were not installed
    code, _, err = run(["view", small_town_dir, "--screenshot", "x.png"], capsys)
    _assert_one_line_error(code, err, "pip install 'whugen[view]'")


@pytest.mark.parametrize("missing,extra,args", [("open3d", "pointclouds", []),
                                                ("rasterio", "raster", ["--dsm-gsd", "1"])])
def test_fuse_without_its_extra_says_so_before_fusing(monkeypatch, capsys, tmp_path, small_fullsize, missing, extra,
                                                       args):
    """#40 item 7: the writer's library is asked for first, by the extra that brings it, and nothing is made."""
    import sys
    from test_cli import _assert_one_line_error, run
    monkeypatch.setitem(sys.modules, missing, None)         # as if the extra were not installed
    code, _, err = run(["fuse", small_fullsize, "-o", tmp_path / "f", *args], capsys)
    _assert_one_line_error(code, err, "whugen fuse", f"pip install 'whugen[{extra}]'")
    assert "--format" not in err and not (tmp_path / "f").exists()
