"""``featrecon predict``: depth (and point clouds) for any images or videos with a trained checkpoint.

Every frame (:mod:`.frames`) is resized to the checkpoint's training size (``data.width x
data.height``, INTER_AREA as the loaders do), run through the depth net in batches, and its depth
resized back to the frame's own size on inverse depth (bilinear, as ``eval-depth`` does:
:func:`featrecon.evaluation.depth_metrics.resize_depth`), times the depth scale of the
intrinsics (:mod:`.camera`). Per frame ``NAME`` in ``out``:

* ``NAME_depth.npy`` -- float32 (H, W) metres;
* ``NAME_depth.png`` -- 16-bit PNG, metres x 256 (KITTI's depth format), 0 = invalid or > 255.99 m;
* ``NAME_depth_color.png`` -- colourised inverse depth with a colour bar in metres;
* ``NAME.ply`` (with ``pointcloud``) -- the coloured point cloud in the camera frame;

and ``predictions.json``: the checkpoint, the network size, the intrinsics of every input size
(where they came from, the depth scale and why), and every frame's files and depth range. The
outputs are written into a temporary folder that becomes ``out`` only when every frame is done
(:func:`featrecon.io.staged_dir`): a failure leaves no half-written output.
"""
from __future__ import annotations

import json
import sys
import time
from itertools import islice
from pathlib import Path

import numpy as np
import torch

from featrecon.data.schema import resize_rgb, to_chw
from featrecon.errors import ConfigError
from featrecon.evaluation.depth_metrics import resize_depth
from featrecon.inference.camera import Camera, resolve_intrinsics, training_camera
from featrecon.inference.depth_files import write_depth_color, write_depth_npy, write_depth_png
from featrecon.inference.frames import count_frames, find_sources, iter_frames
from featrecon.inference.pointcloud import depth_to_points, write_ply
from featrecon.io import atomic_write_text, staged_dir
from featrecon.models.loading import load_trained
from featrecon.runtime import torch_device

__all__ = ["predict", "check_counts"]


def check_counts(batch_size, every, max_frames) -> None:
    """The numeric options of predict / odometry: one-line ConfigErrors naming the flag."""
    if batch_size < 1:
        raise ConfigError(f"--batch-size={batch_size}: expected an integer >= 1")
    if every < 1:
        raise ConfigError(f"--every={every}: expected an integer >= 1 (1 = every frame)")
    if max_frames is not None and max_frames < 1:
        raise ConfigError(f"--max-frames={max_frames}: expected an integer >= 1")


def _batches(frames, n: int):
    it = iter(frames)
    while chunk := list(islice(it, n)):
        yield chunk


class _Intrinsics:
    """The intrinsics of each input size, resolved once per size and said once per size."""

    def __init__(self, train: Camera | None, net_wh: tuple[int, int], given: dict, quiet: bool) -> None:
        self.train, self.net_wh, self.given, self.quiet = train, net_wh, given, quiet
        self.by_size: dict = {}

    def __call__(self, width: int, height: int):
        key = (width, height)
        if key not in self.by_size:
            intr = resolve_intrinsics(self.train, width, height, *self.net_wh, **self.given)
            self.by_size[key] = intr
            if not self.quiet:
                text = intr.note if intr is not None else ("intrinsics: none (the checkpoint records no training "
                                                           "camera and none was given); depth as predicted")
                print(f"predict: {width}x{height} images: {text}", file=sys.stderr)
        return self.by_size[key]

    def report(self) -> list[dict]:
        return [{"size": [h, w], "source": i.source, "camera": i.camera.as_dict(), "depth_scale": i.depth_scale,
                 "note": i.note} if i is not None else {"size": [h, w], "source": None, "depth_scale": 1.0}
                for (w, h), i in self.by_size.items()]


def _write_frame(stage: Path, frame, depth: np.ndarray, intr, pointcloud: bool, max_depth) -> dict:
    name = frame.name
    files = [f"{name}_depth.npy", f"{name}_depth.png", f"{name}_depth_color.png"]
    write_depth_npy(stage / files[0], depth)
    write_depth_png(stage / files[1], depth)
    write_depth_color(stage / files[2], depth)
    if pointcloud:
        points, colours = depth_to_points(depth, intr.camera.K(), frame.rgb, max_depth)
        files.append(f"{name}.ply")
        write_ply(stage / files[-1], points, colours, comment=f"featrecon predict: {frame.source.path} frame "
                                                               f"{frame.index}; camera frame x right, y down, "
                                                               "z forward, metres")
    d = depth[np.isfinite(depth) & (depth > 0)]
    return {"name": name, "input": str(frame.source.path), "frame": frame.index, "size": list(depth.shape),
            "files": files, "depth_m": {"min": float(d.min()), "median": float(np.median(d)), "max": float(d.max())}
            if d.size else None}


@torch.inference_mode()
def predict(ckpt, inputs, out, device: str = "cpu", batch_size: int = 4, pointcloud: bool = False,
            fx=None, fy=None, cx=None, cy=None, fov=None, every: int = 1, max_frames: int | None = None,
            max_depth: float | None = None, overwrite: bool = False, progress: bool = True) -> dict:
    """Depth for every frame of ``inputs`` into folder ``out`` (see the module docstring) -> the
    ``predictions.json`` dict. ``max_depth``: points farther than this are left out of the ``.ply``."""
    check_counts(batch_size, every, max_frames)
    if max_depth is not None and not max_depth > 0:
        raise ConfigError(f"--max-depth={max_depth}: expected a depth in metres > 0")
    dev = torch_device(device)
    sources = find_sources(inputs)
    trained = load_trained(ckpt, device=dev)
    W, H = trained.cfg.data.width, trained.cfg.data.height
    intrinsics = _Intrinsics(training_camera({"camera": trained.camera}), (W, H),
                             dict(fx=fx, fy=fy, cx=cx, cy=cy, fov=fov), quiet=not progress)
    if pointcloud and intrinsics.train is None and fov is None and fx is None:
        raise ConfigError(f"{ckpt}: records no training camera; --pointcloud needs --fx --fy --cx --cy or --fov")
    total = count_frames(sources, every, max_frames)
    bar = None
    if progress:
        from tqdm import tqdm  # lazy: the progress bar only when one is shown

        bar = tqdm(total=total, desc="predict", unit="frame", file=sys.stderr, dynamic_ncols=True)
    start, frames = time.perf_counter(), []
    try:
        with staged_dir(out, overwrite, "predict") as stage:
            for chunk in _batches(iter_frames(sources, every, max_frames), batch_size):
                x = torch.stack([to_chw(resize_rgb(f.rgb, W, H)) for f in chunk]).to(dev)
                depth = trained.depth_net(x)["depth"].float()
                for f, d in zip(chunk, depth):
                    h0, w0 = f.rgb.shape[:2]
                    intr = intrinsics(w0, h0)
                    full = resize_depth(d, h0, w0) * (intr.depth_scale if intr is not None else 1.0)
                    frames.append(_write_frame(stage, f, full.astype(np.float32), intr, pointcloud, max_depth))
                if bar is not None:
                    bar.update(len(chunk))
            seconds = time.perf_counter() - start
            result = {"checkpoint": str(ckpt), "network_size": [H, W], "device": str(dev), "n_frames": len(frames),
                      "seconds": seconds, "frames_per_s": len(frames) / max(seconds, 1e-9),
                      "intrinsics": intrinsics.report(), "frames": frames}
            atomic_write_text(stage / "predictions.json", json.dumps(result, indent=2) + "\n")
    finally:
        if bar is not None:
            bar.close()
    return result
