"""The WHU-OMVS layout from a rig's frames: files as the public readers take them (token positions, EXR through
OpenCV 4), crops equal to their frame windows, view pairs whose sources see the reference, masks and normals
against the depth, the predict layout, check failing broken sets, and careless use."""
import os
import shutil
import subprocess
import sys

import numpy as np
import pytest

from whugen import WhugenError
from whugen.dataset.check import check
from whugen.dataset.omvscheck import read_image_path, read_viewpair
from whugen.formats.exr import read_exr, write_exr
from whugen.formats.images import read_grey8_png, write_grey8_png
from whugen.formats.omvscam import read_omvs_camfile

RIG_FLIGHT = dict(strips=1, images_per_strip=4, width_px=640, height_px=480, gsd_m=0.2, height_agl_m=100.0,
                  forward_overlap=0.5, rig={"name": "oblique5", "cameras": {1: {"fy_px": 520.0}}})


@pytest.fixture(scope="module")
def rig_sets(tmp_path_factory, small_town_dir):
    from whugen.flight import FlightConfig, plan_flight
    from whugen.scene.core import Scene
    from whugen.steps.omvs import OmvsConfig, crop_omvs
    from whugen.steps.render import render_flight
    root = tmp_path_factory.mktemp("omvs")
    sc = Scene.load(small_town_dir)
    plan = plan_flight(FlightConfig(**RIG_FLIGHT), sc.bounds_xy, sc.ground_z_m)
    render_flight(sc, plan, root / "fs", scene_path=small_town_dir)
    res = crop_omvs(root / "fs", root / "omvs", OmvsConfig(tile_w=320, tile_h=160))
    pred = crop_omvs(root / "fs", root / "pred", OmvsConfig(predict=True))
    return root, res, pred


def _areas(omvs):
    for split in ("train", "test"):
        if (omvs / split / "index.txt").is_file():
            for a in (omvs / split / "index.txt").read_text().split():
                yield split, omvs / split / a


