"""`whugen scene import tileset.json` (#30): a tileset made here from a known textured mesh (ECEF, a b3dm with
RTC_CENTER, a glb under a tile transform, an external tileset with a Draco-compressed glb, a coarse root that
REPLACE refinement drops) renders with the depth and colours of the mesh itself; levels; broken content named
and the rest imported; bad tilesets refused in one line with nothing written."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from whugen import WhugenError
from whugen.camera import Camera
from whugen.render import render_frame
from whugen.scene.core import open_scene
from whugen.steps.imports import import_scene

from tilesets import ORIGIN_UTM, build_tileset, write_obj


def _render(store, C_world, size=(480, 360)):
    sc = open_scene(store)
    cam = Camera.nadir(np.asarray(C_world) - np.asarray(sc.meta["origin"]), 1200.0, *size)
    sc = sc.for_camera(cam) if hasattr(sc, "for_camera") else sc
    return render_frame(sc, cam)


@pytest.fixture(scope="module")
def made(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiles")
    parts = build_tileset(root / "ts")
    objs = []
    for k, (V, F, UV, img) in parts.items():
        objs.append(root / f"{k}.obj")
        write_obj(objs[-1], V, F, UV, img)
    import_scene(objs, root / "ref", origin=[0.0, 0.0, 0.0])      # the mesh itself, in local metres
    return root, parts


def test_a_tileset_renders_like_its_mesh(made, tmp_path):
    root, _ = made
    res = import_scene([root / "ts" / "tileset.json"], tmp_path / "store")
    meta = json.loads((tmp_path / "store" / "scene.json").read_text())
    assert meta["generator"] == "whugen.scene.tiles3d" and meta["crs"] == "EPSG:32650" and meta["ecef"]
    assert res["failed_tiles"] == [] and res["tiles"] == 3             # the leaves; the coarse root dropped
    C = np.array(ORIGIN_UTM) + [0.0, 0.0, 300.0]
    a = _render(tmp_path / "store", C)
    b = _render(root / "ref", C - np.array(ORIGIN_UTM))
    both = a.valid & b.valid
    assert a.valid.mean() > 0.3 and (a.valid == b.valid).mean() > 0.999      # the mesh: 90 x 40 m of 120 x 90
    assert (np.abs(a.depth_m - b.depth_m)[both] <= 1 / 64).mean() >= 0.999
    assert (np.abs(a.rgb.astype(int) - b.rgb)[both].max(axis=-1) <= 3).mean() > 0.99


def test_levels_and_the_coarse_root(made, tmp_path):
    root, _ = made
    C = np.array(ORIGIN_UTM) + [0.0, 0.0, 300.0]
    fine = _render(root / "ref", C - np.array(ORIGIN_UTM))
    for kw in ({"lod": 0}, {"max_error": 20.0}):          # the root's own coarse content, 5 m higher
        out = tmp_path / "k".join(map(str, kw))
        res = import_scene([root / "ts" / "tileset.json"], out, **kw)
        assert res["tiles"] == 1
        a = _render(out, C)
        d = (fine.depth_m - a.depth_m)[a.valid & fine.valid]
        assert 4.0 < np.median(d) < 6.0
    res = import_scene([root / "ts" / "tileset.json"], tmp_path / "one", max_error=1.0)
    assert res["tiles"] == 3                      # the external tileset's root (error 0.5 <= 1) is a leaf anyway


def test_broken_content_is_named_and_the_rest_imported(tmp_path):
    build_tileset(tmp_path / "ts", n=6, broken=True)
    res = import_scene([tmp_path / "ts" / "tileset.json"], tmp_path / "store")
    failed = " | ".join(res["failed_tiles"])
    assert res["tiles"] == 3 and len(res["failed_tiles"]) == 2, failed
    assert "bad.b3dm" in failed and "says it is" in failed
    assert "cloud.pnts" in failed and "point cloud" in failed


@pytest.mark.parametrize("doc,msg", [
    ("not json", "not a 3D Tiles tileset .not JSON"),
    ('{"asset": {"version": "1.0"}}', "needs an asset and a root"),
    ('{"asset": {"version": "2.0"}, "root": {}}', "version '2.0'"),
    ('{"asset": {"version": "1.0"}, "root": {"transform": [1, 2, 3], "boundingVolume": {"sphere": [0,0,0,1]}}}',
     "4 x 4 of 16 finite numbers"),
    ('{"asset": {"version": "1.0"}, "root": {"boundingVolume": {"sphere": [6378137,0,0,1]}, '
     '"content": {"uri": "missing.b3dm"}}}', r"tileset.json: 1 of its 1 content files are missing: .*missing\.b3dm"),
    ('{"asset": {"version": "1.0"}, "root": {"boundingVolume": {"sphere": [6378137,0,0,1]}, '
     '"content": {"uri": "https://tiles.example/a.b3dm"}}}',
     r"content https://tiles.example/a.b3dm is remote; .* download the tileset"),
])
def test_bad_tilesets_are_one_line_and_nothing_written(tmp_path, doc, msg):
    ts = tmp_path / "tileset.json"
    ts.write_text(doc)
    with pytest.raises(WhugenError, match=msg) as e:
        import_scene([ts], tmp_path / "store")
    assert "\n" not in str(e.value)
    assert not (tmp_path / "store").exists()


def test_kill_during_an_import_then_a_rerun(tmp_path):
    """kill -9 of a two-process import part-way (some contents in the store, not all): the re-run imports only
    the rest, and its store is the one a single uninterrupted import makes."""
    from tilesets import build_grid_tileset
    build_grid_tileset(tmp_path / "ts", 6, 6, tile_m=40.0, quads=48, tex_px=256)
    ts = tmp_path / "ts" / "tileset.json"
    env = dict(os.environ, PYTHONPATH=os.path.dirname(__file__) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    cmd = [sys.executable, "-m", "whugen", "scene", "import", str(ts), "-o", str(tmp_path / "s"), "--jobs", "2", "-q"]
    p = subprocess.Popen(cmd, env=env)
    t0 = time.time()
    while time.time() - t0 < 120 and len(list((tmp_path / "s" / "units").glob("*.json"))) < 3:
        time.sleep(0.02)
    p.send_signal(signal.SIGKILL)
    p.wait()
    kept = len(list((tmp_path / "s" / "units").glob("*.json")))
    assert 3 <= kept < 36 and not (tmp_path / "s" / "manifest.json").exists()
    r = subprocess.run(cmd, env=env, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    log = (tmp_path / "s" / "whugen.log").read_text()
    import re
    runs = [int(n) for n in re.findall(r": (\d+) tiles on ", log)]
    assert runs[0] == 36 and 36 - kept <= runs[-1] <= 36 - kept + 2, runs       # the rest, not all again
    import_scene([ts], tmp_path / "once")
    a, b = (json.loads((tmp_path / d / "scene.json").read_text()) for d in ("s", "once"))
    assert a["n_faces"] == b["n_faces"] and a["origin"] == b["origin"] and a["tiles"] == b["tiles"]


def test_a_3d_tiles_1_1_tileset_with_contents_and_add_refinement(made, tmp_path):
    """1.1's ``contents`` list, and ADD refinement: the parent's content kept beside its children's."""
    root, _ = made
    ts = root / "ts"
    doc = json.loads((ts / "tileset.json").read_text())
    doc["asset"]["version"] = "1.1"
    r = doc["root"]
    kids = r.pop("children")
    r.pop("content")
    r["contents"] = [{"uri": "a.b3dm"}]
    r["refine"] = "ADD"
    r["children"] = [k for k in kids if k["content"]["uri"] != "a.b3dm"]
    (ts / "tileset11.json").write_text(json.dumps(doc))
    res = import_scene([ts / "tileset11.json"], tmp_path / "store")
    assert res["tiles"] == 3 and res["failed_tiles"] == []
    C = np.array(ORIGIN_UTM) + [0.0, 0.0, 300.0]
    a, b = _render(tmp_path / "store", C), _render(root / "ref", C - np.array(ORIGIN_UTM))
    assert (np.abs(a.depth_m - b.depth_m)[a.valid & b.valid] <= 1 / 64).mean() >= 0.999


