"""Visual-odometry evaluation of a trained checkpoint (``featrecon eval-vo --checkpoint``).

For every sequence the VO net runs on the consecutive pairs in order: the dataset's
pair sample of reference frame ``k`` has ``live_temporal`` = frame ``k-1`` and ``ref`` =
frame ``k``, and ``VONet(live, ref)["T"]`` = T_ref_to_live = T_{k -> k-1}: the pose of
frame k in frame k-1's camera. :func:`chain_relative_poses` chains them into
``T_k->0 = T_k-1->0 @ T_k->k-1`` (frame 0 the identity).

Frames: the VO net sees the left colour camera (KITTI camera 2); KITTI pose files are of
camera 0. Each relative pose is conjugated by ``C = T_cam0_to_cam2`` (from P0/P2 of the
sequence's calib.txt, identity without P0; a dataset may give ``camera_offset(seq)``
itself): ``T0 = inv(C) T2 C``, so the written
``<seq>.txt`` compares directly with ``poses/<seq>.txt``. Rotations are projected onto
SO(3) (SVD, float64) before chaining so that long chains stay rigid.

Ground truth (when ``poses/<seq>.txt`` exists) is re-based to start at the identity
(``inv(G_0) G_k``; KITTI's already does) and evaluated with the KITTI segment metric and
ATE (:mod:`featrecon.evaluation.odometry`), no alignment by default (stereo-trained
models are metric). Reports: :func:`featrecon.evaluation.vo_report.write_vo_report`.
"""
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import torch

from featrecon.data.kitti.files import calib_matrix, read_calib, write_poses
from featrecon.data.kitti.odometry import KittiOdometry
from featrecon.data.kitti.raw import stereo_extrinsics
from featrecon.data.loader import SignalSafeDataLoader, build_dataset
from featrecon.errors import CheckpointError, ConfigError, DataError
from featrecon.evaluation.depth_eval import load_for_eval, resolve_for_eval
from featrecon.evaluation.odometry import (KITTI_LENGTHS, align_trajectory, ate, chain_relative_poses,
                                           kitti_odometry_errors)
from featrecon.evaluation.vo_report import write_vo_report
from featrecon.io import check_output_dir, staged_dir

OWNER = "eval-vo"  # the output folder's marker (featrecon.io.staged_dir)

__all__ = ["evaluate_vo_checkpoint", "predict_sequence", "camera_offset", "project_rotations",
           "trajectory_from_relative"]


def project_rotations(T: np.ndarray) -> np.ndarray:
    """(N, 4, 4) transforms -> the same with each rotation block replaced by its nearest rotation."""
    T = np.array(T, dtype=np.float64)
    U, _, Vt = np.linalg.svd(T[:, :3, :3])
    d = np.sign(np.linalg.det(U @ Vt))
    U[:, :, 2] *= d[:, None]
    T[:, :3, :3] = U @ Vt
    T[:, 3] = (0.0, 0.0, 0.0, 1.0)
    return T


def camera_offset(root, seq: str) -> np.ndarray:
    """``C = T_cam0_to_cam2`` (4, 4) of an odometry-layout sequence (identity without P0)."""
    path = Path(root) / "sequences" / seq / "calib.txt"
    c = read_calib(path)
    if "P0" not in c:
        return np.eye(4)
    return stereo_extrinsics(calib_matrix(c, "P0", (3, 4), path), calib_matrix(c, "P2", (3, 4), path))


def trajectory_from_relative(rel, C=None) -> np.ndarray:
    """Relative poses (N-1, 4, 4) ``T_k->k-1`` of the image camera -> (N, 4, 4) camera-0 trajectory.

    Each pose is conjugated into camera 0 (``inv(C) T C``, ``C = T_cam0_to_cam2``; None =
    identity), its rotation projected onto SO(3), then chained (frame 0 the identity).
    """
    rel = np.asarray(rel, dtype=np.float64)
    if C is not None:
        rel = np.linalg.inv(C) @ rel @ np.asarray(C, dtype=np.float64)
    return chain_relative_poses(project_rotations(rel))


