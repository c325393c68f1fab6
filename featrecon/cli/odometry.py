"""``featrecon odometry``: the VO net's trajectory of a folder of frames or a video.

``featrecon odometry --checkpoint CKPT INPUT --out DIR [--gt POSES.txt] [--calib calib.txt] [--every N]
[--max-frames N] [--batch-size N] [--device D] [--align none|se3|sim3] [--overwrite]``

Writes ``poses.txt`` (a KITTI pose file, the convention of ``eval-vo``), ``trajectory.png`` (top view
in metres), ``odometry.json``, and with ``--gt`` the metrics and pictures of ``eval-vo``
(:mod:`featrecon.inference.odometry`). Exit 0, or 2 on bad input with nothing written.
"""
from __future__ import annotations

import sys
from featrecon.commands import positive_float, positive_int

NAME = "odometry"
HELP = "the VO net's trajectory (KITTI pose file, top-view plot, metrics with --gt) of a folder of frames or a video"
EXAMPLE = "featrecon odometry --checkpoint runs/temporal/latest.pt drive.mp4 --out drive_vo"
SET_HELP = "not used by odometry (the networks and their settings come from the checkpoint)"
TAKES_SET = False


def add_arguments(p) -> None:
    p.add_argument("--checkpoint", required=True, metavar="CKPT", help="a featrecon train checkpoint with a VO net")
    p.add_argument("input", metavar="INPUT", help="a folder of frames (in name order) or a video file")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (must not exist or be empty)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out once the new outputs are done")
    p.add_argument("--gt", metavar="POSES.txt", help="ground-truth KITTI pose file, one pose per frame of INPUT")
    p.add_argument("--calib", metavar="calib.txt", help="KITTI calib.txt: write camera-0 poses (P0/P2), as eval-vo")
    p.add_argument("--every", type=positive_int, default=1, metavar="N", help="every N-th frame (default 1)")
    p.add_argument("--max-frames", type=positive_int, metavar="N", help="at most N frames")
    p.add_argument("--batch-size", type=positive_int, default=8, metavar="N", help="pairs per forward pass (default 8)")
    p.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N (default cpu)")
    p.add_argument("--align", default="none", help="with --gt: none (default, metric models) | se3 | sim3")
    p.add_argument("--lengths", type=positive_float, nargs="+", metavar="M",
                   help="with --gt: segment lengths in metres (default: KITTI's 100-800 m, or lengths that fit)")
    p.add_argument("--step", type=positive_int, default=10, metavar="N", help="with --gt: segment start every N frames")


def run(args) -> int:
    from featrecon.errors import ConfigError
    from featrecon.inference.odometry import odometry  # lazy: keeps featrecon --help free of torch

    for flag, given in (("--align", args.align != "none"), ("--lengths", args.lengths is not None),
                        ("--step", args.step != 10)):
        if given and args.gt is None:
            raise ConfigError(f"{flag}: only used with --gt (the metrics need ground truth)")
    result = odometry(args.checkpoint, args.input, args.out, gt=args.gt, calib=args.calib, device=args.device,
                      batch_size=args.batch_size, every=args.every, max_frames=args.max_frames, align=args.align,
                      lengths=args.lengths, step=args.step, overwrite=args.overwrite)
    text = f"odometry: {result['n_frames']} frames, {result['length_m']:.1f} m"
    m = result.get("metrics")
    if m:
        t = "-" if m.get("t_err") is None else f"{m['t_err']:.2f} %"
        text += f"; t_err {t}, ATE {m['ate']['rmse']:.2f} m"
    print(f"{text} -> {args.out}/", file=sys.stderr)
    print(f"{args.out}/poses.txt")
    return 0
