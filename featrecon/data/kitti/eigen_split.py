"""The Eigen split of KITTI raw, shipped with the package.

``featrecon/data/kitti/splits/eigen_test_files.txt`` is the Eigen et al. (NIPS 2014) depth test
list: 697 frames (left colour camera, ``image_02``) of 28 KITTI raw drives, one line per
frame as ``<date>/<date>_drive_NNNN_sync <frame> l``. Its frames are those of
``data/depth_evaluation/kitti_eigen/test_files_eigen.txt`` of the released Depth-VO-Feat
code (there each line starts with the drive's category folder); only the line format
differs, and :func:`featrecon.data.kitti.raw.parse_split_file` reads both.

* :func:`test_files` -- the packaged test list (:data:`TEST_FILES` is its path);
* :func:`test_drives` -- the 28 drives it covers, as ``<date>_drive_NNNN``;
* :func:`training_files` -- the Eigen training list of a KITTI raw folder: every frame of
  every drive there that is not a test drive (the 28 test drives are never trained on).

``featrecon eval-depth --dataset kitti_raw`` uses the packaged list when no split file
is given and the data root holds every frame of it (:class:`~featrecon.data.kitti.raw.KittiRaw`).
"""
from __future__ import annotations

from pathlib import Path

from featrecon.data.kitti.raw import EIGEN_TEST_FILES, FrameRef, _frames_of, eigen_test_frames, find_drives

__all__ = ["TEST_FILES", "test_files", "test_drives", "training_files", "split_lines"]

#: the packaged Eigen test list (697 lines)
TEST_FILES = EIGEN_TEST_FILES


def test_files() -> list:
    """The 697 frames of the Eigen test split, in file order, as
    :class:`~featrecon.data.kitti.raw.FrameRef` (drive ``<date>_drive_NNNN``, frame, camera ``02``)."""
    return list(eigen_test_frames())


def test_drives() -> list[str]:
    """The 28 drives of the Eigen test split (``<date>_drive_NNNN``, sorted)."""
    return sorted({fr.drive for fr in eigen_test_frames()})


def training_files(kitti_raw_root: str | Path) -> list:
    """Every frame of every drive under ``kitti_raw_root`` that is not an Eigen test drive.

    ``kitti_raw_root`` has the KITTI raw layout (``<date>/<date>_drive_NNNN_sync/image_02/data/
    <frame>.png``, see :mod:`featrecon.data.kitti.raw`). Returns
    :class:`~featrecon.data.kitti.raw.FrameRef` of the left colour camera (``02``), sorted by
    drive and frame; the right image of a frame is ``fr.image(root, "03")``. Raises
    :class:`~featrecon.errors.DataError` when the root does not exist.
    """
    root = Path(kitti_raw_root)
    test = set(test_drives())
    return [FrameRef(d, f) for d in find_drives(root) if d not in test for f in _frames_of(root, d)]


def split_lines(frames) -> list[str]:
    """Frames -> split-file lines ``<date>/<drive>_sync <frame> l|r`` (the packaged file's format)."""
    return [f"{fr.date}/{fr.drive}_sync {fr.frame:010d} {'r' if fr.cam == '03' else 'l'}" for fr in frames]
