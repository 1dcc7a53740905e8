"""OSGB productions built here with the real osgconv (textured tiles, PagedLOD roots naming finer files,
several levels, a metadata.xml), imported and rendered like the source meshes."""
import re
import shutil
import subprocess

import cv2
import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.render import render_frame
from whugen.scene.mesh import load_meshes

pytestmark = pytest.mark.skipif(shutil.which("osgconv") is None, reason="osgconv (openscenegraph) not installed")

SRS_ORIGIN = (500000.0, 3300000.0, 10.0)


def texture(seed):
    rng = np.random.default_rng(seed)
    return cv2.resize(rng.integers(0, 256, (16, 16, 3), dtype=np.uint8), (128, 128), interpolation=cv2.INTER_NEAREST)


def write_textured_quad_obj(path, x0, y0, x1, y1, z, tex_seed):
    """A textured rectangle (two triangles) as OBJ + MTL + PNG beside it."""
    stem = path.stem
    cv2.imwrite(str(path.with_suffix(".png")), texture(tex_seed))
    path.with_suffix(".mtl").write_text(f"newmtl m\nKd 1 1 1\nmap_Kd {stem}.png\n")
    path.write_text("\n".join([f"mtllib {stem}.mtl", "usemtl m",
                               f"v {x0} {y0} {z}", f"v {x1} {y0} {z}", f"v {x1} {y1} {z}", f"v {x0} {y1} {z}",
                               "vt 0 0", "vt 1 0", "vt 1 1", "vt 0 1", "f 1/1 2/2 3/3", "f 1/1 3/3 4/4"]) + "\n")


def paged_lod(path, children):
    rd = "\n".join(f'    "{c}"' for c in children)
    rl = "\n".join("    0 1e+30" for _ in children)
    pl = "\n".join("    0 1" for _ in children)
    path.write_text(f"""#Ascii Scene
#Version 161
#Generator OpenSceneGraph 3.6.5

osg::PagedLOD {{
  UniqueID 1
  CenterMode USER_DEFINED_CENTER
  UserCenter 0 0 0 100
  RangeMode PIXEL_SIZE_ON_SCREEN
  RangeList {len(children)} {{
{rl}
  }}
  DatabasePath FALSE
  RangeDataList {len(children)} {{
{rd}
  }}
  PriorityList {len(children)} {{
{pl}
  }}
}}
""")


def osgconv(src, dst, cwd, *opts):
    subprocess.run(["osgconv", *opts, str(src), str(dst)], cwd=cwd, check=True, capture_output=True)
    assert dst.exists()


@pytest.fixture()
def production(tmp_path):
    """Two tiles: A = root -> L16 (PagedLOD) -> two L17 halves; B = root -> one L17 file. Plus the sources."""
    src = tmp_path / "src"
    src.mkdir()
    prod = tmp_path / "prod"
    (prod / "Data").mkdir(parents=True)
    (prod / "metadata.xml").write_text("<?xml version='1.0' encoding='utf-8'?>\n<ModelMetadata version='1'>"
                                       "<SRS>EPSG:32650</SRS><SRSOrigin>500000,3300000,10</SRSOrigin></ModelMetadata>\n")
    a = prod / "Data" / "Tile_+000_+000"
    b = prod / "Data" / "Tile_+001_+000"
    a.mkdir()
    b.mkdir()
    write_textured_quad_obj(src / "a0.obj", -40, -30, 0, 30, 0.0, 1)
    write_textured_quad_obj(src / "a1.obj", 0, -30, 40, 30, 0.0, 2)
    write_textured_quad_obj(src / "b0.obj", 40, -30, 80, 30, 5.0, 3)
    # textures embedded in the .osgb files, as ContextCapture writes them
    embed = ("-O", "noRotation WriteImageHint=IncludeFile")
    osgconv(src / "a0.obj", a / "Tile_+000_+000_L17_00.osgb", src, *embed)
    osgconv(src / "a1.obj", a / "Tile_+000_+000_L17_01.osgb", src, *embed)
    osgconv(src / "b0.obj", b / "Tile_+001_+000_L17_0.osgb", src, *embed)
    paged_lod(a / "l16.osgt", ["Tile_+000_+000_L17_00.osgb", "Tile_+000_+000_L17_01.osgb"])
    osgconv(a / "l16.osgt", a / "Tile_+000_+000_L16_0.osgb", a)
    paged_lod(a / "root.osgt", ["Tile_+000_+000_L16_0.osgb"])
    osgconv(a / "root.osgt", a / "Tile_+000_+000.osgb", a)
    paged_lod(b / "root.osgt", ["Tile_+001_+000_L17_0.osgb"])
    osgconv(b / "root.osgt", b / "Tile_+001_+000.osgb", b)
    for p in list(a.glob("*.osgt")) + list(b.glob("*.osgt")):
        p.unlink()
    return prod, src


def _render_world(sc, C_world, size=(400, 300)):
    cam = Camera.nadir(np.asarray(C_world) - np.asarray(sc.meta["origin"]), 2000.0, *size)
    return render_frame(sc, cam)


