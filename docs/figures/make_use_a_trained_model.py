"""Draw the README's "Use a trained model" pictures from a checkpoint and a folder of frames.

    python docs/figures/make_use_a_trained_model.py --checkpoint runs/demo/temporal_feat/latest.pt \\
        --frames DATA/sequences/01/image_2 [--gt DATA/poses/01.txt] [--out docs/figures]

Runs ``featrecon predict --pointcloud`` on one frame and ``featrecon odometry`` on the folder
(through the command line, as a user would), then writes into ``--out``:
``use_depth.png`` (the frame above its colourised depth with the colour bar in metres),
``use_pointcloud.png`` (the frame's point cloud seen from the side: forward distance against
height, metres, coloured by the image) and ``use_trajectory.png`` (the odometry's top view).
Needs matplotlib.
"""
from __future__ import annotations

import argparse
import shutil
import tempfile
from pathlib import Path

import cv2
import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from featrecon.cli import main  # noqa: E402
from featrecon.inference.pointcloud import read_ply  # noqa: E402


def side_view(ply: Path, path: Path, max_points: int = 40000) -> None:
    """Forward distance z against height -y (camera frame), each point in its image colour."""
    pts, col = read_ply(ply)
    keep = np.random.default_rng(0).permutation(len(pts))[:max_points]
    pts, col = pts[keep], col[keep]
    fig, ax = plt.subplots(figsize=(7.5, 2.8), dpi=120)
    ax.scatter(pts[:, 2], -pts[:, 1], c=col / 255.0, s=0.6, linewidths=0)
    ax.set_xlabel("forward z [m]")
    ax.set_ylabel("up -y [m]")
    ax.set_xlim(0, float(np.percentile(pts[:, 2], 98)))
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(True, alpha=0.3)
    ax.set_title("point cloud from the side (featrecon predict --pointcloud)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def main_(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--checkpoint", required=True)
    ap.add_argument("--frames", required=True, help="a folder of frames (one sequence)")
    ap.add_argument("--gt", help="its KITTI pose file")
    ap.add_argument("--frame", type=int, default=0, help="which frame predict shows (index in the folder)")
    ap.add_argument("--out", default=str(Path(__file__).parent))
    args = ap.parse_args(argv)
    out, tmp = Path(args.out), Path(tempfile.mkdtemp(prefix="featrecon_figures_"))
    frame = sorted(Path(args.frames).glob("*.png"))[args.frame]
    assert main(["predict", "--checkpoint", args.checkpoint, str(frame), "--out", str(tmp / "pred"),
                 "--pointcloud", "--max-depth", "60"]) == 0
    rgb = cv2.imread(str(frame))
    depth = cv2.imread(str(tmp / "pred" / f"{frame.stem}_depth_color.png"))
    canvas = np.full((rgb.shape[0] + depth.shape[0], depth.shape[1], 3), 255, np.uint8)
    canvas[:rgb.shape[0], :rgb.shape[1]] = rgb
    canvas[rgb.shape[0]:] = depth
    scale = max(1, 600 // canvas.shape[1])  # small network sizes: enlarged (nearest) so that a reader can see
    cv2.imwrite(str(out / "use_depth.png"), cv2.resize(canvas, None, fx=scale, fy=scale,
                                                      interpolation=cv2.INTER_NEAREST))
    side_view(tmp / "pred" / f"{frame.stem}.ply", out / "use_pointcloud.png")
    vo = ["odometry", "--checkpoint", args.checkpoint, args.frames, "--out", str(tmp / "vo")]
    assert main(vo + (["--gt", args.gt] if args.gt else [])) == 0
    shutil.copy(tmp / "vo" / "trajectory.png", out / "use_trajectory.png")
    print(f"wrote {out / 'use_depth.png'}, {out / 'use_pointcloud.png'}, {out / 'use_trajectory.png'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main_())
