"""RED-Net: parameter count, the warp's geometry, the constant-memory loop, training, metrics, errors."""
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from whugen import WhugenError  # noqa: E402
from whugen.camera import Camera  # noqa: E402
from whugen.rednet.data import MVSDataset, camera_arrays, standardise  # noqa: E402
from whugen.rednet.geometry import (PlaneSweep, camera_matrices, plane_count, sweep_cameras,  # noqa: E402
                                    warp, warp_coefficients, warp_grid)
from whugen.rednet.infer import load_checkpoint, sweep  # noqa: E402
from whugen.rednet.metrics import average, image_metrics  # noqa: E402
from whugen.rednet.model import RedNet, count_parameters  # noqa: E402
from whugen.rednet.train import TrainConfig, save_checkpoint, train  # noqa: E402

from conftest import plane_scene  # noqa: E402


def _conv(cin, cout, k, bias=True):
    return cin * cout * k * k + (cout if bias else 0)


def test_parameter_count_matches_the_spec_table():
    gn = lambda c: 2 * c   # noqa: E731
    feat = (_conv(3, 8, 3, False) + gn(8) + _conv(8, 8, 3, False) + gn(8) + _conv(8, 16, 5, False) + gn(16)
            + _conv(16, 16, 3, False) + gn(16) + _conv(16, 16, 3))
    gru = lambda cin, h: _conv(cin + h, 2 * h, 3, False) + _conv(cin + h, h, 3, False) + 3 * gn(h)   # noqa: E731
    grus = gru(16, 8) + gru(16, 16) + gru(32, 32) + gru(64, 64)
    enc = _conv(16, 16, 3) + _conv(16, 32, 3) + _conv(32, 64, 3)
    dec = _conv(64, 32, 3) + _conv(32, 16, 3) + _conv(16, 8, 3) + _conv(8, 1, 3)
    n = count_parameters(RedNet())
    assert n == feat + grus + enc + dec
    assert abs(n - 355_000) / 355_000 < 0.01


def test_plane_count_rule():
    # 500.0 .. 540.0 at 0.1 m: 401 planes -> 408 (a multiple of 8)
    assert plane_count(500.0, 540.0, 0.1) == (pytest.approx(0.1), 408)
    # doubled interval: 201 -> 208
    assert plane_count(500.0, 540.0, 0.1, interval_scale=2.0) == (pytest.approx(0.2), 208)
    # past max_d the interval is stretched so max_d planes cover the range
    itv, d = plane_count(500.0, 540.0, 0.1, max_d=128)
    assert d == 128 and itv == pytest.approx(40.0 / 127)
    assert 500.0 + (d - 1) * itv == pytest.approx(540.0)
    with pytest.raises(WhugenError):
        plane_count(540.0, 500.0, 0.1)


def _tilted_cameras():
    ref = Camera.from_angles(0.02, -0.03, 0.4, (3.0, -2.0, 550.0), 1375.0, 60.3, 33.7, 128, 64)
    src = Camera.from_angles(-0.015, 0.025, 0.38, (16.4, 1.5, 548.0), 1375.0, 71.1, 28.2, 128, 64)
    return ref, src


def _grid(ref, src, convention, depth):
    mats = [camera_matrices(c, convention) for c in (ref, src)]
    t = lambda a: torch.as_tensor(a, dtype=torch.float64)[None]   # noqa: E731
    A, b, zs = warp_coefficients(*[(t(K), t(R), t(C), z) for K, R, C, z in mats], ref.height, ref.width)
    return warp_grid(A, b, zs, depth, ref.height, ref.width)


def test_both_camera_conventions_give_the_same_warp_and_the_hand_projection():
    ref, src = _tilted_cameras()
    for depth in (530.0, 551.5):
        g_photo = _grid(ref, src, "photo", depth)
        g_cv = _grid(ref, src, "opencv", depth)
        assert torch.allclose(g_photo, g_cv, atol=1e-6)
        # independent math: back-project a reference pixel to the depth, project it into the source by hand
        for u, v in ((0, 0), (97, 41), (127, 63)):
            X = ref.backproject(np.array([u], float), np.array([v], float), np.array([depth]))[0]
            Xc = src.Rwc.T @ (X - src.C_world)
            us = src.x0_px - src.f_px * Xc[0] / Xc[2]
            vs = src.y0_px + src.f_px * Xc[1] / Xc[2]
            gx, gy = g_photo[0, v, u].double().tolist()
            assert (gx + 1) * (ref.width - 1) / 2 == pytest.approx(us, abs=2e-3)
            assert (gy + 1) * (ref.height - 1) / 2 == pytest.approx(vs, abs=2e-3)