def test_gltf_with_files_beside_it_and_a_ktx2_texture(made, tmp_path):
    """A .gltf whose buffer and texture are files beside it reads as its glb does; the same texture as KTX2
    (KHR_texture_basisu, UASTC, encoded by Basis Universal) decodes to it within 3 DN (#41 item 6)."""
    import struct as st

    import alktx2
    import cv2

    from whugen.scene.tiles3d import read_content
    root, _ = made
    data = (root / "ts" / "b.glb").read_bytes()
    n = st.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + n])
    blob = data[20 + n + 8:]
    (tmp_path / "b.bin").write_bytes(blob)
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    (tmp_path / "b.png").write_bytes(blob[view.get("byteOffset", 0):view.get("byteOffset", 0) + view["byteLength"]])
    doc["buffers"][0]["uri"] = "b.bin"
    doc["images"][0] = {"uri": "b.png"}
    (tmp_path / "b.gltf").write_text(json.dumps(doc))
    ref = read_content(root / "ts" / "b.glb")
    got = read_content(tmp_path / "b.gltf")
    assert len(ref) == len(got) == 1
    for a, b in zip(ref[0][:3], got[0][:3]):
        assert np.array_equal(a, b)
    assert np.array_equal(ref[0][3], got[0][3])
    smooth = cv2.GaussianBlur(ref[0].img, (0, 0), 3.0)       # a block codec keeps a smooth texture to ~1 DN
    rgba = cv2.cvtColor(smooth, cv2.COLOR_RGB2RGBA)
    (tmp_path / "b.ktx2").write_bytes(alktx2.encode_raw_rgba_to_ktx2(
        rgba.tobytes(), rgba.shape[1], rgba.shape[0], has_alpha=False, codec="uastc"))
    doc["textures"][0] = {"extensions": {"KHR_texture_basisu": {"source": 0}}}
    doc["images"][0] = {"uri": "b.ktx2", "mimeType": "image/ktx2"}
    doc["extensionsUsed"] = doc["extensionsRequired"] = ["KHR_texture_basisu"]
    (tmp_path / "k.gltf").write_text(json.dumps(doc))
    k = read_content(tmp_path / "k.gltf")[0]
    assert k.img.shape == smooth.shape and np.array_equal(k.V, ref[0].V)
    assert np.abs(k.img.astype(int) - smooth).mean() < 3.0
    (tmp_path / "b.ktx2").write_bytes(b"\xabKTX 20\xbb\r\n\x1a\n" + b"\0" * 40)
    with pytest.raises(WhugenError, match=r"k.gltf: a KTX2 texture \(KHR_texture_basisu\) does not decode"):
        read_content(tmp_path / "k.gltf")


