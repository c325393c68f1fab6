"""Learning curve of a Temporal run on the synthetic data, without median scaling.

Validates the untrained networks first (step 0), trains with validation every
``--val-every`` steps, and prints step / abs_rel (50 m cap) / a1 / median(gt)/median(pred)
/ elapsed time, then writes ``curve.json`` and ``curve.md`` into the run directory.

    python examples/learning_curve.py --out runs/curve [--steps 300] [--set k=v ...]
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from featrecon.config import load_config
from featrecon.data.loader import build_dataset
from featrecon.io import atomic_write_text
from featrecon.models.loading import build_networks
from featrecon.training.system import DepthVOSystem
from featrecon.training.trainer import Trainer
from featrecon.training.validation import validate

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default="runs/curve")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--val-every", type=int, default=50)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    args = ap.parse_args()
    over = ["data.width=256", "data.height=80", "train.batch_size=4", f"train.steps={args.steps}",
            f"train.val_every={args.val_every}", "train.val_batches=8", "train.log_every=10", "train.panel_every=100",
            "train.ckpt_every=100", "train.schedule=none", *args.overrides]
    cfg = load_config(ROOT / "configs" / "rows" / "temporal.yaml", over)
    val_ds = build_dataset(cfg, "val")
    val_loader = torch.utils.data.DataLoader(val_ds, batch_size=1, shuffle=False)
    torch.manual_seed(cfg.train.seed)
    untrained = validate(DepthVOSystem(cfg, *build_networks(cfg)), val_loader, torch.device("cpu"),
                         cfg.train.val_batches * cfg.train.batch_size)
    rows = [(0, untrained, 0.0)]
    t0 = time.time()
    Trainer(cfg, args.out, resume=(Path(args.out) / "latest.pt").exists()).run()
    elapsed = time.time() - t0
    for line in (Path(args.out) / "val.jsonl").read_text().splitlines():
        r = json.loads(line)
        rows.append((r["step"], r, None))
    lines = ["| step | abs_rel (50 m) | a1 | median(gt)/median(pred) |", "|---|---|---|---|"]
    for step, r, _ in rows:
        d = r["depth"]["cap50"]
        lines.append(f"| {step} | {d['abs_rel']:.3f} | {d['a1']:.3f} | {r['scale_ratio']:.3f} |")
    table = "\n".join(lines)
    first, last = rows[0][1]["depth"]["cap50"]["abs_rel"], rows[-1][1]["depth"]["cap50"]["abs_rel"]
    summary = (f"training: {args.steps} steps in {elapsed:.0f} s; abs_rel {first:.3f} -> {last:.3f} "
               f"({last / first:.2f} of the untrained net), no median scaling")
    print(table + "\n" + summary)
    atomic_write_text(Path(args.out) / "curve.md", table + "\n\n" + summary + "\n")
    atomic_write_text(Path(args.out) / "curve.json", json.dumps(
        {"elapsed_s": elapsed, "rows": [{"step": s, "val": r} for s, r, _ in rows]}, indent=1, default=float))


if __name__ == "__main__":
    main()
