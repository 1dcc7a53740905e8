"""Multi-view units cut from a real render, read back with the project's readers, and the checker
failing on each kind of broken set."""
import json
import shutil

import cv2
import numpy as np
import pytest

from whugen import WhugenError
from whugen.dataset.check import check
from whugen.steps.crop import CropConfig, crop
from whugen.dataset.fullset import FullSet
from whugen.formats.camfile import format_camfile, read_camfile
from whugen.formats.images import read_depth_png
from whugen.formats.lists import parse_pair_lines, parse_pair_tokens, read_index, read_pairs


def _units(mvs):
    out = {}
    for split in ("train", "test"):
        if (mvs / split / "index.txt").exists():
            for u in read_index(mvs / split / "index.txt"):
                out[u] = split
    return out


def test_units_views_and_layout(small_mvs, small_fullsize):
    mvs, res = small_mvs
    units = _units(mvs)
    assert sorted(units) == ["002_2", "002_3", "002_4"]
    rep = json.loads((mvs / "reports" / "units" / "002_3.json").read_text())
    assert rep["views"] == ["002_2", "002_3", "002_4", "001_3", "003_3"]
    assert rep["tiles"] >= 6 and res["tiles"] == sum(r["tiles"] for r in res["per_unit"].values())
    split = units["002_3"]
    base = mvs / split
    names = None
    for v in range(5):
        for sub, ext in (("Images", "png"), ("Cams", "txt"), ("Depths", "png")):
            got = sorted(p.name.split(".")[0] for p in (base / sub / "002_3" / str(v)).glob(f"*.{ext}"))
            names = names or got
            assert got == names
    assert all(len(n) == 6 and n.isdigit() for n in names)
    img = cv2.imread(str(base / "Images" / "002_3" / "1" / f"{names[0]}.png"), cv2.IMREAD_UNCHANGED)
    assert img.shape == (128, 256, 3) and img.dtype == np.uint8
    assert (base / "pair.txt").read_text() == "1\n1\n4 0 2 3 4\n"


def test_tile_cameras_place_a_ground_point_like_the_full_camera(small_mvs, small_fullsize):
    mvs, _ = small_mvs
    fs = FullSet.open(small_fullsize)
    split = _units(mvs)["002_3"]
    rep = json.loads((mvs / "reports" / "units" / "002_3.json").read_text())
    for v, img_name in enumerate(rep["views"]):
        full = fs.camera(img_name)
        for t in rep["tile_names"]:
            cf = read_camfile(mvs / split / "Cams" / "002_3" / str(v) / f"{t}.txt")
            left = cf.xoff_px + cf.col * cf.camera.width
            top = cf.yoff_px + cf.row * cf.camera.height
            assert cf.camera.x0_px == full.x0_px - left and cf.camera.y0_px == full.y0_px - top
            X = full.backproject(np.array([left + 100.25]), np.array([top + 60.5]), np.array([540.0]))
            ut, vt, dt = cf.camera.project(X)
            uf, vf, df = full.project(X)
            assert abs(ut[0] - (uf[0] - left)) <= 1e-6 and abs(vt[0] - (vf[0] - top)) <= 1e-6
            # the tile holds the full image's pixels at that window
            tile_d = read_depth_png(mvs / split / "Depths" / "002_3" / str(v) / f"{t}.png")
            assert np.array_equal(tile_d, fs.depth(img_name)[top:top + 128, left:left + 256])


def test_one_tile_name_covers_the_same_ground_in_every_view(small_mvs, small_fullsize):
    mvs, _ = small_mvs
    split = _units(mvs)["002_3"]
    rep = json.loads((mvs / "reports" / "units" / "002_3.json").read_text())
    z = rep["ground_z_m"]
    for t in rep["tile_names"]:
        cams = [read_camfile(mvs / split / "Cams" / "002_3" / str(v) / f"{t}.txt").camera for v in range(5)]
        ref = cams[1]
        d = ref.rays(np.array([127.5]), np.array([63.5]))[0]
        X = ref.C_world + d * (z - ref.C_world[2]) / d[2]
        for c in cams:
            u, v, _ = c.project(X[None])
            assert abs(u[0] - 127.5) <= 0.5 + 1e-9 and abs(v[0] - 63.5) <= 0.5 + 1e-9


