"""Which dataset a data root holds: each registered dataset's ``detect`` looks at the folder.

The built-in layouts (see their loaders for the full description):

* ``kitti_raw``: date folders ``<date>/<date>_drive_NNNN_sync/image_02/data``;
* ``kitti_odometry``: ``sequences/NN/image_2`` (also the synthetic renderer's output and a
  ``featrecon prepare`` cache, which keep the layout);
* ``posed_rgbd``: ``format.json`` of the posed RGB-D format, or ``views.txt`` scene files
  (at most three folders down);
* ``tum``: TUM RGB-D sequences, ``rgb.txt`` + ``depth.txt`` (at most three folders down).

:func:`resolve_dataset` is what ``train`` and the evaluation commands do with a data root
that was given explicitly: the dataset named explicitly must look like the folder (when it
can tell: it has a ``detect``); without an explicit name the folder decides; a dataset
that generates its own data (``reads_root=False``: synthetic) refuses a root.
"""
from __future__ import annotations

import json
from pathlib import Path

from featrecon.data.capabilities import capabilities
from featrecon.errors import ConfigError, DataError, FeatreconError, PluginError

__all__ = ["looks_like_kitti_raw", "looks_like_kitti_odometry", "looks_like_posed_rgbd", "looks_like_tum",
           "detect_layouts", "resolve_dataset", "LAYOUTS"]

#: on-disk layouts of the built-in datasets, as shown in error messages
LAYOUTS = {
    "kitti_raw": "<date>/<date>_drive_NNNN_sync/image_02/data",
    "kitti_odometry": "sequences/NN/image_2",
    "posed_rgbd": "format.json or <scene>/views.txt",
    "tum": "rgb.txt + depth.txt",
}
_DEPTHS = ("", "*/", "*/*/", "*/*/*/")  # a file at the root or up to three folders below it


def _any(paths) -> bool:
    return next(iter(paths), None) is not None


def _near(root: Path, name: str):
    for prefix in _DEPTHS:
        yield from root.glob(prefix + name)


def looks_like_kitti_raw(root) -> bool:
    """``root/<date>/<date>_drive_NNNN_sync/image_02/data`` exists for some drive."""
    root = Path(root)
    return any(p.is_dir() for p in root.glob("????_??_??/????_??_??_drive_????_sync/image_02/data"))


def looks_like_kitti_odometry(root) -> bool:
    """``root/sequences/<NN>/image_2`` exists for some sequence."""
    return any(p.is_dir() for p in (Path(root) / "sequences").glob("*/image_2"))


def looks_like_posed_rgbd(root) -> bool:
    """``root/format.json`` names the posed RGB-D format, or a ``views.txt`` scene file is near the root."""
    root = Path(root)
    marker = root / "format.json"
    if marker.is_file():
        try:
            m = json.loads(marker.read_text())
        except (OSError, ValueError):
            m = None
        if isinstance(m, dict) and m.get("format") == "featrecon-posed-rgbd":
            return True
    return _any(p for p in _near(root, "views.txt") if p.is_file())


def looks_like_tum(root) -> bool:
    """A TUM RGB-D sequence (``rgb.txt`` next to ``depth.txt``) at or near the root."""
    return _any(p for p in _near(Path(root), "rgb.txt") if p.is_file() and (p.parent / "depth.txt").is_file())


def _matches(name: str, caps, root: Path) -> bool:
    try:
        return bool(caps.detect(root))
    except OSError:  # unreadable folder: not this layout
        return False
    except FeatreconError:
        raise
    except Exception as exc:
        raise PluginError(f"dataset {name!r}: detect({root}) failed: {type(exc).__name__}: {exc}") from exc


def _detectable(registry) -> list:
    out = []
    for name in registry.names():
        try:
            caps = capabilities(registry, name)
        except PluginError:
            continue
        if caps.detect is not None and caps.reads_root:
            out.append((name, caps))
    return out


def detect_layouts(registry, root) -> list[str]:
    """Registered datasets whose ``detect`` says ``root`` has their layout (sorted names)."""
    registry = getattr(registry, "datasets", registry)
    root = Path(root).expanduser()
    if not root.is_dir():
        return []
    return [name for name, caps in _detectable(registry) if _matches(name, caps, root)]


def _looked_for(registry) -> str:
    return "; ".join(f"{n}: {c.layout or 'its layout'}" for n, c in _detectable(registry)) or "none registered"


def _folder(root: Path) -> Path:
    if not root.exists():
        raise DataError(f"{root}: data root not found")
    if not root.is_dir():
        raise DataError(f"{root}: data root is not a folder")
    return root


def resolve_dataset(registry, data_cfg, dataset_explicit: bool, root_explicit: bool,
                    choose: str = "--set data.dataset=NAME") -> str | None:
    """Check or choose ``data_cfg.dataset`` for a data root given explicitly; raises ConfigError.

    ``registry``: the DatasetRegistry (or loaded Plugins); ``data_cfg``: a DataConfig
    (``dataset`` may be set here); ``dataset_explicit``: the user named ``data.dataset``;
    ``root_explicit``: the user gave ``data.root`` (``--data-root``); ``choose``: how the
    user names a dataset, for the messages.

    * no root given: nothing to check (a dataset that needs one says so when built);
    * an explicit dataset: refused when it reads no root (synthetic), or when it has a
      ``detect`` and the folder does not look like it (the message names both);
    * no explicit dataset: the current one (e.g. the checkpoint's) stays when it reads a
      root and the folder looks like it (or it cannot tell: no ``detect``); otherwise the
      one registered dataset whose ``detect`` matches is chosen; none or several matching
      is an error naming the folder.

    Returns the chosen name when the folder chose it, else None.
    """
    registry = getattr(registry, "datasets", registry)
    name = data_cfg.dataset
    if not root_explicit or not str(data_cfg.root or "").strip():
        if dataset_explicit:
            capabilities(registry, name)  # unknown name: PluginError listing the known ones
        return None
    root = Path(str(data_cfg.root)).expanduser()
    if dataset_explicit:
        caps = capabilities(registry, name)
        if not caps.reads_root:
            raise ConfigError(f"data.dataset={name} generates its own data (into data.cache_dir) and reads no data "
                              f"root, got data.root={root}: drop the data root (the render cache is set with "
                              f"--set data.cache_dir=DIR) or name the dataset of {root} with {choose}")
        if caps.detect is not None and not _matches(name, caps, _folder(root)):
            hits = [n for n in detect_layouts(registry, root) if n != name]
            seen = f"; it looks like {' or '.join(hits)}" if hits else ""
            raise ConfigError(f"{root}: does not look like data.dataset={name} "
                              f"(expected {caps.layout or 'its layout'}){seen}")
        return None
    try:
        current = capabilities(registry, name)
    except PluginError:
        current = None
    if current is not None and current.reads_root:
        if current.detect is None or _matches(name, current, _folder(root)):
            return None
    hits = detect_layouts(registry, _folder(root))
    if len(hits) == 1:
        data_cfg.dataset = hits[0]
        return hits[0]
    if not hits:
        raise ConfigError(f"{root}: no known dataset layout found (looked for {_looked_for(registry)}); "
                          f"name the dataset with {choose}")
    raise ConfigError(f"{root}: looks like several dataset layouts ({', '.join(hits)}); choose one with {choose}")
