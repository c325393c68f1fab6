"""``featrecon eval-depth``: Eigen-protocol depth metrics of a trained checkpoint.

``featrecon eval-depth --checkpoint CKPT [--data-root DIR] [--dataset NAME] [--split-file F] [--out DIR]
[--median-scaling] [--crop garg|none] [--device cpu]``

``--dataset`` takes any registered dataset (``featrecon plugins`` lists them) whose
capabilities declare ground-truth depth; a ``--data-root`` without ``--dataset`` is read
as the checkpoint's dataset when it looks like it, else as the layout found on disk.
The test split and the network resolution come from the checkpoint's stored config;
``--set data.*=...`` / ``--set eval.*=...`` change it. Writes ``metrics.json``,
``metrics.md``, ``per_image.csv`` and ``depth_grid.png`` to ``--out`` (default: ``eval_depth``
next to the checkpoint) and prints the Markdown table. Exit 0, or 2 on bad input.
"""
from __future__ import annotations

from pathlib import Path
from featrecon.commands import positive_int

NAME = "eval-depth"
HELP = "evaluate the depth network of a checkpoint (Eigen metrics, both caps) on a test split"


EXAMPLE = "featrecon eval-depth --checkpoint runs/baseline/latest.pt --data-root /data/kitti_raw"
def add_arguments(parser) -> None:
    parser.add_argument("--checkpoint", required=True, metavar="CKPT", help="a featrecon training checkpoint (.pt)")
    parser.add_argument("--data-root", metavar="DIR", help="dataset root (default: the checkpoint's data.root)")
    parser.add_argument("--dataset", metavar="NAME",
                        help="a registered dataset with ground-truth depth, e.g. kitti_raw, kitti_odometry, "
                             "synthetic (default: the checkpoint's data.dataset, or the layout found in --data-root)")
    parser.add_argument("--split-file", metavar="F", help="KITTI raw Eigen test split file (sets data.split)")
    parser.add_argument("--out", metavar="DIR", help="output folder (default: eval_depth next to the checkpoint)")
    parser.add_argument("--overwrite", action="store_true",
                   help="replace an --out folder that holds other files (its earlier outputs are replaced anyway)")
    parser.add_argument("--median-scaling", action="store_true", default=None,
                        help="per-image median scaling (monocular models; default off: stereo models are metric)")
    parser.add_argument("--crop", choices=("garg", "none"),
                        help="evaluation crop (default: the dataset's eval_crop capability: garg for the KITTI "
                             "datasets, none otherwise)")
    parser.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N (default cpu)")
    parser.add_argument("--batch-size", type=positive_int, default=4, help="images per forward pass (default 4)")
    parser.add_argument("--save-predictions", action="store_true",
                        help="also write predictions.npz (depth at the network resolution)")


def run(args) -> int:
    # lazy: keeps featrecon --help free of torch (torch, the networks)
    from featrecon.evaluation.depth_eval import evaluate_depth_checkpoint
    from featrecon.evaluation.depth_metrics import metrics_markdown

    out = Path(args.out) if args.out else Path(args.checkpoint).resolve().parent / "eval_depth"
    result = evaluate_depth_checkpoint(
        args.checkpoint, data_root=args.data_root, dataset=args.dataset, split_file=args.split_file, out_dir=out,
        device=args.device, overrides=args.overrides, median_scaling=args.median_scaling,
        batch_size=args.batch_size, crop=args.crop, save_predictions=args.save_predictions,
        overwrite=args.overwrite)
    print(metrics_markdown(result, title=f"{result['dataset']} test: {result['n_images']} images, "
                                         f"crop {result['crop']}, median scaling "
                                         f"{'on' if result['median_scaling'] else 'off'}"), end="")
    sr = result.get("scale_ratio")
    if sr and sr.get("median") is not None:
        print(f"scale ratio median(gt)/median(pred): median {sr['median']:.4f}, std {sr['std']:.4f}")
    for f in result["files"]:
        print(f"wrote {f}")
    return 0
