"""Registers the core datasets through ``featrecon_register_datasets``.

Every factory is ``factory(cfg: DataConfig, split: str, **kwargs) -> Dataset`` with
``split`` in {train, val, test}; ``kwargs`` go to the dataset class. Factories import
their modules lazily so that listing plugins stays cheap.

Splits ("val" = held-out frames used for validation during training):

* ``synthetic``: rendered once into ``data.cache_dir`` (default ``$FEATRECON_CACHE/synthetic``
  or ``~/.cache/featrecon/synthetic``; the renderer adds ``synth_<key>`` keyed by its
  settings) at (data.width, data.height), then read
  with the odometry loader: train = the first ``sequences - test_sequences`` sequences,
  val and test = the last ``data.synthetic.test_sequences``.
* ``kitti_odometry``: train = ``data.train_sequences`` (default 00-08), val and test =
  ``data.test_sequences`` (default 09, 10).
* ``kitti_raw``: train = Eigen training drives, val = frames held out of them
  (:data:`featrecon.data.kitti.raw.VAL_EVERY`), test = the Eigen split file ``data.split``
  in eval mode.

The descriptor-training pairs ``posed_rgbd`` and ``tum`` are registered by the descriptor plugin
(:mod:`featrecon_plugins.weerasekera`) through the same hook.

Ground-truth depth is loaded by default for val/test only (``depth_gt=True`` to force).

Each dataset registers its :class:`~featrecon.data.capabilities.DatasetCapabilities`
(schema, poses, stereo, depth ground truth, default evaluation crop, layout detection):
the commands consult those, never the names (:func:`featrecon.data.capabilities.require`,
:func:`featrecon.data.detect.resolve_dataset`).
"""
from __future__ import annotations

import os
from pathlib import Path

from featrecon.data import detect
from featrecon.data.capabilities import DatasetCapabilities
from featrecon.errors import ConfigError
from featrecon.plugins.hookspecs import hookimpl


def _root(cfg, name: str) -> str:
    if not cfg.root:
        raise ConfigError(f"data.root: set it to the {name} dataset root (data.dataset={name})")
    return cfg.root


def _check_split(split: str) -> None:
    if split not in ("train", "val", "test"):
        raise ConfigError(f"dataset split must be train, val or test, got {split!r}")


def default_cache_dir(cfg) -> Path:
    """``data.cache_dir``, else ``$FEATRECON_CACHE/synthetic``, else ``~/.cache/featrecon/synthetic``.

    The renderer renders into ``synth_<hash of its settings>`` below this folder.
    """
    if cfg.cache_dir:
        return Path(cfg.cache_dir).expanduser()
    env = os.environ.get("FEATRECON_CACHE", "").strip()
    return (Path(env).expanduser() if env else Path.home() / ".cache" / "featrecon") / "synthetic"


def synthetic_root(cfg, sequences: int | None = None, format: str = "kitti_odometry") -> Path:
    """The rendered (cached) folder of data config ``cfg``'s synthetic sequences in ``format``:
    all of them, or the first ``sequences``."""
    from featrecon.data.synthetic import SynthConfig, ensure_synthetic_dataset

    sc = cfg.synthetic
    return ensure_synthetic_dataset(default_cache_dir(cfg), sequences=sc.sequences if sequences is None else sequences,
                                    frames=sc.frames, width=cfg.width, height=cfg.height, seed=sc.seed,
                                    config=SynthConfig(clean=sc.clean), format=format)


def synthetic_factory(cfg, split: str, **kwargs):
    _check_split(split)
    # lazy: keeps featrecon --help free of torch (the dataset modules import torch, cv2)
    from featrecon.data.kitti.odometry import KittiOdometry, find_sequences

    sc = cfg.synthetic
    root = synthetic_root(cfg)
    seqs = find_sequences(root)
    if len(seqs) != sc.sequences:
        raise ConfigError(f"{root}: synthetic cache has {len(seqs)} sequences, data.synthetic.sequences="
                          f"{sc.sequences}")
    n_test = sc.test_sequences
    if split != "train" and n_test == 0:
        raise ConfigError(f"data.synthetic.test_sequences=0: no held-out sequences for the {split} split")
    chosen = seqs[: len(seqs) - n_test] if split == "train" else seqs[len(seqs) - n_test:]
    kwargs.setdefault("depth_gt", split != "train")
    return KittiOdometry(root, chosen, cfg.width, cfg.height, name="synthetic", **kwargs)


def kitti_odometry_factory(cfg, split: str, **kwargs):
    _check_split(split)
    # lazy: keeps featrecon --help free of torch (the dataset modules import torch, cv2)
    from featrecon.data.kitti.odometry import DEFAULT_TEST_SEQUENCES, DEFAULT_TRAIN_SEQUENCES, KittiOdometry

    if split == "train":
        seqs = list(cfg.train_sequences) or list(DEFAULT_TRAIN_SEQUENCES)
    else:
        seqs = list(cfg.test_sequences) or list(DEFAULT_TEST_SEQUENCES)
    kwargs.setdefault("depth_gt", split != "train")
    return KittiOdometry(_root(cfg, "kitti_odometry"), seqs, cfg.width, cfg.height, **kwargs)


def kitti_raw_factory(cfg, split: str, **kwargs):
    _check_split(split)
    # lazy: keeps featrecon --help free of torch (the dataset modules import torch, cv2)
    from featrecon.data.kitti.raw import KittiRaw

    kwargs.setdefault("split_file", cfg.split)
    return KittiRaw(_root(cfg, "kitti_raw"), split, cfg.width, cfg.height, **kwargs)


#: capabilities of the core datasets (registry metadata ``capabilities``)
CAPABILITIES = {
    "synthetic": DatasetCapabilities(poses=True, stereo=True, depth_gt=True, eval_crop="none", metric_scale=True,
                                     layout="rendered into data.cache_dir", reads_root=False),
    "kitti_raw": DatasetCapabilities(poses=False, stereo=True, depth_gt=True, eval_crop="garg", metric_scale=True,
                                     detect=detect.looks_like_kitti_raw, layout=detect.LAYOUTS["kitti_raw"]),
    "kitti_odometry": DatasetCapabilities(poses=True, stereo=True, depth_gt=True, eval_crop="garg",
                                          metric_scale=True, detect=detect.looks_like_kitti_odometry,
                                          layout=detect.LAYOUTS["kitti_odometry"]),
}


@hookimpl
def featrecon_register_datasets(registry):
    caps = CAPABILITIES
    registry.add("synthetic", synthetic_factory, description="procedural stereo driving sequences (rendered once)",
                 capabilities=caps["synthetic"])
    registry.add("kitti_raw", kitti_raw_factory, description="KITTI raw, Eigen split (Velodyne depth ground truth)",
                 capabilities=caps["kitti_raw"])
    registry.add("kitti_odometry", kitti_odometry_factory, description="KITTI odometry layout (00-08 / 09-10)",
                 capabilities=caps["kitti_odometry"])
