"""The authors' own RED-Net (their PyTorch code, trained on the real WHU MVS data), built here so that their
published checkpoint loads and runs unchanged: its layer names and order, BatchNorm in the feature net,
GroupNorm(1) in the GRU cells, and their inference (3 views, 128 planes at twice the camera file's interval,
stretched past 128 planes, the depth as the probability-weighted mean of the planes).

What differs from whugen's own RED-Net (:mod:`whugen.rednet.model`, after the TensorFlow code):
- the feature net normalises with BatchNorm (running statistics at inference), not GroupNorm;
- the GRU gate and candidate convolutions carry biases, and every GRU norm is one group;
- the encoder convolutions have no bias; the decoder's ReLU follows each transposed convolution and its
  output is added to the GRU output of the next scale, the finest GRU taking the cost itself;
- depth is the softmax expectation over the planes (whugen's: the most probable plane).

A checkpoint (``torch.load`` gives {"epoch", "model", "optimizer"}, "model" a DataParallel state dict whose
keys start with ``module.``) is recognised by its keys: :func:`is_authors_state`.
"""
from __future__ import annotations

from . import require_torch
from .model import CostRegulariser, PlaneSweepNet

torch = require_torch()
nn = torch.nn

#: their WHU test: the reference and its first two sources, 128 planes at twice the file's interval
INFERENCE = {"n_views": 3, "interval_scale": 2.0, "max_d": 128, "plane_rule": "authors", "depth": "expectation"}
#: a key only the authors' layout has (after ``module.`` is taken off)
MARK = "feature.conv0_0.conv.weight"


class ConvBnReLU(nn.Module):
    """conv (no bias), BatchNorm2d, ReLU: keys ``conv.weight`` and ``bn.*``."""

    def __init__(self, cin, cout, k=3, stride=1):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, k, stride, k // 2, bias=False)
        self.bn = nn.BatchNorm2d(cout)

    def forward(self, x):
        return torch.relu(self.bn(self.conv(x)))


class FeatureNet(nn.Module):
    """3 -> 16 channels at half resolution."""

    def __init__(self):
        super().__init__()
        self.conv0_0, self.conv0_1 = ConvBnReLU(3, 8), ConvBnReLU(8, 8)
        self.conv1_0, self.conv1_1 = ConvBnReLU(8, 16, 5, 2), ConvBnReLU(16, 16)
        self.conv1_2 = nn.Conv2d(16, 16, 3, 1, 1)

    def forward(self, x):
        return self.conv1_2(self.conv1_1(self.conv1_0(self.conv0_1(self.conv0_0(x)))))


class ConvReLU(nn.Module):
    """A stride-2 3x3 conv without bias, ReLU after: key ``conv.weight``."""

    def __init__(self, cin, cout):
        super().__init__()
        self.conv = nn.Conv2d(cin, cout, 3, 2, 1, bias=False)

    def forward(self, x):
        return torch.relu(self.conv(x))


class DeconvReLU(nn.Module):
    """A stride-2 3x3 transposed conv without bias (padding 1, output padding 1), ReLU after."""

    def __init__(self, cin, cout):
        super().__init__()
        self.conv = nn.ConvTranspose2d(cin, cout, 3, 2, padding=1, output_padding=1, bias=False)

    def forward(self, x):
        return torch.relu(self.conv(x))


class ConvGRUCell(nn.Module):
    """g = gate_conv([x, h]); r, u = sigmoid(norm(halves of g)); y = tanh(norm(output_conv([x, r h])));
    h' = u h + (1 - u) y. The norms are GroupNorm with one group."""

    def __init__(self, cin, hidden):
        super().__init__()
        self.hidden = hidden
        self.gate_conv = nn.Conv2d(cin + hidden, 2 * hidden, 3, 1, 1)
        self.reset_gate_norm = nn.GroupNorm(1, hidden)
        self.update_gate_norm = nn.GroupNorm(1, hidden)
        self.output_conv = nn.Conv2d(cin + hidden, hidden, 3, 1, 1)
        self.output_norm = nn.GroupNorm(1, hidden)

    def forward(self, x, h):
        g = self.gate_conv(torch.cat([x, h], 1))
        r = torch.sigmoid(self.reset_gate_norm(g[:, :self.hidden]))
        u = torch.sigmoid(self.update_gate_norm(g[:, self.hidden:]))
        y = torch.tanh(self.output_norm(self.output_conv(torch.cat([x, r * h], 1))))
        return u * h + (1 - u) * y


class CostRegularization(nn.Module):
    """The authors' recurrent encoder-decoder, one plane at a time; the state is the four GRU maps."""

    def __init__(self):
        super().__init__()
        self.conv1, self.conv2, self.conv3 = ConvReLU(16, 16), ConvReLU(16, 32), ConvReLU(32, 64)
        self.upconv3, self.upconv2, self.upconv1 = DeconvReLU(64, 32), DeconvReLU(32, 16), DeconvReLU(16, 8)
        self.conv_gru1, self.conv_gru2 = ConvGRUCell(16, 8), ConvGRUCell(16, 16)
        self.conv_gru3, self.conv_gru4 = ConvGRUCell(32, 32), ConvGRUCell(64, 64)
        self.upconv2d = nn.ConvTranspose2d(8, 1, 3, 2, padding=1, output_padding=1)

    initial_state = staticmethod(CostRegulariser.initial_state)

    def forward(self, neg_cost, state):
        """``neg_cost``: minus the variance (what whugen's :func:`plane_cost` gives): the network's input."""
        h1, h2, h3, h4 = state
        a1 = self.conv1(neg_cost)
        a2 = self.conv2(a1)
        a3 = self.conv3(a2)
        h4 = self.conv_gru4(a3, h4)
        h3 = self.conv_gru3(a2, h3)
        s3 = self.upconv3(h4) + h3
        h2 = self.conv_gru2(a1, h2)
        s2 = self.upconv2(s3) + h2
        h1 = self.conv_gru1(neg_cost, h1)
        s1 = self.upconv1(s2) + h1
        return self.upconv2d(s1)[:, 0], (h1, h2, h3, h4)


class AuthorsRedNet(PlaneSweepNet):
    """The authors' RED-Net with whugen's RedNet interface (``prepare``, ``plane``), for their checkpoint."""

    variant = "authors"
    inference = INFERENCE
    #: their loader standardises each image as read (0-255) with the population std and this epsilon
    std_eps = 1e-8

    def __init__(self):
        super().__init__()
        self.feature = FeatureNet()
        self.cost_regularization = CostRegularization()
        self.convention = "opencv"          # their loader's R diag(1, -1, -1) and +f: the same projection

    def standardise(self, images):
        x = images * 255.0
        mean = x.mean(dim=(-2, -1), keepdim=True)
        std = x.std(dim=(-2, -1), keepdim=True, unbiased=False)
        return (x - mean) / (std + self.std_eps)

    @property
    def feature_net(self):
        return self.feature

    @property
    def cost_net(self):
        return self.cost_regularization


def is_authors_state(state: dict) -> bool:
    """True for a state dict in the authors' layout (with or without DataParallel's ``module.``)."""
    return any(k == MARK or k == "module." + MARK for k in state)


def authors_state(state: dict) -> dict:
    """The state dict with DataParallel's ``module.`` taken off every key."""
    return {k[len("module."):] if k.startswith("module.") else k: v for k, v in state.items()}
