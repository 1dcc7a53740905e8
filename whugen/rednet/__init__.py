"""RED-Net (Liu & Ji, CVPR 2020) in PyTorch, its two baselines, and the tools that train it on whugen's
multi-view sets and validate datasets with it.

PyTorch is an optional extra (``pip install -e '.[rednet]'``); everything else in whugen works without it.
The modules follow the MVS field's usual split: ``geometry`` (depth planes, cameras, homography warp),
``model`` (RED-Net), ``baselines`` (MVSNet, R-MVSNet), ``data`` (the WHU multi-view layout), ``train``,
``infer`` (the plane-by-plane loop, prediction files, validation) and ``metrics``.
"""
from __future__ import annotations

from pathlib import Path

from .. import WhugenError

WEIGHTS_DIR = Path(__file__).parent / "weights"
BUNDLED_CHECKPOINT = WEIGHTS_DIR / "rednet_whugen.pt"


def require_torch():
    """Import torch or raise a one-line error saying how to install it."""
    try:
        import torch
    except ImportError:
        raise WhugenError("RED-Net needs PyTorch: pip install torch==2.13.0, then pip install -e '.[rednet]'") from None
    return torch