@torch.no_grad()
def predict_sequence(vo_net, dataset, seq: str, device="cpu", batch_size: int = 8, num_workers: int = 0,
                     bar=None) -> np.ndarray:
    """Relative poses (N-1, 4, 4) float64 ``T_k->k-1`` (camera of the images) of sequence ``seq``."""
    from torch.utils.data import Subset

    idx = dataset.sequence_indices(seq)
    loader = SignalSafeDataLoader(Subset(dataset, idx), batch_size=int(batch_size), shuffle=False, num_workers=num_workers)
    dev = torch.device(device)
    out = []
    for batch in loader:
        T = vo_net(batch["live_temporal"].to(dev), batch["ref"].to(dev))["T"]  # (B, 4, 4) T_{k -> k-1}
        out.append(T.double().cpu().numpy())
        if bar is not None:
            bar.update(len(T))
    rel = np.concatenate(out, 0)
    if len(rel) != dataset.frame_count(seq) - 1:
        raise DataError(f"sequence {seq}: {len(rel)} pairs for {dataset.frame_count(seq)} frames")
    return rel


def path_length(poses: np.ndarray) -> float:
    """(N, 4, 4) camera-to-world poses -> metres travelled by the camera centre."""
    c = poses[:, :3, 3]
    return float(np.linalg.norm(np.diff(c, axis=0), axis=1).sum()) if len(c) > 1 else 0.0


def fitting_lengths(shortest_path_m: float) -> tuple:
    """KITTI's 100..800 m when a test sequence of ``shortest_path_m`` metres fits the shortest,
    else five lengths of a round step (1, 2 or 5 x 10^k m) up to about 5/6 of that path."""
    if shortest_path_m >= min(KITTI_LENGTHS):
        return KITTI_LENGTHS
    raw = max(shortest_path_m / 6.0, 1e-3)
    k = 10.0 ** np.floor(np.log10(raw))
    unit = next(m * k for m in (5, 2, 1) if m * k <= raw)
    return tuple(round(unit * i, 6) for i in range(1, 6))


def _trajectory_result(gt, pred, align, lengths, step) -> dict:
    """:func:`featrecon.evaluation.vo_report.evaluate_trajectory` with segment ``lengths``/``step``."""
    aligned, s, _, _ = align_trajectory(gt, pred, align)
    out = {"n_frames": int(len(gt)), "align": align, "scale": float(s)}
    out.update(kitti_odometry_errors(gt, aligned, lengths=lengths, step=step))
    a = ate(gt, aligned, "none")
    out["ate"] = {k: a[k] for k in ("rmse", "mean", "max")}
    return out


_VO_API = ("sequences", "sequence_indices", "poses", "frame_count")


def sequence_trajectory(vo_net, ds, seq: str, device="cpu", batch_size: int = 8, num_workers: int = 0,
                        bar=None) -> np.ndarray:
    """(N, 4, 4) chained poses ``T_k->0`` of sequence ``seq`` in the frame of ``ds``'s pose files
    (:func:`predict_sequence`, then :func:`trajectory_from_relative` with the dataset's camera offset)."""
    rel = predict_sequence(vo_net, ds, seq, device, batch_size, num_workers, bar)
    return trajectory_from_relative(rel, _dataset_camera_offset(ds, seq))


def has_sequences(ds) -> bool:
    """Whether dataset ``ds`` has the sequence API that VO evaluation reads (:data:`_VO_API`)."""
    return all(hasattr(ds, a) for a in _VO_API)


