"""DSM + orthophoto GeoTIFFs (written here with rasterio) into a 2.5D scene, rendered against the rasters."""
import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.render import render_frame

rasterio = pytest.importorskip("rasterio")
from rasterio.transform import from_origin  # noqa: E402

E0, N0 = 500000.0, 3300000.0


def write_rasters(tmp_path, hole=True):
    z = np.full((80, 100), 10.0, np.float32)            # 0.5 m pixels: 50 x 40 m
    z[30:50, 40:60] = 25.0                              # a 10 x 10 m block, 15 m high
    if hole:
        z[:10, :10] = -9999.0
    dsm = tmp_path / "dsm.tif"
    with rasterio.open(dsm, "w", driver="GTiff", width=100, height=80, count=1, dtype="float32",
                       crs="EPSG:32650", transform=from_origin(E0, N0, 0.5, 0.5), nodata=-9999.0) as d:
        d.write(z, 1)
    rng = np.random.default_rng(0)
    ortho = rng.integers(0, 256, (3, 160, 200), dtype=np.uint8)      # 0.25 m pixels, the same extent
    op = tmp_path / "ortho.tif"
    with rasterio.open(op, "w", driver="GTiff", width=200, height=160, count=3, dtype="uint8", crs="EPSG:32650",
                       transform=from_origin(E0, N0, 0.25, 0.25)) as o:
        o.write(ortho)
    return dsm, op, np.moveaxis(ortho, 0, -1)


def test_dsm_with_ortho_renders_heights_and_colours(tmp_path):
    from whugen.scene.dsm import load_dsm
    dsm, op, ortho = write_rasters(tmp_path)
    sc = load_dsm(dsm, op)
    org = np.array(sc.meta["origin"])
    assert sc.meta["crs"] == "EPSG:32650" and np.abs(sc.vertices).max() < 100
    # a nadir camera over the middle of the rasters, 0.05 m per pixel
    C = np.array([E0 + 25.0, N0 - 20.0, 200.0]) - org
    cam = Camera.nadir(C, 4000.0, 800, 640)
    fr = render_frame(sc, cam)
    X, valid = cam.backproject_depth(fr.depth_m)
    Xw = X + org
    # heights where the DSM is flat: the ground at 10 m and the block's top at 25 m
    col = (Xw[:, 0] - E0) / 0.5
    row = (N0 - Xw[:, 1]) / 0.5
    inner_block = (col > 41) & (col < 58) & (row > 31) & (row < 48)
    ground = ((col < 38) | (col > 62) | (row < 28) | (row > 52)) & (col > 11) & (row > 11) & (col < 99) & (row < 79)
    assert inner_block.sum() > 1000 and ground.sum() > 1000
    assert np.abs(Xw[inner_block, 2] - 25.0).max() < 1e-3
    assert np.abs(Xw[ground, 2] - 10.0).max() < 1e-3
    # colours: at the centre of an ortho pixel the render shows that pixel's colour
    oc, orow = 70, 30                     # an ortho pixel on the ground
    Xo = np.array([[E0 + (oc + 0.5) * 0.25, N0 - (orow + 0.5) * 0.25, 10.0]]) - org
    u, v, _ = cam.project(Xo)
    got = fr.rgb[int(round(v[0])), int(round(u[0]))].astype(int)
    assert np.abs(got - ortho[orow, oc]).max() <= 12     # bilinear, 0.2 px from a pixel centre at most


def test_nodata_makes_a_hole(tmp_path):
    from whugen.scene.dsm import load_dsm
    dsm, op, _ = write_rasters(tmp_path)
    sc = load_dsm(dsm, op)
    org = np.array(sc.meta["origin"])
    # above the nodata corner (the first 10 x 10 pixels): nothing to see
    C = np.array([E0 + 2.0, N0 - 2.0, 200.0]) - org
    fr = render_frame(sc, Camera.nadir(C, 4000.0, 60, 60))
    assert not fr.valid.any()
    assert np.isfinite(sc.vertices).all()


def test_raster_without_georeferencing_is_refused(tmp_path):
    from whugen.scene.dsm import load_dsm
    p = tmp_path / "plain.tif"
    with rasterio.open(p, "w", driver="GTiff", width=10, height=10, count=1, dtype="float32") as d:
        d.write(np.zeros((10, 10), np.float32), 1)
    with pytest.raises(WhugenError, match="no georeferencing") as e:
        load_dsm(p)
    assert str(p) in str(e.value)
    (tmp_path / "junk.tif").write_bytes(b"not a tiff")
    with pytest.raises(WhugenError, match="cannot read raster"):
        load_dsm(tmp_path / "junk.tif")


