"""Imported scenes fly at the height asked: a flat textured ground 35 m up in its CRS, brought in as an OBJ,
an OSGB production (real osgconv), a DSM and a 3D Tiles tileset, rendered with --height and --gsd; the
height above the ground and the GSD are measured from the written camera files and depth maps."""
import json
import shutil
import struct

import numpy as np
import pytest

from whugen.cli import main
from whugen.formats.camfile import read_camfile
from whugen.formats.images import read_depth_png

from productions import EMBED, SRS, osgconv
from tilesets import _tile, _yup, b3dm, glb, to_ecef, write_obj

GROUND_M = 35.0                 # the ground's height in the CRS (the scene's origin lies this far up)
E0, N0 = 500000.0, 3300000.0
HEIGHT_M, GSD_M = 120.0, 0.1


def run(args):
    with pytest.raises(SystemExit) as e:
        main([str(a) for a in args])
    return e.value.code


def flat_mesh(z_m, n=8, half_m=40.0):
    g = np.linspace(-half_m, half_m, n + 1)
    gx, gy = np.meshgrid(g, g)
    V = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, z_m)])
    gu, gv = np.meshgrid(np.linspace(0, 1, n + 1), np.linspace(0, 1, n + 1))
    UV = np.column_stack([gu.ravel(), 1.0 - gv.ravel()])
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel(), idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    F = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]).astype(np.uint32)
    img = np.random.default_rng(5).integers(0, 256, (128, 128, 3), dtype=np.uint8)
    return V, F, UV, img


def obj_source(tmp):
    V, F, UV, img = flat_mesh(GROUND_M)
    write_obj(tmp / "ground.obj", V + [E0, N0, 0.0], F, UV, img)
    return [tmp / "ground.obj", "--crs", "EPSG:32650"]


def osgb_source(tmp):
    if shutil.which("osgconv") is None:
        pytest.skip("osgconv (apt-get install openscenegraph) is not installed")
    V, F, UV, img = flat_mesh(0.0)                      # vertices relative to SRSOrigin, which is 35 m up
    src = tmp / "src"
    src.mkdir()
    write_obj(src / "ground.obj", V, F, UV, img)
    prod = tmp / "prod"
    tile = prod / "Data" / "Tile_+000_+000"
    tile.mkdir(parents=True)
    (prod / "metadata.xml").write_text(
        "<?xml version='1.0' encoding='utf-8'?>\n<ModelMetadata version='1'>"
        f"<SRS>{SRS}</SRS><SRSOrigin>{E0:g},{N0:g},{GROUND_M:g}</SRSOrigin></ModelMetadata>\n")
    osgconv(src / "ground.obj", tile / "Tile_+000_+000.osgb", src, *EMBED)
    return [prod]


def dsm_source(tmp):
    rasterio = pytest.importorskip("rasterio")
    from rasterio.transform import from_origin
    z = np.full((160, 160), GROUND_M, np.float32)       # 0.5 m pixels, 80 x 80 m
    with rasterio.open(tmp / "dsm.tif", "w", driver="GTiff", width=160, height=160, count=1, dtype="float32",
                       crs="EPSG:32650", transform=from_origin(E0, N0, 0.5, 0.5)) as d:
        d.write(z, 1)
    return [tmp / "dsm.tif"]


def tiles3d_source(tmp):
    pytest.importorskip("pyproj")
    V, F, UV, img = flat_mesh(GROUND_M - 20.0)           # tilesets.ORIGIN_UTM lies 20 m up
    E = to_ecef(V)
    rtc = np.round(E.mean(0))
    (tmp / "ground.b3dm").write_bytes(b3dm(glb(_yup(E - rtc), F, UV, img), rtc))
    box = [float(v) for v in rtc] + [100.0, 0, 0, 0, 100.0, 0, 0, 0, 100.0]
    (tmp / "tileset.json").write_text(json.dumps({"asset": {"version": "1.0"}, "geometricError": 10.0,
                                                  "root": {**_tile("ground.b3dm", 0.0), "boundingVolume": {"box": box}}}))
    assert struct.unpack("<I", (tmp / "ground.b3dm").read_bytes()[8:12])[0] > 0
    return [tmp / "tileset.json"]


@pytest.mark.parametrize("make", [obj_source, osgb_source, dsm_source, tiles3d_source],
                         ids=["obj", "osgb", "dsm", "3dtiles"])
def test_an_imported_scene_flies_at_the_height_and_gsd_asked(tmp_path, make):
    src = make(tmp_path)
    assert run(["scene", "import", *src, "-o", tmp_path / "scene", "--quiet"]) == 0
    meta = json.loads((tmp_path / "scene" / "scene.json").read_text())
    assert meta["origin"][2] >= 20.0
    assert run(["render", "--scene", tmp_path / "scene", "--height", HEIGHT_M, "--gsd", GSD_M, "--strips", 1,
                "--images-per-strip", 1, "--image-size", 240, 200, "-o", tmp_path / "fs", "--quiet"]) == 0
    cam = read_camfile(tmp_path / "fs" / "Cams" / "001_1.txt").camera
    depth_m = read_depth_png(tmp_path / "fs" / "Depths" / "001_1.png")
    assert (depth_m > 0).all()
    # a nadir camera over flat ground: the z-depth is the height above it, and a pixel covers depth / f
    above_m = float(np.median(depth_m))
    assert abs(above_m - HEIGHT_M) <= 0.005 * HEIGHT_M, above_m
    assert abs(above_m / cam.f_px - GSD_M) <= 0.005 * GSD_M
    # the camera's height in the CRS: the ground's plus the height asked
    assert abs(cam.C_world[2] + meta["origin"][2] - (GROUND_M + HEIGHT_M)) <= 0.005 * HEIGHT_M


def test_a_store_imported_before_ground_heights_were_local_flies_at_the_height_asked(tmp_path):
    """Stores written by an earlier whugen hold the ground in CRS heights: read as the local height."""
    from whugen.scene.core import open_scene
    assert run(["scene", "import", *obj_source(tmp_path), "-o", tmp_path / "scene", "--quiet"]) == 0
    path = tmp_path / "scene" / "scene.json"
    meta = json.loads(path.read_text())
    local = meta["ground_z_m"]
    assert abs(local) < 0.01
    meta.pop("ground_z_frame")
    meta["ground_z_m"] = local + meta["origin"][2]
    path.write_text(json.dumps(meta))
    assert abs(open_scene(tmp_path / "scene").ground_z_m - local) < 1e-9
