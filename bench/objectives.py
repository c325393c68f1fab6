"""Benchmark: the cost of each loss-term option, as training-step time relative to the paper's objective.

The trainer's own step (forward, backward, Adam) on a Temporal + rgb-feature model, batch 2 at
608x160 by default, with the image term ``ir`` (the paper's) replaced by each option of the
photometric plugin: ``ssim_l1``, ``min_reprojection``, ``automask``; and, on the learnable
decoder (``model.scales=4``), ``automask`` + ``multiscale`` against that decoder's paper
objective. Every row is measured in this one run and printed with its ratio to its reference
row (best of ``--repeats`` steps after two warm-up steps).

    python bench/objectives.py [--device cpu|cuda] [--batch 2] [--repeats 3]
"""
from __future__ import annotations

import argparse
import json
import tempfile
import time

import torch

from featrecon.config import load_config
from featrecon.training.trainer import Trainer

PAPER = ["loss.terms.ir=1"]
ROWS = [  # (name, overrides, reference row)
    ("paper (ir)", PAPER, None),
    ("ssim_l1", ["loss.terms.ir=0", "loss.terms.ssim_l1=1"], "paper (ir)"),
    ("min_reprojection", ["loss.terms.ir=0", "loss.terms.min_reprojection=1"], "paper (ir)"),
    ("automask", ["loss.terms.ir=0", "loss.terms.automask=1"], "paper (ir)"),
    ("learnable, paper (ir)", ["model.decoder=learnable", *PAPER], None),
    ("learnable, automask + multiscale x4", ["model.decoder=learnable", "model.scales=4", "loss.terms.ir=0",
                                             "loss.terms.automask=1", "loss.terms.multiscale=1"],
     "learnable, paper (ir)"),
]


def step_time(device: str, B: int, W: int, H: int, repeats: int, overrides) -> float:
    cfg = load_config(None, ["feature.name=rgb", f"train.device={device}", f"data.width={W}", f"data.height={H}",
                             *overrides])
    tr = Trainer(cfg, tempfile.mkdtemp(prefix="featrecon_bench_"), datasets=(None, None), quiet=True)
    tr.system.train()
    g = torch.Generator().manual_seed(0)
    K = torch.tensor([[0.58 * W, 0, 0.49 * W], [0, 1.92 * H, 0.46 * H], [0, 0, 1]]).expand(B, 3, 3).clone()
    T = torch.eye(4).repeat(B, 1, 1)
    T[:, 0, 3] = -0.54
    batch = {k: torch.rand(B, 3, H, W, generator=g).to(device) for k in ("ref", "live_stereo", "live_temporal")}
    batch.update(K=K.to(device), K_stereo=K.to(device), T_ref_to_stereo=T.to(device))

    def one():
        total, terms, _ = tr.model(batch)
        if tr.sync_free:
            tr._apply_step_sync_free(total)
        else:
            tr._apply_step(total, terms)
        if device.startswith("cuda"):
            torch.cuda.synchronize()

    one()
    one()
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        one()
        best = min(best, time.perf_counter() - t0)
    return best


def main(argv=None) -> list[dict]:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batch", type=int, default=2)
    ap.add_argument("--width", type=int, default=608)
    ap.add_argument("--height", type=int, default=160)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args(argv)
    times, rows = {}, []
    print(f"loss-term options, {args.width}x{args.height}, batch {args.batch}, {args.device}; "
          f"best of {args.repeats} steps")
    print(f"{'objective':<40} {'step (s)':>9} {'x reference':>12}")
    for name, overrides, ref in ROWS:
        t = step_time(args.device, args.batch, args.width, args.height, args.repeats, overrides)
        times[name] = t
        ratio = t / times[ref] if ref else 1.0
        rows.append({"objective": name, "step_s": t, "ratio": ratio, "reference": ref or name})
        print(f"{name:<40} {t:>9.3f} {ratio:>11.2f}x")
    print(json.dumps(rows))
    return rows


if __name__ == "__main__":
    main()