@torch.no_grad()
def dataset_vo_errors(vo_net, ds, device="cpu", lengths=None, step: int = 10, batch_size: int = 8) -> dict | None:
    """KITTI segment errors of ``vo_net`` on every sequence of ``ds`` that has ground-truth poses,
    averaged over them: ``{"t_err": %, "r_err": deg/100 m, "sequences": n}``, or None without any.

    As :func:`evaluate_vo_checkpoint` without files: no alignment, ``lengths`` (None: those that
    fit the shortest sequence, :func:`fitting_lengths`), start frames every ``step``."""
    was_training = vo_net.training
    vo_net.eval()
    try:
        pairs = []
        for seq in ds.sequences:
            gt = ds.poses(seq)
            if gt is None:
                continue
            pairs.append((np.linalg.inv(gt[0]) @ gt, sequence_trajectory(vo_net, ds, seq, device, batch_size)))
    finally:
        vo_net.train(was_training)
    if not pairs:
        return None
    lengths = tuple(lengths) if lengths else fitting_lengths(min(path_length(g) for g, _ in pairs))
    errs = [kitti_odometry_errors(g, p, lengths=lengths, step=step) for g, p in pairs]
    errs = [e for e in errs if e.get("t_err") is not None]
    if not errs:
        return None
    return {"t_err": float(np.mean([e["t_err"] for e in errs])), "r_err": float(np.mean([e["r_err"] for e in errs])),
            "sequences": len(errs)}


def _dataset_camera_offset(ds, seq: str) -> np.ndarray:
    """``C`` of ``seq``: the dataset's ``camera_offset(seq)`` when it has one, else from the
    odometry-layout calib.txt under its ``root``, else the identity (images of camera 0)."""
    if callable(getattr(ds, "camera_offset", None)):
        return np.asarray(ds.camera_offset(seq), dtype=np.float64)
    root = getattr(ds, "root", None)
    if root is not None and (Path(root) / "sequences" / seq / "calib.txt").is_file():
        return camera_offset(root, seq)
    return np.eye(4)


def _test_dataset(cfg, sequences, plugins=None):
    if sequences:
        cfg.data.test_sequences = [str(s) for s in sequences]
    ds = build_dataset(cfg, "test", plugins=plugins, depth_gt=False)
    missing = [a for a in _VO_API if not hasattr(ds, a)]
    if missing:
        raise ConfigError(f"data.dataset={cfg.data.dataset}: its test split ({type(ds).__name__}) lacks the "
                          f"sequence API that VO evaluation reads ({', '.join(missing)}; see "
                          "featrecon.data.kitti.odometry.KittiOdometry), although the dataset declares poses")
    if sequences and list(ds.sequences) != [str(s) for s in sequences]:
        if not isinstance(ds, KittiOdometry):
            raise DataError(f"{cfg.data.dataset}: cannot select sequences {', '.join(map(str, sequences))}")
        ds = KittiOdometry(ds.root, [str(s) for s in sequences], ds.width, ds.height, depth_gt=False, name=ds.name)
    return ds


def _run_sequences(vo_net, ds, final: Path, device, batch_size: int, workers: int, progress: bool):
    """The VO net over every sequence of ``ds``: ``(per-sequence results, [(seq, result, gt re-based,
    poses)] of those with ground truth, {seq: (N, 4, 4) poses})``; pose files named in ``final``."""
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=sum(ds.frame_count(s) - 1 for s in ds.sequences), desc="eval-vo", unit="pair",
                   file=sys.stderr, dynamic_ncols=True)
    per_seq, with_gt, trajectories = {}, [], {}
    try:
        for seq in ds.sequences:
            poses = sequence_trajectory(vo_net, ds, seq, device, batch_size, workers, bar)
            trajectories[seq] = poses
            res = {"pose_file": str(final / f"{seq}.txt"), "n_frames": int(len(poses))}
            gt = ds.poses(seq)
            res["has_gt"] = gt is not None
            if gt is not None:
                with_gt.append((seq, res, np.linalg.inv(gt[0]) @ gt, poses))
            per_seq[seq] = res
    finally:
        if bar is not None:
            bar.close()
    return per_seq, with_gt, trajectories


