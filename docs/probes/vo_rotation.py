"""Does a VO net predict the per-frame rotation, or a constant? The measurements behind
docs/results.md ("What the VO learns").

  python docs/probes/vo_rotation.py yaw GT_POSES_DIR PRED_POSES_DIR SEQ [SEQ ...]
      per-frame yaw (degrees, about the camera's y axis) of the estimate against the truth:
      its spread and the least-squares slope of estimate on truth (1 = the turns are followed,
      0 = a constant rotation), and the sum over the sequence (the whole turn); poses are KITTI
      odometry files (N lines of 3x4 T_world<-cam).
  python docs/probes/vo_rotation.py supervised DATA_ROOT STEPS {imagenet,caffe} [--train 00 01 ..] [--test 04 05]
      trains featrecon's VONet from random init on the ground-truth relative poses of a
      synthetic (KITTI odometry layout) dataset, batch 4, Adam 1e-3 on the suite's step
      schedule (x0.1 at 0.375 and 0.75 of STEPS), pose layer at lr_mult 0.1 / 0.2 as in
      training (the other biases at the weights' rate, not the code's 2x), loss = 10 |R - R_gt|_1 + |t - t_gt|_1; prints the yaw slope on held-out and
      training pairs five times, and the share of fc1 units alive (also after steps 1, 2, 5, 10
      and 20). Variants: --warmup N (linear learning-rate warm-up over N steps), --lr-scale F
      (every layer's rate x F), --fc-lr-scale F (fc1 and fc2 only), --pose-lr-scale F (the pose
      layer fc3 only), --rot-weight W (the 10 of the loss), --conv-bn (a BatchNorm
      between every conv and its ReLU; not an option of featrecon), --max-frame N (train on the
      pairs of frames 0 .. N-1 of each training sequence only). 1 torch thread, seed 0.
  python docs/probes/vo_rotation.py alive CHECKPOINT DATA_ROOT SEQ [SEQ ...]   (or CHECKPOINT = init:caffe|init:imagenet)
      the share of the VO net's last conv channels and fc1 / fc2 units that are active (> 0)
      on at least one of the first 128 frame pairs of SEQ: a ReLU unit that is 0 on every
      input passes no gradient and stays dead.
"""
from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from featrecon.data.kitti.files import read_poses


def yaw_deg(T: np.ndarray) -> np.ndarray:
    """(N, 4, 4) or (N, 3, 3) rotations -> (N,) angle about the camera's y axis (degrees)."""
    return np.degrees(np.arctan2(T[:, 0, 2], T[:, 2, 2]))


def frame_yaw(T_world_cam: np.ndarray) -> np.ndarray:
    """(N, 4, 4) camera poses -> (N - 1,) yaw of each step (degrees)."""
    return yaw_deg(np.linalg.inv(T_world_cam[:-1]) @ T_world_cam[1:])


def yaw_fit(gt_deg: np.ndarray, est_deg: np.ndarray) -> dict:
    slope = float(np.polyfit(gt_deg, est_deg, 1)[0])
    return {"gt_std": float(gt_deg.std()), "est_mean": float(est_deg.mean()), "est_std": float(est_deg.std()),
            "slope": slope, "corr": float(np.corrcoef(gt_deg, est_deg)[0, 1]),
            "gt_total": float(gt_deg.sum()), "est_total": float(est_deg.sum())}


def cmd_yaw(a) -> None:
    for seq in a.seqs:
        f = yaw_fit(frame_yaw(read_poses(f"{a.gt}/{seq}.txt")), frame_yaw(read_poses(f"{a.pred}/{seq}.txt")))
        print(f"{seq}: true yaw std {f['gt_std']:.3f} deg | estimate mean {f['est_mean']:+.3f} std "
              f"{f['est_std']:.3f} deg | slope {f['slope']:+.2f} corr {f['corr']:+.2f} | whole turn "
              f"{f['est_total']:+.1f} deg (truth {f['gt_total']:+.1f})")


def alive_shares(net, ds, n: int = 128) -> dict:
    """Share of units active on at least one of the first ``n`` pairs of ``ds``."""
    acts = {}
    net.eval()
    with torch.no_grad():
        for i in range(0, min(n, len(ds)), 16):
            s = [ds[j] for j in range(i, min(i + 16, n, len(ds)))]
            h = net.hidden(torch.stack([x["live_temporal"] for x in s]), torch.stack([x["ref"] for x in s]))
            for k, v in h.items():
                on = (v > 0).flatten(2).any(2) if v.dim() == 4 else v > 0
                acts[k] = on.any(0) | acts.get(k, torch.zeros_like(on[0]))
    net.train()
    return {k: v.float().mean().item() for k, v in acts.items()}


def cmd_alive(a) -> None:
    from featrecon.data.kitti.odometry import KittiOdometry
    from featrecon.models.loading import load_trained
    from featrecon.models.vo_net import VONet

    torch.set_num_threads(1)
    if a.checkpoint.startswith("init:"):
        torch.manual_seed(0)
        net = VONet(input_norm=a.checkpoint[5:])
    else:
        net = load_trained(a.checkpoint).vo_net
    shares = alive_shares(net, KittiOdometry(a.root, a.seqs, 256, 80, depth_gt=False))
    print(" | ".join(f"{k} alive {v:.2f}" for k, v in shares.items()))


