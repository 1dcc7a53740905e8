"""The full-size set: real renders written and read back, resumed, and run in parallel processes."""

import cv2
import numpy as np
import pytest

from whugen.flight import FlightConfig, plan_flight
from whugen.formats.camfile import read_camfile
from whugen.formats.images import read_depth_png, read_rgb_png
from whugen.render import render_frame
from whugen.steps.render import RenderSettings, render_flight

SMALL = dict(strips=2, images_per_strip=3, width_px=320, height_px=256, gsd_m=0.5)


def small_plan(scene, **kw):
    return plan_flight(FlightConfig(**{**SMALL, **kw}), scene.bounds_xy, scene.ground_z_m)


def test_full_size_layout_and_contents(tmp_path, small_town):
    plan = small_plan(small_town)
    res = render_flight(small_town, plan, tmp_path / "fs")
    out = tmp_path / "fs"
    assert res["rendered"] == 6 and res["skipped"] == 0
    names = [im.name for im in plan.images]
    for i, nm in enumerate(names):
        rgb = read_rgb_png(out / "Images" / f"{nm}.png")
        raw = cv2.imread(str(out / "Depths" / f"{nm}.png"), cv2.IMREAD_UNCHANGED)
        assert rgb.shape == (256, 320, 3) and raw.dtype == np.uint16 and raw.shape == (256, 320)
        cf = read_camfile(out / "Cams" / f"{nm}.txt")
        assert cf.camera == plan.camera(nm).__class__(**{**plan.camera(nm).__dict__, "name": nm})
        lines = (out / "Cams" / f"{nm}.txt").read_text().splitlines()
        assert lines[9] == f"{i} 0 0 0 0 320 256"
        # the depth line brackets every valid depth with two intervals to spare
        d = raw[raw > 0] / 64.0
        assert cf.depth_interval_m == 0.1
        assert cf.depth_min_m + 2 * 0.1 <= d.min() + 1e-9 and d.max() <= cf.depth_max_m - 2 * 0.1 + 1e-9
        # the image is what the renderer gives for that camera
        fr = render_frame(small_town, plan.camera(nm))
        assert np.array_equal(fr.rgb, rgb)
        assert np.array_equal(np.round(fr.depth_m * 64), raw)
    ori = (out / "orientations.txt").read_text().splitlines()
    assert ori[0].startswith("# name Xs_m Ys_m Zs_m phi_deg")
    tok = ori[1].split()
    assert tok[0] == "001_1" and len(tok) == 1 + 3 + 3 + 9
    assert [float(t) for t in tok[4:7]] == [0.0, 0.0, 0.0]
    vp = (out / "viewpair.txt").read_text().splitlines()
    assert vp[0] == "6" and vp[1] == "5" and len(vp) == 8
    first = vp[2].split()
    assert first[0] == "001_1" and first[1] == "0" and len(first) == 10
    assert not list(out.rglob(".*.tmp-*"))


def test_rerun_resumes_only_missing_frames(tmp_path, small_town):
    plan = small_plan(small_town)
    out = tmp_path / "fs"
    render_flight(small_town, plan, out)
    before = {p: p.stat().st_mtime_ns for p in out.rglob("*.png")}
    (out / "Cams" / "002_2.txt").unlink()                    # an interrupted frame: no camera file
    (out / "Images" / ".001_1.png.tmp-123-abcd").write_bytes(b"half")   # a stale temporary
    res = render_flight(small_town, plan, out)
    assert res["rendered"] == 1 and res["skipped"] == 5 and res["temporaries_swept"] == 1
    after = {p: p.stat().st_mtime_ns for p in out.rglob("*.png")}
    changed = {p.name for p in before if before[p] != after[p]}
    assert changed == {"002_2.png"}
    assert (out / "Cams" / "002_2.txt").exists()


def test_rerun_with_other_settings_is_refused(tmp_path, small_town):
    from whugen import WhugenError
    plan = small_plan(small_town, strips=1, images_per_strip=1)
    render_flight(small_town, plan, tmp_path / "fs")
    with pytest.raises(WhugenError, match="other settings"):
        render_flight(small_town, plan, tmp_path / "fs", RenderSettings(antialias=2))


def test_parallel_jobs_give_identical_bytes(tmp_path, small_town, small_town_dir):
    plan = small_plan(small_town)
    render_flight(str(small_town_dir), plan, tmp_path / "a", jobs=1)
    render_flight(str(small_town_dir), plan, tmp_path / "b", jobs=2)
    fa = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    fb = sorted(p.relative_to(tmp_path / "b") for p in (tmp_path / "b").rglob("*") if p.is_file())
    assert fa == fb
    for rel in fa:
        if rel.name in ("render.json", "whugen.log", ".journal.jsonl"):   # times, completion order
            continue
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel


def test_raycast_set_matches_raster_set(tmp_path, small_town):
    plan = small_plan(small_town, strips=1, images_per_strip=2)
    render_flight(small_town, plan, tmp_path / "r", RenderSettings(renderer="raster"))
    render_flight(small_town, plan, tmp_path / "c", RenderSettings(renderer="raycast"))
    for nm in ("001_1", "001_2"):
        a = read_depth_png(tmp_path / "r" / "Depths" / f"{nm}.png")
        b = read_depth_png(tmp_path / "c" / "Depths" / f"{nm}.png")
        both = (a > 0) & (b > 0)
        assert (np.abs(a - b)[both] <= 1 / 64).mean() >= 0.999


def test_same_seed_gives_byte_identical_scene_and_images(tmp_path):
    from whugen.scene.synth import SynthConfig, synth_town
    cfg = SynthConfig(size_x_m=200, size_y_m=200, seed=3, detail=0.5)
    a, b = synth_town(cfg), synth_town(cfg)
    a.save(tmp_path / "a")
    b.save(tmp_path / "b")
    files = sorted(p.relative_to(tmp_path / "a") for p in (tmp_path / "a").rglob("*") if p.is_file())
    assert len(files) >= 8
    for rel in files:
        assert (tmp_path / "a" / rel).read_bytes() == (tmp_path / "b" / rel).read_bytes(), rel
    other = synth_town(SynthConfig(size_x_m=200, size_y_m=200, seed=4, detail=0.5))
    assert not (len(other.faces) == len(a.faces) and np.array_equal(other.vertices, a.vertices))
    plan = plan_flight(FlightConfig(strips=1, images_per_strip=1, width_px=300, height_px=200, gsd_m=0.5),
                       a.bounds_xy, a.ground_z_m)
    render_flight(tmp_path / "a", plan, tmp_path / "ra")
    render_flight(tmp_path / "b", plan, tmp_path / "rb")
    for sub in ("Images/001_1.png", "Depths/001_1.png", "Cams/001_1.txt"):
        assert (tmp_path / "ra" / sub).read_bytes() == (tmp_path / "rb" / sub).read_bytes()


def test_scene_store_round_trip(tmp_path, small_town):
    from whugen.scene.core import Scene
    small_town.save(tmp_path / "s")
    back = Scene.load(tmp_path / "s")
    for nm in ("vertices", "faces", "uvs", "face_material", "face_tint", "materials", "atlas"):
        assert np.array_equal(getattr(back, nm), getattr(small_town, nm))
    assert back.meta == small_town.meta
    assert back.meta["crs"] == "EPSG:32648" and len(back.meta["origin"]) == 3
    assert [r["id"] for r in back.meta["regions"]] == [1, 2, 3, 4, 5, 6]
