"""Inference: the plane-by-plane loop, predictions as files, evaluation and dataset validation.

:func:`sweep` never stores the per-plane activations: it keeps the GRU states, the running maximum logit
with its plane and a running log-sum-exp, so memory is constant in the number of planes D and the
softmax cannot overflow. Depth is the most probable plane's (winner-take-all); the probability map is that
plane's softmax probability.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .. import WhugenError
from ..formats.atomic import atomic_write_bytes, atomic_write_text
from ..formats.images import encode_rgb_png, write_pfm
from . import BUNDLED_CHECKPOINT, require_torch
from .data import MVSDataset, open_dataset, valid_mask
from .metrics import average, format_table, image_metrics
from .model import RedNet, RunningExpectation, RunningWinner, count_parameters

torch = require_torch()

#: `whugen validate` fails a dataset whose numbers are this bad (the bundled model on a sound whugen set
#: reaches > 90 % below 0.6 m; corrupted cameras give well under half)
VALIDATE_MIN_ACC = 0.6
VALIDATE_MAX_MAE_M = 1.0


def load_checkpoint(path=None, device="cpu"):
    """The RED-Net of ``path`` (default: the bundled checkpoint) with its weights: whugen's own
    (:class:`RedNet`, a dict with ``state_dict``) or, recognised by its keys, the authors' (their
    ``{"epoch", "model", "optimizer"}`` with a DataParallel state dict: :class:`AuthorsRedNet`). One-line
    errors otherwise."""
    from .authors import AuthorsRedNet, authors_state, is_authors_state
    path = Path(path) if path else BUNDLED_CHECKPOINT
    if not path.is_file():
        raise WhugenError(f"{path}: no such checkpoint")
    try:
        blob = torch.load(path, map_location=device, weights_only=False)
    except Exception as e:  # noqa: BLE001 - any unpickling failure is a bad file
        raise WhugenError(f"{path}: not a PyTorch checkpoint ({type(e).__name__}: {e})".splitlines()[0]) from None
    state = None
    if isinstance(blob, dict):
        state = blob.get("state_dict", blob.get("model") if isinstance(blob.get("model"), dict) else blob)
    if not isinstance(state, dict):
        raise WhugenError(f"{path}: expected a RED-Net checkpoint (whugen's dict with 'state_dict', or the "
                          "authors' with 'model')")
    if is_authors_state(state):
        state, model = authors_state(state), AuthorsRedNet()
    else:
        model = RedNet(convention=blob.get("convention", "photo") if "state_dict" in blob else "photo")
    own = model.state_dict()
    missing = [k for k in own if k not in state]
    extra = [k for k in state if k not in own]
    wrong = [k for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or extra or wrong:
        what = []
        if missing:
            what.append(f"{len(missing)} missing (e.g. {missing[0]})")
        if extra:
            what.append(f"{len(extra)} unexpected (e.g. {extra[0]})")
        if wrong:
            k = wrong[0]
            what.append(f"{len(wrong)} of the wrong shape (e.g. {k}: {tuple(state[k].shape)}, "
                        f"expected {tuple(own[k].shape)})")
        which = "the authors' RED-Net" if model.variant == "authors" else "RED-Net"
        raise WhugenError(f"{path}: does not match {which} ({count_parameters(model)} parameters): tensors "
                          + ", ".join(what))
    model.load_state_dict(state)
    return model.to(device).eval()


@torch.no_grad()
def sweep(model, images, K, Rwc, C, depth_min_m, interval_m, n_planes: int):
    """(depth_m, prob) maps (B, H, W) by the constant-memory loop over D planes: the most probable plane's
    depth and probability, or for a model whose inference says "expectation" (the authors') the softmax
    expectation of the plane depths and the largest probability."""
    feats, plane_sweep = model.prepare(images, K, Rwc, C)
    expect = model.inference["depth"] == "expectation"
    state, acc = None, RunningExpectation() if expect else RunningWinner()
    for k in range(n_planes):
        depth_m = depth_min_m + k * interval_m
        logit, state = model.plane(feats, plane_sweep, depth_m, state)
        acc.add(depth_m, logit) if expect else acc.add(k, logit)
    return acc.result() if expect else acc.result(depth_min_m, interval_m)


def _batch(model, sample, device):
    one = lambda k: sample[k].unsqueeze(0).to(device)   # noqa: E731
    return (model.standardise(one("images")), one("K"), one("Rwc"), one("C"), one("depth_min_m"),
            one("interval_m"), sample["n_planes"])


def pick_samples(ds: MVSDataset, max_tiles: int | None) -> list[int]:
    """All samples, or ``max_tiles`` of them spread evenly over the set (deterministic)."""
    n = len(ds)
    if not max_tiles or max_tiles >= n:
        return list(range(n))
    return sorted({int(round(i)) for i in np.linspace(0, n - 1, max_tiles)})


def run(data, *, checkpoint=None, split=None, n_views=None, interval_scale=None, max_d=None, max_tiles=None,
        output=None, device=None, progress=None, need_depth=True):
    """Predict every (or ``max_tiles``) sample; yields (sample ref, loaded sample, depth_m, prob) as numpy.

    ``n_views``, ``interval_scale`` and ``max_d`` left None take the checkpoint's own inference settings
    (whugen's: 3, 2, 256; the authors': 3, 2, 128 under their plane rule). With ``output``, writes
    ``<output>/<unit>/<view>/<tile>_depth.pfm``, ``_prob.pfm`` and ``_depth.png`` (colour) for each,
    atomically.
    """
    from ..report import colour_depth

    device = device or ("cuda" if torch.cuda.is_available() else "cpu")
    model = load_checkpoint(checkpoint, device)
    inf = model.inference
    ds = open_dataset(data, split, n_views or inf["n_views"], need_depth=need_depth, plane_rule=inf["plane_rule"],
                      interval_scale=interval_scale or inf["interval_scale"], max_d=max_d or inf["max_d"])
    picked = pick_samples(ds, max_tiles)
    if progress:
        progress("predict", 0, len(picked), "tile")
    for k, i in enumerate(picked):
        ref = ds.samples[i]
        s = ds[i]
        depth, prob = sweep(model, *_batch(model, s, device))
        depth, prob = depth[0].cpu().numpy(), prob[0].cpu().numpy()
        if output:
            base = Path(output) / ref.unit / str(ref.views[0]) / ref.tile
            base.parent.mkdir(parents=True, exist_ok=True)
            write_pfm(f"{base}_depth.pfm", depth)
            write_pfm(f"{base}_prob.pfm", prob)
            atomic_write_bytes(f"{base}_depth.png", encode_rgb_png(colour_depth(depth), f"{base}_depth.png"))
        if progress:
            progress("predict", k + 1, len(picked), "tile")
        yield ref, s, depth, prob


def evaluate(data, *, output=None, **kw) -> dict:
    """The metrics of docs/format.md per tile, per unit and over all tiles; JSON-ready, with the worst tiles' maps."""
    per_tile, per_unit, keep = [], {}, []
    for ref, s, depth, prob in run(data, output=output, **kw):
        gt = s["depth_m"].numpy()
        itv_file = s["file_interval_m"]          # the metrics count the camera file's intervals
        mask = valid_mask(gt, float(s["depth_min_m"]), float(s["interval_m"]), s["n_planes"], s["plane_rule"]) \
            & (gt > 0)
        m = image_metrics(depth, gt, itv_file, mask)
        m["tile"] = ref.name
        per_tile.append(m)
        per_unit.setdefault(ref.unit, []).append(m)
        keep.append((m.get("acc_0.6m", 1.0), ref.name, s["images"][0].permute(1, 2, 0).numpy(), gt, depth, mask))
        keep = sorted(keep, key=lambda t: t[0])[:3]
    rows = {u: average(ms) for u, ms in per_unit.items()}
    rows["all"] = average(per_tile)
    return {"rows": rows, "tiles": per_tile, "worst": keep}


def error_map_png(worst, path) -> Path:
    """One row per tile: the reference image, ground truth, prediction and |error| (0 .. 1 m, white = more)."""
    import cv2

    from ..report import colour_depth, label

    rows = []
    for acc, name, img, gt, pred, mask in worst:
        lo, hi = float(np.percentile(gt[gt > 0], 1)), float(np.percentile(gt[gt > 0], 99))
        err = np.clip(np.abs(pred - gt) / 1.0, 0, 1)
        e = cv2.applyColorMap((err * 255).astype(np.uint8), cv2.COLORMAP_INFERNO)[:, :, ::-1].copy()
        e[~mask] = 0
        tiles = [label((img * 255).clip(0, 255).astype(np.uint8).copy(), f"{name}"),
                 label(colour_depth(gt, lo, hi), "ground truth"),
                 label(colour_depth(np.where(pred > 0, pred, 0), lo, hi), "RED-Net"),
                 label(e, f"|error| 0-1 m, <0.6 m {100 * acc:.1f}%")]
        rows.append(np.concatenate(tiles, 1))
    sheet = np.concatenate(rows, 0) if rows else np.zeros((8, 8, 3), np.uint8)
    return atomic_write_bytes(path, encode_rgb_png(sheet, str(path)))


def validate(data, *, report_dir=None, max_tiles=6, **kw) -> dict:
    """Run the bundled checkpoint on a dataset; ``ok`` is False when the numbers say it is broken."""
    res = evaluate(data, max_tiles=max_tiles, **kw)
    allm = res["rows"]["all"]
    ok = bool(allm["images"] > 0 and allm["acc_0.6m"] >= VALIDATE_MIN_ACC and allm["mae_m"] <= VALIDATE_MAX_MAE_M)
    out = {"ok": ok, "rows": res["rows"], "tiles": res["tiles"],
           "thresholds": {"acc_0.6m_min": VALIDATE_MIN_ACC, "mae_m_max": VALIDATE_MAX_MAE_M}}
    from .data import is_omvs
    if is_omvs(data):           # the checkpoint and thresholds are nadir WHU ones: no verdict on oblique crops
        out.update(ok=True, judged=False, why="the bundled checkpoint and its thresholds are calibrated on "
                   "nadir WHU sets, not oblique crops")
    root = Path(report_dir) if report_dir else Path(data)
    out["report_json"] = str(root / "validate_report.json")
    out["error_map_png"] = str(error_map_png(res["worst"], root / "validate_errors.png"))
    atomic_write_text(out["report_json"], json.dumps(out, indent=1, default=float))
    out["table"] = format_table(res["rows"], f"RED-Net on {data}")
    return out