def test_absurd_transforms_are_named(made, tmp_path):
    """A tile transform that throws a content 1e30 m away (not ECEF any more): that content is named, not
    imported as a tile of absurd coordinates."""
    root, _ = made
    ts = root / "ts"
    doc = json.loads((ts / "tileset.json").read_text())
    big = np.eye(4)
    big[:3, 3] = 1e30
    doc["root"]["children"][0]["transform"] = big.T.reshape(-1).tolist()
    (ts / "absurd.json").write_text(json.dumps(doc))
    res = import_scene([ts / "absurd.json"], tmp_path / "store")
    assert res["tiles"] == 2 and len(res["failed_tiles"]) == 1 and "a.b3dm" in res["failed_tiles"][0]


def test_one_missing_content_among_several_is_refused_naming_it(tmp_path):
    """#41 item 10: a scene silently missing a building is no ground truth: one line naming the file."""
    build_tileset(tmp_path / "ts", n=6)
    (tmp_path / "ts" / "b.glb").unlink()
    with pytest.raises(WhugenError, match=r"1 of its 3 content files are missing: .*b\.glb") as e:
        import_scene([tmp_path / "ts" / "tileset.json"], tmp_path / "store")
    assert "\n" not in str(e.value) and not (tmp_path / "store").exists()


def test_file_uris_are_read_as_paths(tmp_path):
    """#41 item 8: content named by a file:// URI (absolute, percent-encoded) imports like a relative one."""
    import json as _json
    from pathlib import Path as _P
    build_tileset(tmp_path / "ts", n=6)
    (tmp_path / "ts" / "a b.b3dm").write_bytes((tmp_path / "ts" / "a.b3dm").read_bytes())
    doc = _json.loads((tmp_path / "ts" / "tileset.json").read_text())
    kid = doc["root"]["children"][0]
    kid["content"]["uri"] = _P(tmp_path / "ts" / "a b.b3dm").as_uri()
    (tmp_path / "ts" / "tileset.json").write_text(_json.dumps(doc))
    plain = import_scene([tmp_path / "ts" / "tileset.json"], tmp_path / "store")
    assert plain["tiles"] == 3 and not plain["failed_tiles"]


