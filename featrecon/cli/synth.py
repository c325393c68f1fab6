"""``featrecon synth``: render the built-in synthetic stereo dataset to a folder."""
from __future__ import annotations

import time
from featrecon.commands import non_negative_int, positive_int

NAME = "synth"
TAKES_SET = False  # its own options only: --set is refused
HELP = "render synthetic stereo driving sequences (KITTI odometry layout or posed RGB-D)"


EXAMPLE = "featrecon synth --out data/synth --sequences 2 --frames 30"
def add_arguments(p) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (new, empty or an earlier synth's)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace an --out folder that holds other files (its earlier outputs are replaced anyway)")
    p.add_argument("--sequences", type=positive_int, default=2, metavar="N", help="number of sequences (default 2)")
    p.add_argument("--frames", type=positive_int, default=100, metavar="M", help="stereo frames per sequence (default 100)")
    p.add_argument("--width", type=positive_int, default=256, metavar="W", help="image width (default 256)")
    p.add_argument("--height", type=positive_int, default=80, metavar="H", help="image height (default 80)")
    p.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="random seed (default 0)")
    p.add_argument("--format", default="kitti_odometry", choices=["kitti_odometry", "posed_rgbd"],
                   help="output layout (default kitti_odometry)")
    p.add_argument("--clean", action="store_true", help="no exposure changes, sensor noise or vignetting")
    p.add_argument("--workers", type=non_negative_int, default=0, metavar="K", help="render processes (0 = auto)")


def run(args) -> int:
    # lazy: keeps featrecon --help free of torch (the renderer: numpy, cv2)
    from featrecon.data.synthetic import SynthConfig, render_dataset
    from featrecon.io import staged_dir

    t0 = time.perf_counter()
    with staged_dir(args.out, args.overwrite, NAME) as stage:  # a complete dataset, or the old folder untouched
        render_dataset(stage, sequences=args.sequences, frames=args.frames, width=args.width, height=args.height,
                       seed=args.seed, config=SynthConfig(clean=args.clean), format=args.format,
                       workers=args.workers)
    out = args.out
    dt = time.perf_counter() - t0
    n = args.sequences * args.frames
    print(f"wrote {n} stereo frames ({args.sequences} x {args.frames}, {args.width}x{args.height}, {args.format}) "
          f"to {out} in {dt:.1f} s ({n / max(dt, 1e-9):.1f} frames/s)")
    return 0
