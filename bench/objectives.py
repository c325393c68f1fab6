"""Benchmark: the cost of each loss-term option, as training-step time relative to the paper's objective.

The trainer's own step (forward, backward, Adam) on a Temporal + rgb-feature model, batch 2 at
608x160 by default, with the image term ``ir`` (the paper's) replaced by each option of the
photometric plugin: ``ssim_l1``, ``min_reprojection``, ``automask``; and, on the learnable
decoder (``model.scales=4``), ``automask`` + ``multiscale`` against that decoder's paper
objective; and the feature of ``L_fr``: the FeatDepth auto-encoder's encoder (``featdepth``)
against the Weerasekera descriptor of Full-NYUv2 (untrained weights: the cost does not depend
on them). Every row is measured in this one run and printed with its ratio to its reference
row (best of ``--repeats`` steps after two warm-up steps).

    python -m bench.objectives [--device cpu|cuda] [--batch 2] [--repeats 3]
"""
from __future__ import annotations

import argparse
import json

import torch

from bench.train_step import make_batch, time_fn, trainer_for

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
    ("feature weerasekera_nyuv2 (Full-NYUv2)", ["feature.name=weerasekera_nyuv2", "feature.weights=untrained"], None),
    ("feature featdepth", ["feature.name=featdepth", "feature.weights=untrained"],
     "feature weerasekera_nyuv2 (Full-NYUv2)"),
]


def step_time(device: str, B: int, W: int, H: int, repeats: int, overrides) -> float:
    """Best time of the trainer's own step (as bench/train_step.py times it) under ``overrides``."""
    tr = trainer_for(device, overrides)
    tr.system.train()
    batch = make_batch(B, H, W, torch.device(device), tr.cfg.train.channels_last)

    def one():
        total, terms, _ = tr.model(batch)
        if tr.sync_free:
            tr._apply_step_sync_free(total)
        else:
            tr._apply_step(total, terms)

    return time_fn(one, torch.device(device), repeats)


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
    print(f"{'objective':<40} {'step (s)':>9} {'x reference':>12}")  # a reference row reads 1.00x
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
