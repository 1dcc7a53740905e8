"""Every SRS form ContextCapture writes (#30): EPSG codes, compound codes, WKT (inline and in a <WKT> child),
PROJ strings, a .prj file; each imports to the scene its EPSG twin imports to (the same origin and the same
vertices), scene.json records the CRS, the DSM GeoTIFF carries it; geographic and non-metric systems are
refused in one line; --crs overrides metadata.xml with a warning."""
from __future__ import annotations

import hashlib
import json
import logging
import shutil
from pathlib import Path

import numpy as np
import pytest
from pyproj import CRS

from whugen import WhugenError
from whugen.scene.srs import parse_srs
from whugen.steps.imports import import_scene

from productions import SRS_ORIGIN, build_production

WKT1 = CRS("EPSG:32650").to_wkt("WKT1_GDAL")
WKT2 = CRS("EPSG:32650").to_wkt()
# a CGCS2000 3-degree Gauss-Kruger zone as ESRI's WKT writes it (no authority codes), as Chinese productions carry
CGCS_ESRI = CRS("EPSG:4547").to_wkt("WKT1_ESRI")

# UTM 50N with its central meridian misspelt and no authority code: pyproj drops the parameter (meridian 0)
MISSPELT = ('PROJCS["WGS 84 / UTM zone 50N",GEOGCS["WGS 84",DATUM["WGS_1984",SPHEROID["WGS 84",6378137,'
            '298.257223563]],PRIMEM["Greenwich",0],UNIT["degree",0.0174532925199433]],PROJECTION["Transverse_Mercator"],'
            'PARAMETER["latitude_of_origin",0],PARAMETER["central_meridan",117],PARAMETER["scale_factor",0.9996],'
            'PARAMETER["false_easting",500000],PARAMETER["false_northing",0],UNIT["metre",1]]')

FORMS = {
    "compound": ("<SRS>EPSG:32650+5773</SRS>", "EPSG:32650+5773"),
    "wkt1": (f"<SRS>{WKT1}</SRS>", "EPSG:32650"),
    "wkt2 child": (f"<SRS><WKT>{WKT2}</WKT></SRS>", "EPSG:32650"),
    "proj": ("<SRS>+proj=utm +zone=50 +datum=WGS84 +units=m +no_defs</SRS>", "EPSG:32650"),
    "prj file": ("<SRS>srs/zone.prj</SRS>", "EPSG:32650"),
    "cgcs2000 esri wkt": (f"<SRS>{CGCS_ESRI}</SRS>", "EPSG:4547"),
}


def _metadata(srs_xml: str) -> str:
    return ("<?xml version='1.0' encoding='utf-8'?>\n<ModelMetadata version='1'>" + srs_xml +
            f"<SRSOrigin>{','.join(f'{v:g}' for v in SRS_ORIGIN)}</SRSOrigin></ModelMetadata>\n")


@pytest.fixture(scope="module")
def twin(tmp_path_factory):
    """One real production (osgconv), imported under EPSG:32650: (production, its store)."""
    root = tmp_path_factory.mktemp("srs")
    prod = root / "prod"
    build_production(prod, root / "src", 1, 1, tile_m=60.0, quads=6, tex_px=64)
    out = root / "epsg"
    import_scene([prod], out)
    return prod, out


def _variant(twin_prod: Path, where: Path, srs_xml: str) -> Path:
    prod = where / "prod"
    prod.mkdir(parents=True)
    (prod / "Data").symlink_to(twin_prod / "Data")
    (prod / "metadata.xml").write_text(_metadata(srs_xml))
    (prod / "srs").mkdir()
    (prod / "srs" / "zone.prj").write_text(CRS("EPSG:32650").to_wkt("WKT1_ESRI"))
    return prod


