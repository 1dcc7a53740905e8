"""The tiled scene store: the same renders from only the tiles a camera sees."""
import json

import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.render import render_frame
from whugen.scene.core import Scene, TiledScene, open_scene


@pytest.fixture(scope="module")
def tiled(tmp_path_factory, small_town):
    d = tmp_path_factory.mktemp("tiled") / "s"
    small_town.save(d, tile_m=60.0)
    return d


def test_store_layout_and_full_load(tiled, small_town):
    meta = json.loads((tiled / "scene.json").read_text())
    assert meta["tile_m"] == 60.0 and len(meta["tiles"]) >= 36
    assert sum(t["n_faces"] for t in meta["tiles"]) == small_town.n_faces
    whole = Scene.load(tiled)
    assert whole.n_faces == small_town.n_faces and whole.meta == small_town.meta
    ts = open_scene(tiled)
    assert isinstance(ts, TiledScene) and ts.bounds_xy == pytest.approx(small_town.bounds_xy)
    assert ts.ground_z_m == small_town.ground_z_m


def test_camera_footprint_loads_a_part_and_renders_the_same(tiled, small_town):
    ts = TiledScene(tiled)
    z = small_town.ground_z_m + 550.0
    for cam in (Camera.nadir([30.0, -40.0, z], 5500.0, 700, 500),
                Camera.from_angles(0.05, -0.04, 0.3, [-60.0, 20.0, z], 5500.0, 350.0, 250.0, 700, 500)):
        part = ts.for_camera(cam)
        assert 0 < part.n_faces < small_town.n_faces / 3
        a, b = render_frame(small_town, cam), render_frame(part, cam)
        assert np.array_equal(a.depth_m, b.depth_m)
        assert (a.rgb == b.rgb).all(axis=-1).mean() > 0.9999
    # far away: nothing to load
    assert ts.for_camera(Camera.nadir([5000.0, 5000.0, z], 5500.0, 100, 100)).n_faces == 0


def test_cache_stays_bounded(tiled, small_town):
    ts = TiledScene(tiled, cache_faces=small_town.n_faces // 4)
    z = small_town.ground_z_m + 550.0
    for x in (-120.0, 0.0, 120.0):
        for y in (-120.0, 0.0, 120.0):
            ts.for_camera(Camera.nadir([x, y, z], 5500.0, 800, 800))
            assert sum(s.n_faces for s in ts._tiles.values()) <= small_town.n_faces // 4 + max(
                t["n_faces"] for t in ts.tiles)


def test_render_command_uses_the_tiles(tmp_path, capsys, tiled, small_town):
    from whugen.cli import main
    from whugen.formats.images import read_depth_png
    from whugen.flight import FlightConfig, plan_flight
    from whugen.steps.render import render_flight
    args = ["--strips", "1", "--images-per-strip", "2", "--image-size", "400", "300", "--gsd", "0.5"]
    with pytest.raises(SystemExit) as e:
        main(["render", "--scene", str(tiled), "-o", str(tmp_path / "t"), "--quiet"] + args)
    assert e.value.code == 0
    plan = plan_flight(FlightConfig(strips=1, images_per_strip=2, width_px=400, height_px=300, gsd_m=0.5),
                       small_town.area_xy, small_town.ground_z_m)
    render_flight(small_town, plan, tmp_path / "w")
    for nm in ("001_1", "001_2"):
        assert np.array_equal(read_depth_png(tmp_path / "t" / "Depths" / f"{nm}.png"),
                              read_depth_png(tmp_path / "w" / "Depths" / f"{nm}.png"))


def test_bad_tile_size(tmp_path, small_town):
    with pytest.raises(WhugenError, match="tile size must be > 0"):
        small_town.save(tmp_path / "x", tile_m=0)


def test_tiled_height_map_matches_the_whole_scene(tiled, small_town):
    from whugen.render.ortho import height_map
    a, ea = height_map(TiledScene(tiled), 4.0)
    b, eb = height_map(small_town, 4.0)
    same = np.isclose(a, b, atol=1e-4) | (np.isnan(a) & np.isnan(b))
    # rays that run exactly down a wall's plane can graze it in one BVH and not in another
    assert ea == eb and same.mean() > 0.999


