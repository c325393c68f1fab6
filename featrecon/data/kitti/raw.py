"""KITTI raw (rectified, synced) loader: training pairs and the Eigen depth test split.

Layout (``root`` = the folder holding the date folders)::

    <date>/calib_cam_to_cam.txt        S_rect_0x, R_rect_00, P_rect_02, P_rect_03
    <date>/calib_velo_to_cam.txt       R (3x3), T (3)
    <date>/<date>_drive_NNNN_sync/image_02/data/%010d.png   left colour camera
                                 /image_03/data/%010d.png   right colour camera
                                 /velodyne_points/data/%010d.bin  float32 (N, 4): x y z reflectance

Splits: ``train`` = frame pairs (t, t+1) of every drive under ``root`` that is not one of
the 28 Eigen test drives (:data:`EIGEN_TEST_DRIVES`; a warning is printed when that leaves
a number other than 33); ``val`` = the pairs of those drives whose reference frame index
``f`` has ``f % VAL_EVERY == VAL_OFFSET`` (held out of ``train``); ``test`` = the frames of
an Eigen split file in eval mode (``ref``, ``K``, ``depth_gt``, ``meta``; see
:func:`parse_split_file` for the accepted line formats); with no split file, the packaged
Eigen list (:mod:`featrecon.data.kitti.eigen_split`, 697 frames) when the root holds every frame of
it, else every frame of the test drives found (with a warning). Samples follow
:mod:`featrecon.data.schema`.

Stereo extrinsics come from the rectified projections (:func:`stereo_extrinsics`).
"""
from __future__ import annotations

import re
import sys
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np
from torch.utils.data import Dataset

from featrecon.data import schema
from featrecon.data.kitti.files import calib_matrix, check_stereo_pair, projection_matrix, read_calib
from featrecon.errors import DataError

__all__ = [
    "EIGEN_TEST_DRIVES", "EIGEN_TRAIN_DRIVE_COUNT", "EIGEN_TEST_FILES", "VAL_EVERY", "VAL_OFFSET", "FrameRef",
    "RawCalib", "parse_split_file", "eigen_test_frames", "find_drives", "read_raw_calib", "stereo_extrinsics",
    "read_velodyne", "velodyne_depth", "KittiRaw",
]

_D26 = ("0002", "0009", "0013", "0020", "0023", "0027", "0029", "0036", "0046", "0048", "0052", "0056",
        "0059", "0064", "0084", "0086", "0093", "0096", "0101", "0106", "0117")
#: The 28 drives of the Eigen test split (the drives of :data:`featrecon.data.kitti.eigen_split.TEST_FILES`),
#: as ``<date>_drive_NNNN``.
EIGEN_TEST_DRIVES = tuple(f"2011_09_26_drive_{d}" for d in _D26) + (
    "2011_09_28_drive_0002", "2011_09_29_drive_0071", "2011_09_30_drive_0016", "2011_09_30_drive_0018",
    "2011_09_30_drive_0027", "2011_10_03_drive_0027", "2011_10_03_drive_0047")
EIGEN_TRAIN_DRIVE_COUNT = 33
#: the packaged Eigen test list (697 frames; :mod:`featrecon.data.kitti.eigen_split` builds on it)
EIGEN_TEST_FILES = Path(__file__).resolve().parent / "splits" / "eigen_test_files.txt"
VAL_EVERY = 50  # val = reference frames f with f % VAL_EVERY == VAL_OFFSET (not in train)
VAL_OFFSET = 25
CAMERAS = ("02", "03")  # left, right colour camera

_FMT_LINE = re.compile(r"^(\d{4}_\d{2}_\d{2})/(\d{4}_\d{2}_\d{2}_drive_\d{4})(?:_sync)?\s+(\d+)(?:\s+([lr]))?$")
_FMT_PATH = re.compile(r"(?:^|/)(\d{4}_\d{2}_\d{2}_drive_\d{4})(?:_sync)?/image_(0[23])/data/(\d+)\.(?:png|jpg)$")


@dataclass(frozen=True)
class FrameRef:
    """One raw frame: drive ``<date>_drive_NNNN`` (without ``_sync``), frame index, camera 02|03."""

    drive: str
    frame: int
    cam: str = "02"
    line: int = field(default=0, compare=False)  # split-file line it came from (0 = none)

    @property
    def date(self) -> str:
        return self.drive[:10]

    def image(self, root: Path, cam: str | None = None) -> Path:
        return root / self.date / f"{self.drive}_sync" / f"image_{cam or self.cam}" / "data" / f"{self.frame:010d}.png"

    def velodyne(self, root: Path) -> Path:
        return root / self.date / f"{self.drive}_sync" / "velodyne_points" / "data" / f"{self.frame:010d}.bin"