def test_a_chain_of_a_thousand_external_tilesets_is_read(tmp_path):
    """#41 item 9: external tilesets 1000 deep (the last one holding the content) end in one tile, not a
    RecursionError."""
    import json as _json
    from whugen.scene.tiles3d import select_contents
    build_tileset(tmp_path / "ts", n=4)
    root = tmp_path / "ts"
    for i in range(1000):
        nxt = "tileset.json" if i == 999 else f"chain{i + 1}.json"
        (root / f"chain{i}.json").write_text(_json.dumps({
            "asset": {"version": "1.0"}, "geometricError": 1.0,
            "root": {"boundingVolume": {"sphere": [6378137, 0, 0, 100]}, "geometricError": 1.0,
                     "content": {"uri": nxt}}}))
    got = select_contents(root / "chain0.json")
    assert [c["path"].rsplit("/", 1)[-1] for c in got] == ["a.b3dm", "b.glb", "c.glb"]


@pytest.mark.parametrize("octree", [False, True], ids=["quadtree", "octree"])
def test_implicit_tiling_renders_like_its_leaves(octree, tmp_path):
    """#41 item 5: a 3D Tiles 1.1 implicit quadtree / octree (binary subtrees with bitstreams and constants,
    child subtrees, content templates) imports its seven leaves, and renders with their depth and colours;
    --lod 1 takes level 1's four tiles."""
    import cv2

    from tilesets import build_implicit_tileset, source_in_utm
    made = build_implicit_tileset(tmp_path / "ts", octree=octree)
    leaves = [(1, 1, 0), (1, 0, 1), (1, 1, 1)] + [(2, x, y) for y in (0, 1) for x in (0, 1)]
    lines, mtl, nv = ["mtllib ref.mtl"], [], 0
    (tmp_path / "ref").mkdir()
    for k, key in enumerate(leaves):
        V, F, UV, img = made[key]
        W = source_in_utm(V) + np.asarray(ORIGIN_UTM)
        cv2.imwrite(str(tmp_path / "ref" / f"t{k}.png"), img[..., ::-1])
        mtl.append(f"newmtl m{k}\nKd 1 1 1\nmap_Kd t{k}.png\n")
        lines.append(f"usemtl m{k}")
        lines += [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in W]
        lines += [f"vt {u:.7f} {1.0 - v:.7f}" for u, v in UV]
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in (F.astype(np.int64) + 1 + nv).tolist()]
        nv += len(W)
    (tmp_path / "ref" / "ref.mtl").write_text("\n".join(mtl))
    (tmp_path / "ref" / "ref.obj").write_text("\n".join(lines) + "\n")
    import_scene([tmp_path / "ref" / "ref.obj"], tmp_path / "refstore", origin=list(ORIGIN_UTM))
    res = import_scene([tmp_path / "ts" / "tileset.json"], tmp_path / "store", crs="EPSG:32650")
    assert res["tiles"] == 7 and res["failed_tiles"] == []
    C = np.array(ORIGIN_UTM) + [0.0, 0.0, 300.0]
    a, b = _render(tmp_path / "store", C), _render(tmp_path / "refstore", C)
    both = a.valid & b.valid
    assert b.valid.mean() > 0.3 and (a.valid == b.valid).mean() > 0.999
    assert (np.abs(a.depth_m - b.depth_m)[both] <= 1 / 64).mean() >= 0.999
    assert (np.abs(a.rgb.astype(int) - b.rgb)[both].max(axis=-1) <= 3).mean() > 0.99
    one = import_scene([tmp_path / "ts" / "tileset.json"], tmp_path / "lod1", crs="EPSG:32650", lod=1)
    assert one["tiles"] == 4


def test_implicit_tiling_errors_are_one_line(tmp_path):
    """A missing subtree file and an unknown subdivision scheme: one line naming the file, nothing written."""
    from tilesets import build_implicit_tileset
    build_implicit_tileset(tmp_path / "ts")
    (tmp_path / "ts" / "subtrees" / "2_1_1.subtree").unlink()
    with pytest.raises(WhugenError, match=r"subtree .*2_1_1\.subtree cannot be read") as e:
        import_scene([tmp_path / "ts" / "tileset.json"], tmp_path / "store", crs="EPSG:32650")
    assert "\n" not in str(e.value) and not (tmp_path / "store").exists()
    doc = json.loads((tmp_path / "ts" / "tileset.json").read_text())
    doc["root"]["implicitTiling"]["subdivisionScheme"] = "HEXTREE"
    (tmp_path / "ts" / "hex.json").write_text(json.dumps(doc))
    with pytest.raises(WhugenError, match=r"hex.json: implicitTiling's subdivisionScheme must be QUADTREE or OCTREE"):
        import_scene([tmp_path / "ts" / "hex.json"], tmp_path / "store", crs="EPSG:32650")