def test_recipe_with_a_tiled_scene(tmp_path):
    from whugen.recipe import parse_recipe, run_recipe
    r = parse_recipe({"seed": 5, "scene": {"synth": {"size_x_m": 200.0, "size_y_m": 200.0, "detail": 0.3},
                                           "tile_m": 50.0},
                      "flight": {"strips": 1, "images_per_strip": 2, "width_px": 320, "height_px": 256, "gsd_m": 0.5},
                      "crop": None, "stereo": None, "check": False})
    summ = run_recipe(r, tmp_path / "o")
    assert summ["steps"]["render"]["rendered"] == 2
    assert "tiles" in json.loads((tmp_path / "o" / "scene" / "scene.json").read_text())
    with pytest.raises(WhugenError, match="scene.tile_m"):
        parse_recipe({"scene": {"synth": {}, "tile_m": -1}})


def test_town_streamed_into_a_store_equals_the_town_in_memory(tmp_path):
    from whugen.scene.synth import SynthConfig, synth_town, synth_town_to_store
    cfg = SynthConfig(size_x_m=240, size_y_m=200, seed=9, detail=0.5)
    info = synth_town_to_store(tmp_path / "s", cfg, tile_m=50.0)
    whole = synth_town(cfg)
    assert info["n_faces"] == whole.n_faces
    assert {t["name"].split("-")[1] for t in info["tiles"]} == {f"r{i}" for i in range(1, 7)}
    ts = TiledScene(tmp_path / "s")
    assert ts.meta == whole.meta
    z = whole.ground_z_m + 550.0
    cam = Camera.nadir([10.0, 5.0, z], 5500.0, 600, 600)
    a, b = render_frame(whole, cam), render_frame(ts.for_camera(cam), cam)
    assert np.array_equal(a.depth_m, b.depth_m) and (a.rgb == b.rgb).all(axis=-1).mean() > 0.9999


def test_a_store_reads_a_cameras_pieces_side_by_side_and_names_a_damaged_one(tmp_path):
    """The pieces a camera needs are read on several threads: the merged view is the one the pieces read one
    after another make, and a damaged piece among them is one line naming its file, leaving nothing of it
    cached; once it is whole again the view reads."""
    from productions import build_production

    from whugen.scene.core import merge_scenes
    from whugen.steps.imports import import_scene

    build_production(tmp_path / "prod", tmp_path / "src", 2, 2, tile_m=60.0, quads=8, tex_px=128)
    import_scene([tmp_path / "prod"], tmp_path / "store")
    store = open_scene(tmp_path / "store")
    b = store.bounds_xy
    cam = Camera.nadir([(b[0] + b[2]) / 2, (b[1] + b[3]) / 2, store.ground_z_m + 400.0], 2000.0, 320, 320)
    picked = store.tiles_for(cam, 1.0)
    assert len(picked) >= 3
    one_by_one = merge_scenes([store._read_tile(t) for t in picked], {})
    view = store.for_camera(cam)
    for nm in ("vertices", "faces", "uvs", "face_material", "atlas", "materials"):
        assert np.array_equal(getattr(view, nm), getattr(one_by_one, nm)), nm
    fresh = open_scene(tmp_path / "store")
    victim = tmp_path / "store" / "tiles" / picked[-1]["name"] / "atlas.png"
    good = victim.read_bytes()
    victim.write_bytes(good[:len(good) // 2])
    with pytest.raises(WhugenError) as e:
        fresh.for_camera(cam)
    assert str(victim) in str(e.value) and "\n" not in str(e.value)
    assert picked[-1]["name"] not in fresh._tiles
    victim.write_bytes(good)
    again = fresh.for_camera(cam)
    assert np.array_equal(again.atlas, view.atlas) and np.array_equal(again.vertices, view.vertices)