def parse_split_file(path: str | Path) -> list[FrameRef]:
    """Eigen split file -> frames. Both common formats (blank and ``#`` lines skipped)::

        2011_09_26/2011_09_26_drive_0002_sync 0000000069 l      (l|r optional: camera 02|03)
        city/2011_09_26_drive_0002/image_02/data/0000000069.png  (the authors' list)
    """
    path = Path(path)
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise DataError(f"{path}: cannot read split file ({exc.strerror or exc})") from None
    out = []
    for i, line in enumerate(lines, 1):
        text = line.strip()
        if not text or text.startswith("#"):
            continue
        m = _FMT_LINE.match(text)
        if m:
            date, drive, frame, side = m.groups()
            if not drive.startswith(date):
                raise DataError(f"{path}:{i}: drive {drive} is not in date folder {date}")
            out.append(FrameRef(drive, int(frame), "03" if side == "r" else "02", i))
            continue
        m = _FMT_PATH.search(text)
        if m:
            out.append(FrameRef(m.group(1), int(m.group(3)), m.group(2), i))
            continue
        raise DataError(f"{path}:{i}: cannot parse split line {text[:60]!r} (expected "
                        "'<date>/<drive>_sync <frame> l|r' or '.../<drive>/image_02/data/<frame>.png')")
    if not out:
        raise DataError(f"{path}: split file lists no frames")
    return out


@lru_cache(maxsize=1)
def eigen_test_frames() -> tuple[FrameRef, ...]:
    """The frames of the packaged Eigen test list :data:`EIGEN_TEST_FILES`, in file order (read once)."""
    return tuple(parse_split_file(EIGEN_TEST_FILES))


def find_drives(root: str | Path) -> list[str]:
    """Drives (``<date>_drive_NNNN``) under ``root`` that have an ``image_02/data`` folder, sorted."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: KITTI raw root not found")
    return sorted(p.parent.parent.name[:-5] for p in root.glob("????_??_??/????_??_??_drive_????_sync/image_02/data"))


def _frames_of(root: Path, drive: str, cam: str = "02") -> list[int]:
    d = FrameRef(drive, 0).image(root, cam).parent
    return sorted(int(p.stem) for p in d.glob("*.png") if p.stem.isdigit())


@dataclass
class RawCalib:
    """Calibration of one date (``P_rect``: 3x4 per camera, ``size``: (W, H) per camera)."""

    P_rect: dict
    size: dict
    R_rect_00: np.ndarray
    Tr_velo_to_cam: np.ndarray | None  # (4, 4); None without calib_velo_to_cam.txt
    path: Path  # calib_cam_to_cam.txt


def read_raw_calib(date_dir: str | Path, need_velo: bool = False) -> RawCalib:
    """Read ``calib_cam_to_cam.txt`` (+ ``calib_velo_to_cam.txt``) of one date folder."""
    date_dir = Path(date_dir)
    cpath = date_dir / "calib_cam_to_cam.txt"
    if not cpath.is_file():
        raise DataError(f"{cpath}: calibration file not found")
    c = read_calib(cpath)
    P = {cam: projection_matrix(c, f"P_rect_{cam}", cpath) for cam in CAMERAS}
    check_stereo_pair(P["02"], P["03"], cpath, "P_rect_02", "P_rect_03")
    S = {cam: tuple(int(round(v)) for v in calib_matrix(c, f"S_rect_{cam}", (2,), cpath)) for cam in CAMERAS}
    R0 = calib_matrix(c, "R_rect_00", (3, 3), cpath)
    vpath = date_dir / "calib_velo_to_cam.txt"
    Tr = None
    if vpath.is_file() or need_velo:
        if not vpath.is_file():
            raise DataError(f"{vpath}: calibration file not found (needed for Velodyne depth)")
        v = read_calib(vpath)
        Tr = np.eye(4)
        Tr[:3, :3] = calib_matrix(v, "R", (3, 3), vpath)
        Tr[:3, 3] = calib_matrix(v, "T", (3,), vpath)
    return RawCalib(P, S, R0, Tr, cpath)


def stereo_extrinsics(P_left: np.ndarray, P_right: np.ndarray, full: bool = False) -> np.ndarray:
    """T_left_to_right (4,4) of a rectified pair from its 3x4 projections.

    Default (the standard KITTI rule): translation ``(-b, 0, 0)`` with
    ``b = (P_left[0,3] - P_right[0,3]) / P_left[0,0]``; the small ``P[1,3]``/``P[2,3]``
    terms (millimetre offsets of the rectified centres) are ignored. ``full=True`` keeps
    them: ``t = K^-1 (P_right[:,3] - P_left[:,3])`` with ``K = P_left[:, :3]``, which is
    exact when both cameras share K.
    """
    T = np.eye(4)
    if full:
        T[:3, 3] = np.linalg.solve(P_left[:, :3], P_right[:, 3] - P_left[:, 3])
    else:
        T[0, 3] = -(P_left[0, 3] - P_right[0, 3]) / P_left[0, 0]
    return T


def read_velodyne(path: str | Path) -> np.ndarray:
    """Read a Velodyne scan -> (N, 4) float32 (x, y, z in metres, reflectance)."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise DataError(f"{path}: Velodyne scan not found") from None
    except OSError as exc:
        raise DataError(f"{path}: cannot read Velodyne scan ({exc.strerror or exc})") from None
    if len(raw) % 16:
        raise DataError(f"{path}: Velodyne scan size {len(raw)} bytes is not a multiple of 16 (float32 x 4)")
    return np.frombuffer(raw, dtype=np.float32).reshape(-1, 4)


