"""What a registered dataset can do, as registry metadata: the commands ask this, not the name.

A dataset plugin registers its capabilities with its factory::

    registry.add("my_drives", factory, description="...",
                 capabilities=DatasetCapabilities(poses=True, stereo=True, depth_gt=True,
                                                  eval_crop="garg", metric_scale=True,
                                                  detect=looks_like_my_drives, layout="drive_*/cam0"))

(a plain dict of the same fields is accepted too). A dataset registered without
capabilities gets :data:`DEFAULT`: triplet schema, train/val/test, nothing else -- it can
be trained on, but eval-depth, eval-vo and export-pseudo-gt refuse it until it declares
ground-truth depth, poses or stereo. :func:`require` raises the one-line
:class:`~featrecon.errors.ConfigError` a command gives when a capability is missing.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Callable, Optional

from featrecon.errors import ConfigError, PluginError

__all__ = ["DatasetCapabilities", "DEFAULT", "SCHEMAS", "CROPS", "capabilities", "require", "with_capability"]

SCHEMAS = ("triplet", "pair")
CROPS = ("garg", "none")


@dataclass(frozen=True)
class DatasetCapabilities:
    """Facts about a dataset that decide which commands can use it.

    Attributes:
        splits: split names the factory serves (of train, val, test).
        schema: ``"triplet"`` = the training sample of :mod:`featrecon.data.schema`
            (reference, right view, previous frame, intrinsics, stereo transform: what
            ``train``, ``eval-depth``, ``eval-vo`` and ``export-pseudo-gt`` read);
            ``"pair"`` = descriptor-training pairs (PAIR SAMPLE schema).
        poses: ground-truth poses of whole sequences (the dataset has ``sequences``,
            ``sequence_indices``, ``frame_count`` and ``poses``): odometry evaluation.
        stereo: a calibrated stereo pair per sample (``live_stereo``, ``K_stereo``,
            ``T_ref_to_stereo``).
        depth_gt: the test split carries ground-truth depth (``depth_gt``).
        eval_crop: the evaluation crop when ``eval.crop`` is not set explicitly:
            ``"none"`` = the whole image; ``"garg"`` = the configured ``eval.crop``
            (default garg: the Garg crop fits KITTI's camera and LiDAR coverage).
        metric_scale: poses / depth are in metres (a stereo baseline in metres).
        detect: ``detect(root: Path) -> bool``: does this folder look like this dataset's
            layout? Used to pick the dataset of a ``--data-root`` (None: never picked
            from disk, and a root named for it explicitly is not checked).
        layout: short text of the on-disk layout (for error messages).
        reads_root: False for a dataset that generates its data (into
            ``data.cache_dir``) and reads no ``data.root``: a data root given for it is
            refused.
    """

    splits: tuple = ("train", "val", "test")
    schema: str = "triplet"
    poses: bool = False
    stereo: bool = False
    depth_gt: bool = False
    eval_crop: str = "none"
    metric_scale: bool = False
    detect: Optional[Callable[[Path], bool]] = field(default=None, compare=False)
    layout: str = ""
    reads_root: bool = True

    def __post_init__(self) -> None:
        splits = (self.splits,) if isinstance(self.splits, str) else tuple(self.splits)
        object.__setattr__(self, "splits", splits)
        bad = [s for s in splits if s not in ("train", "val", "test")]
        if bad or not splits:
            raise PluginError(f"dataset capabilities: splits must be among train, val, test, got {list(splits)}")
        if self.schema not in SCHEMAS:
            raise PluginError(f"dataset capabilities: schema must be one of {', '.join(SCHEMAS)}, got {self.schema!r}")
        if self.eval_crop not in CROPS:
            raise PluginError(f"dataset capabilities: eval_crop must be one of {', '.join(CROPS)}, "
                              f"got {self.eval_crop!r}")
        if self.detect is not None and not callable(self.detect):
            raise PluginError(f"dataset capabilities: detect must be callable(root) -> bool, got {self.detect!r}")
        for name in ("poses", "stereo", "depth_gt", "metric_scale", "reads_root"):
            if not isinstance(getattr(self, name), bool):
                raise PluginError(f"dataset capabilities: {name} must be true or false, got {getattr(self, name)!r}")


#: What a dataset registered without ``capabilities`` gets: trainable, nothing else claimed.
DEFAULT = DatasetCapabilities()


def capabilities(registry, name: str) -> DatasetCapabilities:
    """The capabilities of dataset ``name`` (:data:`DEFAULT` when it registered none).

    ``registry``: a :class:`~featrecon.plugins.DatasetRegistry` (or a loaded
    :class:`~featrecon.plugins.Plugins`). An unknown name raises PluginError listing the
    registered datasets.
    """
    registry = getattr(registry, "datasets", registry)
    entry = registry.get(name)  # PluginError: unknown dataset ... known: ...
    caps = entry.metadata.get("capabilities")
    if caps is None:
        return DEFAULT
    if isinstance(caps, DatasetCapabilities):
        return caps
    if isinstance(caps, dict):
        known = {f.name for f in fields(DatasetCapabilities)}
        unknown = sorted(set(caps) - known)
        if unknown:
            raise PluginError(f"dataset {name!r} ({entry.source}): unknown capabilities {', '.join(unknown)} "
                              f"(known: {', '.join(sorted(known))})")
        return DatasetCapabilities(**caps)
    raise PluginError(f"dataset {name!r} ({entry.source}): capabilities must be a DatasetCapabilities or a dict, "
                      f"got {type(caps).__name__}")


# what -> (what the command needs, test, what a dataset without it lacks, label of the list of those with it)
_NEEDS = {
    "poses": ("ground-truth poses", lambda c: c.poses, lambda c: "this dataset has none", "datasets with poses"),
    "depth_gt": ("ground-truth depth", lambda c: c.depth_gt, lambda c: "this dataset has none",
                 "datasets with depth ground truth"),
    "stereo": ("a calibrated stereo pair per sample", lambda c: c.stereo, lambda c: "this dataset has none",
               "datasets with stereo"),
    "triplet": ("training samples (triplet schema: stereo pair + previous frame, featrecon/data/schema.py)",
                lambda c: c.schema == "triplet", lambda c: f"this dataset serves the {c.schema} schema",
                "datasets of the triplet schema"),
    "pair": ("descriptor-training pairs (pair schema)", lambda c: c.schema == "pair",
             lambda c: f"this dataset serves the {c.schema} schema", "datasets of the pair schema"),
    "metric_scale": ("metric scale", lambda c: c.metric_scale, lambda c: "this dataset has no metric scale",
                     "metric datasets"),
}


def _check(what: str):
    if what in _NEEDS:
        return _NEEDS[what]
    if what in ("train", "val", "test"):
        return (f"a {what} split", lambda c: what in c.splits,
                lambda c: f"this dataset serves {', '.join(c.splits)}", f"datasets with a {what} split")
    raise ValueError(f"unknown capability {what!r} (known: {', '.join(_NEEDS)}, train, val, test)")


def with_capability(registry, what: str) -> list[str]:
    """Names of the registered datasets that have capability ``what`` (sorted)."""
    registry = getattr(registry, "datasets", registry)
    test = _check(what)[1]
    out = []
    for name in registry.names():
        try:
            if test(capabilities(registry, name)):
                out.append(name)
        except PluginError:  # a plugin with malformed capabilities is left out of the list
            continue
    return out


def require(registry, name: str, what: str, command: str) -> DatasetCapabilities:
    """Raise ConfigError unless dataset ``name`` has capability ``what``; returns its capabilities.

    ``what``: ``poses`` | ``depth_gt`` | ``stereo`` | ``triplet`` | ``pair`` |
    ``metric_scale`` | a split name. The message is one line, e.g. ``data.dataset=tum:
    command eval-vo needs ground-truth poses; this dataset has none (datasets with poses:
    kitti_odometry, synthetic)``.
    """
    need, test, lacks, label = _check(what)
    caps = capabilities(registry, name)
    if not test(caps):
        others = ", ".join(with_capability(registry, what)) or "none registered"
        raise ConfigError(f"data.dataset={name}: command {command} needs {need}; {lacks(caps)} ({label}: {others})")
    return caps
