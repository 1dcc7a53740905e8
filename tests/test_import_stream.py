"""`whugen scene import` streaming productions into tiled stores: pieces with textures of their own that
render like the production held in one piece, resume after kill -9, broken tiles skipped, executors agree,
DSM windows, the manifest."""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.manifest import verify_manifest
from whugen.parallel import ExecutorConfig
from whugen.render import render_frame
from whugen.scene.core import Scene, TiledScene, open_scene
from whugen.steps.imports import import_scene

from productions import SRS_ORIGIN, build_production

pytestmark = pytest.mark.skipif(shutil.which("osgconv") is None, reason="osgconv (openscenegraph) not installed")
WHUGEN = [sys.executable, "-m", "whugen"]


@pytest.fixture(scope="module")
def prod3x2(tmp_path_factory):
    root = tmp_path_factory.mktemp("prod")
    objs = build_production(root / "prod", root / "src", 3, 2)
    return root / "prod", objs


def _files(store: Path) -> dict:
    """Every file of a store but the log, journal and lock, with its bytes' digest."""
    import hashlib
    return {p.relative_to(store).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(store.rglob("*")) if p.is_file() and p.name not in ("whugen.log", ".journal.jsonl")
            and not p.name.startswith(".whugen")}


def _render_pair(store_scene, ref, C_world, size=(700, 500), f_px=2500.0, tilt=None):
    org_a, org_b = np.asarray(store_scene.meta["origin"]), np.asarray(ref.meta["origin"])
    cams = []
    for org in (org_a, org_b):
        c = Camera.nadir(np.asarray(C_world) - org, f_px, *size)
        if tilt is not None:
            c = Camera.look_at(np.asarray(C_world) - org, np.asarray(tilt) - org, f_px, *size)
        cams.append(c)
    sc = store_scene.for_camera(cams[0]) if isinstance(store_scene, TiledScene) else store_scene
    return render_frame(sc, cams[0]), render_frame(ref, cams[1])


def test_a_streamed_production_renders_like_the_production_in_one_piece(prod3x2, tmp_path):
    from whugen.scene.osgb import load_osgb
    prod, _ = prod3x2
    res = import_scene([prod], tmp_path / "store")
    assert res["tiles"] == 6 and res["failed_tiles"] == [] and res["pieces"] > 6      # tiles cut by the cells
    ref, failed = load_osgb(prod)
    assert failed == [] and res["triangles"] == ref.n_faces
    ts = open_scene(tmp_path / "store")
    assert isinstance(ts, TiledScene) and ts.meta["origin"] == ref.meta["origin"]
    # no texel lost: the same depth everywhere, the same colours but for texture seams (<= 0.1 % of pixels)
    for C, tilt in [((170.0, 110.0, 350.0), None), ((60.0, 40.0, 250.0), None),
                    ((-40.0, 110.0, 200.0), (150.0, 120.0, 0.0))]:
        Cw = np.array(SRS_ORIGIN) + C
        tw = None if tilt is None else np.array(SRS_ORIGIN) + tilt
        a, b = _render_pair(ts, ref, Cw, tilt=tw)
        assert a.valid.mean() > 0.3 and np.array_equal(a.valid, b.valid)
        assert np.abs(a.depth_m - b.depth_m)[a.valid].max() <= 1 / 64
        assert (np.abs(a.rgb.astype(int) - b.rgb).max(axis=-1) > 2).mean() <= 0.001
    # each piece carries only the texels its faces use, no image above 8192 px
    texels = 0
    for p in (tmp_path / "store" / "tiles").glob("*/atlas.png"):
        im = cv2.imread(str(p))
        assert max(im.shape[:2]) <= 8192
        texels += im.shape[0] * im.shape[1]
    source = ref.atlas.shape[0] * ref.atlas.shape[1]
    assert texels < 1.5 * 24 * 256 * 256 and texels < 1.5 * source
    assert verify_manifest(tmp_path / "store")["ok"]
    # each texel held once: the pieces kept after a camera are windows of its merged atlas, those it does
    # not see have left the cache, and a piece asked for alone has its own atlas, as stored
    ts2 = open_scene(tmp_path / "store")
    for C in [(170.0, 110.0, 350.0), (60.0, 40.0, 150.0), (170.0, 110.0, 350.0)]:
        cam = Camera.nadir(np.array(C) + np.array(SRS_ORIGIN) - np.asarray(ts2.meta["origin"]), 2500.0, 700, 500)
        seen = ts2.tiles_for(cam, 1.0)
        sc = ts2.for_camera(cam)
        assert 0 < len(seen) < len(ts2.tiles) and sorted(ts2._tiles) == sorted(t["name"] for t in seen)
        assert all(np.shares_memory(p.atlas, sc.atlas) for p in ts2._tiles.values())
        again = ts2.tile_scene(seen[-1])
        stored = cv2.imread(str(tmp_path / "store" / "tiles" / seen[-1]["name"] / "atlas.png"))[:, :, ::-1]
        assert again.atlas.flags.c_contiguous and np.array_equal(again.atlas, stored)


