"""Benchmark: inference memory and time of RED-Net, R-MVSNet and MVSNet against the number of planes D
(the paper's Table 2).

    python bench/rednet_memory.py [--d 128 200 400 800] [--json bench/out/rednet_memory.json]

One 384 x 768 tile, 3 views, random weights (memory and time do not depend on them), D planes. Every
(model, D) runs in a fresh process; its peak memory is the process's peak RSS (VmHWM) minus its RSS just
before inference (model, inputs and libraries loaded), i.e. what inference itself needs. On a GPU the
CUDA peak (torch.cuda.max_memory_allocated) is recorded as well. Output size is the depth map's.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

MODELS = ("rednet", "rmvsnet", "mvsnet")


def rss_mib(field="VmRSS"):
    for ln in open("/proc/self/status"):
        if ln.startswith(field + ":"):
            return int(ln.split()[1]) / 1024
    return float("nan")


def one(model_name, n_planes, device):
    import torch

    from whugen.rednet.baselines import MVSNet, RMVSNet
    from whugen.rednet.infer import sweep
    from whugen.rednet.model import RedNet, count_parameters

    torch.manual_seed(0)
    model = {"rednet": RedNet, "rmvsnet": RMVSNet, "mvsnet": MVSNet}[model_name]().eval().to(device)
    h, w = 384, 768
    images = torch.randn(1, 3, 3, h, w, device=device)
    K = torch.tensor([[-5500.0, 0, w / 2], [0, 5500.0, h / 2], [0, 0, 1]], dtype=torch.float64).expand(1, 3, 3, 3)
    R = torch.eye(3, dtype=torch.float64).expand(1, 3, 3, 3)
    C = torch.tensor([[[0, 0, 550.0], [53.76, 0, 550.0], [-53.76, 0, 550.0]]], dtype=torch.float64)
    K, R, C = K.to(device), R.to(device), C.to(device)
    dmin = torch.tensor([500.0], dtype=torch.float64, device=device)
    itv = torch.tensor([60.0 / n_planes], dtype=torch.float64, device=device)
    try:        # reset the peak (VmHWM) to the current RSS, so the peak is inference's alone
        Path("/proc/self/clear_refs").write_text("5")
    except OSError:
        pass
    base = rss_mib()
    if device == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        cuda_base = torch.cuda.memory_allocated()
    t = time.perf_counter()
    with torch.no_grad():
        if model_name == "rednet":
            depth, prob = sweep(model, images, K, R, C, dmin, itv, n_planes)
        else:
            depth, prob = model.infer(images, K, R, C, dmin, itv, n_planes)
    if device == "cuda":
        torch.cuda.synchronize()
    secs = time.perf_counter() - t
    out = {"model": model_name, "D": n_planes, "params": count_parameters(model), "seconds": secs,
           "peak_mib": rss_mib("VmHWM") - base, "output": list(depth.shape[-2:]), "device": device}
    if device == "cuda":
        out["cuda_peak_mib"] = (torch.cuda.max_memory_allocated() - cuda_base) / 2**20
    print(json.dumps(out))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--d", type=int, nargs="+", default=[128, 200, 400, 800])
    ap.add_argument("--models", nargs="+", default=list(MODELS))
    ap.add_argument("--device", default=None)
    ap.add_argument("--json", default=None)
    ap.add_argument("--one", nargs=2, default=None, help=argparse.SUPPRESS)
    a = ap.parse_args()
    import torch
    device = a.device or ("cuda" if torch.cuda.is_available() else "cpu")
    if a.one:
        return one(a.one[0], int(a.one[1]), device)
    rows = []
    for m in a.models:
        for d in a.d:
            r = subprocess.run([sys.executable, __file__, "--one", m, str(d), "--device", device],
                               capture_output=True, text=True)
            if r.returncode != 0:
                print(r.stderr, file=sys.stderr)
                raise SystemExit(f"{m} D={d} failed")
            row = json.loads(r.stdout.strip().splitlines()[-1])
            rows.append(row)
            print(f"{m:8s} D={d:4d}: peak {row['peak_mib']:8.1f} MiB"
                  + (f", CUDA {row['cuda_peak_mib']:8.1f} MiB" if "cuda_peak_mib" in row else "")
                  + f", {row['seconds']:7.1f} s, output {row['output'][0]} x {row['output'][1]}", flush=True)
    print(f"\n| model | params | output | " + " | ".join(f"D={d} peak MiB / s" for d in a.d) + " |")
    print("|---|---|---|" + "---|" * len(a.d))
    for m in a.models:
        rs = [r for r in rows if r["model"] == m]
        print(f"| {m} | {rs[0]['params']:,} | {rs[0]['output'][0]} x {rs[0]['output'][1]} | "
              + " | ".join(f"{r['peak_mib']:.0f} / {r['seconds']:.1f}" for r in rs) + " |")
    for m in a.models:
        rs = {r["D"]: r for r in rows if r["model"] == m}
        lo, hi = min(rs), max(rs)
        print(f"{m}: peak at D={hi} / peak at D={lo} = {rs[hi]['peak_mib'] / rs[lo]['peak_mib']:.2f}")
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()