def test_a_region_reads_only_the_tiles_that_meet_it(tmp_path):
    """#41 item 11: --region (the scene's CRS) takes the leaves whose volumes meet it, and nothing else is
    read: every other content file is deleted first; the report counts the files, bytes and tiles cut off."""
    from tilesets import build_quadtree_tileset
    made = build_quadtree_tileset(tmp_path / "ts", size_m=800.0, levels=3)
    E0, N0 = ORIGIN_UTM[:2]
    box = (E0 - 190.0, N0 - 90.0, E0 + 15.0, N0 + 30.0)           # local x -190..15, y -90..30
    want = {k for k, (x0, y0, side) in made.items() if k[0] == 3 and x0 <= 15.0 + 0.5 and x0 + side >= -190.0 - 0.5
            and y0 <= 30.0 + 0.5 and y0 + side >= -90.0 - 0.5}
    assert len(want) == 3 * 2
    for (lv, i, j) in made:
        if (lv, i, j) not in want:
            (tmp_path / "ts" / "t" / f"{lv}_{i}_{j}.glb").unlink()
    res = import_scene([tmp_path / "ts" / "tileset.json"], tmp_path / "store", region=box)
    assert res["tiles"] == len(want) and res["failed_tiles"] == []
    r = res["region"]
    assert r["contents"] == len(want) and r["pruned_tiles"] > 0
    assert r["bytes"] == sum((tmp_path / "ts" / "t" / f"{lv}_{i}_{j}.glb").stat().st_size for lv, i, j in want)
    meta = json.loads((tmp_path / "store" / "scene.json").read_text())
    assert sorted(Path(p).name for p in meta["sources"]) == sorted(f"{lv}_{i}_{j}.glb" for lv, i, j in want)
    lonlat = import_scene([tmp_path / "ts" / "tileset.json"], tmp_path / "ll", region_lonlat=_lonlat_box(box))
    assert lonlat["tiles"] >= len(want)


def _lonlat_box(box):
    from pyproj import Transformer
    tr = Transformer.from_crs("EPSG:32650", "EPSG:4326", always_xy=True)
    lon, lat = tr.transform([box[0], box[2]], [box[1], box[3]])
    return (lon[0] + 1e-6, lat[0] + 1e-6, lon[1] - 1e-6, lat[1] - 1e-6)


def test_a_plan_picks_its_footprint_and_its_level(tmp_path):
    """--plan: a flight planned in the frame of --origin takes the tiles under its footprints plus the margin,
    at the level its GSD can show (the leaves here: geometric error 0 <= 0.1 m); without --origin, one line."""
    import subprocess
    import sys

    from tilesets import build_quadtree_tileset
    made = build_quadtree_tileset(tmp_path / "ts", size_m=800.0, levels=3)
    plan = tmp_path / "plan.yaml"
    r = subprocess.run([sys.executable, "-m", "whugen", "plan", "--area", "-150,-60,-20,40", "--height", "150",
                        "--gsd", "0.1", "--strips", "1", "--ground-z", "0", "-o", str(plan)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    from whugen.flight import FlightPlan
    from whugen.steps.dsm import plan_area
    x0, y0, x1, y1 = plan_area(FlightPlan.load(plan))
    m = 20.0
    want = {k for k, (a, b, side) in made.items() if k[0] == 3 and a <= x1 + m and a + side >= x0 - m
            and b <= y1 + m and b + side >= y0 - m}
    res = import_scene([tmp_path / "ts" / "tileset.json"], tmp_path / "store", plan=plan, origin=list(ORIGIN_UTM),
                       margin_m=m)
    assert res["tiles"] == len(want) and 0 < len(want) < 64
    r = subprocess.run([sys.executable, "-m", "whugen", "scene", "import", str(tmp_path / "ts" / "tileset.json"),
                        "--plan", str(plan), "-o", str(tmp_path / "no")], capture_output=True, text=True)
    assert r.returncode != 0 and len(r.stderr.strip().splitlines()) == 1 and "--origin" in r.stderr
    assert not (tmp_path / "no").exists()
