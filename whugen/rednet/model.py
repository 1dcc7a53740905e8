"""RED-Net: a recurrent encoder-decoder that regularises one 2D cost map per depth plane
(Liu & Ji, CVPR 2020; the official TensorFlow code's choices, see docs/rednet.md).

Shapes for one 384 x 768 tile: features 16 x 192 x 384; per plane the cost (minus the variance of the
warped features over all views), conv-GRUs with 8/16/32/64 channels at 1/2, 1/4, 1/8, 1/16 of the input, a
decoder whose outputs are added to the GRU outputs of their scale, and a transposed conv to one full-size
logit map. About 355 k parameters.
"""
from __future__ import annotations

from .. import WhugenError
from . import require_torch
from .geometry import PlaneSweep, sweep_cameras, warp

torch = require_torch()
nn = torch.nn


def _gn(channels: int) -> nn.GroupNorm:
    return nn.GroupNorm(max(1, channels // 8), channels)


def conv_gn_relu(cin, cout, k=3, stride=1):
    return nn.Sequential(nn.Conv2d(cin, cout, k, stride, k // 2, bias=False), _gn(cout), nn.ReLU(inplace=True))


class FeatureNet(nn.Module):
    """3 -> 16 channels at half resolution, shared by all views."""

    def __init__(self):
        super().__init__()
        self.body = nn.Sequential(conv_gn_relu(3, 8), conv_gn_relu(8, 8), conv_gn_relu(8, 16, 5, 2),
                                  conv_gn_relu(16, 16), nn.Conv2d(16, 16, 3, 1, 1))

    def forward(self, x):
        return self.body(x)


class ConvGRU(nn.Module):
    """h' = u*h + (1-u)*c with [r, u] = sigmoid(norm(conv([x, h]))), c = tanh(norm(conv([x, r*h])))."""

    def __init__(self, cin: int, hidden: int, groups: int):
        super().__init__()
        self.hidden = hidden
        self.gates = nn.Conv2d(cin + hidden, 2 * hidden, 3, 1, 1, bias=False)
        self.cand = nn.Conv2d(cin + hidden, hidden, 3, 1, 1, bias=False)
        self.norm_r = nn.GroupNorm(groups, hidden)
        self.norm_u = nn.GroupNorm(groups, hidden)
        self.norm_c = nn.GroupNorm(groups, hidden)

    def forward(self, x, h):
        g = self.gates(torch.cat([x, h], 1))
        r = torch.sigmoid(self.norm_r(g[:, :self.hidden]))
        u = torch.sigmoid(self.norm_u(g[:, self.hidden:]))
        c = torch.tanh(self.norm_c(self.cand(torch.cat([x, r * h], 1))))
        return u * h + (1 - u) * c


def _deconv(cin, cout):
    return nn.ConvTranspose2d(cin, cout, 3, 2, padding=1, output_padding=1)


class CostRegulariser(nn.Module):
    """The recurrent encoder-decoder, one plane at a time; the state is the four GRU hidden maps."""

    def __init__(self):
        super().__init__()
        # layer norm (one group) for the 8- and 16-channel cells, 2 and 4 groups for 32 and 64
        self.gru1, self.gru2 = ConvGRU(16, 8, 1), ConvGRU(16, 16, 1)
        self.gru3, self.gru4 = ConvGRU(32, 32, 2), ConvGRU(64, 64, 4)
        self.enc1 = nn.Sequential(nn.Conv2d(16, 16, 3, 2, 1), nn.ReLU(inplace=True))
        self.enc2 = nn.Sequential(nn.Conv2d(16, 32, 3, 2, 1), nn.ReLU(inplace=True))
        self.enc3 = nn.Sequential(nn.Conv2d(32, 64, 3, 2, 1), nn.ReLU(inplace=True))
        self.dec3, self.dec2, self.dec1 = _deconv(64, 32), _deconv(32, 16), _deconv(16, 8)
        self.out = _deconv(8, 1)

    @staticmethod
    def initial_state(cost):
        """The four GRU states at the first plane: zeros of 8, 16, 32, 64 channels at 1, 1/2, 1/4, 1/8 of
        the cost map (the same for every RED-Net variant)."""
        b, _, h, w = cost.shape
        z = lambda c, s: cost.new_zeros(b, c, h // s, w // s)   # noqa: E731
        return (z(8, 1), z(16, 2), z(32, 4), z(64, 8))

    def forward(self, cost, state):
        h1, h2, h3, h4 = state
        h1 = self.gru1(cost, h1)
        e1 = self.enc1(cost)
        h2 = self.gru2(e1, h2)
        e2 = self.enc2(e1)
        h3 = self.gru3(e2, h3)
        e3 = self.enc3(e2)
        h4 = self.gru4(e3, h4)
        x = torch.relu(self.dec3(h4)) + h3
        x = torch.relu(self.dec2(x)) + h2
        x = torch.relu(self.dec1(x)) + h1
        return self.out(x)[:, 0], (h1, h2, h3, h4)


def variance_cost(ref_feat, warped):
    """Minus the variance over views (the reference included) of the features: (B, C, H, W)."""
    n = 1 + len(warped)
    s = ref_feat.clone()
    sq = ref_feat * ref_feat
    for w in warped:
        s = s + w
        sq = sq + w * w
    mean = s / n
    return -(sq / n - mean * mean)


def plane_cost(feats, sweep, depth_m):
    """The cost map of one depth plane: minus the variance of all views' features warped to it."""
    return variance_cost(feats[:, 0], [warp(feats[:, i + 1], g) for i, g in enumerate(sweep.grids(depth_m))])


class PlaneSweepNet(nn.Module):
    """What every RED-Net variant shares: features of all views at half resolution, a plane-sweep warp of
    them, and a cost regulariser stepped plane by plane. A variant names its feature net and regulariser
    (``feature_net``, ``cost_net``: its own attribute names make its checkpoint's keys)."""

    feature_scale = 0.5
    convention = "photo"

    @property
    def feature_net(self):
        raise NotImplementedError

    @property
    def cost_net(self):
        raise NotImplementedError

    def prepare(self, images, K, Rwc, C):
        b, v, _, h, w = images.shape
        if h % 16 or w % 16:
            raise WhugenError(f"RED-Net needs image sizes divisible by 16, got {w} x {h}")
        feats = self.feature_net(images.reshape(b * v, *images.shape[2:]))
        feats = feats.reshape(b, v, *feats.shape[1:])
        sweep = PlaneSweep(*sweep_cameras(K, Rwc, C, self.convention, self.feature_scale),
                           feats.shape[-2], feats.shape[-1])
        return feats, sweep

    def plane(self, feats, sweep, depth_m, state):
        """One plane: the cost at ``depth_m`` ((B,) tensor), regularised; returns (logit map, state)."""
        cost = plane_cost(feats, sweep, depth_m)
        if state is None:
            state = self.cost_net.initial_state(cost)
        return self.cost_net(cost, state)


class RedNet(PlaneSweepNet):
    """Images (B, V, 3, H, W) (view 0 the reference, standardised RGB), cameras (photo K at full
    resolution, Rwc, C) and depth planes -> one logit map per plane at full resolution.

    ``forward`` unrolls every plane and returns the logits (B, D, H, W) (training; memory grows with D).
    The inference loop that keeps only the running statistics is :func:`whugen.rednet.infer.sweep`.
    """

    variant = "whugen"
    #: how whugen runs it by default: 3 views, planes at twice the file's interval, at most 256, the most
    #: probable plane's depth
    inference = {"n_views": 3, "interval_scale": 2.0, "max_d": 256, "plane_rule": "whugen", "depth": "winner"}

    def __init__(self, convention: str = "photo"):
        super().__init__()
        self.features = FeatureNet()
        self.regulariser = CostRegulariser()
        self.convention = convention

    @property
    def feature_net(self):
        return self.features

    @property
    def cost_net(self):
        return self.regulariser

    @staticmethod
    def standardise(images):
        from .data import standardise
        return standardise(images)

    def forward(self, images, K, Rwc, C, depth_min_m, interval_m, n_planes: int):
        feats, sweep = self.prepare(images, K, Rwc, C)
        state, logits = None, []
        for k in range(n_planes):
            logit, state = self.plane(feats, sweep, depth_min_m + k * interval_m, state)
            logits.append(logit)
        return torch.stack(logits, 1)


class RunningWinner:
    """Winner-take-all over planes seen one at a time: the running maximum logit, its plane index and a
    running log-sum-exp, so the winner's softmax probability comes out without storing the logits and
    without a bare exp (which overflows)."""

    def __init__(self):
        self.best = self.lse = self.best_k = None

    def add(self, k: int, logit):
        logit = logit.float()
        if self.best is None:
            self.best, self.lse = logit.clone(), logit.clone()
            self.best_k = torch.zeros_like(logit, dtype=torch.long)
            return
        up = logit > self.best
        self.best = torch.where(up, logit, self.best)
        self.best_k = torch.where(up, torch.full_like(self.best_k, k), self.best_k)
        self.lse = torch.logaddexp(self.lse, logit)

    def result(self, depth_min_m, interval_m):
        """(depth_m, prob) (B, H, W): the winning plane's depth and softmax probability."""
        dmin = torch.as_tensor(depth_min_m, dtype=torch.float64, device=self.best.device).reshape(-1, 1, 1)
        itv = torch.as_tensor(interval_m, dtype=torch.float64, device=self.best.device).reshape(-1, 1, 1)
        return (dmin + self.best_k.double() * itv).float(), torch.exp(self.best - self.lse)


class RunningExpectation:
    """The softmax expectation of the plane depths (soft-argmin) and the largest probability, over planes
    seen one at a time: a running maximum, the sum of exp(logit - max) and of it times the depth, rescaled
    when the maximum grows (no bare exp, no stored logits)."""

    def __init__(self):
        self.best = self.total = self.weighted = None

    def add(self, depth_m, logit):
        logit = logit.double()
        d = torch.as_tensor(depth_m, dtype=torch.float64, device=logit.device).reshape(-1, 1, 1)
        if self.best is None:
            self.best = logit.clone()
            self.total = torch.ones_like(logit)
            self.weighted = d.expand_as(logit).clone()
            return
        top = torch.maximum(self.best, logit)
        old, new = torch.exp(self.best - top), torch.exp(logit - top)
        self.total = self.total * old + new
        self.weighted = self.weighted * old + new * d
        self.best = top

    def result(self):
        """(depth_m, prob) (B, H, W): the expected depth and the most probable plane's probability."""
        return (self.weighted / self.total).float(), (1.0 / self.total).float()


def count_parameters(model) -> int:
    return sum(p.numel() for p in model.parameters())
