"""KITTI odometry loader (also reads the synthetic renderer's output, same layout).

Layout (``root`` holds ``sequences/`` and ``poses/``)::

    sequences/NN/image_2/%06d.png   left colour camera (frames 0..N-1, contiguous)
    sequences/NN/image_3/%06d.png   right colour camera
    sequences/NN/calib.txt          P0..P3 (3x4), Tr; P2 and P3 are required
    sequences/NN/times.txt          optional, one timestamp a line
    sequences/NN/depth_2/%06d.png   optional ground truth, uint16 metres*256 (0 = invalid)
    poses/NN.txt                    optional, T_world<-cam0 per frame (KITTI pose file)

One sample per consecutive pair (t, t+1) with the reference frame t+1, in sequence then
frame order (schema: :mod:`featrecon.data.schema`). The calibration's image size is
the size of the sequence's images; every image must have it (a ``featrecon prepare``
cache has images and calib.txt at the target size: nothing is resized).

Poses are of camera 0 (the KITTI convention); ``pose_gt`` is for the left colour camera
(camera 2) that the images come from: ``pose_gt = C inv(P_t) P_t+1 inv(C)`` with
``C = T_cam0_to_cam2`` from P0/P2 (:func:`~featrecon.data.kitti.raw.stereo_extrinsics`;
identity when calib.txt has no P0). :meth:`KittiOdometry.poses` returns the file's
camera-0 poses unchanged (what the KITTI odometry devkit evaluates).

Odometry sequences 00, 04, 05 and 07 are drives of the Eigen depth test split: leave
them out of training when depth is tested on Eigen (``data.train_sequences``).
"""
from __future__ import annotations

import struct
from pathlib import Path

import numpy as np
from torch.utils.data import Dataset

from featrecon.data import schema
from featrecon.data.image_io import KITTI_DEPTH_SCALE, read_depth_png, read_rgb
from featrecon.data.kitti.files import check_stereo_pair, projection_matrix, read_calib, read_poses, read_times
from featrecon.data.kitti.raw import stereo_extrinsics
from featrecon.errors import DataError

__all__ = ["DEFAULT_TRAIN_SEQUENCES", "DEFAULT_TEST_SEQUENCES", "find_sequences", "image_size", "KittiOdometry"]

DEFAULT_TRAIN_SEQUENCES = tuple(f"{i:02d}" for i in range(9))  # 00-08
DEFAULT_TEST_SEQUENCES = ("09", "10")


def find_sequences(root: str | Path) -> list[str]:
    """Sequence names under ``root/sequences`` that have an ``image_2`` folder, sorted."""
    d = Path(root) / "sequences"
    if not d.is_dir():
        raise DataError(f"{d}: KITTI odometry 'sequences' folder not found")
    return sorted(p.parent.name for p in d.glob("*/image_2"))


def image_size(path: str | Path) -> tuple[int, int]:
    """(W, H) of an image: from the PNG header when possible, else by decoding."""
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(24)
    except FileNotFoundError:
        raise DataError(f"{path}: image not found") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read image ({exc.strerror or exc})") from None
    if head[:8] == b"\x89PNG\r\n\x1a\n" and head[12:16] == b"IHDR":
        return struct.unpack(">II", head[16:24])
    img = read_rgb(path)
    return img.shape[1], img.shape[0]


class _Seq:
    """Per-sequence facts read once at construction."""

    def __init__(self, root: Path, gt_root: Path, name: str) -> None:
        self.name = name
        self.dir = root / "sequences" / name
        left = self.dir / "image_2"
        if not left.is_dir():
            raise DataError(f"{left}: sequence {name} not found (no image_2 folder)")
        stems = sorted(int(p.stem) for p in left.glob("*.png") if p.stem.isdigit())
        self.n = len(stems)
        if self.n < 2:
            raise DataError(f"{left}: sequence {name} has {self.n} frame(s), need at least 2")
        if stems != list(range(self.n)):
            missing = sorted(set(range(stems[-1] + 1)) - set(stems))[0]
            raise DataError(f"{left / f'{missing:06d}.png'}: frame missing (frames must be 0..N-1)")
        n_right = sum(1 for p in (self.dir / "image_3").glob("*.png") if p.stem.isdigit())
        if n_right != self.n:
            raise DataError(f"{self.dir / 'image_3'}: {n_right} right images for {self.n} left images")
        self.calib_path = self.dir / "calib.txt"
        if not self.calib_path.is_file():
            raise DataError(f"{self.calib_path}: calibration file not found")
        c = read_calib(self.calib_path)
        self.P2 = projection_matrix(c, "P2", self.calib_path)
        self.P3 = projection_matrix(c, "P3", self.calib_path)
        check_stereo_pair(self.P2, self.P3, self.calib_path, "P2", "P3")
        self.C = stereo_extrinsics(projection_matrix(c, "P0", self.calib_path), self.P2) if "P0" in c \
            else np.eye(4)
        self.size = image_size(self.image(0, 2))  # (W, H) the calibration belongs to
        self.poses_path = root / "poses" / f"{name}.txt"
        self.poses = read_poses(self.poses_path) if self.poses_path.is_file() else None
        if self.poses is not None and len(self.poses) != self.n:
            raise DataError(f"{self.poses_path}: {len(self.poses)} poses for {self.n} frames of sequence {name}")
        self.depth_dir = gt_root / "sequences" / name / "depth_2"
        self.has_depth = self.depth_dir.is_dir()

    def image(self, frame: int, cam: int) -> Path:
        return self.dir / f"image_{cam}" / f"{frame:06d}.png"