def velodyne_depth(points: np.ndarray, P_rect: np.ndarray, R_rect_00: np.ndarray, Tr_velo_to_cam: np.ndarray,
                   size_hw: tuple) -> np.ndarray:
    """Sparse depth map (H, W) float32 in metres (0 = none) from a Velodyne scan.

    ``P = P_rect @ R_rect_00(4x4) @ Tr_velo_to_cam``; points with ``x_velo < 0`` (behind)
    or camera z <= 0 are dropped; pixel = ``(rint(u), rint(v))`` with OUR integer-pixel-
    centre convention (pixel (u, v) is column u, row v). Common tools subtract 1 after
    rounding (a MATLAB 1-based indexing leftover): we do not. The stored value is the
    camera z (third row of ``P X``), not the LiDAR forward value ``x_velo`` that those tools
    store. Out-of-image points are dropped; where several points land on one pixel the
    nearest depth is kept.
    """
    H, W = int(size_hw[0]), int(size_hw[1])
    pts = np.asarray(points, dtype=np.float64)
    pts = pts[pts[:, 0] >= 0]
    R4 = np.eye(4)
    R4[:3, :3] = R_rect_00
    P = np.asarray(P_rect, dtype=np.float64) @ R4 @ np.asarray(Tr_velo_to_cam, dtype=np.float64)
    uvz = np.c_[pts[:, :3], np.ones(len(pts))] @ P.T
    z = uvz[:, 2]
    front = z > 0
    uvz, z = uvz[front], z[front]
    u = np.rint(uvz[:, 0] / z).astype(np.int64)
    v = np.rint(uvz[:, 1] / z).astype(np.int64)
    inside = (u >= 0) & (u < W) & (v >= 0) & (v < H)
    depth = np.full(H * W, np.inf)
    np.minimum.at(depth, v[inside] * W + u[inside], z[inside])
    depth[~np.isfinite(depth)] = 0.0
    return depth.reshape(H, W).astype(np.float32)