def _geometry(store: Path) -> dict:
    """Every file of the store's tiles by content (their vertices, faces, textures)."""
    return {str(p.relative_to(store)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted((store / "tiles").rglob("*")) if p.is_file()}


@pytest.mark.parametrize("form", list(FORMS))
def test_every_srs_form_imports_to_its_epsg_twin(twin, tmp_path, form):
    prod0, store0 = twin
    srs_xml, crs = FORMS[form]
    prod = _variant(prod0, tmp_path, srs_xml)
    out = tmp_path / "store"
    import_scene([prod], out)
    meta, meta0 = (json.loads((d / "scene.json").read_text()) for d in (out, store0))
    assert meta["crs"] == crs
    assert CRS.from_wkt(meta["crs_wkt"]).equals(CRS.from_user_input(crs), ignore_axis_order=True)
    assert meta["crs_epsg"] == (None if "+" in crs else int(crs.split(":")[1]))
    assert np.allclose(meta["origin"], meta0["origin"], atol=1e-3)
    assert meta["bounds_local_m"] == meta0["bounds_local_m"]
    assert _geometry(out) == _geometry(store0)


def test_the_dsm_carries_the_scene_crs(twin, tmp_path):
    import rasterio

    from whugen.scene.core import open_scene
    from whugen.steps.dsm import DsmSettings, make_dsm
    prod0, _ = twin
    for form in ("compound", "cgcs2000 esri wkt"):
        prod = _variant(prod0, tmp_path / form.replace(" ", "-"), FORMS[form][0])
        store = tmp_path / form.replace(" ", "-") / "store"
        import_scene([prod], store)
        sc = open_scene(store)
        make_dsm(sc, store.parent / "dsm.tif", DsmSettings(gsd_m=1.0))
        with rasterio.open(store.parent / "dsm.tif") as ds:
            assert CRS.from_wkt(ds.crs.to_wkt()).equals(CRS.from_user_input(FORMS[form][1]), ignore_axis_order=True), ds.crs


@pytest.mark.parametrize("srs_xml,msg", [
    ("<SRS>EPSG:4326</SRS>", r"geographic \(latitude and longitude in degrees\)"),
    ("<SRS>EPSG:2263</SRS>", r"its axes are in us survey foot"),
    ("<SRS>WGS84-ish</SRS>", r"unknown SRS 'WGS84-ish'"),
    ("<SRS>missing/zone.prj</SRS>", r"the SRS names .*missing/zone.prj, which cannot be read"),
    ("<SRS><WKT>  </WKT></SRS>", r"no <SRS>"),
    ("<SRS>ENU:95,10</SRS>", r"is not a latitude and longitude"),
    (f"<SRS>{MISSPELT}</SRS>", r'PARAMETER\["central_meridan"\] is not a parameter of its projection'),
])
def test_bad_srs_is_one_line_and_nothing_written(twin, tmp_path, srs_xml, msg):
    prod = _variant(twin[0], tmp_path, srs_xml)
    with pytest.raises(WhugenError, match=msg) as e:
        import_scene([prod], tmp_path / "store")
    assert "metadata.xml" in str(e.value) and "\n" not in str(e.value)
    assert not (tmp_path / "store").exists()


class _Kept(logging.Handler):
    def __init__(self):
        super().__init__(logging.WARNING)
        self.messages = []

    def emit(self, record):
        self.messages.append(record.getMessage())


def test_crs_option_overrides_metadata_with_a_warning(twin, tmp_path):
    prod0, store0 = twin
    kept = _Kept()          # on whugen's own logger: the CLI's set-up stops its records reaching the root
    logging.getLogger("whugen").addHandler(kept)
    try:
        import_scene([prod0], tmp_path / "same", crs="+proj=utm +zone=50 +datum=WGS84")
        assert not [m for m in kept.messages if "--crs" in m]
        import_scene([prod0], tmp_path / "other", crs="EPSG:4547")
    finally:
        logging.getLogger("whugen").removeHandler(kept)
    warned = [m for m in kept.messages if "--crs" in m]
    assert len(warned) == 1 and "differs from the SRS of" in warned[0] and "EPSG:32650" in warned[0]
    assert json.loads((tmp_path / "other" / "scene.json").read_text())["crs"] == "EPSG:4547"
    with pytest.raises(WhugenError, match="--crs: .*geographic"):
        import_scene([prod0], tmp_path / "geo", crs="EPSG:4326")


def test_a_wkt_parameter_pyproj_drops_is_refused_unless_it_changes_nothing():
    assert CRS.from_wkt(MISSPELT).coordinate_operation.params[1].value != 117     # what pyproj does with it
    assert parse_srs(MISSPELT.replace("meridan", "meridian"), "metadata.xml").crs == "EPSG:32650"
    with pytest.raises(WhugenError, match=r'metadata\.xml: .*PARAMETER\["central_meridan"\]'):
        parse_srs(MISSPELT, "metadata.xml")
    # WKT 1 of Web Mercator and of many systems, as GDAL and ESRI write them, all read
    for epsg in (3857, 32650, 2154, 4547, 27700, 3035, 3031):
        for fmt in ("WKT1_GDAL", "WKT1_ESRI", "WKT2_2019"):
            parse_srs(CRS.from_epsg(epsg).to_wkt(fmt), "x.prj")


def test_parse_srs_forms_agree():
    want = CRS("EPSG:32650")
    for text in ("EPSG:32650", WKT1, WKT2, "+proj=utm +zone=50 +datum=WGS84", "epsg:32650"):
        s = parse_srs(text, "test")
        assert s.epsg == 32650 and s.crs == "EPSG:32650" and CRS.from_wkt(s.wkt).equals(want), text
    enu = parse_srs("ENU: 30.5 , 114.3", "test")
    assert enu.enu == (30.5, 114.3) and enu.wkt is None and enu.meta()["crs"] == "ENU:30.5,114.3"
    assert parse_srs("EPSG:32650+5773", "t").same_as(parse_srs(CRS("EPSG:32650+5773").to_wkt(), "t"))
    assert not parse_srs("EPSG:32650", "t").same_as(parse_srs("EPSG:32651", "t"))
    shutil.rmtree("nothing-made", ignore_errors=True)


def test_a_tiled_obj_production_imports_like_its_meshes(tmp_path):
    """Data/Tile_X/Tile_X.obj beside metadata.xml (Metashape's, DJI Terra's, ContextCapture's OBJ export):
    one production, shifted by SRSOrigin, in its SRS; it renders with the depth of its meshes imported by
    hand at that origin."""
    from productions import write_height_field_obj

    from whugen.camera import Camera
    from whugen.render import render_frame
    from whugen.scene.core import open_scene
    prod = tmp_path / "prod"
    objs = []
    for i in range(2):
        d = prod / "Data" / f"Tile_{i:+04d}_+000"
        d.mkdir(parents=True)
        objs.append(d / f"{d.name}.obj")
        write_height_field_obj(objs[-1], -30.0 + 30.0 * i, -15.0, 30.0, 8, i + 1, 64)
    (prod / "metadata.xml").write_text(_metadata(f"<SRS><WKT>{WKT2}</WKT></SRS>"))
    res = import_scene([prod], tmp_path / "store")
    meta = json.loads((tmp_path / "store" / "scene.json").read_text())
    assert meta["generator"] == "whugen.scene.objtiles" and meta["crs"] == "EPSG:32650"
    assert meta["srs_origin"] == list(SRS_ORIGIN) and res["failed_tiles"] == []
    ref_meta = import_scene(objs, tmp_path / "ref")                       # the meshes, by hand
    sc, ref = open_scene(tmp_path / "store"), open_scene(tmp_path / "ref")
    C = np.array(SRS_ORIGIN) + [0.0, 0.0, 200.0]
    a = render_frame(sc.for_camera(Camera.nadir(C - np.asarray(meta["origin"]), 1500.0, 320, 240)),
                     Camera.nadir(C - np.asarray(meta["origin"]), 1500.0, 320, 240))
    Cr = C - np.array(SRS_ORIGIN)                                        # the hand import has no SRSOrigin
    b = render_frame(ref.for_camera(Camera.nadir(Cr - np.asarray(ref_meta["origin"]), 1500.0, 320, 240)),
                     Camera.nadir(Cr - np.asarray(ref_meta["origin"]), 1500.0, 320, 240))
    assert a.valid.mean() > 0.9 and (a.valid == b.valid).all()
    assert np.abs(a.depth_m - b.depth_m).max() <= 1 / 64
    with pytest.raises(WhugenError, match="--lod"):
        import_scene([prod], tmp_path / "lod", lod=1)
