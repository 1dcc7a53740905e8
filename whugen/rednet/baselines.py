"""The paper's two baselines, at the sizes docs/rednet.md gives, for the memory comparison.

* :class:`MVSNet`: an 8-layer feature net to 32 channels at 1/4 resolution, a variance volume
  32 x D x H/4 x W/4, a 3D U-Net regulariser, softmax over D and soft-argmin regression. Memory grows
  linearly with D.
* :class:`RMVSNet`: a 2D U-Net feature net (32 channels, 1/4 resolution), three stacked conv-GRUs (16, 4, 2)
  and a conv to one logit per plane at 1/4 resolution, swept plane by plane: memory constant in D.

Both take the same inputs as :class:`whugen.rednet.model.RedNet` and share its warp.
"""
from __future__ import annotations

from . import require_torch
from .geometry import PlaneSweep, sweep_cameras
from .model import RunningWinner, plane_cost

torch = require_torch()
nn = torch.nn


def cbr(cin, cout, k=3, s=1):
    return nn.Sequential(nn.Conv2d(cin, cout, k, s, k // 2, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


def cbr3(cin, cout, s=1):
    return nn.Sequential(nn.Conv3d(cin, cout, 3, s, 1, bias=False), nn.BatchNorm3d(cout), nn.ReLU(inplace=True))


def dbr3(cin, cout):
    return nn.Sequential(nn.ConvTranspose3d(cin, cout, 3, 2, 1, output_padding=1, bias=False),
                         nn.BatchNorm3d(cout), nn.ReLU(inplace=True))


class _Base(nn.Module):
    feature_scale = 0.25
    convention = "photo"

    def _features(self, images):
        b, v = images.shape[:2]
        f = self.features(images.reshape(b * v, *images.shape[2:]))
        return f.reshape(b, v, *f.shape[1:])

    def _sweep(self, feats, K, Rwc, C):
        return PlaneSweep(*sweep_cameras(K, Rwc, C, self.convention, self.feature_scale),
                          feats.shape[-2], feats.shape[-1])


class MVSNet(_Base):
    def __init__(self):
        super().__init__()
        self.features = nn.Sequential(cbr(3, 8), cbr(8, 8), cbr(8, 16, 5, 2), cbr(16, 16), cbr(16, 16),
                                      cbr(16, 32, 5, 2), cbr(32, 32), nn.Conv2d(32, 32, 3, 1, 1))
        self.c0, self.c1, self.c2 = cbr3(32, 8), cbr3(8, 16, 2), cbr3(16, 16)
        self.c3, self.c4, self.c5, self.c6 = cbr3(16, 32, 2), cbr3(32, 32), cbr3(32, 64, 2), cbr3(64, 64)
        self.d7, self.d9, self.d11 = dbr3(64, 32), dbr3(32, 16), dbr3(16, 8)
        self.prob = nn.Conv3d(8, 1, 3, 1, 1)

    def regularise(self, vol):
        c0 = self.c0(vol)
        c2 = self.c2(self.c1(c0))
        c4 = self.c4(self.c3(c2))
        x = self.c6(self.c5(c4))
        x = c4 + self.d7(x)
        x = c2 + self.d9(x)
        x = c0 + self.d11(x)
        return self.prob(x)[:, 0]

    @torch.no_grad()
    def infer(self, images, K, Rwc, C, depth_min_m, interval_m, n_planes: int):
        """(depth_m, prob) at 1/4 resolution: soft-argmin depth and the probability summed over the four
        planes around it (MVSNet's confidence)."""
        feats = self._features(images)
        sw = self._sweep(feats, K, Rwc, C)
        vol = []
        for k in range(n_planes):
            d = depth_min_m + k * interval_m
            vol.append(plane_cost(feats, sw, d))
        vol = -torch.stack(vol, 2)           # B x 32 x D x h x w: the variance itself, as MVSNet uses it
        prob = torch.softmax(self.regularise(vol), 1)
        del vol
        planes = (depth_min_m.reshape(-1, 1) + torch.arange(n_planes, device=prob.device) * interval_m.reshape(-1, 1))
        depth = (prob * planes.float()[:, :, None, None]).sum(1)
        idx = (prob * torch.arange(n_planes, device=prob.device, dtype=prob.dtype)[None, :, None, None]).sum(1)
        idx = idx.round().long().clamp(1, n_planes - 3)
        conf = sum(prob.gather(1, (idx + o).unsqueeze(1))[:, 0] for o in (-1, 0, 1, 2))
        return depth, conf


class _GRU(nn.Module):
    def __init__(self, cin, hidden):
        super().__init__()
        self.hidden = hidden
        self.gates = nn.Conv2d(cin + hidden, 2 * hidden, 3, 1, 1)
        self.cand = nn.Conv2d(cin + hidden, hidden, 3, 1, 1)

    def forward(self, x, h):
        r, u = torch.sigmoid(self.gates(torch.cat([x, h], 1))).chunk(2, 1)
        c = torch.tanh(self.cand(torch.cat([x, r * h], 1)))
        return u * h + (1 - u) * c


class UNetFeatures(nn.Module):
    """A 2D U-Net down to 1/16 and back up to 1/4 resolution, 32 output channels."""

    def __init__(self):
        super().__init__()
        self.s0 = nn.Sequential(cbr(3, 8), cbr(8, 8))
        self.s1 = nn.Sequential(cbr(8, 16, 3, 2), cbr(16, 16))            # 1/2
        self.s2 = nn.Sequential(cbr(16, 32, 3, 2), cbr(32, 32))           # 1/4
        self.s3 = nn.Sequential(cbr(32, 64, 3, 2), cbr(64, 64))           # 1/8
        self.s4 = nn.Sequential(cbr(64, 128, 3, 2), cbr(128, 128))        # 1/16
        self.u3 = nn.ConvTranspose2d(128, 64, 3, 2, 1, output_padding=1)
        self.m3 = cbr(128, 64)
        self.u2 = nn.ConvTranspose2d(64, 32, 3, 2, 1, output_padding=1)
        self.m2 = cbr(64, 32)
        self.out = nn.Conv2d(32, 32, 3, 1, 1)

    def forward(self, x):
        x2 = self.s2(self.s1(self.s0(x)))
        x3 = self.s3(x2)
        x4 = self.s4(x3)
        y3 = self.m3(torch.cat([torch.relu(self.u3(x4)), x3], 1))
        y2 = self.m2(torch.cat([torch.relu(self.u2(y3)), x2], 1))
        return self.out(y2)


class RMVSNet(_Base):
    def __init__(self):
        super().__init__()
        self.features = UNetFeatures()
        self.g1, self.g2, self.g3 = _GRU(32, 16), _GRU(16, 4), _GRU(4, 2)
        self.logit = nn.Conv2d(2, 1, 3, 1, 1)

    @torch.no_grad()
    def infer(self, images, K, Rwc, C, depth_min_m, interval_m, n_planes: int):
        """(depth_m, prob) at 1/4 resolution by the same running winner-take-all as RED-Net's loop."""
        feats = self._features(images)
        sw = self._sweep(feats, K, Rwc, C)
        b, _, h, w = feats[:, 0].shape
        s1, s2, s3 = (feats.new_zeros(b, c, h, w) for c in (16, 4, 2))
        win = RunningWinner()
        for k in range(n_planes):
            d = depth_min_m + k * interval_m
            s1 = self.g1(plane_cost(feats, sw, d), s1)
            s2 = self.g2(s1, s2)
            s3 = self.g3(s2, s3)
            win.add(k, self.logit(s3)[:, 0])
        return win.result(depth_min_m, interval_m)