def test_production_imports_to_the_finest_level_and_renders_like_its_sources(production):
    from whugen.scene.osgb import load_osgb
    prod, src = production
    sc, failed = load_osgb(prod)
    assert failed == [] and sc.meta["crs"] == "EPSG:32650" and sc.n_faces == 6
    assert len(sc.meta["sources"]) == 2
    ref = load_meshes(sorted(src.glob("*.obj")))
    ref.meta["origin"] = (np.array(ref.meta["origin"]) + SRS_ORIGIN).tolist()
    C = np.array(SRS_ORIGIN) + [20.0, 0.0, 300.0]
    a, b = _render_world(sc, C), _render_world(ref, C)
    assert a.valid.mean() > 0.5
    assert np.abs(a.depth_m - b.depth_m).max() <= 1 / 64
    assert np.abs(a.depth_m[a.valid] - 300.0).min() <= 1 / 64            # the ground at SRSOrigin's height
    assert (np.abs(a.rgb.astype(int) - b.rgb).max(axis=-1) <= 2).mean() > 0.99


def test_a_broken_tile_is_reported_and_the_rest_imported(production):
    from whugen.scene.osgb import load_osgb
    prod, _ = production
    bad = prod / "Data" / "Tile_+002_+000"
    bad.mkdir()
    (bad / "Tile_+002_+000.osgb").write_bytes(b"this is not an osgb file")
    warnings = []
    sc, failed = load_osgb(prod, warn=warnings.append)
    assert sc.n_faces == 6 and len(failed) == 1 and "Tile_+002_+000.osgb" in failed[0]
    assert warnings and "Tile_+002_+000" in warnings[0]


@pytest.mark.parametrize("xml,msg", [
    (None, "metadata.xml: missing"),
    ("<ModelMetadata><SRS>EPSG:32650</SRS>", "malformed XML"),
    ("<ModelMetadata><SRS>WGS84-ish</SRS><SRSOrigin>0,0,0</SRSOrigin></ModelMetadata>", "unknown SRS"),
    ("<ModelMetadata><SRS>EPSG:32650</SRS><SRSOrigin>a,b</SRSOrigin></ModelMetadata>", "SRSOrigin"),
])
def test_bad_metadata_is_refused(production, xml, msg):
    from whugen.scene.osgb import load_osgb
    prod, _ = production
    if xml is None:
        (prod / "metadata.xml").unlink()
    else:
        (prod / "metadata.xml").write_text(xml)
    with pytest.raises(WhugenError, match=msg) as e:
        load_osgb(prod)
    assert "metadata.xml" in str(e.value)
    from whugen.steps.imports import import_scene
    with pytest.raises(WhugenError, match=msg):
        import_scene([prod], prod.parent / "s")
    assert not (prod.parent / "s").exists()


def test_scene_import_command_for_a_production(production, tmp_path, capsys):
    from whugen.cli import main
    from whugen.scene.core import Scene
    prod, _ = production
    with pytest.raises(SystemExit) as e:
        main(["scene", "import", str(prod), "-o", str(tmp_path / "s"), "--quiet"])
    assert e.value.code == 0
    assert Scene.load(tmp_path / "s").meta["srs_origin"] == list(SRS_ORIGIN)


def test_lod_levels(production, tmp_path):
    from whugen.scene.osgb import finest_files
    prod, _ = production
    root_a = prod / "Data" / "Tile_+000_+000" / "Tile_+000_+000.osgb"
    root_b = prod / "Data" / "Tile_+001_+000" / "Tile_+001_+000.osgb"
    work = tmp_path / "w"
    work.mkdir()
    assert [p.name for p in finest_files(root_a, work, 1)] == ["Tile_+000_+000_L16_0.osgb"]
    assert [p.name for p in finest_files(root_a, work)] == ["Tile_+000_+000_L17_00.osgb", "Tile_+000_+000_L17_01.osgb"]
    assert [p.name for p in finest_files(root_a, work, 2)] == [p.name for p in finest_files(root_a, work)]
    assert [p.name for p in finest_files(root_b, work, 5)] == ["Tile_+001_+000_L17_0.osgb"]   # ends earlier
    assert [p.name for p in finest_files(root_b, work, 0)] == ["Tile_+001_+000.osgb"]


HEAD = "#Ascii Scene\n#Version 161\n#Generator OpenSceneGraph 3.6.5\n\n"
EMBED = ("-O", "noRotation WriteImageHint=IncludeFile")


def _node_text(obj, work, id_offset):
    """The root node block of an OBJ converted by osgconv (texture embedded), its UniqueIDs shifted so that
    several can live in one file."""
    osgb, osgt = work / (obj.stem + ".osgb"), work / (obj.stem + ".osgt")
    osgconv(obj, osgb, obj.parent, *EMBED)
    osgconv(osgb, osgt, work)
    t = osgt.read_text()
    osgb.unlink()
    osgt.unlink()
    t = t[t.index("osg::"):]
    return re.sub(r"UniqueID (\d+)", lambda m: f"UniqueID {int(m.group(1)) + id_offset}", t)