def test_cells_whose_charts_do_not_fit_one_atlas_become_several_pieces(prod3x2):
    from whugen.scene.mesh import load_meshes
    from whugen.scene.pieces import split_to_cells
    from whugen.scene.core import merge_scenes
    _, objs = prod3x2
    sc = load_meshes(objs[:8])
    off = np.asarray(sc.meta["origin"])
    # 512 px textures, atlases of 200 px: charts cut, cells split
    pieces = split_to_cells(sc, off, 100.0, max_px=200)
    assert len(pieces) > 2 * len({n.split(".")[0] for n, _ in pieces})
    assert all(max(p.atlas.shape[:2]) <= 200 for _, p in pieces)
    assert sum(p.n_faces for _, p in pieces) == sc.n_faces
    merged = merge_scenes([p for _, p in pieces], dict(sc.meta))
    cam = Camera.nadir(np.array([0.0, 0.0, 300.0]), 2000.0, 600, 600)
    a, b = render_frame(merged, cam), render_frame(sc, cam)
    assert np.array_equal(a.valid, b.valid) and np.abs(a.depth_m - b.depth_m).max() == 0
    assert (np.abs(a.rgb.astype(int) - b.rgb).max(axis=-1) > 2).mean() <= 0.001


def test_import_resumes_after_kill_9_and_a_rerun_is_up_to_date(prod3x2, tmp_path):
    prod, _ = prod3x2
    whole = tmp_path / "whole"
    import_scene([prod], whole)
    out = tmp_path / "store"
    p = subprocess.Popen(WHUGEN + ["scene", "import", str(prod), "-o", str(out), "--quiet"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, start_new_session=True)
    t0 = time.time()
    while len(list((out / "units").glob("*.json"))) < 2 and time.time() - t0 < 120 and p.poll() is None:
        time.sleep(0.05)
    os.killpg(p.pid, signal.SIGKILL)
    p.wait()
    from whugen.manifest import StepRecord
    done_before = len(StepRecord(out, "import").entries())         # a tile's record may be written, not journalled
    assert 1 <= done_before < 6 and not (out / "scene.json").exists()
    r = subprocess.run(WHUGEN + ["scene", "import", str(prod), "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    log = (out / "whugen.log").read_text()
    assert f"{6 - done_before} tiles on 1 local process" in log           # only the missing ones were read
    assert _files(out) == _files(whole)
    r = subprocess.run(WHUGEN + ["scene", "import", str(prod), "-o", str(out)], capture_output=True, text=True)
    assert r.returncode == 0 and "up to date" in r.stderr
    # another cell size on the finished store is refused in one line; --overwrite makes it again
    r = subprocess.run(WHUGEN + ["scene", "import", str(prod), "-o", str(out), "--tile", "50"], capture_output=True,
                       text=True)
    assert r.returncode == 2 and r.stderr.count("whugen: error:") == 1 and "--overwrite" in r.stderr
    import_scene([prod], out, tile_m=50.0, overwrite=True)
    assert json.loads((out / "scene.json").read_text())["tile_m"] == 50.0 and verify_manifest(out)["ok"]


def test_a_broken_tile_is_skipped_named_and_tried_again(prod3x2, tmp_path):
    prod = tmp_path / "prod"
    shutil.copytree(prod3x2[0], prod)
    bad = prod / "Data" / "Tile_+009_+000"
    bad.mkdir()
    (bad / "Tile_+009_+000.osgb").write_bytes(b"this is not an osgb file")
    r = subprocess.run(WHUGEN + ["scene", "import", str(prod), "-o", str(tmp_path / "s")], capture_output=True,
                       text=True)
    assert r.returncode == 0, r.stderr
    warn = [ln for ln in r.stderr.splitlines() if "warning" in ln]
    assert len(warn) == 1 and "Tile_+009_+000" in warn[0]
    meta = json.loads((tmp_path / "s" / "scene.json").read_text())
    assert len(meta["failed_tiles"]) == 1 and "Tile_+009_+000" in meta["failed_tiles"][0]
    assert len(meta["tiles"]) > 6
    # a re-run tries the broken tile again (and only it)
    r = subprocess.run(WHUGEN + ["scene", "import", str(prod), "-o", str(tmp_path / "s")], capture_output=True,
                       text=True)
    assert r.returncode == 0 and "1 tiles on 1 local process" in (tmp_path / "s" / "whugen.log").read_text()
    shutil.rmtree(bad)                         # the tile removed from the production: the store follows
    r = subprocess.run(WHUGEN + ["scene", "import", str(prod), "-o", str(tmp_path / "s")], capture_output=True,
                       text=True)
    assert r.returncode == 0 and json.loads((tmp_path / "s" / "scene.json").read_text())["failed_tiles"] == []
    assert verify_manifest(tmp_path / "s")["ok"]


def test_executors_give_the_same_store(prod3x2, tmp_path, dask_cluster):
    prod, _ = prod3x2
    import_scene([prod], tmp_path / "one")
    import_scene([prod], tmp_path / "two", executor=ExecutorConfig(jobs=2))
    import_scene([prod], tmp_path / "dask", executor=ExecutorConfig(scheduler=dask_cluster))
    a = _files(tmp_path / "one")
    assert a == _files(tmp_path / "two") == _files(tmp_path / "dask")
    # rendering from the store: the worker's two threads share its piece cache, each camera's atlas built
    # from the pieces the other left; the frames are the same bytes as one process's
    from whugen.flight import FlightConfig, plan_flight
    from whugen.steps.render import render_flight
    ts = open_scene(tmp_path / "one")
    plan = plan_flight(FlightConfig(height_agl_m=150.0, gsd_m=0.1, width_px=640, height_px=480, strips=2,
                                    images_per_strip=4), ts.bounds_xy, ts.ground_z_m)
    render_flight(str(tmp_path / "one"), plan, tmp_path / "r1")
    render_flight(str(tmp_path / "one"), plan, tmp_path / "rd", executor=ExecutorConfig(scheduler=dask_cluster))
    for sub in ("Images", "Depths"):
        one = {p.name: p.read_bytes() for p in (tmp_path / "r1" / sub).iterdir()}
        assert len(one) == 8 and one == {p.name: p.read_bytes() for p in (tmp_path / "rd" / sub).iterdir()}


def test_a_dsm_read_by_windows_is_the_dsm_read_whole(tmp_path, monkeypatch):
    import rasterio
    from rasterio.transform import from_origin
    import whugen.scene.dsm as D
    H, W = 70, 90
    yy, xx = np.mgrid[0:H, 0:W]
    z = (20 + 5 * np.sin(xx / 7.0) + 3 * np.cos(yy / 5.0)).astype(np.float32)
    z[10:14, 20:30] = -9999.0
    T = from_origin(500000.0, 3300000.0, 1.0, 1.0)
    with rasterio.open(tmp_path / "dsm.tif", "w", driver="GTiff", width=W, height=H, count=1, dtype="float32",
                       crs="EPSG:32650", transform=T, nodata=-9999.0) as ds:
        ds.write(z, 1)
    rng = np.random.default_rng(3)
    ortho = (rng.integers(0, 4000, (3, 2 * H, 2 * W))).astype(np.uint16)
    with rasterio.open(tmp_path / "ortho.tif", "w", driver="GTiff", width=2 * W, height=2 * H, count=3,
                       dtype="uint16", crs="EPSG:32650", transform=from_origin(500000.0, 3300000.0, 0.5, 0.5)) as o:
        o.write(ortho)
    whole = D.load_dsm(tmp_path / "dsm.tif", tmp_path / "ortho.tif")
    monkeypatch.setattr(D, "WINDOW_PX", 16)
    res = import_scene([tmp_path / "dsm.tif"], tmp_path / "s", ortho=tmp_path / "ortho.tif", tile_m=25.0)
    assert res["tiles"] == len(D.dsm_windows(tmp_path / "dsm.tif")) == 5 * 6
    sc = Scene.load(tmp_path / "s")
    assert sc.n_faces == whole.n_faces
    C = np.array([500045.0, 3299965.0, 200.0])
    a, b = _render_pair(sc, whole, C, (500, 400), 3000.0)
    assert a.valid.mean() > 0.9 and np.array_equal(a.valid, b.valid)
    assert np.abs(a.depth_m - b.depth_m)[a.valid].max() <= 1 / 64
    assert (np.abs(a.rgb.astype(int) - b.rgb).max(axis=-1) > 2).mean() <= 0.001


def test_a_folder_of_mesh_tiles_with_a_broken_one(tmp_path, prod3x2):
    _, objs = prod3x2
    d = tmp_path / "tiles"
    d.mkdir()
    for o in objs[:4]:
        for f in o.parent.glob(o.stem + ".*"):
            shutil.copy(f, d / f.name)
    (d / "zz.obj").write_text("v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n")
    res = import_scene([d], tmp_path / "s", origin=(0.0, 0.0, 0.0))
    assert res["tiles"] == 4 and len(res["failed_tiles"]) == 1 and "zz.obj" in res["failed_tiles"][0]
    assert "NaN" in res["failed_tiles"][0]
    with pytest.raises(WhugenError, match="zz.obj: the mesh has NaN"):
        import_scene([d / "zz.obj"], tmp_path / "s2")
    assert not (tmp_path / "s2").exists()
