"""``featrecon eval-vo``: KITTI odometry metrics (t_err, r_err, ATE) of a trajectory.

Pose-file mode: ``featrecon eval-vo --pred PRED.txt --gt GT.txt [--json OUT]
[--align none|se3|sim3] [--out DIR]``. Exit 0 on success, 1 when the trajectory is too
short for any evaluation segment, 2 on bad input (one-line ``error:`` naming the file).
"""
from __future__ import annotations

import sys

NAME = "eval-vo"
HELP = "evaluate visual odometry: KITTI t_err/r_err and ATE of a pose file against ground truth"


def add_arguments(parser) -> None:
    src = parser.add_argument_group("pose-file mode")
    src.add_argument("--pred", metavar="PRED.txt", help="estimated poses (KITTI format, 12 numbers a line)")
    src.add_argument("--gt", metavar="GT.txt", help="ground-truth poses (KITTI format)")
    parser.add_argument("--align", choices=("none", "se3", "sim3"), default="none",
                        help="align the estimate onto the gt before evaluating (default none: metric methods)")
    parser.add_argument("--json", metavar="OUT", help="write the results as JSON to this file")
    parser.add_argument("--out", metavar="DIR",
                        help="write the report (Markdown, JSON, trajectory and per-length plots) here")


def _print_result(r: dict) -> None:
    print(f"eval-vo: {r['pred']} vs {r['gt']}: {r['n_frames']} frames, {r['length_m']:.1f} m, "
          f"align {r['align']} (scale {r['scale']:.4f})")
    if r["n_segments"]:
        print(f"t_err {r['t_err']:.3f} %   r_err {r['r_err']:.3f} deg/100m   "
              f"ATE {r['ate']['rmse']:.3f} m   segments {r['n_segments']}")
    else:
        print(f"t_err -   r_err -   ATE {r['ate']['rmse']:.3f} m   segments 0")


def run(args) -> int:
    from featrecon.errors import ConfigError
    from featrecon.evaluation.vo_report import evaluate_pose_files, to_json
    from featrecon.io import atomic_write_text

    if not args.pred or not args.gt:
        raise ConfigError("eval-vo: pose-file mode needs both --pred PRED.txt and --gt GT.txt")
    result = evaluate_pose_files(args.pred, args.gt, out_dir=args.out, align=args.align)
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
