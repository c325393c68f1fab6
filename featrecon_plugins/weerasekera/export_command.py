"""``featrecon export-pseudo-gt``: a Temporal model's depth and chained poses as posed RGB-D pseudo ground truth.

``featrecon export-pseudo-gt --checkpoint TEMPORAL.ckpt [--data-root DIR] [--dataset NAME] --out PSEUDO_DIR
[--max-frames N]``; ``--dataset``: any registered dataset whose capabilities declare the triplet schema with
stereo (kitti_raw, kitti_odometry, synthetic, ...). The output is a posed RGB-D folder
(:mod:`featrecon.data.posed_rgbd`) for a command that trains on posed pairs to read with
``--data-root PSEUDO_DIR`` (see :mod:`featrecon_plugins.weerasekera.pseudo_gt`). Registered by the
descriptor plugin's hook module, as ``train-descriptor`` is.
"""
from __future__ import annotations

import json

from featrecon.commands import positive_float, positive_int

NAME = "export-pseudo-gt"
HELP = "write a Temporal checkpoint's predicted depth + chained VO poses over the train split as posed RGB-D"
EXAMPLE = "featrecon export-pseudo-gt --checkpoint runs/temporal/latest.pt --out runs/pseudo_gt"


def add_arguments(p) -> None:
    p.add_argument("--checkpoint", required=True, metavar="CKPT", help="a depth+VO checkpoint with a VO net (Temporal)")
    p.add_argument("--data-root", metavar="DIR", help="dataset root (default: the checkpoint's data)")
    p.add_argument("--dataset", metavar="NAME",
                   help="a registered stereo dataset of the triplet schema, e.g. kitti_raw, kitti_odometry, synthetic "
                        "(default: the checkpoint's, or the layout found in --data-root)")
    p.add_argument("--out", required=True, metavar="PSEUDO_DIR",
                   help="output folder (new, empty or an earlier export's; written whole or not at all)")
    p.add_argument("--overwrite", action="store_true", help="replace an --out folder that holds other files")
    p.add_argument("--max-frames", type=positive_int, metavar="N", help="export only the first N reference frames")
    p.add_argument("--max-depth", type=positive_float, default=80.0, metavar="M",
                   help="predicted depths above M metres are stored as invalid (default 80)")
    p.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N (default cpu)")
    p.add_argument("--batch-size", type=positive_int, default=8, help="frames per forward pass (default 8)")


def run(args) -> int:
    # lazy: keeps featrecon --help free of torch (torch, the networks, evaluation)
    from featrecon_plugins.weerasekera.pseudo_gt import export_pseudo_gt

    info = export_pseudo_gt(args.checkpoint, args.out, data_root=args.data_root, dataset=args.dataset,
                            max_frames=args.max_frames, device=args.device, batch_size=args.batch_size,
                            max_depth=args.max_depth, overrides=args.overrides, overwrite=args.overwrite)
    print(json.dumps({k: info[k] for k in ("dataset", "frames", "views")} | {"scenes": len(info["scenes"]),
                                                                               "out": args.out}))
    return 0
