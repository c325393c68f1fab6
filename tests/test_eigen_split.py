"""The packaged Eigen split: the test list, its drives, the training list of a KITTI raw folder."""
from __future__ import annotations

import re
import tomllib
from pathlib import Path

import cv2
import numpy as np
import pytest

from featrecon.data.kitti import eigen_split
from featrecon.data.kitti.raw import EIGEN_TEST_DRIVES, FrameRef, KittiRaw, parse_split_file
from featrecon.errors import DataError

ROOT = Path(__file__).resolve().parents[1]
TEST_DRIVE = "2011_09_26_drive_0002"  # an Eigen test drive
OTHER_DRIVES = ("2011_09_26_drive_0001", "2011_09_28_drive_0001")  # not test drives


def _png_bytes() -> bytes:
    ok, buf = cv2.imencode(".png", np.zeros((2, 4, 3), np.uint8))
    assert ok
    return buf.tobytes()


def _write_frames(root: Path, frames) -> None:
    data = _png_bytes()
    for fr in frames:
        for cam in ("02", "03"):
            p = fr.image(root, cam)
            p.parent.mkdir(parents=True, exist_ok=True)
            p.write_bytes(data)


def test_packaged_test_list_has_697_frames_of_28_drives():
    assert eigen_split.TEST_FILES.is_file()
    lines = eigen_split.TEST_FILES.read_text().splitlines()
    assert len(lines) == 697
    assert all(re.fullmatch(r"\d{4}_\d{2}_\d{2}/\d{4}_\d{2}_\d{2}_drive_\d{4}_sync \d{10} l", ln) for ln in lines)
    frames = eigen_split.test_files()
    assert len(frames) == 697 and len(set(frames)) == 697
    assert all(fr.cam == "02" for fr in frames)
    assert frames == parse_split_file(eigen_split.TEST_FILES)
    assert eigen_split.split_lines(frames) == lines  # the file's own format, line for line
    drives = eigen_split.test_drives()
    assert len(drives) == 28 and drives == sorted(EIGEN_TEST_DRIVES)


def test_packaged_list_is_package_data():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    data = cfg["tool"]["setuptools"]["package-data"]["featrecon.data"]
    assert any(eigen_split.TEST_FILES.relative_to(ROOT / "featrecon" / "data").match(g) for g in data)


def test_training_files_leave_out_the_test_drives(tmp_path):
    raw = tmp_path / "kitti_raw"
    frames = {TEST_DRIVE: (0, 1, 69), OTHER_DRIVES[0]: (0, 1, 2, 3), OTHER_DRIVES[1]: (5, 6)}
    _write_frames(raw, [FrameRef(d, f) for d, fs in frames.items() for f in fs])
    got = eigen_split.training_files(raw)
    assert not [fr for fr in got if fr.drive == TEST_DRIVE]
    assert got == [FrameRef(d, f) for d in sorted(OTHER_DRIVES) for f in frames[d]]
    assert all(fr.image(raw).is_file() and fr.image(raw, "03").is_file() for fr in got)
    with pytest.raises(DataError, match="KITTI raw root not found"):
        eigen_split.training_files(tmp_path / "nope")


def test_kitti_raw_tests_on_the_packaged_list_by_default(tmp_path, capsys):
    raw = tmp_path / "kitti_raw"
    frames = eigen_split.test_files()
    _write_frames(raw, frames + [FrameRef(OTHER_DRIVES[0], 0)])
    ds = KittiRaw(raw, "test")
    assert ds.frames == frames
    assert "no Eigen split file" not in capsys.readouterr().err
    # a root without every frame of the list: every frame of the test drives found, with a warning
    frames[0].image(raw).unlink()
    ds = KittiRaw(raw, "test")
    assert "no Eigen split file" in capsys.readouterr().err
    assert len(ds.frames) == 696 and {fr.drive for fr in ds.frames} <= set(EIGEN_TEST_DRIVES)
