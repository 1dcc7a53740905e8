"""The authors' RED-Net (their PyTorch code and checkpoint layout): a checkpoint made here from random weights
in their key layout loads by its keys alone, every tensor has the shape their table gives, a convolution with
BatchNorm in eval mode and one GRU step agree with numpy by hand, their plane rule and soft-argmin hold, and
`whugen validate --checkpoint` runs it their way and judges the set with whugen's thresholds."""
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from whugen import WhugenError  # noqa: E402
from whugen.rednet.authors import AuthorsRedNet  # noqa: E402
from whugen.rednet.geometry import plane_count  # noqa: E402
from whugen.rednet.infer import load_checkpoint, sweep  # noqa: E402
from whugen.rednet.model import count_parameters  # noqa: E402

#: their checkpoint's tensors (after "module."), as their code builds them
FEATURE = {"conv0_0": (8, 3, 3), "conv0_1": (8, 8, 3), "conv1_0": (16, 8, 5), "conv1_1": (16, 16, 3)}
GRUS = {1: (16, 8), 2: (16, 16), 3: (32, 32), 4: (64, 64)}


def expected_shapes() -> dict:
    out = {}
    for name, (cout, cin, k) in FEATURE.items():
        out[f"feature.{name}.conv.weight"] = (cout, cin, k, k)
        for t in ("weight", "bias", "running_mean", "running_var"):
            out[f"feature.{name}.bn.{t}"] = (cout,)
        out[f"feature.{name}.bn.num_batches_tracked"] = ()
    out["feature.conv1_2.weight"], out["feature.conv1_2.bias"] = (16, 16, 3, 3), (16,)
    r = "cost_regularization"
    for name, (cout, cin) in {"conv1": (16, 16), "conv2": (32, 16), "conv3": (64, 32)}.items():
        out[f"{r}.{name}.conv.weight"] = (cout, cin, 3, 3)
    for name, (cin, cout) in {"upconv3": (64, 32), "upconv2": (32, 16), "upconv1": (16, 8)}.items():
        out[f"{r}.{name}.conv.weight"] = (cin, cout, 3, 3)
    out[f"{r}.upconv2d.weight"], out[f"{r}.upconv2d.bias"] = (8, 1, 3, 3), (1,)
    for k, (cin, h) in GRUS.items():
        g = f"{r}.conv_gru{k}"
        out[f"{g}.gate_conv.weight"], out[f"{g}.gate_conv.bias"] = (2 * h, cin + h, 3, 3), (2 * h,)
        out[f"{g}.output_conv.weight"], out[f"{g}.output_conv.bias"] = (h, cin + h, 3, 3), (h,)
        for n in ("reset_gate_norm", "update_gate_norm", "output_norm"):
            out[f"{g}.{n}.weight"], out[f"{g}.{n}.bias"] = (h,), (h,)
    return out


def authors_checkpoint(path, seed=0):
    """A checkpoint as their training script saves it: a DataParallel state dict of random weights (and
    BatchNorm statistics that are not the identity), under 'model', beside 'epoch' and 'optimizer'."""
    torch.manual_seed(seed)
    shapes = expected_shapes()
    state = {}
    for k, shape in shapes.items():
        if k.endswith("num_batches_tracked"):
            state[k] = torch.tensor(1000)
        elif k.endswith("running_var"):
            state[k] = torch.rand(shape) + 0.5
        else:
            state[k] = torch.randn(shape) * 0.2
    torch.save({"epoch": 5, "model": {f"module.{k}": v for k, v in state.items()}, "optimizer": {}}, path)
    return state


def conv2d_np(x, w, b=None, stride=1, pad=1):
    """A plain convolution (cross-correlation) in numpy: x (C, H, W), w (O, C, k, k)."""
    c, h, wd = x.shape
    o, _, k, _ = w.shape
    xp = np.pad(x, ((0, 0), (pad, pad), (pad, pad)))
    ho, wo = (h + 2 * pad - k) // stride + 1, (wd + 2 * pad - k) // stride + 1
    out = np.zeros((o, ho, wo))
    for i in range(ho):
        for j in range(wo):
            patch = xp[:, i * stride:i * stride + k, j * stride:j * stride + k]
            out[:, i, j] = np.tensordot(w, patch, axes=([1, 2, 3], [0, 1, 2]))
    return out + (b[:, None, None] if b is not None else 0)