def test_batched_sweep_cameras_match_camera_matrices():
    ref, src = _tilted_cameras()
    K, R, C = (torch.as_tensor(np.stack(a))[None] for a in zip(*(camera_arrays(_cf(c)) for c in (ref, src))))
    for conv in ("photo", "opencv"):
        Kb, Rb, Cb, z = sweep_cameras(K, R, C, conv, scale=0.5)
        Ks, Rs, Cs, zs = camera_matrices(src, conv, scale=0.5)
        assert np.allclose(Kb[0, 1].numpy(), Ks) and np.allclose(Rb[0, 1].numpy(), Rs) and z == zs


def _cf(cam):
    from whugen.formats.camfile import CamFile
    return CamFile(cam, 500.0, 560.0)


@pytest.fixture(scope="module")
def planar_pair():
    """A finely textured plane at z = 0 seen by a nadir reference and a tilted, shifted source."""
    rng = np.random.default_rng(5)
    tex = rng.integers(0, 256, (1024, 1024, 3)).astype(np.uint8)
    import cv2
    tex = cv2.GaussianBlur(tex, (0, 0), 1.0)
    sc = plane_scene(0.0, half_m=60.0, texture=tex)           # 0.12 m texels
    from whugen.render import render_frame
    ref = Camera.nadir((0.0, 0.0, 550.0), 5500.0, 256, 128)
    src = Camera.from_angles(0.002, -0.003, 0.05, (10.0, 1.0, 551.0), 5500.0, 130.0, 60.0, 256, 128)
    return ref, src, render_frame(sc, ref), render_frame(sc, src)


def test_warping_with_the_true_plane_reproduces_the_reference(planar_pair):
    ref, src, fr_ref, fr_src = planar_pair
    assert np.allclose(fr_ref.depth_m, 550.0, atol=1e-3)
    img_ref = torch.from_numpy(fr_ref.rgb).permute(2, 0, 1).float()[None] / 255
    img_src = torch.from_numpy(fr_src.rgb).permute(2, 0, 1).float()[None] / 255
    K, R, C = (torch.as_tensor(np.stack(a))[None] for a in zip(*(camera_arrays(_cf(c)) for c in (ref, src))))
    errs = {}
    for conv in ("photo", "opencv"):
        sw = PlaneSweep(*sweep_cameras(K, R, C, conv, scale=1.0), 128, 256)
        for depth in (550.0, 540.0, 560.0):
            out = warp(img_src, sw.grids(torch.tensor([depth], dtype=torch.float64))[0])
            inside = out.sum(1)[0] > 0
            errs[conv, depth] = float((out - img_ref).abs().sum(1)[0][inside].mean())
    assert errs["photo", 550.0] == pytest.approx(errs["opencv", 550.0], abs=1e-5)
    assert errs["photo", 550.0] < 0.04                       # the same image, up to interpolation
    # 10 m off the plane moves the warp by f*B*10/550^2 ~ 1.8 px: far worse
    assert errs["photo", 550.0] < 0.3 * min(errs["photo", 540.0], errs["photo", 560.0])


