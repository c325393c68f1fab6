"""``featrecon predict``: depth maps (and point clouds) of one's own images or videos.

``featrecon predict --checkpoint CKPT INPUT... --out DIR [--pointcloud] [--fx F --fy F --cx C --cy C |
--fov DEG] [--batch-size N] [--device D] [--every N] [--max-frames N] [--max-depth M] [--overwrite]``

INPUT: image files, folders of images, video files (anything OpenCV reads), any size. Writes per
frame the depth in metres (``.npy``, 16-bit PNG as KITTI's metres x 256, a colourised PNG with a
colour bar) and with ``--pointcloud`` a coloured ``.ply``, plus ``predictions.json``
(:mod:`featrecon.inference.predict`; intrinsics and the depth scale: :mod:`featrecon.inference.camera`).
Exit 0, or 2 on bad input with nothing written.
"""
from __future__ import annotations

import sys
from featrecon.commands import finite_float, positive_float, positive_int

NAME = "predict"
HELP = "depth in metres (and point clouds) for any images, folders of images or videos with a trained checkpoint"
EXAMPLE = "featrecon predict --checkpoint runs/temporal/latest.pt photo.jpg clip.mp4 --out predictions --pointcloud"
SET_HELP = "not used by predict (the networks and their settings come from the checkpoint)"
TAKES_SET = False


def add_arguments(p) -> None:
    p.add_argument("--checkpoint", required=True, metavar="CKPT", help="a featrecon train checkpoint (.pt)")
    p.add_argument("inputs", nargs="+", metavar="INPUT", help="image files, folders of images, video files")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (must not exist or be empty)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out once the new outputs are done")
    p.add_argument("--pointcloud", action="store_true", help="also write a coloured .ply point cloud per frame")
    p.add_argument("--max-depth", type=positive_float, metavar="M", help="leave points farther than M metres out of the .ply")
    for k, what in (("fx", "focal length x"), ("fy", "focal length y"), ("cx", "principal point x"),
                    ("cy", "principal point y")):
        p.add_argument(f"--{k}", type=finite_float, metavar="PX", help=f"{what} in pixels of the input images (all four together)")
    p.add_argument("--fov", type=finite_float, metavar="DEG", help="horizontal field of view in degrees (instead of --fx ...)")
    p.add_argument("--batch-size", type=positive_int, default=4, metavar="N", help="frames per forward pass (default 4)")
    p.add_argument("--device", default="cpu", help="cpu | cuda | cuda:N (default cpu)")
    p.add_argument("--every", type=positive_int, default=1, metavar="N", help="videos: every N-th frame (default 1)")
    p.add_argument("--max-frames", type=positive_int, metavar="N", help="at most N frames in all")


def run(args) -> int:
    from featrecon.inference.predict import predict  # lazy: keeps featrecon --help free of torch

    result = predict(args.checkpoint, args.inputs, args.out, device=args.device, batch_size=args.batch_size,
                     pointcloud=args.pointcloud, fx=args.fx, fy=args.fy, cx=args.cx, cy=args.cy, fov=args.fov,
                     every=args.every, max_frames=args.max_frames, max_depth=args.max_depth,
                     overwrite=args.overwrite)
    print(f"predict: {result['n_frames']} frames in {result['seconds']:.1f} s ({result['frames_per_s']:.1f} frames/s, "
          f"network {result['network_size'][1]}x{result['network_size'][0]}) -> {args.out}/", file=sys.stderr)
    print(f"{args.out}/predictions.json")
    return 0