def evaluate_vo_checkpoint(ckpt, data_root=None, sequences=None, out_dir=None, device="cpu", overrides=None,
                           dataset=None, align: str = "none", lengths=None, step: int | None = None, batch_size: int = 8,
                           num_workers=None, progress: bool = True, overwrite: bool = False) -> dict:
    """Run the VO net of ``ckpt`` over whole sequences, write pose files and reports to ``out_dir``.

    ``sequences``: names (default: the dataset's test sequences: 09 10 for KITTI
    odometry, the held-out ones for synthetic); ``data_root`` without ``dataset`` is read
    as the checkpoint's dataset when the folder looks like it, else as the registered
    dataset whose layout it has (a synthetic checkpoint's root of odometry sequences:
    ``kitti_odometry``); the dataset must declare ground-truth poses; ``lengths``: segment
    lengths in metres (default ``eval.vo_lengths``, else KITTI's 100..800, or lengths that fit
    when a sequence is too short for them: :func:`fitting_lengths`, said in the report);
    ``step``: start-frame step (default ``eval.vo_step``).
    Returns ``{"checkpoint", "dataset", "sequences": {seq: {"pose_file", "n_frames",
    "has_gt"[, evaluate_trajectory keys]}}, "files": [...]}``. Raises CheckpointError
    when the checkpoint has no VO net (a run without the temporal loss). ``out_dir`` appears
    complete or not at all (:func:`featrecon.io.staged_dir`: an existing folder is replaced when it
    holds an earlier eval-vo's outputs, else refused unless ``overwrite``).
    """
    if out_dir is None:
        raise ConfigError("evaluate_vo_checkpoint: out_dir is required (pose files are written there)")
    check_output_dir(out_dir, overwrite, OWNER)
    cfg, _, vo_net, explicit = load_for_eval(ckpt, device, overrides, dataset, data_root)
    if vo_net is None:
        raise CheckpointError(f"{ckpt}: the run has no VO network (trained without the temporal loss, "
                              "loss.temporal=false, e.g. the stereo-only Baseline): nothing to evaluate for VO")
    plugins = resolve_for_eval(cfg, explicit, "eval-vo", needs=("triplet", "test", "poses"))
    ds = _test_dataset(cfg, sequences, plugins)
    workers = cfg.data.num_workers if num_workers is None else int(num_workers)
    lengths = tuple(lengths) if lengths else (tuple(cfg.eval.vo_lengths) or None)  # None: fit the data
    step = int(step) if step else cfg.eval.vo_step
    final = Path(out_dir)
    per_seq, with_gt, trajectories = _run_sequences(vo_net, ds, final, device, batch_size, workers, progress)
    note = None
    if lengths is None and with_gt:
        shortest = min(path_length(gt) for _, _, gt, _ in with_gt)
        lengths = fitting_lengths(shortest)
        if lengths != KITTI_LENGTHS:
            note = (f"segment lengths {', '.join(f'{x:g}' for x in lengths)} m, chosen to fit the shortest test "
                    f"sequence ({shortest:.0f} m; KITTI's 100-800 m segments need longer ones; set eval.vo_lengths)")
    entries = []
    for seq, res, gt, poses in with_gt:
        res.update(_trajectory_result(gt, poses, align, lengths or KITTI_LENGTHS, step))
        if note:
            res["lengths_note"] = note
        entries.append((seq, res, gt, poses))
    with staged_dir(final, overwrite, OWNER) as stage:
        for seq, poses in trajectories.items():
            write_poses(stage / f"{seq}.txt", poses)
        written = write_vo_report(stage, entries, title=f"Odometry: {cfg.data.dataset}") if entries else []
    files = [str(final / f"{seq}.txt") for seq in trajectories] + [str(final / Path(f).name) for f in written]
    return {"checkpoint": str(ckpt), "dataset": cfg.data.dataset, "data_root": cfg.data.root,
            "sequences": per_seq, "files": files, "lengths": list(lengths or KITTI_LENGTHS), "lengths_note": note}