def test_scene_import_of_a_dsm(tmp_path, capsys):
    from whugen.cli import main
    from whugen.scene.core import Scene
    dsm, op, _ = write_rasters(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(["scene", "import", str(dsm), "--ortho", str(op), "-o", str(tmp_path / "s"), "--quiet"])
    assert e.value.code == 0
    sc = Scene.load(tmp_path / "s")
    assert sc.meta["crs"] == "EPSG:32650" and sc.n_faces == 2 * (99 * 79 - 10 * 10)   # every cell touching the 10 x 10 nodata corner is dropped


def _dsm_heights(sc, org, E, N, f_px=4000.0):
    """The rendered heights (world z) over a window of the DSM, seen from 300 m, 400 px wide."""
    C = np.array([E, N, 300.0]) - org
    cam = Camera.nadir(C, f_px, 400, 400)
    fr = render_frame(sc, cam)
    X, valid = cam.backproject_depth(fr.depth_m)
    return X[:, 2] + org[2], fr


@pytest.mark.parametrize("how", ["internal mask", "alpha band"])
def test_voids_without_a_nodata_tag_are_holes_not_spikes(tmp_path, how):
    """-9999 under a mask (no nodata tag): GDAL's mask makes them holes, as a nodata tag does."""
    from whugen.scene.dsm import load_dsm
    z = np.full((80, 100), 10.0, np.float32)
    z[20:40, 20:40] = -9999.0
    dsm = tmp_path / "dsm.tif"
    prof = dict(driver="GTiff", width=100, height=80, dtype="float32", crs="EPSG:32650",
                transform=from_origin(E0, N0, 0.5, 0.5))
    if how == "internal mask":
        with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True):
            with rasterio.open(dsm, "w", count=1, **prof) as d:
                d.write(z, 1)
                d.write_mask(np.where(z > -9999, 255, 0).astype(np.uint8))
        assert not (tmp_path / "dsm.tif.msk").exists()
    else:
        from rasterio.enums import ColorInterp
        with rasterio.open(dsm, "w", count=2, photometric="MINISBLACK", alpha="YES", **prof) as d:
            d.write(z, 1)
            d.write(np.where(z > -9999, 255, 0).astype(np.float32), 2)
        with rasterio.open(dsm) as d:       # a float alpha band, which GDAL's own mask does not use
            assert d.colorinterp[1] == ColorInterp.alpha
    with rasterio.open(dsm) as d:
        assert d.nodata is None
    sc = load_dsm(dsm)
    org = np.array(sc.meta["origin"])
    assert sc.vertices[:, 2].min() + org[2] >= 10.0 - 1e-6        # no -9999 vertex: no 10 km spike
    heights, fr = _dsm_heights(sc, org, E0 + 15.0, N0 - 15.0)     # over the void and around it
    assert 0.1 < (~fr.valid).mean() < 0.3 and np.abs(heights - 10.0).max() < 1e-3


def test_an_orthophotos_mask_and_16_bits(tmp_path):
    from whugen.scene.dsm import VOID_RGB, load_dsm, ortho_to_rgb8
    dsm, _, _ = write_rasters(tmp_path, hole=False)
    rng = np.random.default_rng(1)
    ortho = rng.integers(1000, 4000, (3, 160, 200)).astype(np.uint16)     # a 12-bit camera in 16-bit words
    ortho[:, 0, 0] = 65535                                                   # one saturated pixel
    ortho[:, 100:160, 150:200] = 0                                           # the void, masked
    op = tmp_path / "ortho16.tif"
    with rasterio.Env(GDAL_TIFF_INTERNAL_MASK=True):
        with rasterio.open(op, "w", driver="GTiff", width=200, height=160, count=3, dtype="uint16",
                           crs="EPSG:32650", transform=from_origin(E0, N0, 0.25, 0.25)) as o:
            o.write(ortho)
            m = np.full((160, 200), 255, np.uint8)
            m[100:160, 150:200] = 0
            o.write_mask(m)
    with rasterio.open(op) as o:
        img, void = ortho_to_rgb8(o.read([1, 2, 3], masked=True))
    assert void.sum() == 60 * 50 and (img[void] == VOID_RGB).all()
    # the percentile, not the one saturated pixel, sets the scale: the typical value stays mid-grey or brighter
    top = np.percentile(ortho[:, ~void].astype(float), 99.5)
    assert abs(int(img[50, 50, 0]) - round(int(ortho[0, 50, 50]) * 255 / top)) <= 1 and img[50:60, 50:60].mean() > 100
    sc = load_dsm(dsm, op)
    org = np.array(sc.meta["origin"])
    heights, fr = _dsm_heights(sc, org, E0 + 43.75, N0 - 32.5, 16000.0)  # 7.5 m square inside the ortho's void
    assert fr.valid.all()                                                 # the DSM there is sound: no hole
    assert (np.abs(fr.rgb.reshape(-1, 3).astype(int) - VOID_RGB).max(axis=1) <= 2).mean() > 0.99