class KittiRaw(Dataset):
    """KITTI raw samples resized to (height, width); see the module docstring for splits.

    Args:
        root: KITTI raw root, or a ``featrecon prepare`` cache of it (then ground truth is
            read from the manifest's ``source`` at the original resolution).
        split: ``train`` | ``val`` | ``test``.
        split_file: Eigen split file for ``test`` (empty: every frame of the test drives).
        depth_gt: add Velodyne ``depth_gt`` to training samples (default: not for train);
            eval samples always have it.
    """

    def __init__(self, root: str | Path, split: str = "train", width: int = 608, height: int = 160,
                 split_file: str | Path = "", depth_gt: bool | None = None) -> None:
        if split not in ("train", "val", "test"):
            raise DataError(f"kitti_raw: split must be train, val or test, got {split!r}")
        self.root = Path(root)
        self.split, self.width, self.height = split, int(width), int(height)
        self.mode = "eval" if split == "test" else "train"
        self.load_depth = True if self.mode == "eval" else bool(depth_gt)
        manifest = schema.read_prepared(self.root)
        self.gt_root = Path(manifest["source"]) if manifest else self.root
        self._sizes = {k: tuple(v) for k, v in manifest["sizes"].items()} if manifest else {}
        self._calib: dict = {}
        self._gt_calib: dict = {}
        drives = find_drives(self.root)
        if self.mode == "eval":
            self.frames = self._eval_frames(drives, split_file)
        else:
            self.frames = self._train_frames(drives)
        if not self.frames:
            raise DataError(f"{self.root}: no KITTI raw frames for split {split!r}")

    def _train_frames(self, drives: list[str]) -> list[FrameRef]:
        test = set(EIGEN_TEST_DRIVES)
        train = [d for d in drives if d not in test]
        if len(train) != EIGEN_TRAIN_DRIVE_COUNT:
            print(f"warning: {self.root}: {len(train)} KITTI raw training drives found "
                  f"(Eigen split has {EIGEN_TRAIN_DRIVE_COUNT})", file=sys.stderr)
        out = []
        for d in train:
            fr = _frames_of(self.root, d)
            if len(fr) < 2:
                raise DataError(f"{FrameRef(d, 0).image(self.root).parent}: drive has {len(fr)} frame(s), need >= 2")
            have = set(fr)
            for f in fr:
                if f - 1 in have and ((f % VAL_EVERY == VAL_OFFSET) == (self.split == "val")):
                    out.append(FrameRef(d, f))
        return out

    def _eval_frames(self, drives: list[str], split_file) -> list[FrameRef]:
        if not split_file:  # default: the packaged Eigen list, when every frame of it is here
            if all(fr.image(self.root).is_file() for fr in eigen_test_frames()):
                split_file = EIGEN_TEST_FILES
        if not split_file:
            test = [d for d in drives if d in set(EIGEN_TEST_DRIVES)]
            print(f"warning: {self.root}: no Eigen split file given; testing on every frame of the "
                  f"{len(test)} test drive(s) found", file=sys.stderr)
            return [FrameRef(d, f) for d in test for f in _frames_of(self.root, d)]
        frames = parse_split_file(split_file)
        for fr in frames:
            img = fr.image(self.root)
            if not img.is_file():
                raise DataError(f"{split_file}:{fr.line}: frame {fr.drive} {fr.frame:010d} ({fr.cam}) "
                                f"not found: {img}")
        return frames

    def __len__(self) -> int:
        return len(self.frames)

    def calib(self, date: str, gt: bool = False) -> RawCalib:
        """Calibration of ``date`` at the root (``gt=True``: at the ground-truth root)."""
        cache = self._gt_calib if gt else self._calib
        if date not in cache:
            cache[date] = read_raw_calib((self.gt_root if gt else self.root) / date, need_velo=gt)
        return cache[date]

    def _view(self, fr: FrameRef, cam: str, c: RawCalib):
        img = schema.load_resized(fr.image(self.root, cam), self.width, self.height, c.size[cam],
                                  f"{c.path} S_rect_{cam}")
        W0, H0 = c.size[cam]
        K = schema.scale_K(c.P_rect[cam][:, :3], self.width / W0, self.height / H0)
        return img, K

    def depth_gt(self, fr: FrameRef) -> np.ndarray:
        """Velodyne depth (H0, W0) of ``fr`` at the original resolution."""
        c = self.calib(fr.date, gt=True)
        pts = read_velodyne(fr.velodyne(self.gt_root))
        W0, H0 = c.size[fr.cam]
        return velodyne_depth(pts, c.P_rect[fr.cam], c.R_rect_00, c.Tr_velo_to_cam, (H0, W0))

    def _size_orig(self, fr: FrameRef, cam: str) -> tuple:
        if fr.date in self._sizes:
            return self._sizes[fr.date]
        W0, H0 = self.calib(fr.date).size[cam]
        return (H0, W0)

    def __getitem__(self, i: int) -> dict:
        fr = self.frames[i]
        c = self.calib(fr.date)
        meta = schema.make_meta("kitti_raw", fr.drive, fr.frame, self._size_orig(fr, fr.cam))
        if self.mode == "eval":
            img, K = self._view(fr, fr.cam, c)
            return {schema.REF: schema.to_chw(img), schema.K: schema.as_f32(K),
                    schema.DEPTH_GT: schema.to_chw(self.depth_gt(fr)), schema.META: meta}
        ref, K_l = self._view(fr, "02", c)
        stereo, K_r = self._view(fr, "03", c)
        temporal, _ = self._view(FrameRef(fr.drive, fr.frame - 1), "02", c)
        T = stereo_extrinsics(c.P_rect["02"], c.P_rect["03"])
        return schema.make_train_sample(ref, stereo, temporal, K_l, K_r, T, meta,
                                        depth_gt=self.depth_gt(fr) if self.load_depth else None)
