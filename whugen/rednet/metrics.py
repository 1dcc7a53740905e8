"""Depth metrics as the RED-Net code computes them (docs/format.md, "Metrics").

Per image over the valid ground-truth pixels, then averaged over images:

* ``mae_m``: mean |error| over the pixels that have an estimate and whose error is at most 100 depth
  intervals (10 m at 0.1 m);
* ``acc_0.6m``: the share of valid pixels whose error is at most 0.6 m;
* ``acc_3int``: the share whose error is at most 3 intervals;
* ``completeness``: the share of valid pixels that received an estimate (ours). A valid pixel without an
  estimate counts as wrong in both accuracy shares.
"""
from __future__ import annotations

import numpy as np

KEYS = ("mae_m", "acc_0.6m", "acc_3int", "completeness")


def image_metrics(pred_m: np.ndarray, gt_m: np.ndarray, interval_m: float, valid: np.ndarray | None = None) -> dict:
    """Metrics of one depth map (metres, 0 or non-finite = none) against its ground truth."""
    pred = np.asarray(pred_m, np.float64)
    gt = np.asarray(gt_m, np.float64)
    if valid is None:
        valid = gt > 0
    n = int(valid.sum())
    if n == 0:
        return {"pixels": 0}
    has = valid & np.isfinite(pred) & (pred > 0)
    err = np.abs(pred - gt)
    err = np.where(has, err, np.inf)
    e = err[valid]
    kept = e <= 100 * interval_m
    return {"pixels": n,
            "mae_m": float(e[kept].mean()) if kept.any() else float("nan"),
            "acc_0.6m": float((e <= 0.6).mean()),
            "acc_3int": float((e <= 3 * interval_m).mean()),
            "completeness": float(has.sum() / n)}


def average(per_image: list[dict]) -> dict:
    """The mean of each metric over the images that have valid pixels."""
    rows = [m for m in per_image if m.get("pixels", 0) > 0]
    out = {"images": len(rows)}
    for k in KEYS:
        vals = [m[k] for m in rows if np.isfinite(m.get(k, np.nan))]
        out[k] = float(np.mean(vals)) if vals else float("nan")
    return out


def format_table(rows: dict[str, dict], title: str = "") -> str:
    """A plain-text table: one row per name (units, then 'all'), the metrics as columns."""
    head = f"{'':<14}{'images':>7}{'MAE m':>9}{'<0.6 m':>9}{'<3 int':>9}{'compl.':>9}"
    lines = [title, head] if title else [head]
    for name, m in rows.items():
        lines.append(f"{name:<14}{m.get('images', 0):>7}{m['mae_m']:>9.3f}{100 * m['acc_0.6m']:>8.1f}%"
                     f"{100 * m['acc_3int']:>8.1f}%{100 * m['completeness']:>8.1f}%")
    return "\n".join(lines)
