"""``featrecon eval-vo``: KITTI odometry metrics (t_err, r_err, ATE) of a trajectory.

Exactly one of two modes:

* pose-file mode: ``featrecon eval-vo --pred PRED.txt --gt GT.txt [--json OUT]
  [--align none|se3|sim3] [--out DIR]``;
* checkpoint mode: ``featrecon eval-vo --checkpoint CKPT [--data-root DIR] [--dataset NAME]
  [--sequences 09 10] [--out DIR] [--device cpu]``: any registered dataset whose capabilities
  declare ground-truth poses; runs the VO net over whole sequences, writes ``<seq>.txt``
  KITTI pose files and (with ground truth) the report to ``--out`` (default ``eval_vo``
  next to the checkpoint); see :mod:`featrecon.evaluation.vo_eval`.

Exit 0 on success, 1 when a trajectory with ground truth is too short for any
evaluation segment, 2 on bad input (one-line ``error:`` naming the file).
"""
from __future__ import annotations

import sys
from pathlib import Path

from featrecon.commands import positive_int
from featrecon.errors import ConfigError
from featrecon.io import atomic_write_text

NAME = "eval-vo"
HELP = "evaluate visual odometry: KITTI t_err/r_err and ATE of a pose file or of a checkpoint's VO net"


EXAMPLE = "featrecon eval-vo --checkpoint runs/temporal/latest.pt --data-root /data/kitti_odometry"
def add_arguments(parser) -> None:
    src = parser.add_argument_group("pose-file mode")
    src.add_argument("--pred", metavar="PRED.txt", help="estimated poses (KITTI format, 12 numbers a line)")
    src.add_argument("--gt", metavar="GT.txt", help="ground-truth poses (KITTI format)")
    ck = parser.add_argument_group("checkpoint mode")
    ck.add_argument("--checkpoint", metavar="CKPT", help="a featrecon training checkpoint with a VO net")
    ck.add_argument("--data-root", metavar="DIR",
                    help="dataset root (default: the checkpoint's data; without --dataset it is read as the "
                         "checkpoint's dataset when it looks like it, else as the layout found on disk, e.g. "
                         "sequences/NN/image_2 = kitti_odometry)")
    ck.add_argument("--dataset", metavar="NAME",
                    help="a registered dataset with ground-truth poses, e.g. kitti_odometry, synthetic "
                         "(default: the checkpoint's)")
    ck.add_argument("--sequences", nargs="+", metavar="SEQ",
                    help="sequences to run (default: the test sequences: 09 10 for KITTI, held-out synthetic)")
    ck.add_argument("--device", help="cpu | cuda | cuda:N (default cpu)")
    ck.add_argument("--batch-size", type=positive_int, help="frame pairs per forward pass (default 8)")
    parser.add_argument("--align", choices=("none", "se3", "sim3"), default="none",
                        help="align the estimate onto the gt before evaluating (default none: metric methods)")
    parser.add_argument("--json", metavar="OUT", help="write the results as JSON to this file")
    parser.add_argument("--out", metavar="DIR",
                        help="write the report (Markdown, JSON, trajectory and per-length plots) here")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an --out folder that holds other files (its earlier outputs are replaced anyway)")


def _print_result(r: dict) -> None:
    print(f"eval-vo: {r['pred']} vs {r['gt']}: {r['n_frames']} frames, {r['length_m']:.1f} m, "
          f"align {r['align']} (scale {r['scale']:.4f})")
    if r["n_segments"]:
        print(f"t_err {r['t_err']:.3f} %   r_err {r['r_err']:.3f} deg/100m   "
              f"ATE {r['ate']['rmse']:.3f} m   segments {r['n_segments']}")
    else:
        print(f"t_err -   r_err -   ATE {r['ate']['rmse']:.3f} m   segments 0")


def _print_checkpoint_result(res: dict) -> int:
    short = []
    for seq, r in res["sequences"].items():
        if not r["has_gt"]:
            print(f"{seq}: {r['n_frames']} frames, no ground-truth poses: wrote {r['pose_file']}")
            continue
        t = "-" if r["t_err"] is None else f"{r['t_err']:.3f} %"
        rr = "-" if r["r_err"] is None else f"{r['r_err']:.3f} deg/100m"
        print(f"{seq}: t_err {t}   r_err {rr}   ATE {r['ate']['rmse']:.3f} m   segments {r['n_segments']}   "
              f"({r['n_frames']} frames, {r['length_m']:.1f} m)")
        if not r["n_segments"]:
            short.append(f"{seq}: {r['message']}")
    for f in res["files"]:
        print(f"wrote {f}")
    for msg in short:
        print(f"eval-vo: {msg}", file=sys.stderr)
    return 1 if short else 0


def _run_checkpoint(args) -> int:
    # lazy: keeps featrecon --help free of torch (torch, the networks)
    from featrecon.evaluation.vo_eval import evaluate_vo_checkpoint
    from featrecon.evaluation.vo_report import to_json

    out = Path(args.out) if args.out else Path(args.checkpoint).resolve().parent / "eval_vo"
    res = evaluate_vo_checkpoint(args.checkpoint, data_root=args.data_root, sequences=args.sequences, out_dir=out,
                                 device=args.device or "cpu", overrides=args.overrides, dataset=args.dataset,
                                 align=args.align, batch_size=args.batch_size or 8, overwrite=args.overwrite)
    rc = _print_checkpoint_result(res)
    if args.json:
        atomic_write_text(args.json, to_json(res))
        print(f"wrote {args.json}")
    return rc


def run(args) -> int:
    # lazy: keeps featrecon --help free of torch (numpy, the report plots)
    from featrecon.evaluation.vo_report import evaluate_pose_files, to_json

    pose_mode = bool(args.pred or args.gt)
    if args.checkpoint and pose_mode:
        raise ConfigError("eval-vo: give either --checkpoint CKPT or --pred PRED.txt --gt GT.txt, not both")
    ck_only = [f"--{k.replace('_', '-')}" for k in ("data_root", "dataset", "sequences", "device", "batch_size")
               if getattr(args, k, None) is not None]
    if pose_mode and ck_only:
        raise ConfigError(f"eval-vo: {', '.join(ck_only)} belong to the checkpoint mode (--checkpoint CKPT)")
    if pose_mode and args.overrides:
        raise ConfigError(f"--set {args.overrides[0]}: the pose-file mode of eval-vo takes no config overrides "
                          "(the checkpoint mode's eval.* settings do not apply to pose files)")
    if args.checkpoint:
        return _run_checkpoint(args)
    if not args.pred or not args.gt:
        raise ConfigError("eval-vo: give --checkpoint CKPT, or both --pred PRED.txt and --gt GT.txt "
                          "(pose-file mode)")
    if args.out:
        from featrecon.io import staged_dir

        with staged_dir(args.out, args.overwrite, NAME) as stage:  # the whole report, or the old folder untouched
            result = evaluate_pose_files(args.pred, args.gt, out_dir=stage, align=args.align)
        result["files"] = [str(Path(args.out) / Path(f).name) for f in result["files"]]
    else:
        result = evaluate_pose_files(args.pred, args.gt, align=args.align)
    _print_result(result)
    if args.json:
        atomic_write_text(args.json, to_json({k: v for k, v in result.items() if k != "files"}))
        print(f"wrote {args.json}")
    for f in result.get("files", []):
        print(f"wrote {f}")
    if not result["n_segments"]:
        print(f"eval-vo: {result['message']}", file=sys.stderr)
        return 1
    return 0
