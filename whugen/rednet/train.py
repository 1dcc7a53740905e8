"""Training: the paper's loss, optimiser and schedule, all configurable, resumable from a checkpoint.

Loss: cross-entropy at full resolution between the per-plane logits and the plane index
round((gt - DEPTH_MIN) / interval) over the valid pixels, averaged per image. Optimiser: RMSprop at
``lr`` decaying smoothly by ``lr_decay`` every ``decay_steps``. Per view colour jitter (colour,
brightness, contrast, sharpness), then per image and channel standardisation.

The paper trains on whole 768 x 384 tiles with D = 128 planes at twice the camera file's interval. A CPU
cannot afford that, so ``crop`` takes a random window of every tile (the same window in every view, with
the principal points moved with it) and ``planes`` puts D planes at a random place around the ground
truth instead of from DEPTH_MIN ("window"); ``planes="camfile"`` is the paper's placement.
"""
from __future__ import annotations

import io
import json
import logging
import math
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..formats.atomic import atomic_write_bytes, atomic_write_text
from ..settings import Flag, Int, Num, OneOf, check_fields, setting
from . import require_torch
from .data import open_dataset, standardise, valid_mask
from .model import RedNet, count_parameters

LOG = logging.getLogger("whugen.rednet")

torch = require_torch()
F = torch.nn.functional

CHECKPOINT_FORMAT = "whugen-rednet-1"


@dataclass
class TrainConfig:
    data: str = ""
    split: str = "train"
    n_views: int = setting(3, Int(2, 64))
    steps: int = setting(150_000, Int(1))
    lr: float = setting(1e-3, Num(0, 1, lo_open=True))
    lr_decay: float = setting(0.9, Num(0, 1, lo_open=True))
    decay_steps: int = setting(5000, Int(1))
    n_planes: int = setting(128, Int(8, 4096))
    interval_scale: float = setting(2.0, Num(0, 1000, lo_open=True))
    #: (height, width) of the training window, multiples of 16; None = whole tiles
    crop: tuple[int, int] | None = None
    #: "camfile": planes from DEPTH_MIN (the paper); "window": D planes placed around the ground truth
    planes: str = setting("camfile", OneOf("camfile", "window"))
    jitter: bool = setting(True, Flag())
    batch_size: int = setting(1, Int(1, 1024))
    seed: int = setting(0, Int())
    save_every: int = setting(200, Int(1))
    log_every: int = setting(20, Int(1))
    threads: int | None = setting(None, Int(1, 4096, none=True))
    extra: dict = field(default_factory=dict)

    def validate(self):
        check_fields(self)
        if self.crop is not None and (len(self.crop) != 2 or not all(Int(16, 32768, multiple=16).ok(c) for c in self.crop)):
            raise WhugenError(f"crop must be two multiples of 16 (height, width), got {self.crop}")


def jitter_views(images, gen):
    """Colour, brightness, contrast and sharpness varied per view (images (V, 3, H, W) in [0, 1])."""
    out = []
    for img in images:
        r = torch.rand(5, generator=gen)
        colour = 1 + 0.2 * (torch.rand(3, 1, 1, generator=gen) - 0.5)
        x = img * colour * (0.8 + 0.4 * r[0])                             # colour balance, brightness
        m = x.mean()
        x = (x - m) * (0.7 + 0.6 * r[1]) + m                              # contrast
        blur = F.avg_pool2d(x[None], 3, 1, 1, count_include_pad=False)[0]
        x = x + (r[2] * 1.5 - 0.5) * (x - blur)                           # sharpness: -0.5 (blur) .. +1
        out.append(x.clamp(0, 1))
    return torch.stack(out)


def crop_sample(s, crop, gen):
    h, w = s["images"].shape[-2:]
    ch, cw = crop
    if ch > h or cw > w:
        raise WhugenError(f"{s['name']}: crop {cw} x {ch} is larger than the tile {w} x {h}")
    y = int(torch.randint(0, h - ch + 1, (1,), generator=gen)) if h > ch else 0
    x = int(torch.randint(0, w - cw + 1, (1,), generator=gen)) if w > cw else 0
    s = dict(s)
    s["images"] = s["images"][..., y:y + ch, x:x + cw]
    s["depth_m"] = s["depth_m"][y:y + ch, x:x + cw]
    K = s["K"].clone()
    K[:, 0, 2] -= x
    K[:, 1, 2] -= y
    s["K"] = K
    return s


def place_planes(s, cfg: TrainConfig, gen):
    """(DEPTH_MIN, interval, D) for one training sample."""
    interval = float(s["interval_m"])
    if cfg.planes == "camfile":
        return float(s["depth_min_m"]), interval, cfg.n_planes
    gt = s["depth_m"][s["depth_m"] > 0]
    if gt.numel() == 0:
        return float(s["depth_min_m"]), interval, cfg.n_planes
    pick = float(gt[int(torch.randint(0, gt.numel(), (1,), generator=gen))])
    k = 2 + float(torch.rand(1, generator=gen)) * (cfg.n_planes - 5)
    return max(pick - k * interval, 1e-3), interval, cfg.n_planes