def _paged_node(uid, names, children_text=None):
    """A PagedLOD naming ``names`` (an empty name: the range its inline children serve), in the property order
    osgconv reads (the Group's children after the LOD's and PagedLOD's own properties)."""
    n = len(names)
    return (f"osg::PagedLOD {{\n  UniqueID {uid}\n  CenterMode USER_DEFINED_CENTER\n  UserCenter 0 0 0 100\n"
            f"  RangeMode PIXEL_SIZE_ON_SCREEN\n  RangeList {n} {{\n" + "".join("    0 1e+30\n" for _ in names)
            + f"  }}\n  DatabasePath FALSE\n  RangeDataList {n} {{\n" + "".join(f'    "{x}"\n' for x in names)
            + f"  }}\n  PriorityList {n} {{\n" + "".join("    0 1\n" for _ in names) + "  }\n"
            + (f"  Children 1 {{\n{children_text}\n  }}\n" if children_text else "") + "}\n")


def test_mixed_nodes_keep_their_own_geometry_and_a_shared_file_is_converted_once(tmp_path):
    """A root holding the finest geometry of one part (a plain node), a PagedLOD whose coarse inline child
    is replaced by two finer files, and a second PagedLOD naming one of those files again."""
    from whugen.scene.osgb import load_osgb
    src = tmp_path / "src"
    src.mkdir()
    prod = tmp_path / "prod"
    tile = prod / "Data" / "Tile_+000_+000"
    tile.mkdir(parents=True)
    (prod / "metadata.xml").write_text("<?xml version='1.0' encoding='utf-8'?>\n<ModelMetadata version='1'>"
                                       "<SRS>EPSG:32650</SRS><SRSOrigin>500000,3300000,10</SRSOrigin></ModelMetadata>\n")
    write_textured_quad_obj(src / "m0.obj", -80, -30, -40, 30, 0.0, 4)       # finest, in the root itself
    write_textured_quad_obj(src / "a0.obj", -40, -30, 0, 30, 0.0, 1)
    write_textured_quad_obj(src / "a1.obj", 0, -30, 40, 30, 0.0, 2)
    coarse = tmp_path / "coarse"
    coarse.mkdir()
    write_textured_quad_obj(coarse / "c.obj", -40, -30, 40, 30, 3.0, 9)       # 3 m above: it must not show
    for k in (0, 1):
        osgconv(src / f"a{k}.obj", tile / f"Tile_+000_+000_L17_{k}.osgb", src, *EMBED)
    kids = ["Tile_+000_+000_L17_0.osgb", "Tile_+000_+000_L17_1.osgb"]
    root = (f"osg::Group {{\n  UniqueID 9000\n  Children 3 {{\n{_node_text(src / 'm0.obj', tmp_path, 100)}\n"
            f"{_paged_node(9001, [''] + kids, _node_text(coarse / 'c.obj', tmp_path, 200))}\n"
            f"{_paged_node(9002, kids[1:])}\n  }}\n}}\n")
    (tile / "root.osgt").write_text(HEAD + root)
    osgconv(tile / "root.osgt", tile / "Tile_+000_+000.osgb", tile)
    (tile / "root.osgt").unlink()
    sc, failed = load_osgb(prod)
    assert failed == [] and sc.n_faces == 6                   # m0, a0, a1: each once, the coarse quad gone
    ref = load_meshes(sorted(src.glob("*.obj")))
    ref.meta["origin"] = (np.array(ref.meta["origin"]) + SRS_ORIGIN).tolist()
    C = np.array(SRS_ORIGIN) + [-20.0, 0.0, 300.0]
    a, b = _render_world(sc, C, (600, 300)), _render_world(ref, C, (600, 300))
    assert a.valid.mean() > 0.5 and np.array_equal(a.valid, b.valid)
    assert np.abs(a.depth_m - b.depth_m).max() <= 1 / 64
    assert (np.abs(a.rgb.astype(int) - b.rgb).max(axis=-1) <= 2).mean() > 0.99
    # streamed into a store, the same faces
    from whugen.steps.imports import import_scene
    assert import_scene([prod], tmp_path / "store")["triangles"] == 6


def test_osgconv_timeouts_and_enu_frames(production, monkeypatch):
    import whugen.scene.osgb as O
    prod, _ = production
    monkeypatch.setattr(O, "OSGCONV_TIMEOUT_S", 0.001)        # every call runs past it: every tile skipped
    with pytest.raises(WhugenError, match="no tile could be converted .*osgconv ran past 0.001 s"):
        O.load_osgb(prod)
    monkeypatch.undo()
    (prod / "metadata.xml").write_text("<ModelMetadata><SRS>ENU:30.5,114.3</SRS><SRSOrigin>0,0,0</SRSOrigin>"
                                       "</ModelMetadata>")
    sc, _ = O.load_osgb(prod)
    assert "local east-north-up" in sc.meta["frame"] and "30.5,114.3" in sc.meta["frame"]