def test_split_follows_the_regions(small_mvs, small_fullsize):
    mvs, _ = small_mvs
    fs = FullSet.open(small_fullsize)
    regions = {r["id"]: r for r in fs.regions}
    assert len(regions) == 6
    for unit, split in _units(mvs).items():
        rep = json.loads((mvs / "reports" / "units" / f"{unit}.json").read_text())
        assert regions[rep["region"]]["split"] == split
        assert split == ("train" if rep["region"] in (1, 4, 5, 6) else "test")


def test_depth_line_brackets_each_tile(small_mvs):
    mvs, _ = small_mvs
    for cam in mvs.rglob("Cams/*/*/*.txt"):
        cf = read_camfile(cam)
        d = read_depth_png(str(cam).replace("/Cams/", "/Depths/").replace(".txt", ".png"))
        dv = d[d > 0]
        D = round((cf.depth_max_m - cf.depth_min_m) / cf.depth_interval_m)
        assert dv.min() > cf.depth_min_m + cf.depth_interval_m
        assert dv.max() <= cf.depth_min_m + (D - 2) * cf.depth_interval_m


def test_three_views_pairs_all_and_unit_range(tmp_path, small_fullsize):
    res = crop(small_fullsize, tmp_path / "m3", CropConfig(views=3, tile_w=256, tile_h=128, pairs="all",
                                                          depth_range="unit"))
    assert res["units"] == 9             # every image with both strip neighbours
    split = next(iter(res["splits"]))
    base = tmp_path / "m3" / split
    recs = read_pairs(base / "pair.txt", 3)
    assert [r[0] for r in recs] == [0, 1, 2] and all(len(s) == 2 for _, s in recs)
    u = res["splits"][split]["units"][0]
    assert sorted(p.name for p in (base / "Images" / u).iterdir()) == ["0", "1", "2"]
    ranges = {read_camfile(p).depth_min_m for p in (base / "Cams" / u).rglob("*.txt")}
    assert len(ranges) == 1              # one range for the whole unit
    assert check(tmp_path / "m3").ok


def test_crop_resumes(tmp_path, small_fullsize):
    cfg = CropConfig(tile_w=256, tile_h=128)
    crop(small_fullsize, tmp_path / "m", cfg)
    (tmp_path / "m" / "reports" / "units" / "002_4.json").unlink()
    res = crop(small_fullsize, tmp_path / "m", cfg)
    assert res["cropped"] == 1 and res["skipped"] == 2
    with pytest.raises(WhugenError, match="other settings"):
        crop(small_fullsize, tmp_path / "m", CropConfig(tile_w=256, tile_h=128, views=3))


def test_bad_crop_settings():
    for kw, msg in [({"views": 4}, "views must be 3 or 5"), ({"tile_w": 100}, "tile width must be a multiple of 16"),
                    ({"depth_range": "fixed"}, "fixed depth range")]:
        with pytest.raises(WhugenError, match=msg):
            CropConfig(**kw).validate()


# ------------------------------------------------------------------------------------ pair.txt grammars
def test_pair_grammars_agree_on_what_whugen_writes():
    from whugen.formats.lists import default_pairs, format_pairs
    for recs in (default_pairs(5), default_pairs(3), [(0, [1, 2]), (1, [0, 2]), (2, [1, 0])]):
        text = format_pairs(recs)
        assert parse_pair_tokens(text) == parse_pair_lines(text) == recs
    with pytest.raises(WhugenError, match="needs 2 sources"):
        format_pairs([(0, [1, 2]), (1, [0]), (2, [1, 0])])