def loss_fn(logits, depth_m, depth_min_m, interval_m, n_planes):
    """Cross-entropy over valid pixels, averaged per image; logits (B, D, H, W), depth (B, H, W)."""
    dmin = depth_min_m.reshape(-1, 1, 1)
    itv = interval_m.reshape(-1, 1, 1)
    mask = valid_mask(depth_m, dmin, itv, n_planes)
    idx = torch.round((depth_m - dmin) / itv).long().clamp(0, n_planes - 1)
    ce = F.cross_entropy(logits.float(), idx, reduction="none")
    per_image = (ce * mask).sum(dim=(1, 2)) / mask.sum(dim=(1, 2)).clamp(min=1)
    has = mask.flatten(1).any(1)
    return per_image[has].mean() if has.any() else logits.sum() * 0.0


def save_checkpoint(path, model, cfg: TrainConfig, step: int, optimiser=None, scheduler=None,
                    history=None, weights_only: bool = False):
    blob = {"format": CHECKPOINT_FORMAT, "arch": "rednet", "n_params": count_parameters(model),
            "convention": model.convention, "step": step, "config": asdict(cfg),
            "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}}
    if not weights_only:
        blob["optimiser"] = optimiser.state_dict() if optimiser else None
        blob["scheduler"] = scheduler.state_dict() if scheduler else None
        blob["history"] = history or []
    return _save(blob, path)


def _save(blob, path) -> Path:
    """torch.save through the atomic writer: a killed run never leaves half a checkpoint under its name."""
    buf = io.BytesIO()
    torch.save(blob, buf)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    return atomic_write_bytes(path, buf.getvalue())


def make_optimiser(model, cfg: TrainConfig):
    opt = torch.optim.RMSprop(model.parameters(), lr=cfg.lr, alpha=0.9, eps=1e-8)
    gamma = cfg.lr_decay ** (1.0 / cfg.decay_steps)
    return opt, torch.optim.lr_scheduler.ExponentialLR(opt, gamma)


def export_weights(checkpoint, path) -> Path:
    """The weights and training record of a run's checkpoint, without the optimiser: what gets bundled."""
    blob = torch.load(checkpoint, map_location="cpu", weights_only=False)
    blob = {k: v for k, v in blob.items() if k not in ("optimiser", "scheduler")}
    return _save(blob, path)


def train(cfg: TrainConfig, out_dir, *, resume: bool = True, device: str | None = None, progress=None) -> dict:
    """Train RED-Net; checkpoints ``out_dir/last.pt`` (resumable) and writes ``out_dir/history.json``.

    ``progress("train", step, steps, "step")`` is called after every step; the running loss goes to the
    ``whugen.rednet`` logger."""
    cfg.validate()
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    ds = open_dataset(cfg.data, cfg.split, cfg.n_views, interval_scale=cfg.interval_scale)
    torch.manual_seed(cfg.seed)
    model = RedNet().to(device)
    opt, sched = make_optimiser(model, cfg)
    step, history = 0, []
    last = out_dir / "last.pt"
    gen = torch.Generator().manual_seed(cfg.seed)
    if resume and last.is_file():
        blob = torch.load(last, map_location=device, weights_only=False)
        model.load_state_dict(blob["state_dict"])
        opt.load_state_dict(blob["optimiser"])
        sched.load_state_dict(blob["scheduler"])
        step, history = blob["step"], blob.get("history", [])
        gen.manual_seed(cfg.seed + step)
        LOG.info(f"resumed from {last} at step {step}")
    if progress:
        progress("train", step, cfg.steps, "step")
    order = np.random.default_rng([cfg.seed, step])
    model.train()
    t0, run_loss, n_loss = time.time(), 0.0, 0
    while step < cfg.steps:
        batch = []
        for _ in range(cfg.batch_size):
            s = ds[int(order.integers(len(ds)))]
            if cfg.crop:
                s = crop_sample(s, cfg.crop, gen)
            if cfg.jitter:
                s["images"] = jitter_views(s["images"], gen)
            batch.append(s)
        dmin, itv, n_planes = zip(*(place_planes(s, cfg, gen) for s in batch))
        n_planes = n_planes[0]
        dev = lambda k: torch.stack([s[k] for s in batch]).to(device)   # noqa: E731
        images = standardise(dev("images"))
        dmin_t = torch.tensor(dmin, dtype=torch.float64, device=device)
        itv_t = torch.tensor(itv, dtype=torch.float64, device=device)
        logits = model(images, dev("K"), dev("Rwc"), dev("C"), dmin_t, itv_t, n_planes)
        loss = loss_fn(logits, dev("depth_m"), dmin_t.float(), itv_t.float(), n_planes)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        step += 1
        loss_value = float(loss.detach())
        if math.isfinite(loss_value):
            run_loss, n_loss = run_loss + loss_value, n_loss + 1
        if progress:
            progress("train", step, cfg.steps, "step")
        if step % cfg.log_every == 0 or step == cfg.steps:
            history.append({"step": step, "loss": run_loss / max(n_loss, 1), "lr": sched.get_last_lr()[0],
                            "seconds": round(time.time() - t0, 1)})
            LOG.info(f"step {step}: loss {history[-1]['loss']:.4f}")
            run_loss, n_loss = 0.0, 0
        if step % cfg.save_every == 0 or step == cfg.steps:
            save_checkpoint(last, model, cfg, step, opt, sched, history)
            atomic_write_text(out_dir / "history.json", json.dumps(history, indent=1))
    return {"steps": step, "history": history, "checkpoint": str(last), "device": device}
