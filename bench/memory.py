"""Peak memory of one training step at 608x160 per batch size (CPU RSS; GPU memory on CUDA).

Each (batch size, gradient checkpointing) setting runs in a fresh subprocess so that its
peak resident set size (``ru_maxrss``) or ``torch.cuda.max_memory_allocated`` is its own.

    python bench/memory.py [--device cpu|cuda] [--batches 1 2 4 8]
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys

CHILD = r"""
import json, resource, sys, torch
sys.path.insert(0, {root!r})
from bench.train_step import build, make_batch
from featrecon.runtime import keep_freed_memory
keep_freed_memory()  # as the CLI does
dev = torch.device({device!r})
torch.manual_seed(0)
system = build(dev, channels_last=True, overrides=["model.checkpoint_encoder={ckpt}"])  # as train.channels_last
system.train()
batch = make_batch({batch}, 160, 608, dev, channels_last=True)
opt = torch.optim.Adam([p for p in system.parameters() if p.requires_grad], lr=1e-4)
for _ in range(2):
    total, _, _ = system(batch)
    opt.zero_grad(set_to_none=True)
    total.backward()
    opt.step()
out = {{"rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}}
if dev.type == "cuda":
    out["gpu_peak_mib"] = torch.cuda.max_memory_allocated() / 2**20
print(json.dumps(out))
"""


def main(argv=None) -> dict:
    import os

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--device", default="cpu")
    ap.add_argument("--batches", type=int, nargs="+", default=[1, 2, 4, 8])
    args = ap.parse_args(argv)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    rows = []
    for ckpt in ("false", "true"):
        for b in args.batches:
            code = CHILD.format(root=root, device=args.device, ckpt=ckpt, batch=b)
            r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
            if r.returncode != 0:
                rows.append({"batch": b, "checkpoint_encoder": ckpt == "true", "error": r.stderr.strip()[-200:]})
                continue
            rows.append({"batch": b, "checkpoint_encoder": ckpt == "true", **json.loads(r.stdout.strip().splitlines()[-1])})
    key = "gpu_peak_mib" if args.device.startswith("cuda") else "rss_mib"
    print(f"peak memory of a Temporal + rgb training step at 608x160 on {args.device} ({key})")
    print("| batch | no checkpointing | encoder gradient checkpointing |")
    print("|---|---|---|")
    for b in args.batches:
        cells = []
        for flag in (False, True):
            r = next(x for x in rows if x["batch"] == b and x["checkpoint_encoder"] == flag)
            cells.append(f"{r[key]:.0f} MiB" if key in r else "failed")
        print(f"| {b} | {cells[0]} | {cells[1]} |")
    return {"memory": rows}


if __name__ == "__main__":
    main()