def group_norm1_np(x, gamma, beta, eps=1e-5):
    m, v = x.mean(), x.var()
    return (x - m) / np.sqrt(v + eps) * gamma[:, None, None] + beta[:, None, None]


def sigmoid(x):
    return 1 / (1 + np.exp(-x))


def test_an_authors_checkpoint_loads_by_its_keys_with_every_shape(tmp_path):
    state = authors_checkpoint(tmp_path / "model_000005.ckpt")
    model = load_checkpoint(tmp_path / "model_000005.ckpt")
    assert isinstance(model, AuthorsRedNet) and not model.training
    got = {k: tuple(v.shape) for k, v in model.state_dict().items()}
    assert got == expected_shapes()
    assert sum(np.prod(s, dtype=int) for s in got.values()) == 354_989      # their file's numbers
    assert count_parameters(model) == 354_889
    for k, v in state.items():
        assert torch.equal(model.state_dict()[k], v), k
    # a key of theirs missing, or one of another shape: one line naming it
    bad = torch.load(tmp_path / "model_000005.ckpt", weights_only=False)
    del bad["model"]["module.feature.conv1_2.bias"]
    torch.save(bad, tmp_path / "cut.ckpt")
    with pytest.raises(WhugenError, match=r"cut\.ckpt: does not match the authors' RED-Net .* feature\.conv1_2\.bias"):
        load_checkpoint(tmp_path / "cut.ckpt")


def test_a_conv_with_batchnorm_and_one_gru_step_agree_with_numpy(tmp_path):
    state = authors_checkpoint(tmp_path / "m.ckpt", seed=4)
    model = load_checkpoint(tmp_path / "m.ckpt").double()
    S = {k: v.double().numpy() for k, v in state.items()}
    rng = np.random.default_rng(2)
    x = rng.normal(size=(3, 9, 10))
    # conv0_0: conv (no bias), BatchNorm with the running statistics, ReLU
    y = conv2d_np(x, S["feature.conv0_0.conv.weight"])
    bn = (y - S["feature.conv0_0.bn.running_mean"][:, None, None]) / np.sqrt(
        S["feature.conv0_0.bn.running_var"][:, None, None] + 1e-5)
    want = np.maximum(bn * S["feature.conv0_0.bn.weight"][:, None, None] + S["feature.conv0_0.bn.bias"][:, None, None], 0)
    with torch.no_grad():
        got = model.feature.conv0_0(torch.from_numpy(x)[None])[0].numpy()
    assert np.abs(got - want).max() < 1e-9
    # conv1_0: 5 x 5, stride 2
    y1 = conv2d_np(want, S["feature.conv0_1.conv.weight"])
    with torch.no_grad():
        t = model.feature.conv0_1.conv(torch.from_numpy(want)[None])[0].numpy()
    assert np.abs(t - y1).max() < 1e-9
    # one GRU step of conv_gru1 (16 in, 8 hidden) from a non-zero state
    g = "cost_regularization.conv_gru1"
    xi, h = rng.normal(size=(16, 6, 8)), rng.normal(size=(8, 6, 8))
    gates = conv2d_np(np.concatenate([xi, h]), S[f"{g}.gate_conv.weight"], S[f"{g}.gate_conv.bias"])
    r = sigmoid(group_norm1_np(gates[:8], S[f"{g}.reset_gate_norm.weight"], S[f"{g}.reset_gate_norm.bias"]))
    u = sigmoid(group_norm1_np(gates[8:], S[f"{g}.update_gate_norm.weight"], S[f"{g}.update_gate_norm.bias"]))
    cand = conv2d_np(np.concatenate([xi, r * h]), S[f"{g}.output_conv.weight"], S[f"{g}.output_conv.bias"])
    yv = np.tanh(group_norm1_np(cand, S[f"{g}.output_norm.weight"], S[f"{g}.output_norm.bias"]))
    want_h = u * h + (1 - u) * yv
    with torch.no_grad():
        got_h = model.cost_regularization.conv_gru1(torch.from_numpy(xi)[None], torch.from_numpy(h)[None])[0].numpy()
    assert np.abs(got_h - want_h).max() < 1e-9


