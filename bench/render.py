"""Benchmark: the synthetic renderer, 200 stereo frames at 256x80 (target: "well under a minute").

Renders the dataset with ``featrecon.data.synthetic.render_dataset`` (default realism
knobs: nuisances on, supersampling 2, lens blur, anisotropic texture filtering) into a
temp dir with 1 and with 2 worker processes, and times one frame (left + right) at the
training size 608x160. Run: ``python bench/render.py [--frames 200]``.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path


def render_seconds(frames: int, width: int, height: int, workers: int) -> float:
    from featrecon.data.synthetic import render_dataset

    with tempfile.TemporaryDirectory(prefix="featrecon-bench-render-") as tmp:
        t0 = time.perf_counter()
        render_dataset(Path(tmp), sequences=1, frames=frames, width=width, height=height, seed=0, workers=workers)
        return time.perf_counter() - t0


def frame_seconds(width: int, height: int, repeats: int = 3) -> float:
    from featrecon.data.synthetic import build_sequence, render_frame

    seq = build_sequence(0, 0, repeats + 1, width, height)
    render_frame(seq, 0)  # warm-up
    t0 = time.perf_counter()
    for i in range(1, repeats + 1):
        render_frame(seq, i)
    return (time.perf_counter() - t0) / repeats


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=200)
    args = ap.parse_args(argv)
    one = render_seconds(args.frames, 256, 80, workers=1)
    two = render_seconds(args.frames, 256, 80, workers=2)
    big = frame_seconds(608, 160)
    print(f"synthetic renderer, {args.frames} stereo frames at 256x80 written as PNG ({os.cpu_count()} CPUs)")
    print("| what | seconds | frames/s |")
    print("|---|---|---|")
    print(f"| 1 worker | {one:.1f} | {args.frames / one:.1f} |")
    print(f"| 2 workers | {two:.1f} | {args.frames / two:.1f} |")
    print(f"| one stereo frame at 608x160, in memory | {big:.2f} | {1 / big:.1f} |")
    print(f"2 workers: {two:.1f} s for {args.frames} frames (target well under 60 s)")
    return {"render": {"frames": args.frames, "size": [80, 256], "seconds_1_worker": one, "seconds_2_workers": two,
                       "seconds_per_frame_608x160": big, "target_seconds": 60.0}}


if __name__ == "__main__":
    main()
