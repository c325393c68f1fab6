"""Pseudo ground truth for descriptor training ("KITTI Feat."): a Temporal model's depth and poses.

:func:`export_pseudo_gt` runs a trained depth + VO checkpoint over the TRAIN split of its
dataset (any registered dataset whose capabilities declare the triplet schema with stereo:
kitti_raw, kitti_odometry, synthetic, or a plugin's), in sequence then frame order, and
writes the posed RGB-D format (:mod:`featrecon.data.posed_rgbd`) at the network
resolution (data.width x data.height of the checkpoint, K of that resolution):

* ``left_<frame>``: the left image with the PREDICTED depth (depths above ``max_depth``
  stored as invalid); ``right_<frame>``: the right image, no depth.
* Poses. The dataset's sample of reference frame ``t+1`` holds ``live_temporal`` = frame
  ``t`` and ``VONet(live, ref)["T"]`` = ``T_{t+1 -> t}``: it maps points of camera t+1
  into camera t, ``X_t = T_{t+1->t} X_{t+1}``. With ``X_w = T_world_t X_t`` this gives
  ``T_world_{t+1} = T_world_t @ T_{t+1->t}`` (no inverse; the world is the left camera
  of the segment's first frame; rotations are projected onto SO(3)). The right camera:
  ``X_R = T_L_to_R X_L`` (the KNOWN stereo transform of the dataset) so
  ``T_world_R = T_world_L @ inv(T_L_to_R)``, and K_R is the dataset's right K.
* Pairs (``pairs.txt``): ``(L_t, R_t)``, ``(L_{t+1}, L_t)`` and ``(L_t, L_{t+1})``.

A scene is a run of consecutive frames of one sequence: ``<seq>``, and
``<seq>_<first frame>`` for later runs when the split skips frames (KITTI raw holds
validation frames out of its training drives). ``ROOT/format.json`` and
``ROOT/export.json`` (checkpoint, dataset, frame counts, scenes) plus ``export.md`` are
written last; every file is written atomically, into a folder that becomes the output only when
complete.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Subset

from featrecon.data.loader import SignalSafeDataLoader, build_dataset
from featrecon.data.posed_rgbd import View, write_format_marker, write_index, write_view_files
from featrecon.errors import CheckpointError, ConfigError, FeatreconError
from featrecon.evaluation.depth_eval import load_for_eval, resolve_for_eval
from featrecon.evaluation.odometry import chain_relative_poses
from featrecon.evaluation.vo_eval import project_rotations
from featrecon.io import atomic_write_text, check_output_dir, staged_dir

__all__ = ["NEEDS", "chain_left_poses", "right_pose", "export_pseudo_gt"]

#: capabilities the exported dataset must declare (featrecon.data.capabilities.require)
NEEDS = ("triplet", "stereo", "train")
OWNER = "export-pseudo-gt"  # the output folder's marker (featrecon.io.staged_dir)


def chain_left_poses(rel) -> np.ndarray:
    """(N-1, 4, 4) ``T_{t+1 -> t}`` (VO output) -> (N, 4, 4) ``T_world<-cam_t``, frame 0 the identity."""
    rel = np.asarray(rel, dtype=np.float64).reshape(-1, 4, 4)
    return chain_relative_poses(project_rotations(rel) if len(rel) else rel)


def right_pose(T_world_left: np.ndarray, T_left_to_right: np.ndarray) -> np.ndarray:
    """``T_world<-right = T_world<-left @ inv(T_left_to_right)`` (4, 4)."""
    return np.asarray(T_world_left, np.float64) @ np.linalg.inv(np.asarray(T_left_to_right, np.float64))


def _hwc(t: torch.Tensor) -> np.ndarray:
    return t.detach().float().cpu().permute(1, 2, 0).numpy()


class _Segment:
    """Views, records and pairs of one run of consecutive frames (one scene)."""

    def __init__(self, root: Path, name: str, seq: str, first: int):
        self.dir, self.name, self.seq, self.first, self.last = root / name, name, seq, first, first
        self.records, self.pairs, self.T = [], [], np.eye(4)

    def add(self, name, rgb, depth, K, T):
        self.records.append(write_view_files(self.dir, View(name, rgb, depth, K, T)))

    def close(self):
        write_index(self.dir, self.records, self.pairs)


class _SegmentWriter:
    """Cuts the exported frames into segments of consecutive frames and writes their views: the
    reference frame's predicted depth and chained VO pose, its stereo view, and the first frame of
    each segment (its live temporal view) with its own predicted depth."""

    def __init__(self, out: Path, max_depth: float) -> None:
        self.out, self.max_depth = out, max_depth
        self.segments: list[_Segment] = []
        self.seg: _Segment | None = None
        self.n_seq: dict[str, int] = {}

    def add_batch(self, batch: dict, depth_net, vo_net, dev, bar=None) -> None:
        seqs, frames = list(batch["meta"]["sequence"]), [int(f) for f in batch["meta"]["frame"]]
        starts, state = [], (self.seg.seq, self.seg.last) if self.seg is not None else None
        for s, f in zip(seqs, frames):
            starts.append(state is None or state != (s, f - 1))
            state = (s, f)
        ref, live = batch["ref"].to(dev), batch["live_temporal"].to(dev)
        depth = depth_net(ref)["depth"].float().cpu()
        idx = [i for i, st in enumerate(starts) if st]
        depth_first = depth_net(live[idx])["depth"].float().cpu() if idx else None
        rel = vo_net(live, ref)["T"].double().cpu().numpy()  # T_{t+1 -> t}
        for i, (s, f) in enumerate(zip(seqs, frames)):
            K, K_r = batch["K"][i].double().numpy(), batch["K_stereo"][i].double().numpy()
            if starts[i]:
                self._new_segment(s, f, batch["live_temporal"][i], depth_first[idx.index(i), 0].numpy(), K)
            seg = self.seg
            seg.T = seg.T @ project_rotations(rel[i:i + 1])[0]  # T_world_{t+1} = T_world_t @ T_{t+1->t}
            seg.add(f"left_{f:06d}", _hwc(batch["ref"][i]), _cap(depth[i, 0].numpy(), self.max_depth), K, seg.T)
            seg.add(f"right_{f:06d}", _hwc(batch["live_stereo"][i]), None, K_r,
                    right_pose(seg.T, batch["T_ref_to_stereo"][i].double().numpy()))
            L0, L1 = f"left_{f - 1:06d}", f"left_{f:06d}"
            seg.pairs += [(L1, f"right_{f:06d}"), (L1, L0), (L0, L1)]
            seg.last = f
            if bar is not None:
                bar.update(1)

    def _new_segment(self, seq: str, frame: int, first_rgb, first_depth, K) -> None:
        """Close the current segment and start one at ``frame - 1`` (the live view of ``frame``)."""
        if self.seg is not None:
            self.seg.close()
        k = self.n_seq.get(seq, 0)
        self.n_seq[seq] = k + 1
        self.seg = _Segment(self.out, seq if k == 0 else f"{seq}_{frame - 1:06d}", seq, frame - 1)
        self.segments.append(self.seg)
        self.seg.add(f"left_{frame - 1:06d}", _hwc(first_rgb), _cap(first_depth, self.max_depth), K, self.seg.T)

    def close(self) -> None:
        if self.seg is not None:
            self.seg.close()


@torch.no_grad()
def export_pseudo_gt(checkpoint, out_dir, data_root=None, dataset=None, max_frames=None, device="cpu",
                     batch_size: int = 8, max_depth: float = 80.0, overrides=None, num_workers=None,
                     progress: bool = True, overwrite: bool = False) -> dict:
    """Write the pseudo-ground-truth posed RGB-D folder ``out_dir`` (module docstring) -> export.json content.

    ``data_root`` (default: the checkpoint's) without ``dataset`` is read as the checkpoint's
    dataset when the folder looks like it, else as the registered dataset whose layout it has
    (a synthetic checkpoint's root of odometry sequences: kitti_odometry); the dataset must
    declare the triplet schema with stereo (:data:`NEEDS`); ``max_frames``: export only the
    first N reference frames;
    ``overrides``: ``data.*`` / ``eval.*`` ``--set`` strings. A checkpoint without a VO net
    (the stereo-only Baseline) raises CheckpointError. ``out_dir`` appears complete or not at all
    (:func:`featrecon.io.staged_dir`: an earlier export there is replaced, other files need ``overwrite``).
    """
    out = Path(out_dir)
    check_output_dir(out, overwrite, OWNER)
    cfg, depth_net, vo_net, explicit = load_for_eval(checkpoint, device, overrides, dataset, data_root)
    if vo_net is None:
        raise CheckpointError(f"{checkpoint}: the run has no VO network (trained without the temporal loss, e.g. "
                              "the stereo-only Baseline); export-pseudo-gt needs a Temporal checkpoint")
    plugins = resolve_for_eval(cfg, explicit, "export-pseudo-gt", needs=NEEDS)
    ds = build_dataset(cfg, "train", plugins=plugins, depth_gt=False)
    if max_frames is not None:
        if int(max_frames) < 1:
            raise ConfigError(f"--max-frames: must be >= 1, got {max_frames}")
        ds = Subset(ds, range(min(int(max_frames), len(ds))))
    workers = cfg.data.num_workers if num_workers is None else int(num_workers)
    loader = SignalSafeDataLoader(ds, batch_size=int(batch_size), shuffle=False, num_workers=workers)
    dev = torch.device(device)
    bar = None
    if progress:
        from tqdm import tqdm
        bar = tqdm(total=len(ds), desc="export-pseudo-gt", unit="frame", file=sys.stderr, dynamic_ncols=True)
    with staged_dir(out, overwrite, OWNER) as stage:
        info = _export_into(stage, loader, depth_net, vo_net, dev, bar, max_depth, checkpoint, cfg)
    return info


def _export_into(stage: Path, loader, depth_net, vo_net, dev, bar, max_depth: float, checkpoint, cfg) -> dict:
    """Every batch's views into ``stage``, then the marker and the export's JSON / Markdown."""
    writer = _SegmentWriter(stage, max_depth)
    try:
        for batch in loader:
            writer.add_batch(batch, depth_net, vo_net, dev, bar)
        writer.close()
    finally:
        if bar is not None:
            bar.close()
    segs = writer.segments
    if not segs:
        raise FeatreconError(f"{cfg.data.dataset}: the train split has no frames to export")
    H, W = int(batch["ref"].shape[-2]), int(batch["ref"].shape[-1])
    info = {"format": "featrecon-pseudo-gt", "version": 1, "checkpoint": str(checkpoint),
            "dataset": cfg.data.dataset, "data_root": cfg.data.root, "split": "train",
            "frames": sum(sg.last - sg.first for sg in segs), "views": sum(len(sg.records) for sg in segs),
            "width": W, "height": H, "max_depth": float(max_depth),
            "scenes": {sg.name: {"sequence": sg.seq, "first_frame": sg.first, "last_frame": sg.last,
                                 "views": len(sg.records), "pairs": len(sg.pairs)} for sg in segs}}
    write_format_marker(stage)
    atomic_write_text(stage / "export.md", _export_md(info))
    atomic_write_text(stage / "export.json", json.dumps(info, indent=2) + "\n")
    return info


def _cap(depth: np.ndarray, max_depth: float) -> np.ndarray:
    return np.where(depth <= max_depth, depth, 0.0).astype(np.float32)


def _export_md(info: dict) -> str:
    lines = [f"# Pseudo ground truth from `{info['checkpoint']}`", "",
             f"{info['frames']} reference frames of the {info['dataset']} train split at {info['width']}x"
             f"{info['height']}; predicted depth (<= {info['max_depth']:g} m) and chained VO poses.", "",
             "| scene | sequence | frames | views | pairs |", "|---|---|---|---|---|"]
    for name, s in info["scenes"].items():
        lines.append(f"| {name} | {s['sequence']} | {s['first_frame']}-{s['last_frame']} | {s['views']} | "
                     f"{s['pairs']} |")
    return "\n".join(lines) + "\n"