@pytest.mark.parametrize("text,msg", [
    ("1\n1\n3 0 2 3 4\n", "announces 3 sources|tokens after the last record"),
    ("2\n1\n4 0 2 3 4\n0\n4 1 2 3 4\n", "with 2 records each needs 1"),
    ("1\n\n1\n4 0 2 3 4\n", "reference view alone|blank"),
    ("1\n1\n4 0 2 3 9\n", "do not exist"),
])
def test_bad_pair_files_are_refused(tmp_path, text, msg):
    p = tmp_path / "pair.txt"
    p.write_text(text)
    with pytest.raises(WhugenError, match=msg):
        read_pairs(p, 5)


# ------------------------------------------------------------------------------------ the checker
def test_check_passes_a_correct_set(small_mvs):
    mvs, _ = small_mvs
    rep = check(mvs, mvs.parent / "r.json", mvs.parent / "r.png")
    assert rep.ok, rep.failures()
    for split, m in rep.metrics.items():
        assert m["agreement"] >= 0.95 and m["photometric_ratio"] < 0.5
    assert cv2.imread(str(mvs.parent / "r.png")) is not None
    assert json.loads((mvs.parent / "r.json").read_text())["ok"] is True


def _rewrite_cams(folder, fn):
    for p in folder.rglob("*.txt"):
        cf = read_camfile(p)
        p.write_text(format_camfile(fn(cf)))


def _corrupt_pp(mvs, unit, split):
    from dataclasses import replace
    def fn(cf):
        left = cf.xoff_px + cf.col * cf.camera.width
        top = cf.yoff_px + cf.row * cf.camera.height
        return replace(cf, camera=replace(cf.camera, x0_px=cf.camera.x0_px + left, y0_px=cf.camera.y0_px + top))
    _rewrite_cams(mvs / split / "Cams" / unit, fn)


def _corrupt_depth_x100(mvs, unit, split):
    for p in (mvs / split / "Depths" / unit).rglob("*.png"):
        d = read_depth_png(p)
        cv2.imwrite(str(p), np.clip(np.round(d * 100), 0, 65535).astype(np.uint16))


def _corrupt_move_camera(mvs, unit, split):
    from dataclasses import replace
    def fn(cf):
        return replace(cf, camera=replace(cf.camera, C_world=cf.camera.C_world + [1.0, 0.0, 0.0]))
    _rewrite_cams(mvs / split / "Cams" / unit / "2", fn)


def _corrupt_swap_images(mvs, unit, split):
    a, b = mvs / split / "Images" / unit / "0", mvs / split / "Images" / unit / "2"
    a.rename(a.with_name("tmp"))
    b.rename(a)
    a.with_name("tmp").rename(b)


def _corrupt_rgba(mvs, unit, split):
    p = sorted((mvs / split / "Images" / unit / "3").glob("*.png"))[0]
    img = cv2.imread(str(p))
    cv2.imwrite(str(p), cv2.cvtColor(img, cv2.COLOR_BGR2BGRA))


def _corrupt_pairs(mvs, unit, split):
    (mvs / split / "pair.txt").write_text("1\n1\n3 0 2 3\n4\n")


@pytest.mark.parametrize("corrupt,needle", [
    (_corrupt_pp, "reprojection agreement"),
    (_corrupt_depth_x100, "depth range"),
    (_corrupt_move_camera, "photometric"),
    (_corrupt_swap_images, "photometric"),
    (_corrupt_rgba, "8-bit RGB"),
    (_corrupt_pairs, "pair.txt"),
])
def test_check_fails_on_each_corruption(tmp_path, small_mvs, corrupt, needle):
    mvs, _ = small_mvs
    bad = tmp_path / "bad"
    shutil.copytree(mvs, bad)
    unit = "002_3"
    corrupt(bad, unit, _units(bad)[unit])
    rep = check(bad)
    assert not rep.ok
    text = " | ".join(f"{c['check']}: {c['detail']}" for c in rep.failures())
    assert needle in text, text


def test_index_read_by_tokens_and_by_lines(small_mvs):
    mvs, _ = small_mvs
    for split in ("train", "test"):
        p = mvs / split / "index.txt"
        if p.exists():
            text = p.read_text()
            by_lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
            assert read_index(p) == text.split() == by_lines
            assert all((mvs / split / "Images" / u).is_dir() for u in by_lines)
