"""The inputs of ``featrecon predict`` / ``odometry``: image files, folders of images and video files.

:func:`find_sources` expands and checks the paths a user gave (in their order; a folder's images
sorted by name, not recursive) before anything is written; :func:`iter_frames` reads them one
frame at a time as float32 (H, W, 3) RGB in [0, 1], at the file's own size. A file with an image suffix
(:data:`IMAGE_SUFFIXES`) is an image; any other is a video when OpenCV's video reader opens it
(any format OpenCV reads), else an image when it decodes as one.
"""
from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import cv2
import numpy as np

from featrecon.data.image_io import read_rgb
from featrecon.errors import ConfigError, DataError

__all__ = ["IMAGE_SUFFIXES", "Source", "Frame", "find_sources", "iter_frames", "count_frames"]

#: the file names a folder's images are recognised by
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".ppm", ".pgm", ".webp")


@dataclass(frozen=True)
class Source:
    """One input: an image file or a video file (``frames``: the video's frame count as it reports it)."""

    path: Path
    kind: str  # "image" | "video"
    frames: int = 1


@dataclass
class Frame:
    """One frame: ``name`` (unique among the inputs: the image's stem, or ``<video stem>_<index:06d>``),
    ``rgb`` float32 (H, W, 3) in [0, 1], its ``source`` and ``index`` (the frame number in a video)."""

    name: str
    rgb: np.ndarray
    source: Source
    index: int


def _probe_video(path: Path) -> Source | None:
    os.environ.setdefault("OPENCV_FFMPEG_LOGLEVEL", "-8")  # FFmpeg's own log lines stay out of the one-line errors
    cap = cv2.VideoCapture(str(path))
    try:
        if not cap.isOpened():
            return None
        ok, img = cap.read()
        if not ok or img is None:
            raise DataError(f"{path}: a video with no readable frames")
        return Source(path, "video", max(int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), 1))
    finally:
        cap.release()


def _probe_file(path: Path) -> Source:
    """An image by its suffix (decoded when read: a file that does not decode fails then, before any
    output is in place), else a video OpenCV can open, else an image that decodes."""
    if not os.access(path, os.R_OK):
        raise DataError(f"{path}: cannot read (permission denied)")
    if path.suffix.lower() in IMAGE_SUFFIXES:
        return Source(path, "image")
    video = _probe_video(path)
    if video is not None:
        return video
    try:
        read_rgb(path)
    except DataError:
        raise DataError(f"{path}: not an image or video file that OpenCV can read") from None
    return Source(path, "image")


def find_sources(inputs, allow_video: bool = True) -> list[Source]:
    """The inputs, checked: every path exists, every image decodes, every video has a frame, no
    folder is empty. Raises a one-line DataError / ConfigError naming the input otherwise."""
    if not inputs:
        raise ConfigError("INPUT: give at least one image, folder of images or video")
    sources: list[Source] = []
    for item in inputs:
        path = Path(item)
        if path.is_dir():
            images = sorted(p for p in path.iterdir() if p.is_file() and p.suffix.lower() in IMAGE_SUFFIXES)
            if not images:
                raise DataError(f"{path}: folder has no images ({', '.join(IMAGE_SUFFIXES)})")
            sources += [_probe_file(p) for p in images]
        elif path.is_file():
            src = _probe_file(path)
            if src.kind == "video" and not allow_video:
                raise ConfigError(f"{path}: a video; give it as the only input")
            sources.append(src)
        elif path.exists():
            raise DataError(f"{path}: not a regular file or folder")
        else:
            raise DataError(f"{path}: no such file or folder")
    names = [_stem(s) for s in sources]
    dup = next((n for n in names if names.count(n) > 1), None)
    if dup is not None:
        paths = [str(s.path) for s in sources if _stem(s) == dup]
        raise ConfigError(f"{paths[0]}, {paths[1]}: two inputs named {dup!r} would write the same output files")
    return sources


def _stem(src: Source) -> str:
    return src.path.stem


def _video_frames(src: Source, every: int) -> Iterator[tuple[int, np.ndarray]]:
    cap = cv2.VideoCapture(str(src.path))
    try:
        index = 0
        while True:
            ok, img = cap.read()
            if not ok or img is None:
                return
            if index % every == 0:
                yield index, cv2.cvtColor(img, cv2.COLOR_BGR2RGB).astype(np.float32) / 255.0
            index += 1
    finally:
        cap.release()


def iter_frames(sources: list[Source], every: int = 1, max_frames: int | None = None) -> Iterator[Frame]:
    """Every image, and every ``every``-th frame of every video (from its first), up to ``max_frames``
    frames in all (None: no limit)."""
    n = 0
    for src in sources:
        frames = [(0, None)] if src.kind == "image" else _video_frames(src, every)
        for index, rgb in frames:
            if max_frames is not None and n >= max_frames:
                return
            if rgb is None:
                rgb = read_rgb(src.path)
            name = src.path.stem if src.kind == "image" else f"{src.path.stem}_{index:06d}"
            yield Frame(name, rgb, src, index)
            n += 1


def count_frames(sources: list[Source], every: int = 1, max_frames: int | None = None) -> int:
    """How many frames :func:`iter_frames` gives, as far as the videos' reported lengths tell."""
    n = sum(1 if s.kind == "image" else -(-s.frames // every) for s in sources)
    return min(n, max_frames) if max_frames is not None else n
