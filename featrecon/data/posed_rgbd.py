"""Posed RGB-D format: images with intrinsics, camera poses and (optional) depth.

The on-disk format of descriptor training data: written by the synthetic renderer (``featrecon
synth --format posed_rgbd``) and by the descriptor plugin's pseudo-ground-truth export, read as
pairs by its dataset (:class:`featrecon_plugins.weerasekera.pairs.PosedRGBDPairs`, registered as
``posed_rgbd``). This module is the format alone: writing views and scenes, reading them back.

Layout::

    ROOT/format.json        {"format": "featrecon-posed-rgbd", "version": 1}
    ROOT/<scene>/views.txt  first line a '#' header; then one line per view:
                            name rgb_relpath depth_relpath_or_- fx fy cx cy + 12 numbers
                            (row-major 3x4 T_world<-cam); paths relative to the scene folder
    ROOT/<scene>/pairs.txt  optional; lines "ref_name src_name"; ref must have depth.
                            Absent: each view with depth is paired with the previous and
                            the next view in views.txt order.
    ROOT/<scene>/rgb/*.png, ROOT/<scene>/depth/*.png (uint16 metres*256, 0 = invalid)

A scene is any sub-directory of ROOT (at any depth) that holds a views.txt. Names have
no whitespace; blank lines and further '#' lines are ignored. Intrinsics are in the pixel
units of the stored image.

PAIR SAMPLE SCHEMA (of the descriptor plugin's ``PosedRGBDPairs[i]``)::

    "ref"          (3, H, W) float32 in [0, 1]   the view that has the depth
    "src"          (3, H, W) float32 in [0, 1]   the view that is sampled (warped)
    "depth_ref"    (1, H, W) float32 metres (camera z), 0 = invalid
    "K_ref"        (3, 3) float32 at (H, W)
    "K_src"        (3, 3) float32 at (H, W)
    "T_ref_to_src" (4, 4) float32 = inv(T_world_src) @ T_world_ref
    "meta"         {"scene": str, "ref": str, "src": str}

Resizing to (width, height) scales K by the :func:`featrecon.geometry.scale_intrinsics`
rule (fx, cx by W'/W; fy, cy by H'/H); images use area interpolation, depth nearest.
Errors (missing files, a line with the wrong column count, pairs naming unknown views,
a reference without depth) raise :class:`~featrecon.errors.DataError` naming file and line.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from featrecon.data.image_io import write_depth_png, write_rgb
from featrecon.errors import DataError
from featrecon.io import atomic_write_text

__all__ = ["FORMAT_NAME", "FORMAT_VERSION", "View", "ViewRecord", "write_scene", "write_view_files",
           "write_index", "write_format_marker", "read_scene", "read_pairs", "find_scenes"]

FORMAT_NAME, FORMAT_VERSION = "featrecon-posed-rgbd", 1
HEADER = "# name rgb depth fx fy cx cy T_world_cam(3x4 row-major)"
_COLS = 19


@dataclass
class View:
    """A view to write: rgb (H, W, 3) float [0,1] or uint8, depth (H, W) metres or None, K (3, 3), T (4, 4)."""

    name: str
    rgb: np.ndarray
    depth: np.ndarray | None
    K: np.ndarray
    T_world_cam: np.ndarray


@dataclass
class ViewRecord:
    """A view as listed in views.txt: absolute paths, K (3, 3) and T_world_cam (4, 4) float64."""

    name: str
    rgb_path: Path
    depth_path: Path | None
    K: np.ndarray
    T_world_cam: np.ndarray


# ----------------------------------------------------------------------------- writing

def write_format_marker(root) -> None:
    """Write ROOT/format.json."""
    atomic_write_text(Path(root) / "format.json", json.dumps({"format": FORMAT_NAME, "version": FORMAT_VERSION}) + "\n")


def write_view_files(scene_dir, view: View) -> ViewRecord:
    """Write ``rgb/<name>.png`` (and ``depth/<name>.png``) of one view; returns its record."""
    d = Path(scene_dir)
    if not view.name or any(c.isspace() for c in view.name):
        raise DataError(f"{d}: view name {view.name!r} must be non-empty without whitespace")
    rgb_path = d / "rgb" / f"{view.name}.png"
    write_rgb(rgb_path, np.asarray(view.rgb))
    depth_path = None
    if view.depth is not None:
        depth_path = d / "depth" / f"{view.name}.png"
        write_depth_png(depth_path, view.depth)
    return ViewRecord(view.name, rgb_path, depth_path, np.asarray(view.K, np.float64),
                      np.asarray(view.T_world_cam, np.float64))


def write_index(scene_dir, records: list, pairs=None) -> None:
    """Write views.txt (and pairs.txt when ``pairs`` is given) for records inside ``scene_dir``."""
    d = Path(scene_dir)
    lines = [HEADER]
    for r in records:
        rel = lambda p: "-" if p is None else Path(p).relative_to(d).as_posix()  # noqa: E731
        nums = [r.K[0, 0], r.K[1, 1], r.K[0, 2], r.K[1, 2], *np.asarray(r.T_world_cam)[:3, :4].ravel()]
        lines.append(" ".join([r.name, rel(r.rgb_path), rel(r.depth_path)] + [f"{x:.9g}" for x in nums]))
    if pairs is not None:
        names = {r.name: r for r in records}
        for ref, src in pairs:
            if ref not in names or src not in names:
                raise DataError(f"{d}: pair ({ref}, {src}) names an unknown view")
            if names[ref].depth_path is None:
                raise DataError(f"{d}: pair reference {ref!r} has no depth")
        atomic_write_text(d / "pairs.txt", "".join(f"{a} {b}\n" for a, b in pairs))
    atomic_write_text(d / "views.txt", "\n".join(lines) + "\n")


def write_scene(scene_dir, views: list, pairs=None) -> list:
    """Write a whole scene (views as :class:`View` or dicts with its fields); also ROOT/format.json.

    Returns the :class:`ViewRecord` list.
    """
    views = [v if isinstance(v, View) else View(**v) for v in views]
    records = [write_view_files(scene_dir, v) for v in views]
    write_index(scene_dir, records, pairs)
    write_format_marker(Path(scene_dir).parent)
    return records


# ----------------------------------------------------------------------------- reading

def read_scene(scene_dir) -> list:
    """Parse ``scene_dir/views.txt`` -> list of :class:`ViewRecord` (files checked to exist)."""
    d = Path(scene_dir)
    path = d / "views.txt"
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise DataError(f"{path}: cannot read views file ({exc.strerror or exc})") from None
    if not lines or not lines[0].startswith("#"):
        raise DataError(f"{path}:1: expected a '#' header line")
    out, seen = [], set()
    for i, line in enumerate(lines[1:], 2):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        f = line.split()
        if len(f) != _COLS:
            raise DataError(f"{path}:{i}: expected {_COLS} columns (name rgb depth fx fy cx cy + 12 pose numbers), "
                            f"got {len(f)}")
        try:
            nums = np.array([float(x) for x in f[3:]])
        except ValueError:
            raise DataError(f"{path}:{i}: intrinsics and pose must be numbers") from None
        if not np.isfinite(nums).all() or nums[0] <= 0 or nums[1] <= 0:
            raise DataError(f"{path}:{i}: need finite numbers and fx, fy > 0")
        if f[0] in seen:
            raise DataError(f"{path}:{i}: duplicate view name {f[0]!r}")
        seen.add(f[0])
        rgb = d / f[1]
        depth = None if f[2] == "-" else d / f[2]
        for p in (rgb, depth):
            if p is not None and not p.is_file():
                raise DataError(f"{path}:{i}: file {p} not found")
        K = np.array([[nums[0], 0, nums[2]], [0, nums[1], nums[3]], [0, 0, 1.0]])
        T = np.eye(4)
        T[:3] = nums[4:].reshape(3, 4)
        R = T[:3, :3]
        if np.abs(R @ R.T - np.eye(3)).max() > 1e-3 or np.linalg.det(R) < 0:
            raise DataError(f"{path}:{i}: pose rotation block is not a rotation")
        out.append(ViewRecord(f[0], rgb, depth, K, T))
    if not out:
        raise DataError(f"{path}: no views listed")
    return out


def read_pairs(scene_dir, records: list) -> list:
    """(ref_index, src_index) pairs of a scene: pairs.txt, or neighbours in views.txt order."""
    d = Path(scene_dir)
    index = {r.name: k for k, r in enumerate(records)}
    path = d / "pairs.txt"
    if not path.is_file():
        n = len(records)
        return [(k, j) for k in range(n) if records[k].depth_path is not None for j in (k - 1, k + 1) if 0 <= j < n]
    pairs = []
    for i, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.lstrip().startswith("#"):
            continue
        f = line.split()
        if len(f) != 2:
            raise DataError(f"{path}:{i}: expected 'ref_name src_name', got {len(f)} columns")
        for name in f:
            if name not in index:
                raise DataError(f"{path}:{i}: unknown view {name!r} (not in views.txt)")
        if records[index[f[0]]].depth_path is None:
            raise DataError(f"{path}:{i}: reference view {f[0]!r} has no depth")
        pairs.append((index[f[0]], index[f[1]]))
    return pairs


def find_scenes(root) -> list:
    """Scene folders (containing views.txt) under ``root``, sorted; checks ROOT/format.json if present."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: posed RGB-D root not found")
    marker = root / "format.json"
    if marker.is_file():
        try:
            m = json.loads(marker.read_text())
        except (OSError, ValueError) as exc:
            raise DataError(f"{marker}: unreadable ({exc})") from None
        if not isinstance(m, dict) or m.get("format") != FORMAT_NAME or m.get("version") != FORMAT_VERSION:
            raise DataError(f"{marker}: expected {{'format': {FORMAT_NAME!r}, 'version': {FORMAT_VERSION}}}, got {m!r}")
    scenes = sorted(p.parent for p in root.rglob("views.txt"))
    if not scenes:
        raise DataError(f"{root}: no posed RGB-D scenes (no */views.txt)")
    return scenes
