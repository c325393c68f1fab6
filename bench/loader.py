"""Benchmark: data-loading rate vs the CPU training step rate, measured in one run.

Writes ~20 KITTI-sized (1242x375) stereo frames of random-but-smooth texture in the
kitti_odometry layout to a temp dir, then measures the samples/s that
:class:`~featrecon.data.kitti.odometry.KittiOdometry` + :func:`make_dataloader` deliver
resized to 608x160 (batch 4) with 0 and 2 workers, and the samples/s one training step
consumes: DepthNet (ResNet50-1by2 + bilinear decoder) on the reference view and VONet on
(live, ref), forward + backward at batch 4, 608x160, on this CPU. Target: 2 workers
deliver >= 2x the training rate. Both are measured here, separately (in real training
the workers share the CPU with the step). Run: ``python bench/loader.py``.
"""
from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np
import torch

W0, H0 = 1242, 375
P2 = np.array([[718.856, 0, 607.1928, 45.38225], [0, 718.856, 185.2157, -0.1130887], [0, 0, 1, 3.779761e-03]])
P3 = np.array([[718.856, 0, 607.1928, -337.2877], [0, 718.856, 185.2157, 2.369057], [0, 0, 1, 4.915215e-03]])


def _texture(rng: np.random.Generator) -> np.ndarray:
    """Random but smooth uint8 (H0, W0, 3): low-frequency noise plus finer detail."""
    coarse = cv2.resize(rng.uniform(0, 255, (12, 40, 3)).astype(np.float32), (W0, H0), interpolation=cv2.INTER_CUBIC)
    fine = cv2.resize(rng.normal(0, 25, (94, 311, 3)).astype(np.float32), (W0, H0), interpolation=cv2.INTER_LINEAR)
    return np.clip(coarse + fine, 0, 255).astype(np.uint8)


def write_fixture(root: Path, frames: int = 20, seed: int = 0) -> Path:
    """KITTI odometry layout, one sequence "00" with ``frames`` stereo PNGs at 1242x375."""
    from featrecon.data.kitti.files import write_calib, write_times

    rng = np.random.default_rng(seed)
    d = root / "sequences" / "00"
    for cam in (2, 3):
        (d / f"image_{cam}").mkdir(parents=True, exist_ok=True)
    for f in range(frames):
        for cam in (2, 3):
            cv2.imwrite(str(d / f"image_{cam}" / f"{f:06d}.png"), _texture(rng))
    write_calib(d / "calib.txt", {"P0": np.c_[P2[:, :3], np.zeros(3)], "P1": P2, "P2": P2, "P3": P3,
                                  "Tr": np.eye(4)[:3]})
    write_times(d / "times.txt", np.arange(frames) * 0.1)
    return root


def loader_rate(root: Path, workers: int, epochs: int, batch: int = 4, width: int = 608, height: int = 160) -> float:
    """Samples/s of the seeded DataLoader over ``epochs`` passes (after one warm-up pass)."""
    from featrecon.data.kitti.odometry import KittiOdometry
    from featrecon.data.loader import make_dataloader

    ds = KittiOdometry(root, ["00"], width=width, height=height)
    dl = make_dataloader(ds, batch, shuffle=True, seed=0, num_workers=workers)
    for _ in dl:  # warm-up: worker start, page cache
        pass
    n, t0 = 0, time.perf_counter()
    for _ in range(epochs):
        for b in dl:
            n += b["ref"].shape[0]
    return n / (time.perf_counter() - t0)


def train_rate(steps: int, batch: int = 4, width: int = 608, height: int = 160) -> float:
    """Samples/s of DepthNet + VONet forward + backward (+ Adam step) at (batch, 3, height, width)."""
    from featrecon.models import DepthNet, VONet

    torch.manual_seed(0)
    depth, vo = DepthNet("resnet50_1by2", "bilinear"), VONet()
    opt = torch.optim.Adam(list(depth.parameters()) + list(vo.parameters()), lr=1e-4)
    ref, live = torch.rand(batch, 3, height, width), torch.rand(batch, 3, height, width)

    def step():
        out = depth(ref)
        T = vo(live, ref)["T"]
        loss = out["inv_depth"].mean() + out["depth"].mean() * 1e-3 + T[:, :3, 3].pow(2).sum()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    step()  # warm-up
    t0 = time.perf_counter()
    for _ in range(steps):
        step()
    return steps * batch / (time.perf_counter() - t0)


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=20, help="stereo frames to write (default 20)")
    ap.add_argument("--epochs", type=int, default=3, help="timed passes over the data per setting")
    ap.add_argument("--steps", type=int, default=3, help="timed training steps")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="featrecon-bench-loader-") as tmp:
        root = write_fixture(Path(tmp), args.frames)
        load0 = loader_rate(root, 0, args.epochs)
        load2 = loader_rate(root, 2, args.epochs)
    train = train_rate(args.steps)
    res = {"cpu_threads": torch.get_num_threads(), "frames": args.frames, "batch": 4, "size": [160, 608],
           "source_size": [H0, W0], "loader_samples_per_s_0_workers": load0, "loader_samples_per_s_2_workers": load2,
           "train_samples_per_s": train, "train_steps_per_s": train / 4, "ratio_2_workers_over_train": load2 / train,
           "target_ratio": 2.0}
    print(f"data loading ({W0}x{H0} PNG -> 608x160, batch 4) vs training (DepthNet + VONet fwd+bwd, batch 4, "
          f"{torch.get_num_threads()} CPU threads)")
    print("| what | samples/s |")
    print("|---|---|")
    print(f"| loader, 0 workers | {load0:.1f} |")
    print(f"| loader, 2 workers | {load2:.1f} |")
    print(f"| training step ({train / 4:.3f} steps/s) | {train:.2f} |")
    print(f"2 workers / training = {load2 / train:.1f}x (target >= 2x)")
    return {"loader": res}


if __name__ == "__main__":
    main()