def cmd_supervised(a) -> None:
    from featrecon.data.kitti.odometry import KittiOdometry
    from featrecon.models.vo_net import VONet

    torch.manual_seed(0)
    torch.set_num_threads(1)
    train = KittiOdometry(a.root, a.train, 256, 80, depth_gt=False)
    test = KittiOdometry(a.root, a.test, 256, 80, depth_gt=False)
    net = VONet(input_norm=a.vo_input)
    if a.conv_bn:  # probe-only variant: a BatchNorm between every conv and its ReLU
        net.convs = torch.nn.Sequential(*[m for layer in net.convs for m in (
            (layer, torch.nn.BatchNorm2d(layer.out_channels)) if isinstance(layer, torch.nn.Conv2d) else (layer,))])
    convs = [p for n, p in net.named_parameters() if n.startswith("convs.")]
    fcs = [p for n, p in net.named_parameters() if n.startswith(("fc1.", "fc2."))]
    groups = [{"params": convs, "lr": 1e-3}, {"params": fcs, "lr": 1e-3 * a.fc_lr_scale},
              {"params": [net.fc3.weight], "lr": 1e-4 * a.pose_lr_scale},
              {"params": [net.fc3.bias], "lr": 2e-4 * a.pose_lr_scale}]
    for g in groups:
        g["lr"] *= a.lr_scale
    opt = torch.optim.Adam(groups, betas=(0.9, 0.999), eps=1e-8)
    base = [g["lr"] for g in groups]

    def batch(ds, idx):
        s = [ds[i] for i in idx]
        return (torch.stack([x["live_temporal"] for x in s]), torch.stack([x["ref"] for x in s]),
                torch.stack([torch.as_tensor(x["pose_gt"]) for x in s]).float())

    def slope(ds, n=None) -> float:
        net.eval()
        gt, est = [], []
        with torch.no_grad():
            idx = list(range(len(ds) if n is None else min(n, len(ds))))
            for i in range(0, len(idx), 16):
                live, ref, T = batch(ds, idx[i:i + 16])
                gt.append(T.numpy())
                est.append(net(live, ref)["T"].numpy())
        net.train()
        return yaw_fit(yaw_deg(np.concatenate(gt)), yaw_deg(np.concatenate(est)))["slope"]

    pairs = [i for i, (_, f) in enumerate(train.index) if f < a.max_frame]  # f: the pair's later frame
    rng, t0 = np.random.default_rng(0), time.time()
    for step in range(1, a.steps + 1):
        for g, lr in zip(groups, base):
            warm = min(1.0, step / a.warmup) if a.warmup else 1.0
            g["lr"] = lr * warm * 0.1 ** int(step / (0.375 * a.steps))
        live, ref, T = batch(train, [pairs[j] for j in rng.integers(0, len(pairs), 4)])
        P = net(live, ref)["T"]
        loss = a.rot_weight * (P[:, :3, :3] - T[:, :3, :3]).abs().sum() + (P[:, :3, 3] - T[:, :3, 3]).abs().sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if step in (1, 2, 5, 10, 20):
            print(f"step {step}: fc1 alive {alive_shares(net, test)['fc1']:.2f}", flush=True)
        if step % max(1, a.steps // 5) == 0:
            print(f"step {step}: yaw slope held-out {slope(test):+.2f}, training (first 149 pairs) "
                  f"{slope(train, 149):+.2f}; fc1 alive {alive_shares(net, test)['fc1']:.2f} "
                  f"({time.time() - t0:.0f} s)", flush=True)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="cmd", required=True)
    y = sub.add_parser("yaw")
    y.add_argument("gt")
    y.add_argument("pred")
    y.add_argument("seqs", nargs="+")
    s = sub.add_parser("supervised")
    s.add_argument("root")
    s.add_argument("steps", type=int)
    s.add_argument("vo_input", choices=("imagenet", "caffe"))
    s.add_argument("--train", nargs="+", default=["00", "01", "02", "03"])
    s.add_argument("--test", nargs="+", default=["04", "05"])
    s.add_argument("--warmup", type=int, default=0)
    s.add_argument("--lr-scale", type=float, default=1.0)
    s.add_argument("--fc-lr-scale", type=float, default=1.0)
    s.add_argument("--pose-lr-scale", type=float, default=1.0)
    s.add_argument("--rot-weight", type=float, default=10.0)
    s.add_argument("--conv-bn", action="store_true")
    s.add_argument("--max-frame", type=int, default=10 ** 9)
    al = sub.add_parser("alive")
    al.add_argument("checkpoint")
    al.add_argument("root")
    al.add_argument("seqs", nargs="+")
    a = p.parse_args()
    {"yaw": cmd_yaw, "supervised": cmd_supervised, "alive": cmd_alive}[a.cmd](a)


if __name__ == "__main__":
    main()
