"""KITTI raw loader on tiny fixtures in the real layout, with the real 2011_09_26 calibration."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from featrecon.data.kitti.raw import (
    EIGEN_TEST_DRIVES, FrameRef, KittiRaw, parse_split_file, read_raw_calib, read_velodyne, stereo_extrinsics,
    velodyne_depth,
)
from featrecon.data.schema import validate_sample
from featrecon.errors import DataError

# The real 2011_09_26 calibration (KITTI raw's calib_cam_to_cam.txt of that date, plus its R_rect_00 and
# velo->cam values) so that fixtures are realistic.
CAM_TO_CAM = """calib_time: 09-Jan-2012 13:57:47
corner_dist: 9.950000e-02
S_rect_00: 1.242000e+03 3.750000e+02
R_rect_00: 9.999239e-01 9.837760e-03 -7.445048e-03 -9.869795e-03 9.999421e-01 -4.278459e-03 7.402527e-03 4.351614e-03 9.999631e-01
P_rect_00: 7.215377e+02 0.000000e+00 6.095593e+02 0.000000e+00 0.000000e+00 7.215377e+02 1.728540e+02 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00
S_rect_02: 1.242000e+03 3.750000e+02
P_rect_02: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 0 0 1 2.745884e-03
S_rect_03: 1.242000e+03 3.750000e+02
P_rect_03: 7.215377e+02 0 6.095593e+02 -3.395242e+02 0 7.215377e+02 1.728540e+02 2.199936e+00 0 0 1 2.729905e-03
"""
VELO_TO_CAM = """calib_time: 15-Mar-2012 11:37:16
R: 7.533745e-03 -9.999714e-01 -6.166020e-04 1.480249e-02 7.280733e-04 -9.998902e-01 9.998621e-01 7.523790e-03 1.480755e-02
T: -4.069766e-03 -7.631618e-02 -2.717806e-01
delta_f: 0.000000e+00 0.000000e+00
delta_c: 0.000000e+00 0.000000e+00
"""
W0, H0 = 1242, 375
P2 = np.array([7.215377e+02, 0, 6.095593e+02, 4.485728e+01, 0, 7.215377e+02, 1.728540e+02, 2.163791e-01,
               0, 0, 1, 2.745884e-03]).reshape(3, 4)
P3 = np.array([7.215377e+02, 0, 6.095593e+02, -3.395242e+02, 0, 7.215377e+02, 1.728540e+02, 2.199936e+00,
               0, 0, 1, 2.729905e-03]).reshape(3, 4)
TRAIN_DRIVE = "2011_09_26_drive_0001"  # not an Eigen test drive
TEST_DRIVE = "2011_09_26_drive_0002"  # an Eigen test drive


def smooth_image(seed: int, w: int = W0, h: int = H0) -> np.ndarray:
    """Random but smooth uint8 RGB texture (H, W, 3)."""
    rng = np.random.default_rng(seed)
    small = rng.uniform(0, 255, (max(h // 16, 2), max(w // 16, 2), 3)).astype(np.float32)
    return np.clip(cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC), 0, 255).astype(np.uint8)


def write_png(path: Path, rgb: np.ndarray) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(str(path), cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))


def velo_point_for_pixel(u: float, v: float, z: float) -> np.ndarray:
    """Invert the calibration chain by hand: cam-2 pixel + depth -> Velodyne point (x, y, z, 1)."""
    K = P2[:, :3]
    X_cam2 = z * np.linalg.solve(K, [u, v, 1.0])  # rectified camera-2 frame
    X_rect0 = X_cam2 - np.linalg.solve(K, P2[:, 3])  # P_rect_02 = K [I | K^-1 p]
    R0 = np.array([float(x) for x in CAM_TO_CAM.splitlines()[3].split()[1:]]).reshape(3, 3)
    X_cam0 = R0.T @ X_rect0
    vals = [np.array([float(x) for x in ln.split()[1:]]) for ln in VELO_TO_CAM.splitlines()[1:3]]
    R, T = vals[0].reshape(3, 3), vals[1]
    X_velo = np.linalg.solve(R, X_cam0 - T)
    return np.r_[X_velo, 1.0]


def make_raw(root: Path, drives=((TRAIN_DRIVE, (24, 25, 26)), (TEST_DRIVE, (68, 69, 70))), size=(W0, H0),
             velo=True) -> Path:
    """Write a KITTI raw fixture: one date, the given drives/frames, stereo PNGs, Velodyne."""
    date = root / "2011_09_26"
    date.mkdir(parents=True, exist_ok=True)
    (date / "calib_cam_to_cam.txt").write_text(CAM_TO_CAM)
    (date / "calib_velo_to_cam.txt").write_text(VELO_TO_CAM)
    for k, (drive, frames) in enumerate(drives):
        for f in frames:
            fr = FrameRef(drive, f)
            write_png(fr.image(root, "02"), smooth_image(100 * k + 2 * f, *size))
            write_png(fr.image(root, "03"), smooth_image(100 * k + 2 * f + 1, *size))
            if velo:
                pts = np.stack([velo_point_for_pixel(600.0, 200.0, 10.0 + f),
                                velo_point_for_pixel(100.0, 300.0, 7.5)]).astype(np.float32)
                pts[:, 3] = 0.5  # reflectance
                p = fr.velodyne(root)
                p.parent.mkdir(parents=True, exist_ok=True)
                pts.tofile(p)
    return root


@pytest.fixture
def raw(tmp_path):
    return make_raw(tmp_path / "raw")


def test_calibration_baseline_and_intrinsics(raw):
    c = read_raw_calib(raw / "2011_09_26", need_velo=True)
    assert c.size["02"] == (1242, 375)
    T = stereo_extrinsics(c.P_rect["02"], c.P_rect["03"])
    b = (4.485728e+01 - -3.395242e+02) / 7.215377e+02
    assert abs(b - 0.5327) < 1e-4
    assert np.allclose(T, np.array([[1, 0, 0, -b], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]), atol=1e-12)
    ds = KittiRaw(raw, "train", width=608, height=160)
    s = ds[0]
    validate_sample(s, "kitti_raw train")
    K = s["K"].double().numpy()
    expect = np.array([[721.5377 * 608 / 1242, 0, 609.5593 * 608 / 1242],
                       [0, 721.5377 * 160 / 375, 172.854 * 160 / 375], [0, 0, 1]])
    assert np.allclose(K, expect, rtol=1e-6)
    assert torch.allclose(s["T_ref_to_stereo"], torch.tensor(T, dtype=torch.float32))
    assert s["ref"].shape == (3, 160, 608) and s["meta"]["size_orig"] == (375, 1242)


def test_full_stereo_extrinsics_match_right_projection():
    """With full=True, K @ (T X) is exactly what P_rect_03 gives for the same point."""
    T = stereo_extrinsics(P2, P3, full=True)
    K = P2[:, :3]
    rng = np.random.default_rng(0)
    for _ in range(5):
        X2 = rng.uniform([-5, -2, 4], [5, 2, 40])  # a point in rectified camera-2 coordinates
        X_rect0 = X2 - np.linalg.solve(K, P2[:, 3])
        a = P3 @ np.r_[X_rect0, 1]
        b = K @ (T @ np.r_[X2, 1])[:3]
        assert np.allclose(a[:2] / a[2], b[:2] / b[2], atol=1e-9)
    assert abs(T[0, 3] + 0.5327) < 1e-3 and abs(T[1, 3]) < 5e-3


def test_velodyne_depth_pixels_nearest_and_behind():
    c_R0 = np.array([float(x) for x in CAM_TO_CAM.splitlines()[3].split()[1:]]).reshape(3, 3)
    v = [np.array([float(x) for x in ln.split()[1:]]) for ln in VELO_TO_CAM.splitlines()[1:3]]
    Tr = np.eye(4)
    Tr[:3, :3], Tr[:3, 3] = v[0].reshape(3, 3), v[1]
    far = velo_point_for_pixel(500.2, 120.3, 20.0)  # rounds to (500, 120)
    near = velo_point_for_pixel(499.8, 119.7, 12.0)  # rounds to the same pixel, nearer
    known = velo_point_for_pixel(10.0, 370.0, 5.0)
    outside = velo_point_for_pixel(1300.0, 100.0, 9.0)  # right of the image
    behind = np.array([-8.0, 0.3, 0.1, 1.0])  # x_velo < 0
    for order in ([far, near, known, outside, behind], [behind, outside, known, near, far]):
        pts = np.stack(order).astype(np.float32)
        d = velodyne_depth(pts, P2, c_R0, Tr, (H0, W0))
        assert d.shape == (375, 1242) and d.dtype == np.float32
        assert d[120, 500] == pytest.approx(12.0, abs=1e-4)
        assert d[370, 10] == pytest.approx(5.0, abs=1e-4)
        assert np.count_nonzero(d) == 2
    assert np.count_nonzero(velodyne_depth(behind[None].astype(np.float32), P2, c_R0, Tr, (H0, W0))) == 0


def test_eval_split_both_formats_and_depth_gt(raw, tmp_path):
    a = tmp_path / "eigen_test_files.txt"
    a.write_text("2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n\n"
                 "2011_09_26/2011_09_26_drive_0002_sync 0000000070 l\n")
    b = tmp_path / "authors.txt"
    b.write_text("# authors' list\ncity/2011_09_26_drive_0002/image_02/data/0000000069.png\n"
                 "city/2011_09_26_drive_0002/image_02/data/0000000070.png\n")
    fa, fb = parse_split_file(a), parse_split_file(b)
    assert fa == fb == [FrameRef(TEST_DRIVE, 69, "02"), FrameRef(TEST_DRIVE, 70, "02")]
    ds = KittiRaw(raw, "test", split_file=str(a))
    assert len(ds) == 2
    s = ds[0]
    validate_sample(s, "kitti_raw eval", mode="eval")
    assert set(s) == {"ref", "K", "depth_gt", "meta"}
    d = s["depth_gt"][0].numpy()
    assert d.shape == (375, 1242)
    assert d[200, 600] == pytest.approx(10.0 + 69, abs=1e-3) and d[300, 100] == pytest.approx(7.5, abs=1e-4)
    assert np.count_nonzero(d) == 2
    assert s["meta"] == {"dataset": "kitti_raw", "sequence": TEST_DRIVE, "frame": 69, "size_orig": (375, 1242)}


def test_train_val_split_excludes_test_drives(raw, capsys):
    train = KittiRaw(raw, "train")
    assert "1 KITTI raw training drives" in capsys.readouterr().err
    assert [(f.drive, f.frame) for f in train.frames] == [(TRAIN_DRIVE, 26)]  # 25 is a val frame
    val = KittiRaw(raw, "val")
    assert [(f.drive, f.frame) for f in val.frames] == [(TRAIN_DRIVE, 25)]
    s = train[0]
    # the temporal view is frame 25 of the left camera, resized the same way
    from featrecon.data.schema import load_resized
    expect = load_resized(FrameRef(TRAIN_DRIVE, 25).image(raw, "02"), 608, 160)
    assert torch.allclose(s["live_temporal"], torch.from_numpy(expect.transpose(2, 0, 1)))
    assert TEST_DRIVE in EIGEN_TEST_DRIVES and len(EIGEN_TEST_DRIVES) == 28
    assert "depth_gt" not in s and "depth_gt" in KittiRaw(raw, "train", depth_gt=True)[0]


def test_read_velodyne_roundtrip(tmp_path):
    pts = np.arange(20, dtype=np.float32).reshape(5, 4)
    pts.tofile(tmp_path / "a.bin")
    assert np.array_equal(read_velodyne(tmp_path / "a.bin"), pts)
    (tmp_path / "b.bin").write_bytes(b"\0" * 10)
    with pytest.raises(DataError, match="b.bin"):
        read_velodyne(tmp_path / "b.bin")


# ------------------------------------------------------------------ bad input

def test_missing_and_truncated_images(raw):
    ds = KittiRaw(raw, "train")
    right = FrameRef(TRAIN_DRIVE, 26).image(raw, "03")
    right.unlink()
    with pytest.raises(DataError, match=str(right)):
        ds[0]
    left = FrameRef(TRAIN_DRIVE, 26).image(raw, "02")
    left.write_bytes(left.read_bytes()[:200])
    with pytest.raises(DataError, match=f"{left}.*truncated"):
        ds[0]


def test_calibration_missing_key(raw):
    c = raw / "2011_09_26" / "calib_cam_to_cam.txt"
    c.write_text("\n".join(ln for ln in CAM_TO_CAM.splitlines() if not ln.startswith("P_rect_03")))
    with pytest.raises(DataError, match=f"{c}.*P_rect_03"):
        KittiRaw(raw, "train")[0]


def test_split_file_with_missing_frame(raw, tmp_path):
    bad = tmp_path / "split.txt"
    bad.write_text("2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n"
                   "2011_09_26/2011_09_26_drive_0002_sync 0000000999 l\n")
    with pytest.raises(DataError, match=f"{bad}:2: .*0000000999"):
        KittiRaw(raw, "test", split_file=str(bad))
    garbage = tmp_path / "garbage.txt"
    garbage.write_text("hello world\n")
    with pytest.raises(DataError, match=f"{garbage}:1"):
        parse_split_file(garbage)


def test_drive_with_one_frame(tmp_path):
    root = make_raw(tmp_path / "r", drives=((TRAIN_DRIVE, (5,)),), velo=False)
    with pytest.raises(DataError, match="1 frame"):
        KittiRaw(root, "train")


def test_image_size_disagrees_with_calibration(tmp_path):
    root = make_raw(tmp_path / "r", drives=((TRAIN_DRIVE, (1, 2)),), size=(1240, 375), velo=False)
    with pytest.raises(DataError, match="1240x375 but .*calib_cam_to_cam.txt S_rect_02 says 1242x375"):
        KittiRaw(root, "train")[0]
