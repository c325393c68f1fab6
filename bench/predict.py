"""Benchmark: ``featrecon predict`` on 100 frames at 608x160 (the paper's size and encoder).

Renders 100 frames at 608x160 (one synthetic sequence), saves a checkpoint of the paper's
networks (ResNet50-1by2, bilinear decoder; one training step: the timing does not depend on the
weights), then times :func:`featrecon.inference.predict.predict` over the folder: depth files
only, and with ``--pointcloud``. Prints the torch thread count, frames/s and the share of the
depth net's forward pass (timed alone on a batch of the same frames, as often, in the same run).

    python -m bench.predict [--frames 100] [--batch 4] [--device cpu]
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import torch

from featrecon.config import load_config
from featrecon.data.synthetic import render_dataset
from featrecon.inference.predict import predict
from featrecon.data.image_io import read_rgb
from featrecon.data.schema import to_chw
from featrecon.models.loading import load_trained
from featrecon.runtime import configure_cpu
from featrecon.training.trainer import Trainer


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=100)
    ap.add_argument("--batch", type=int, default=4)
    ap.add_argument("--device", default="cpu")
    args = ap.parse_args(argv)
    configure_cpu()  # what the command line applies to every command
    tmp = Path(tempfile.mkdtemp(prefix="featrecon_bench_predict_"))
    root = render_dataset(tmp / "data", sequences=1, frames=args.frames, width=608, height=160, seed=0, workers=1)
    cfg = load_config(None, ["data.dataset=kitti_odometry", f"data.root={root}", "data.train_sequences=[00]",
                             "data.test_sequences=[00]", "data.num_workers=0", "train.steps=1", "train.batch_size=1",
                             "train.val_every=0", "train.panel_every=0"])
    Trainer(cfg, tmp / "run", quiet=True).run()
    ckpt, images = tmp / "run" / "latest.pt", root / "sequences" / "00" / "image_2"
    print(f"torch threads: {torch.get_num_threads()}, device {args.device}, {args.frames} frames of 608x160, "
          f"batch {args.batch}, {cfg.model.encoder} + {cfg.model.decoder} decoder")

    net = load_trained(ckpt, args.device).depth_net
    x = torch.stack([to_chw(read_rgb(p)) for p in sorted(images.glob("*.png"))[:args.batch]]).to(args.device)
    with torch.inference_mode():
        net(x)
        t = time.perf_counter()
        for _ in range(-(-args.frames // args.batch)):
            net(x)
        forward = time.perf_counter() - t
    print(f"depth net forward alone: {forward:.2f} s ({args.frames / forward:.1f} frames/s)")
    for pointcloud in (False, True):
        out = tmp / f"out_{int(pointcloud)}"
        t = time.perf_counter()
        res = predict(ckpt, [images], out, device=args.device, batch_size=args.batch, pointcloud=pointcloud,
                      progress=False)
        total = time.perf_counter() - t
        print(f"predict{' --pointcloud' if pointcloud else ''}: {total:.2f} s for {res['n_frames']} frames "
              f"({res['n_frames'] / total:.1f} frames/s; forward share {forward / total:.0%})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
