"""The built-in town's materials: laid out on one grid with ``materials: repeating`` (the flat look's),
turned and shifted at random with ``materials: varied`` (the aerial look's, the default); checked on the true orthophoto (vertical rays, so a 12.8 m shift is exactly 128 cells
of 0.1 m whatever the terrain's height)."""
import cv2
import numpy as np
import pytest
import rasterio

from whugen import WhugenError
from whugen.render.raycast import RayCaster
from whugen.scene.synth import SynthConfig, synth_town
from whugen.scene.textures import build_atlas
from whugen.steps.dsm import DsmSettings, make_dsm

PERIOD_CELLS = 128      # 12.8 m, the period of the town's grass, concrete, asphalt, soil and forest floor tiles


def _ortho(tmp_path, materials):
    """(scene, orthophoto grey (H, W) float, each cell's material (-1 = none)) over the middle 200 m."""
    sc = synth_town(SynthConfig(size_x_m=240.0, size_y_m=240.0, seed=5, detail=0.3, tree_density=0.0,
                                materials=materials))
    out = tmp_path / materials
    out.mkdir()
    make_dsm(sc, out / "dsm.tif", DsmSettings(gsd_m=0.1, area_xy=(-100.0, -100.0, 100.0, 100.0)), out / "o.tif")
    with rasterio.open(out / "o.tif") as ds:
        grey = ds.read().astype(np.float32).mean(axis=0)
    H, W = grey.shape            # the cells' centres, north up, as the orthophoto has them
    gx, gy = np.meshgrid(-100.0 + (np.arange(W) + 0.5) * 0.1, 100.0 - (np.arange(H) + 0.5) * 0.1)
    org = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, 1000.0)])
    prim = RayCaster(sc).cast_prims(org, np.tile([0.0, 0.0, -1.0], (gx.size, 1)))[2].reshape(H, W)
    return sc, grey, np.where(prim >= 0, sc.face_material[np.maximum(prim, 0)], -1)


def _texture_correlation(grey, mat, material, shift):
    """Correlation of the fine texture (grey minus its 0.9 m mean) with the texture ``shift`` cells east,
    over the cells where both lie on ``material``."""
    hp = grey - cv2.blur(grey, (9, 9))
    sel = (mat[:, :-shift] == material) & (mat[:, shift:] == material)
    assert sel.sum() > 20_000
    return float(np.corrcoef(hp[:, :-shift][sel], hp[:, shift:][sel])[0, 1])


@pytest.fixture(scope="module")
def orthos(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("materials")
    return {m: _ortho(tmp, m) for m in ("repeating", "varied")}


@pytest.mark.parametrize("name", ["grass", "soil"])
def test_repeating_tiles_recur_one_period_on_and_varied_ones_do_not(orthos, name):
    m = build_atlas(5)[1][name]
    _, g, mat = orthos["repeating"]
    rep_on, rep_off = _texture_correlation(g, mat, m, PERIOD_CELLS), _texture_correlation(g, mat, m, 100)
    _, g, mat = orthos["varied"]
    var_on, var_off = _texture_correlation(g, mat, m, PERIOD_CELLS), _texture_correlation(g, mat, m, 100)
    assert rep_on > 0.6 and rep_on > rep_off + 0.3     # the same texels one period on
    assert var_on < 0.35 and var_on < var_off + 0.05   # one period on is like any other shift


def test_varied_materials_change_texture_coordinates_only(orthos):
    """Same geometry, classes, instances, materials and tints: the ground truth of the repeating town."""
    a, b = orthos["repeating"][0], orthos["varied"][0]
    for k in ("vertices", "faces", "face_material", "face_tint", "face_class", "face_instance", "atlas"):
        assert np.array_equal(getattr(a, k), getattr(b, k)), k
    assert not np.array_equal(a.uvs, b.uvs)
    again = synth_town(SynthConfig(size_x_m=240.0, size_y_m=240.0, seed=5, detail=0.3, tree_density=0.0,
                                   materials="varied"))
    assert np.array_equal(again.uvs, b.uvs)             # deterministic by seed


def test_unknown_materials_are_one_line():
    with pytest.raises(WhugenError, match="the materials must be 'repeating' or 'varied', got 'marble'"):
        synth_town(SynthConfig(size_x_m=240.0, size_y_m=240.0, materials="marble"))