def _random_inputs(h=64, w=128, views=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    images = torch.rand(1, views, 3, h, w, generator=g)
    cams = [Camera.nadir((dx, 0.0, 550.0), 5500.0, w, h) for dx in (0.0, 53.76, -53.76)[:views]]
    K, R, C = (torch.as_tensor(np.stack(a))[None] for a in zip(*(camera_arrays(_cf(c)) for c in cams)))
    return standardise(images), K, R, C


def test_plane_by_plane_loop_equals_the_full_softmax():
    torch.manual_seed(3)
    model = RedNet().eval()
    images, K, R, C = _random_inputs()
    dmin = torch.tensor([540.0], dtype=torch.float64)
    itv = torch.tensor([0.2], dtype=torch.float64)
    with torch.no_grad():
        logits = model(images, K, R, C, dmin, itv, 24)
    prob_full = torch.softmax(logits, 1)
    p_max, k_max = prob_full.max(1)
    depth, prob = sweep(model, images, K, R, C, dmin, itv, 24)
    assert torch.allclose(depth, (540.0 + k_max.double() * 0.2).float())
    assert torch.allclose(prob, p_max, atol=1e-5)
    # huge logits would overflow a bare exp; the running log-sum-exp does not
    with torch.no_grad():
        model.regulariser.out.bias.fill_(1e4)
    depth, prob = sweep(model, images, K, R, C, dmin, itv, 24)
    assert torch.isfinite(prob).all() and (prob > 0).all() and (prob <= 1).all()


def test_metrics_on_a_hand_made_prediction():
    gt = np.array([[500.0, 500.0, 500.0, 500.0], [500.0, 500.0, 0.0, 500.0]])
    pred = np.array([[500.1, 500.5, 501.0, 520.0], [500.0, 0.0, 510.0, 499.8]])
    m = image_metrics(pred, gt, 0.1)
    # valid: 7 pixels; estimates on 6; errors 0.1, 0.5, 1.0, 20 (cut at 10 m), 0, 0.2
    assert m["pixels"] == 7
    assert m["mae_m"] == pytest.approx((0.1 + 0.5 + 1.0 + 0.0 + 0.2) / 5)
    assert m["acc_0.6m"] == pytest.approx(4 / 7)               # 0.1, 0.5, 0, 0.2
    assert m["acc_3int"] == pytest.approx(3 / 7)               # 0.1, 0, 0.2 (<= 0.3 m)
    assert m["completeness"] == pytest.approx(6 / 7)
    avg = average([m, image_metrics(gt, gt, 0.1)])
    assert avg["images"] == 2 and avg["mae_m"] == pytest.approx(m["mae_m"] / 2)
    assert avg["acc_0.6m"] == pytest.approx((4 / 7 + 1) / 2)


def test_a_few_dozen_steps_on_one_tile_reduce_the_loss(small_mvs, tmp_path):
    root, _ = small_mvs
    one = tmp_path / "one"
    split = root / "train" if (root / "train" / "index.txt").is_file() else root / "test"
    ds = MVSDataset(split, n_views=3)
    unit, tile = ds.samples[len(ds) // 2].unit, ds.samples[len(ds) // 2].tile
    for sub in ("Images", "Cams", "Depths"):
        for v in range(5):
            d = one / sub / unit / str(v)
            d.mkdir(parents=True)
            ext = "txt" if sub == "Cams" else "png"
            shutil.copy(split / sub / unit / str(v) / f"{tile}.{ext}", d)
    (one / "index.txt").write_text(unit + "\n")
    shutil.copy(split / "pair.txt", one / "pair.txt")
    # the small set flies at 0.25 m GSD: planes 20 intervals (2 m) apart move ~0.3 px in the sources
    cfg = TrainConfig(data=str(one), split=None, steps=60, n_planes=24, interval_scale=20.0, planes="camfile",
                      lr=1e-3, seed=1, save_every=60, log_every=10, jitter=False)
    res = train(cfg, tmp_path / "run", device="cpu")
    h = [r["loss"] for r in res["history"]]
    assert len(h) == 6 and all(math.isfinite(x) for x in h)
    assert h[-1] < 0.75 * h[0], h
    # the run resumes: asking for 70 steps runs 10 more from the checkpoint
    cfg.steps = 70
    res2 = train(cfg, tmp_path / "run", device="cpu")
    assert res2["steps"] == 70 and res2["history"][:6] == res["history"]
    assert load_checkpoint(tmp_path / "run" / "last.pt") is not None


def test_bad_inputs_give_one_line_errors(tmp_path, small_mvs):
    root, _ = small_mvs
    with pytest.raises(WhugenError, match="not a multi-view set.*index.txt"):
        MVSDataset(tmp_path)
    # tiles whose size is not divisible by 16
    bad = tmp_path / "odd"
    split = root / ("train" if (root / "train").is_dir() else "test")
    shutil.copytree(split, bad / "train")
    import cv2
    p = next((bad / "train" / "Images").glob("*/1/*.png"))        # a reference view's tile
    cv2.imwrite(str(p), cv2.imread(str(p))[:, :250])
    ds = MVSDataset(bad, n_views=3)
    ref = next(s for s in ds.samples if s.unit == p.parent.parent.name and s.tile == p.stem)
    with pytest.raises(WhugenError, match="divisible by 16"):
        ds.load(ref)
    # a checkpoint that does not match the model
    m = torch.nn.Sequential(torch.nn.Conv2d(3, 8, 3))
    ck = tmp_path / "other.pt"
    torch.save({"state_dict": m.state_dict()}, ck)
    with pytest.raises(WhugenError, match="does not match RED-Net") as e:
        load_checkpoint(ck)
    assert "\n" not in str(e.value)
    (tmp_path / "junk.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(WhugenError, match="not a PyTorch checkpoint"):
        load_checkpoint(tmp_path / "junk.pt")
    wrong = RedNet()
    sd = wrong.state_dict()
    sd["regulariser.out.weight"] = torch.zeros(8, 2, 3, 3)
    torch.save({"state_dict": sd}, ck)
    with pytest.raises(WhugenError, match="wrong shape.*regulariser.out.weight"):
        load_checkpoint(ck)
    save_checkpoint(tmp_path / "ok.pt", RedNet(), TrainConfig(), 0, weights_only=True)
    assert isinstance(load_checkpoint(tmp_path / "ok.pt"), RedNet)


@pytest.fixture(scope="module")
def whu_like_mvs(tmp_path_factory, small_town):
    """Three-view tiles of the small town (its aerial look) at the paper's 550 m and 0.1 m GSD, lit by the
    default sun as `whugen render` lights it: the bundled model's domain."""
    from whugen.flight import FlightConfig, plan_flight
    from whugen.render.lighting import DEFAULT_SUN
    from whugen.steps.crop import CropConfig, crop
    from whugen.steps.render import RenderSettings, render_flight
    root = tmp_path_factory.mktemp("whu_like")
    plan = plan_flight(FlightConfig(strips=1, images_per_strip=3, width_px=1536, height_px=512),
                       small_town.bounds_xy, small_town.ground_z_m)
    render_flight(small_town, plan, root / "fs", RenderSettings(lighting=dict(DEFAULT_SUN)))
    crop(root / "fs", root / "mvs", CropConfig(views=3, tile_w=256, tile_h=128))
    return root / "mvs"


def _corrupt_principal_points(src, dst):
    """The classic tile-camera bug: the full image's principal point written into every tile's file."""
    import dataclasses

    from whugen.formats.camfile import read_camfile, write_camfile
    shutil.copytree(src, dst)
    for p in dst.rglob("Cams/*/*/*.txt"):
        cf = read_camfile(p)
        c = cf.camera
        full = Camera(c.Rwc, c.C_world, c.f_px, 767.5, 255.5, c.width, c.height)
        write_camfile(p, dataclasses.replace(cf, camera=full))


def test_validate_passes_a_sound_set_and_fails_corrupted_cameras(whu_like_mvs, tmp_path, capsys):
    from whugen.cli import main
    from whugen.rednet import BUNDLED_CHECKPOINT
    assert BUNDLED_CHECKPOINT.is_file() and BUNDLED_CHECKPOINT.stat().st_size < 4 << 20
    with pytest.raises(SystemExit) as e:
        main(["validate", str(whu_like_mvs), "--max-tiles", "2", "--quiet"])
    out = capsys.readouterr().out
    assert e.value.code == 0, out
    assert "validate: pass" in out
    assert (whu_like_mvs / "validate_errors.png").is_file() and (whu_like_mvs / "validate_report.json").is_file()
    bad = tmp_path / "bad"
    _corrupt_principal_points(whu_like_mvs, bad)
    with pytest.raises(SystemExit) as e:
        main(["validate", str(bad), "--max-tiles", "2", "--quiet"])
    out = capsys.readouterr().out
    assert e.value.code == 1 and "validate: FAIL" in out


def test_rednet_cli_predict_and_eval(whu_like_mvs, tmp_path, capsys):
    from whugen.cli import main
    from whugen.formats.images import read_pfm
    with pytest.raises(SystemExit) as e:
        main(["rednet", "predict", str(whu_like_mvs), "-o", str(tmp_path / "pred"), "--max-tiles", "1",
              "--interval-scale", "10", "--quiet"])
    assert e.value.code == 0
    depth = list((tmp_path / "pred").rglob("*_depth.pfm"))
    assert len(depth) == 1
    d = read_pfm(depth[0])
    p = read_pfm(str(depth[0]).replace("_depth.pfm", "_prob.pfm"))
    assert d.shape == (128, 256) and (d > 400).all() and ((p > 0) & (p <= 1)).all()
    assert Path(str(depth[0]).replace(".pfm", ".png")).is_file()
    with pytest.raises(SystemExit) as e:
        main(["rednet", "eval", str(whu_like_mvs), "--max-tiles", "1", "--interval-scale", "10", "--quiet",
              "--report", str(tmp_path / "m.json")])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert "MAE m" in out and "all" in out
    import json
    rows = json.loads((tmp_path / "m.json").read_text())["rows"]
    assert rows["all"]["images"] == 1 and 0 <= rows["all"]["acc_0.6m"] <= 1
    # a folder in the wrong layout is a one-line error
    with pytest.raises(SystemExit) as e:
        main(["rednet", "eval", str(tmp_path / "pred")])
    assert e.value.code == 2


def test_baselines_run_at_quarter_resolution():
    from whugen.rednet.baselines import MVSNet, RMVSNet
    images, K, R, C = _random_inputs()
    dmin = torch.tensor([540.0], dtype=torch.float64)
    itv = torch.tensor([0.5], dtype=torch.float64)
    for cls in (MVSNet, RMVSNet):
        torch.manual_seed(0)
        depth, prob = cls().eval().infer(images, K, R, C, dmin, itv, 16)
        assert depth.shape == (1, 16, 32) and prob.shape == (1, 16, 32)
        assert ((depth >= 540.0 - 1e-3) & (depth <= 540.0 + 15 * 0.5 + 1e-3)).all()
        assert ((prob > 0) & (prob <= 1 + 1e-5)).all()
    # MVSNet's sizes: the 8-layer feature net ends in 32 channels, the volume has 32 channels
    m = MVSNet()
    assert m.features[-1].out_channels == 32 and m.c0[0].in_channels == 32
    assert 300_000 < count_parameters(m) < 380_000
