"""``featrecon synth``: render the built-in synthetic stereo dataset to a folder."""
from __future__ import annotations

import time

from featrecon.errors import ConfigError

NAME = "synth"
HELP = "render synthetic stereo driving sequences (KITTI odometry layout or posed RGB-D)"


EXAMPLE = "featrecon synth --out data/synth --sequences 2 --frames 30"
def add_arguments(p) -> None:
    p.add_argument("--out", required=True, metavar="DIR", help="output folder")
    p.add_argument("--sequences", type=int, default=2, metavar="N", help="number of sequences (default 2)")
    p.add_argument("--frames", type=int, default=100, metavar="M", help="stereo frames per sequence (default 100)")
    p.add_argument("--width", type=int, default=256, metavar="W", help="image width (default 256)")
    p.add_argument("--height", type=int, default=80, metavar="H", help="image height (default 80)")
    p.add_argument("--seed", type=int, default=0, metavar="S", help="random seed (default 0)")
    p.add_argument("--format", default="kitti_odometry", choices=["kitti_odometry", "posed_rgbd"],
                   help="output layout (default kitti_odometry)")
    p.add_argument("--clean", action="store_true", help="no exposure changes, sensor noise or vignetting")
    p.add_argument("--workers", type=int, default=0, metavar="K", help="render processes (0 = auto)")


def run(args) -> int:
    # lazy: keeps featrecon --help free of torch (the renderer: numpy, cv2)
    from featrecon.data.synthetic import SynthConfig, render_dataset

    if args.overrides:
        raise ConfigError("synth: --set is not used by this command; use its own options (see --help)")
    t0 = time.perf_counter()
    out = render_dataset(args.out, sequences=args.sequences, frames=args.frames, width=args.width,
                         height=args.height, seed=args.seed, config=SynthConfig(clean=args.clean),
                         format=args.format, workers=args.workers)
    dt = time.perf_counter() - t0
    n = args.sequences * args.frames
    print(f"wrote {n} stereo frames ({args.sequences} x {args.frames}, {args.width}x{args.height}, {args.format}) "
          f"to {out} in {dt:.1f} s ({n / max(dt, 1e-9):.1f} frames/s)")
    return 0
