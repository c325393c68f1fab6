"""``featrecon odometry``: the VO net's trajectory of a folder of frames or a video.

The frames (a folder's images in name order, or a video's frames; every ``every``-th, at most
``max_frames``; read one at a time, so a long video needs no more memory than a short one) are
resized to the checkpoint's training size as the loaders do, and the VO net
runs on consecutive pairs exactly as ``eval-vo --checkpoint`` does
(:mod:`featrecon.evaluation.vo_eval`): ``VONet(live = frame k-1, ref = frame k)["T"]`` =
``T_k->k-1``, rotations projected onto SO(3), chained with frame 0 the identity; with ``calib``
(a KITTI ``calib.txt``) each relative pose is conjugated into camera 0 (P0 / P2), so the
written file compares with KITTI's ``poses/<seq>.txt``. A stereo-trained checkpoint is metric:
the trajectory is in metres.

Writes into ``out`` (all or nothing, :func:`featrecon.io.staged_dir`): ``poses.txt`` (KITTI pose
file: 12 numbers per frame, row-major 3x4 camera-to-world, the convention of ``eval-vo``),
``trajectory.png`` (top view, metres on the axes), ``odometry.json`` (frames used, their
positions in the input, the files, the metrics), and with ``gt`` (a KITTI pose file with one pose
per frame of the input) the report of ``eval-vo``: ``vo_metrics.md`` / ``.json``, the trajectory
against ground truth and errors by segment length.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

from featrecon.data.kitti.files import calib_matrix, read_calib, read_poses, write_poses
from featrecon.data.kitti.raw import stereo_extrinsics
from featrecon.data.schema import resize_rgb, to_chw
from featrecon.errors import CheckpointError, ConfigError, DataError
from featrecon.evaluation import plots
from featrecon.evaluation.odometry import KITTI_LENGTHS
from featrecon.evaluation.vo_eval import _trajectory_result, fitting_lengths, path_length, trajectory_from_relative
from featrecon.evaluation.vo_report import write_vo_report
from featrecon.inference.frames import count_frames, find_sources, iter_frames
from featrecon.inference.predict import check_counts
from featrecon.io import atomic_write_text, staged_dir
from featrecon.models.loading import load_trained
from featrecon.runtime import torch_device

__all__ = ["odometry", "calib_camera_offset"]


def calib_camera_offset(path) -> np.ndarray:
    """``C = T_cam0_to_cam2`` (4, 4) from a KITTI ``calib.txt`` (identity without P0)."""
    c = read_calib(path)
    if "P2" not in c:
        raise DataError(f"{path}: no P2 (the left colour camera) in the calibration file")
    if "P0" not in c:
        return np.eye(4)
    return stereo_extrinsics(calib_matrix(c, "P0", (3, 4), path), calib_matrix(c, "P2", (3, 4), path))


def _frames(input_path, every: int, max_frames):
    """``(frames, expected count, name)`` of a folder of images or one video: ``frames`` is an iterator
    (one frame in memory at a time), each with ``position`` (its index among all frames of the input)."""
    path = Path(input_path)
    sources = find_sources([path])
    if sources[0].kind == "video":
        frames = iter_frames(sources, every, max_frames)
        return ((f, f.index) for f in frames), count_frames(sources, every, max_frames), path.stem
    if not path.is_dir():
        raise ConfigError(f"{path}: one image; odometry needs a folder of frames or a video")
    positions = list(range(0, len(sources), every))[:max_frames]
    frames = iter_frames([sources[i] for i in positions])
    # a KITTI-layout image folder (sequences/04/image_2) is named after its sequence
    name = path.parent.name if path.name.startswith("image_") and path.parent.name else path.name
    return zip(frames, positions), len(positions), name


@torch.inference_mode()
def _relative_poses(vo_net, frames, W: int, H: int, dev, batch_size: int, bar=None) -> tuple[np.ndarray, list]:
    """``((N-1, 4, 4) float64 T_k->k-1 of consecutive frames, [position of each frame])``: the pairs of
    eval-vo, reading ``(frame, position)`` one at a time."""
    out, prev, pairs, positions = [], None, [], []

    def flush():
        live = torch.stack([p[0] for p in pairs]).to(dev)
        ref = torch.stack([p[1] for p in pairs]).to(dev)
        out.append(vo_net(live, ref)["T"].double().cpu().numpy())
        if bar is not None:
            bar.update(len(pairs))
        pairs.clear()

    for f, position in frames:
        positions.append(position)
        x = to_chw(resize_rgb(f.rgb, W, H))
        if prev is not None:
            pairs.append((prev, x))
            if len(pairs) == batch_size:
                flush()
        prev = x
    if pairs:
        flush()
    return (np.concatenate(out, 0) if out else np.zeros((0, 4, 4))), positions


def odometry(ckpt, input_path, out, gt=None, calib=None, device: str = "cpu", batch_size: int = 8, every: int = 1,
             max_frames: int | None = None, align: str = "none", lengths=None, step: int = 10,
             overwrite: bool = False, progress: bool = True) -> dict:
    """The trajectory of ``input_path`` into folder ``out`` (see the module docstring) -> the
    ``odometry.json`` dict."""
    check_counts(batch_size, every, max_frames)
    if align not in ("none", "se3", "sim3"):
        raise ConfigError(f"--align={align}: expected none, se3 or sim3")
    if step < 1:
        raise ConfigError(f"--step={step}: expected an integer >= 1")
    if lengths is not None and (not lengths or any(not (L > 0) for L in lengths)):
        raise ConfigError(f"--lengths={lengths}: expected segment lengths in metres > 0")
    dev = torch_device(device)
    frames, expected, name = _frames(input_path, every, max_frames)
    if expected < 2:
        raise DataError(f"{input_path}: {expected} frame(s); odometry needs at least 2")
    C = calib_camera_offset(calib) if calib is not None else None
    all_gt = read_poses(gt) if gt is not None else None
    trained = load_trained(ckpt, device=dev)
    if trained.vo_net is None:
        raise CheckpointError(f"{ckpt}: the run has no VO network (trained without the temporal loss, "
                              "loss.temporal=false, e.g. the stereo-only Baseline): no odometry to run")
    W, H = trained.cfg.data.width, trained.cfg.data.height
    bar = None
    if progress:
        from tqdm import tqdm  # lazy: the progress bar only when one is shown

        bar = tqdm(total=expected - 1, desc="odometry", unit="pair", file=sys.stderr, dynamic_ncols=True)
    try:
        rel, positions = _relative_poses(trained.vo_net, frames, W, H, dev, batch_size, bar)
    finally:
        if bar is not None:
            bar.close()
    if len(positions) < 2:
        raise DataError(f"{input_path}: {len(positions)} readable frame(s); odometry needs at least 2")
    gt_poses = None
    if all_gt is not None:
        if len(all_gt) <= positions[-1]:
            raise DataError(f"{gt}: {len(all_gt)} poses, but the input has frame {positions[-1]} "
                            f"(one pose per frame of {input_path} expected)")
        sel = all_gt[positions]
        gt_poses = np.linalg.inv(sel[0]) @ sel
    poses = trajectory_from_relative(rel, C)
    result = {"checkpoint": str(ckpt), "input": str(input_path), "network_size": [H, W], "n_frames": len(poses),
              "positions": positions, "camera": "camera 0 of " + str(calib) if calib else "the images' camera",
              "length_m": path_length(poses), "files": ["poses.txt", "trajectory.png", "odometry.json"]}
    with staged_dir(out, overwrite, "odometry") as stage:
        write_poses(stage / "poses.txt", poses)
        plots.plot_trajectories(gt_poses, poses, stage / "trajectory.png",
                                title=f"{name}: top view (x-z), {result['length_m']:.1f} m")
        if gt_poses is not None:
            lengths = tuple(lengths) if lengths else fitting_lengths(path_length(gt_poses))
            metrics = _trajectory_result(gt_poses, poses, align, lengths or KITTI_LENGTHS, step)
            files = write_vo_report(stage, [(name, metrics, gt_poses, poses)], title=f"Odometry: {name}")
            result.update(gt=str(gt), metrics=metrics, lengths=list(lengths))
            result["files"] += [Path(f).name for f in files]
        atomic_write_text(stage / "odometry.json", json.dumps(result, indent=2, default=float) + "\n")
    return result