def test_layout_files_read_as_the_public_loaders_read_them(rig_sets):
    root, res, _ = rig_sets
    n_total = 0
    for split, area in _areas(root / "omvs"):
        ids = read_image_path(area / "info" / "image_path.txt")
        recs = read_viewpair(area / "info" / "viewpair.txt", ids)
        assert recs, area
        n_total += len(ids)
        for ref, srcs in recs[:10]:
            name = ids[ref][0]
            cam_id, stem = name.split("/")
            assert cam_id in "12345" and (area / "images" / f"{name}.png").is_file()
            w = (area / "cams" / f"{name}.txt").read_text().split()
            Twc = np.array(w[2:18], float).reshape(4, 4)
            K = np.array(w[18:27], float).reshape(3, 3)
            dmin, dmax, dint = map(float, w[27:30])
            np.testing.assert_array_equal(Twc[3], [0, 0, 0, 1])
            assert K[0, 1] == K[1, 0] == 0 and K[2].tolist() == [0, 0, 1] and K[0, 0] > 0 and K[1, 1] > 0
            if cam_id == "1":
                assert K[1, 1] == 520.0 and K[0, 0] == 500.0
            # the loader's projection: inverse of Twc with R flipped to XrightYdown, then K
            R = Twc[:3, :3] @ np.diag([1.0, -1.0, -1.0])
            T = np.eye(4)
            T[:3, :3], T[:3, 3] = R, Twc[:3, 3]
            Tcw = np.linalg.inv(T)
            dep = read_exr(area / "depths" / f"{name}.exr")
            mask = read_grey8_png(area / "masks" / f"{name}.png")
            assert dep.dtype == np.float32 and mask.dtype == np.uint8 and mask.shape == dep.shape
            v = dep[mask / 255.0 >= 0.5]
            assert dmin <= v.min() and v.max() <= dmax and dint == 0.1
            # a pixel back-projected with our camera lands where the loader's matrices put it
            oc = read_omvs_camfile(area / "cams" / f"{name}.txt")
            i, j = np.argwhere(mask == 255)[len(v) // 2]
            X = oc.camera.backproject(np.array([j]), np.array([i]), np.array([dep[i, j]]))[0]
            p = K @ (Tcw @ np.append(X, 1.0))[:3]
            assert p[0] / p[2] == pytest.approx(j, abs=1e-6) and p[1] / p[2] == pytest.approx(i, abs=1e-6)
            assert p[2] == pytest.approx(dep[i, j], rel=1e-6)       # z-depth along the camera's own axis
    assert n_total == sum(v["crops"] for v in res["splits"].values()) > 50


def test_sources_see_what_the_reference_sees_across_cameras(rig_sets):
    from whugen.depthgeom import reproject
    root, _, _ = rig_sets
    cross = 0
    for split, area in _areas(root / "omvs"):
        ids = read_image_path(area / "info" / "image_path.txt")
        for ref, srcs in read_viewpair(area / "info" / "viewpair.txt", ids)[:40]:
            r = read_omvs_camfile(area / "cams" / f"{ids[ref][0]}.txt")
            rd = read_exr(area / "depths" / f"{ids[ref][0]}.exr")
            for s, score in srcs[:2]:
                assert score >= 0.25
                cross += ids[ref][0].split("/")[0] != ids[s][0].split("/")[0]
                so = read_omvs_camfile(area / "cams" / f"{ids[s][0]}.txt")
                sd = read_exr(area / "depths" / f"{ids[s][0]}.exr")
                agree, dis, occl, landed, *_ = reproject(r.camera, rd, so.camera, sd, 0.3)
                assert agree >= 0.2 * (rd > 0).sum(), (ids[ref], ids[s])
    assert cross > 10         # a forward crop's sources include other cameras


@pytest.mark.skipif(not os.path.isdir(os.path.join(os.environ.get("WHUGEN_OPENCV4", ""), "cv2")),
                    reason="WHUGEN_OPENCV4 names no OpenCV 4 folder")
def test_opencv4_reads_depths_masks_and_normals_as_the_loaders_do(rig_sets):
    root, _, _ = rig_sets
    split, area = next(_areas(root / "omvs"))
    name = read_image_path(area / "info" / "image_path.txt")[0][0]
    code = ("import sys, cv2, numpy as np\n"
            "d = cv2.imread(sys.argv[1], cv2.IMREAD_UNCHANGED)\n"
            "m = np.array(cv2.imread(sys.argv[2], cv2.COLOR_BGR2GRAY)) / 255.\n"
            "d[m < 0.5] = 0\n"
            "n = cv2.imread(sys.argv[3], cv2.IMREAD_UNCHANGED)[..., ::-1]\n"
            "np.save(sys.argv[4], d); np.save(sys.argv[5], n)\n")
    env = dict(os.environ, OPENCV_IO_ENABLE_OPENEXR="1", PYTHONPATH=os.environ["WHUGEN_OPENCV4"])
    out = root / "cv"
    out.mkdir(exist_ok=True)
    r = subprocess.run([sys.executable, "-c", code, str(area / "depths" / f"{name}.exr"),
                        str(area / "masks" / f"{name}.png"), str(area / "normals" / f"{name}.exr"),
                        str(out / "d.npy"), str(out / "n.npy")], capture_output=True, text=True, env=env)
    assert r.returncode == 0, r.stderr
    d = np.load(out / "d.npy")
    assert d.dtype == np.float32 and (d == read_exr(area / "depths" / f"{name}.exr")).all()
    n = np.load(out / "n.npy").astype(np.float64) * 2 - 1       # stored (n + 1) / 2
    valid = d > 0
    assert np.allclose(np.linalg.norm(n[valid], axis=-1), 1.0, atol=2e-3)


def test_the_sets_pass_check(rig_sets):
    root, _, _ = rig_sets
    for sub in ("fs", "omvs", "pred"):
        rep = check(root / sub)
        assert rep.ok, (sub, rep.failures())
    rep = check(root / "omvs")
    names = " ".join(c["check"] for c in rep.checks)
    for k in ("crops equal their windows", "masks are 255", "normals within", "reprojection agreement"):
        assert k in names


def test_predict_layout(rig_sets):
    root, _, pred = rig_sets
    src = root / "pred" / "source"
    ids = read_image_path(src / "image_path.txt")
    assert len(ids) == 20 and all(os.path.isabs(p) and os.path.isfile(p) for _, p in ids.values())
    rows = [ln.split() for ln in (src / "image_info.txt").read_text().splitlines() if not ln.startswith("#")]
    assert len(rows) == 20 and all(len(r) == 17 for r in rows)
    assert len((src / "image_info.txt").read_text().splitlines()) == 24         # four header lines
    cams = [ln.split() for ln in (src / "camera_info.txt").read_text().splitlines() if not ln.startswith("#")]
    assert [c[0] for c in cams] == ["1", "2", "3", "4", "5"] and cams[0][5] == "520.0"
    # image_info's pose is the frame's camera
    from whugen.flight import FlightPlan
    plan = FlightPlan.load(root / "fs" / "plan.yaml")
    r0 = rows[0]
    cam = plan.camera(f"{r0[16].split('/')[1]}-{r0[16].split('/')[0]}")
    np.testing.assert_allclose(np.array(r0[2:11], float).reshape(3, 3), cam.Rwc, atol=1e-12)
    np.testing.assert_allclose(np.array(r0[11:14], float), cam.C_world, atol=1e-9)
    assert pred["dsm"] and (root / "pred" / "GT" / "GT_DSM" / "dsm" / "0_0.tif").is_file()
    d = read_exr(root / "pred" / "GT" / "GT_Depths" / "3" / f"{r0[16].split('/')[1]}.exr")
    assert d.shape == (480, 640)


def test_check_fails_broken_omvs_sets(rig_sets, tmp_path):
    root, _, _ = rig_sets
    bad = tmp_path / "omvs"
    shutil.copytree(root / "omvs", bad)
    holes = [(split, area, n) for split, area in _areas(bad)
             for n, _ in read_image_path(area / "info" / "image_path.txt").values()
             if (read_grey8_png(area / "masks" / f"{n}.png") == 0).any()]
    split, area, name = holes[0]            # a crop that sees sky: its mask marks it
    m = read_grey8_png(area / "masks" / f"{name}.png")
    write_grey8_png(area / "masks" / f"{name}.png", np.full_like(m, 255))
    assert any("masks are 255" in f["check"] for f in check(bad).failures())
    shutil.rmtree(bad)
    shutil.copytree(root / "omvs", bad)
    for p in (area / "depths").rglob("*.exr"):      # every depth 5 % too far: the views disagree
        write_exr(p, read_exr(p) * np.float32(1.05))
    fails = " ".join(f["check"] for f in check(bad).failures())
    assert "reprojection agreement" in fails or "depth range" in fails
    shutil.rmtree(bad)
    shutil.copytree(root / "omvs", bad)
    (area / "info" / "viewpair.txt").write_text("3\n0\n1 99999 0.5\n")
    assert any("info files" in f["check"] for f in check(bad).failures())


def test_careless_use(rig_sets, tmp_path, small_fullsize):
    from whugen.steps.omvs import OmvsConfig, crop_omvs
    from whugen.steps.crop import crop
    root, _, _ = rig_sets
    with pytest.raises(WhugenError, match="nadir flight"):
        crop_omvs(small_fullsize, tmp_path / "x", OmvsConfig())
    with pytest.raises(WhugenError, match="crop --layout omvs"):
        crop(root / "fs", tmp_path / "y")
    out = tmp_path / "o"
    crop_omvs(root / "fs", out, OmvsConfig(tile_w=320, tile_h=160))
    again = crop_omvs(root / "fs", out, OmvsConfig(tile_w=320, tile_h=160))
    assert again["cropped"] == 0
    with pytest.raises(WhugenError, match="settings"):
        crop_omvs(root / "fs", out, OmvsConfig(tile_w=256, tile_h=160))
    # a lost crop is made again on a re-run
    split, area = next(_areas(out))
    victim = sorted((area / "depths").rglob("*.exr"))[0]
    before = victim.read_bytes()
    victim.unlink()
    res = crop_omvs(root / "fs", out, OmvsConfig(tile_w=320, tile_h=160))
    assert res["cropped"] == 1 and victim.read_bytes() == before
    # windows never leave the frame: a frame that is not a whole number of crops keeps its full crops only
    from whugen.steps.omvs import crop_grid
    assert crop_grid(650, 480, 320, 160) == [(r, c, c * 320, r * 160) for r in range(3) for c in range(2)]
    with pytest.raises(WhugenError, match="tile_w must be an integer"):
        OmvsConfig(tile_w=0).validate()


def test_rednet_geometry_warps_oblique_crops_onto_each_other(rig_sets):
    """The network's plane-sweep warp (fx != fy, tilted cameras, per-crop principal points), driven by the
    ground-truth depth, brings a source crop onto its reference: far closer than a 3 px control."""
    torch = pytest.importorskip("torch")
    from whugen.rednet.data import OMVSDataset
    from whugen.rednet.geometry import sweep_cameras, warp, warp_coefficients
    root, _, _ = rig_sets
    ds = OMVSDataset(root / "omvs", n_views=2)
    errs, ctrl, cams = [], [], set()
    for i in range(0, len(ds), max(1, len(ds) // 12)):
        s = ds[i]
        ref = ds.samples[i]
        cams.add((ref.names[0].split("/")[0], ref.names[1].split("/")[0]))
        K, R, C, zs = sweep_cameras(s["K"][None], s["Rwc"][None], s["C"][None], scale=1.0)
        H, W = s["images"].shape[-2:]
        A, b, zsrc = warp_coefficients((K[:, 0], R[:, 0], C[:, 0], zs), (K[:, 1], R[:, 1], C[:, 1], zs), H, W)
        d = s["depth_m"].to(torch.float64).reshape(1, 1, -1)
        ph = d * A + b
        z = ph[:, 2]
        valid = (s["depth_m"].reshape(1, -1) > 0) & (z * zsrc > 0)
        for shift, out in ((0.0, errs), (3.0, ctrl)):
            u = ph[:, 0] / z + shift
            v = ph[:, 1] / z
            grid = torch.stack([u / ((W - 1) / 2) - 1, v / ((H - 1) / 2) - 1], -1).reshape(1, H, W, 2)
            w = warp(s["images"][1:2], grid)[0]
            inside = valid.reshape(H, W) & (u.reshape(H, W) >= 0) & (u.reshape(H, W) <= W - 1) \
                & (v.reshape(H, W) >= 0) & (v.reshape(H, W) <= H - 1)
            if inside.sum() > 500:
                out.append(float((w - s["images"][0]).abs().mean(0)[inside].mean()))
    # (occluded pixels are in both: the bar is the per-pair one of whugen check)
    assert len(errs) >= 5 and np.mean(errs) < 0.6 * np.mean(ctrl), (np.mean(errs), np.mean(ctrl))
    assert any(a != b for a, b in cams)           # across cameras too


def test_rednet_eval_and_predict_run_on_the_omvs_layout(rig_sets, tmp_path):
    pytest.importorskip("torch")
    from whugen.rednet.infer import evaluate
    root, _, _ = rig_sets
    res = evaluate(root / "omvs", max_tiles=1, max_d=32, n_views=3, output=tmp_path / "pred")
    allm = res["rows"]["all"]
    assert allm["images"] == 1 and 0.0 <= allm["acc_0.6m"] <= 1.0 and np.isfinite(allm["mae_m"])
    got = list((tmp_path / "pred").rglob("*_depth.pfm"))
    assert len(got) == 1


def test_validate_on_an_omvs_set_reports_without_a_verdict(rig_sets, capsys):
    pytest.importorskip("torch")
    from test_cli import run
    root, _, _ = rig_sets
    code, out, err = run(["validate", root / "omvs", "--max-tiles", 1, "--max-d", 32, "--quiet"], capsys)
    assert code == 0, err
    assert "validate: not judged" in out and (root / "omvs" / "validate_report.json").is_file()


def test_a_view_selection_nothing_passes_leaves_nothing_written(rig_sets, tmp_path):
    """#40 item 6: --min-share 1 is known to leave every area empty only once the crops are scored: the
    refusal leaves no crop and no crop.json behind, so the folder takes the default next."""
    from whugen.steps.omvs import OmvsConfig, crop_omvs
    root, _, _ = rig_sets
    for out in (tmp_path / "new", tmp_path / "empty"):
        if out.name == "empty":
            out.mkdir()
        with pytest.raises(WhugenError, match=r"over --min-share 1 .* lower --min-share"):
            crop_omvs(root / "fs", out, OmvsConfig(tile_w=320, tile_h=160, min_share=1.0))
        left = sorted(p.name for p in out.iterdir() if p.name != ".whugen.lock") if out.exists() else None
        assert left is None if out.name == "new" else left == [], left      # the lock file stays, by design
        res = crop_omvs(root / "fs", out, OmvsConfig(tile_w=320, tile_h=160))
        assert res["cropped"] > 0


@pytest.mark.parametrize("text,needle", [("", "empty"), ("4\n5\n", "not a view pair list"), ("0\n5\n", "not a view")])
def test_a_rig_set_with_a_broken_viewpair_names_the_file(rig_sets, tmp_path, text, needle):
    """#40 item 9: the rig's full-size viewpair.txt emptied or cut: the check names the file."""
    root, _, _ = rig_sets
    fs = tmp_path / "fs"
    shutil.copytree(root / "fs", fs)
    (fs / "viewpair.txt").write_text(text)
    rep = check(fs)
    bad = [f for f in rep.failures() if f["check"] == "viewpair.txt"]
    assert not rep.ok and bad and str(fs / "viewpair.txt") in bad[0]["detail"] and needle in bad[0]["detail"]
    assert not any("no point lands" in f["detail"] for f in rep.failures())