class KittiOdometry(Dataset):
    """Consecutive-pair samples of KITTI-odometry-layout sequences at (height, width).

    Args:
        root: dataset root (or a ``featrecon prepare`` cache; ground-truth depth is then
            read from the manifest's ``source`` at the original resolution).
        sequences: names such as ``["00", "01"]``; None = every sequence found.
        depth_gt: add ``depth_gt`` where ``depth_2`` exists.
        name: ``meta["dataset"]`` value (the synthetic dataset passes ``"synthetic"``).
    """

    def __init__(self, root: str | Path, sequences=None, width: int = 608, height: int = 160,
                 depth_gt: bool = True, name: str = "kitti_odometry") -> None:
        self.root = Path(root)
        self.width, self.height, self.name, self.load_depth = int(width), int(height), name, bool(depth_gt)
        manifest = schema.read_prepared(self.root)
        gt_root = Path(manifest["source"]) if manifest else self.root
        self._sizes = {k: tuple(v) for k, v in manifest["sizes"].items()} if manifest else {}
        names = find_sequences(self.root) if sequences is None else [str(s) for s in sequences]
        if not names:
            raise DataError(f"{self.root / 'sequences'}: no sequences found")
        missing = [s for s in names if not (self.root / "sequences" / s / "image_2").is_dir()]
        if missing:
            found = ", ".join(find_sequences(self.root)) or "none"
            raise DataError(f"{self.root / 'sequences'}: sequence(s) {', '.join(missing)} not found "
                            f"(no image_2 folder; found: {found})")
        self._seqs = {s: _Seq(self.root, gt_root, s) for s in names}
        self.index = [(s, f) for s in names for f in range(1, self._seqs[s].n)]
        self._start = {}
        for i, (s, f) in enumerate(self.index):
            self._start.setdefault(s, i)

    # ------------------------------------------------------------------ VO API
    @property
    def sequences(self) -> list[str]:
        return list(self._seqs)

    def frame_count(self, seq: str) -> int:
        return self._seq(seq).n

    def sequence_indices(self, seq: str) -> list[int]:
        """Dataset indices of the pairs (0,1), (1,2), ... of ``seq``, in order."""
        s = self._seq(seq)
        return list(range(self._start[seq], self._start[seq] + s.n - 1))

    def poses(self, seq: str) -> np.ndarray | None:
        """(N, 4, 4) float64 T_world<-cam0 from ``poses/NN.txt``, or None without it."""
        p = self._seq(seq).poses
        return None if p is None else p.copy()

    def times(self, seq: str) -> np.ndarray | None:
        """(N,) seconds from ``times.txt``, or None without it."""
        s = self._seq(seq)
        path = s.dir / "times.txt"
        if not path.is_file():
            return None
        t = read_times(path)
        if len(t) != s.n:
            raise DataError(f"{path}: {len(t)} timestamps for {s.n} frames")
        return t

    def _seq(self, seq: str) -> _Seq:
        if seq not in self._seqs:
            raise DataError(f"{self.root}: sequence {seq!r} is not part of this dataset ({', '.join(self._seqs)})")
        return self._seqs[seq]

    # ----------------------------------------------------------------- samples
    def __len__(self) -> int:
        return len(self.index)

    def _load(self, s: _Seq, frame: int, cam: int) -> np.ndarray:
        return schema.load_resized(s.image(frame, cam), self.width, self.height, s.size,
                                   f"the calibration of {s.calib_path} (size of {s.image(0, 2).name})")

    def size_orig(self, seq: str) -> tuple[int, int]:
        """(H0, W0): original image size of ``seq`` (before any prepare/resize)."""
        if seq in self._sizes:
            return self._sizes[seq]
        W0, H0 = self._seq(seq).size
        return (H0, W0)

    def __getitem__(self, i: int) -> dict:
        seq, f = self.index[i]
        s = self._seqs[seq]
        W0, H0 = s.size
        sx, sy = self.width / W0, self.height / H0
        depth = None
        if self.load_depth and s.has_depth:
            path = s.depth_dir / f"{f:06d}.png"
            depth = read_depth_png(path, KITTI_DEPTH_SCALE)
            if depth.shape != self.size_orig(seq):
                raise DataError(f"{path}: depth map is {depth.shape[1]}x{depth.shape[0]}, images of sequence "
                                f"{seq} are {self.size_orig(seq)[1]}x{self.size_orig(seq)[0]}")
        pose = None
        if s.poses is not None:
            rel = np.linalg.inv(s.poses[f - 1]) @ s.poses[f]
            pose = s.C @ rel @ np.linalg.inv(s.C)
        return schema.make_train_sample(
            self._load(s, f, 2), self._load(s, f, 3), self._load(s, f - 1, 2),
            schema.scale_K(s.P2[:, :3], sx, sy), schema.scale_K(s.P3[:, :3], sx, sy),
            stereo_extrinsics(s.P2, s.P3), schema.make_meta(self.name, seq, f, self.size_orig(seq)),
            depth_gt=depth, pose_gt=pose)