def test_their_plane_rule_and_the_soft_argmin():
    # 500 .. 540 m at 0.1 m, doubled: 40 / 0.2 = 200 -> 32 * (6 + 1) = 224 planes, past 128: stretched
    itv, d = plane_count(500.0, 540.0, 0.1, 128, 2.0, "authors")
    assert d == 128 and itv == pytest.approx(0.2 * 224 / 128)
    assert plane_count(500.0, 510.0, 0.1, 128, 2.0, "authors") == (pytest.approx(0.2), 64)
    # the plane-by-plane expectation equals the softmax over all the logits
    torch.manual_seed(1)
    model = AuthorsRedNet().eval()
    images = torch.rand(1, 3, 3, 32, 64)
    K = torch.tensor([[-100.0, 0, 31.5], [0, 100.0, 15.5], [0, 0, 1]], dtype=torch.float64).repeat(1, 3, 1, 1)
    R = torch.eye(3, dtype=torch.float64).repeat(1, 3, 1, 1)
    C = torch.tensor([[0.0, 0, 100], [5.0, 0, 100], [-5.0, 0, 100]], dtype=torch.float64)[None]
    dmin, itv = torch.tensor([90.0], dtype=torch.float64), torch.tensor([0.5], dtype=torch.float64)
    x = model.standardise(images)
    with torch.no_grad():
        feats, sw = model.prepare(x, K, R, C)
        logits, state = [], None
        for k in range(16):
            lg, state = model.plane(feats, sw, dmin + k * itv, state)
            logits.append(lg)
    p = torch.softmax(torch.stack(logits, 1).double(), 1)
    planes = (90.0 + 0.5 * torch.arange(16, dtype=torch.float64)).reshape(1, -1, 1, 1)
    depth, prob = sweep(model, x, K, R, C, dmin, itv, 16)
    assert torch.allclose(depth.double(), (p * planes).sum(1), atol=1e-4)
    assert torch.allclose(prob.double(), p.max(1).values, atol=1e-5)
    # their standardisation: per image and channel, the population std, as read (0-255)
    s = model.standardise(images)
    assert torch.allclose(s.mean(dim=(-2, -1)), torch.zeros(1, 3, 3), atol=1e-4)
    assert torch.allclose(s.std(dim=(-2, -1), unbiased=False), torch.ones(1, 3, 3), atol=1e-4)


def test_validate_with_an_authors_checkpoint_prints_the_four_metrics_and_judges(tmp_path, small_mvs, capsys):
    import shutil
    from whugen.cli import main
    authors_checkpoint(tmp_path / "model_000005.ckpt")
    data = tmp_path / "mvs"
    shutil.copytree(small_mvs[0], data)
    with pytest.raises(SystemExit) as e:
        main(["validate", str(data), "--checkpoint", str(tmp_path / "model_000005.ckpt"), "--max-tiles", "1"])
    out = capsys.readouterr().out
    for col in ("MAE m", "<0.6 m", "<3 int", "compl."):
        assert col in out
    # random weights: the numbers say nothing good, and the verdict is whugen's thresholds'
    assert (e.value.code == 1 and "validate: FAIL" in out) or (e.value.code == 0 and "validate: pass" in out)
    import json
    rep = json.loads((data / "validate_report.json").read_text())
    assert rep["thresholds"] == {"acc_0.6m_min": 0.6, "mae_m_max": 1.0}
    assert rep["ok"] == (e.value.code == 0)
