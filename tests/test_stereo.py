"""The stereo set from a real render: disparities from depth by independent math, shifts, lists, check."""
import shutil

import cv2
import numpy as np
import pytest

from whugen import WhugenError
from whugen.dataset.check import check
from whugen.dataset.fullset import FullSet
from whugen.steps.stereo import StereoConfig, epipolar_baseline, stereo
from whugen.formats.images import read_u16_png


@pytest.fixture(scope="module")
def small_stereo(tmp_path_factory, small_fullsize):
    out = tmp_path_factory.mktemp("stereo") / "st"
    res = stereo(small_fullsize, out, StereoConfig(tile_w=256, tile_h=128))
    return out, res


def _shifts(path):
    out = {}
    for ln in path.read_text().splitlines():
        if ln and not ln.startswith("#"):
            n, s, x, y = ln.split()
            out[n] = (int(s), int(x), int(y))
    return out


def test_pairs_and_full_disparity_by_hand(small_stereo, small_fullsize):
    out, res = small_stereo
    assert res["pairs"] == 12 and res["tiles"] > 0
    fs = FullSet.open(small_fullsize)
    L, R = fs.camera("002_2"), fs.camera("002_3")
    B = R.C_world[0] - L.C_world[0]
    assert B == pytest.approx(0.1 * 1152 * 0.25)          # 10 % of the footprint: 28.8 m
    full = read_u16_png(out / "full" / "002_2-002_3.png")
    depth = fs.depth("002_2")
    ok = depth > 0
    assert np.array_equal(full > 0, ok)
    d = full[ok] / 64.0
    assert np.abs(d - L.f_px * B / depth[ok]).max() <= 1 / 128 + 1e-9
    # a point seen in both images sits d pixels further left in the right image, same row
    vv, uu = np.nonzero(ok)
    X = L.backproject(uu[:500].astype(float), vv[:500].astype(float), depth[vv[:500], uu[:500]])
    ur, vr, _ = R.project(X)
    assert np.allclose(uu[:500] - ur, L.f_px * B / depth[vv[:500], uu[:500]], atol=1e-6)
    assert np.allclose(vr, vv[:500], atol=1e-9)


def test_tiles_shifts_and_range(small_stereo, small_fullsize):
    out, res = small_stereo
    fs = FullSet.open(small_fullsize)
    split = res["per_pair"]["002_2"]["split"]
    unit = out / split / "002_2"
    sh = _shifts(unit / "shifts.txt")
    full = read_u16_png(out / "full" / "002_2-002_3.png") / 64.0
    right = fs.image("002_3")
    assert sh
    for name, (s, x, y) in sh.items():
        stored = read_u16_png(unit / "Disparity" / f"{name}.png")
        valid = stored > 0
        dd = stored[valid] / 256.0
        assert (dd > 0).all() and (dd < 256).all()
        # full disparity = stored / 256 + shift
        assert np.abs(dd + s - full[y:y + 128, x:x + 256][valid]).max() <= 1 / 64
        r_tile = cv2.imread(str(unit / "Right" / f"{name}.png"), cv2.IMREAD_UNCHANGED)[:, :, ::-1]
        assert np.array_equal(r_tile, right[y:y + 128, x - s:x - s + 256])


def test_list_files_in_both_styles(small_stereo):
    out, res = small_stereo
    for split in {p["split"] for p in res["per_pair"].values()}:
        comma = (out / f"{split}_list.txt").read_text().splitlines()
        space = (out / f"{split}_files.txt").read_text().splitlines()
        assert len(comma) == len(space) == sum(p["tiles"] for p in res["per_pair"].values() if p["split"] == split)
        for c, s in zip(comma, space):
            parts = c.split(",")
            assert len(parts) == 3 and all(p.startswith(f"/{split}/") for p in parts)
            assert [p[1:] for p in parts] == s.split(" ")
            assert all((out / p[1:]).is_file() for p in parts)
            assert "/Left/" in parts[0] and "/Right/" in parts[1] and "/Disparity/" in parts[2]


def test_check_passes_and_catches_a_wrong_disparity(tmp_path, small_stereo):
    out, _ = small_stereo
    rep = check(out)
    assert rep.ok, rep.failures()
    assert rep.metrics["stereo"]["photometric_ratio"] < 0.5
    bad = tmp_path / "bad"
    shutil.copytree(out, bad)
    for p in bad.rglob("Disparity/*.png"):
        d = read_u16_png(p).astype(np.int64)
        cv2.imwrite(str(p), np.where(d > 0, np.clip(d + 4 * 256, 1, 65535), 0).astype(np.uint16))   # 4 px off
    rep = check(bad)
    assert not rep.ok and any("photometric" in f["check"] or "control" in f["check"] for f in rep.failures())


def test_non_epipolar_pair_is_refused():
    from whugen.camera import Camera
    a = Camera.nadir([0, 0, 550], 5500, 100, 100, "001_1")
    b = Camera.nadir([50, 3, 550], 5500, 100, 100, "001_2")
    with pytest.raises(WhugenError, match="not along the image rows"):
        epipolar_baseline(a, b)
