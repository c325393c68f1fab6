"""TUM RGB-D reader: association, interpolated poses, depth scale, pair schema, bad input."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from featrecon.data.schema import PAIR_KEYS, validate_pair_sample
from featrecon_plugins.weerasekera.pairs import PosedRGBDPairs
from featrecon_plugins.weerasekera.tum import (
    TUM_DEFAULT_INTRINSICS, TumRGBDPairs, associate, quat_to_rot, read_groundtruth, rot_to_quat,
)
from featrecon.errors import DataError

W, H = 640, 480
T0 = 1305031102.0  # a TUM-like epoch timestamp
OMEGA = 0.3  # rad/s about the camera's z axis
VEL = np.array([0.2, -0.05, 0.4])  # m/s


def true_pose(t: float) -> np.ndarray:
    """Analytic T_world<-cam: constant-rate rotation about z, constant velocity."""
    a = OMEGA * (t - T0)
    T = np.eye(4)
    T[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    T[:3, 3] = np.array([1.0, 2.0, 0.5]) + VEL * (t - T0)
    return T


def make_tum(root: Path, n: int = 8, drop_depth: int = 3) -> Path:
    """One TUM sequence: RGB at 30 Hz (jittered), depth 5 ms later (one missing), gt at 100 Hz."""
    rng = np.random.default_rng(0)
    (root / "rgb").mkdir(parents=True)
    (root / "depth").mkdir()
    rgb_lines, depth_lines = ["# color images", "# timestamp filename"], ["# depth maps"]
    for i in range(n):
        t = T0 + 0.2 + i / 30 + rng.uniform(-2e-3, 2e-3)
        small = rng.uniform(0, 255, (6, 8, 3)).astype(np.float32)
        cv2.imwrite(str(root / "rgb" / f"{t:.6f}.png"), cv2.resize(small, (W, H)).astype(np.uint8))
        rgb_lines.append(f"{t:.6f} rgb/{t:.6f}.png")
        if i == drop_depth:
            continue
        td = t + 0.005
        raw = np.full((H, W), 5000 * (1.0 + 0.25 * i), np.uint16)
        raw[:10] = 0  # invalid rows
        cv2.imwrite(str(root / "depth" / f"{td:.6f}.png"), raw)
        depth_lines.append(f"{td:.6f} depth/{td:.6f}.png")
    (root / "rgb.txt").write_text("\n".join(rgb_lines) + "\n")
    (root / "depth.txt").write_text("\n".join(depth_lines) + "\n")
    gt = ["# timestamp tx ty tz qx qy qz qw"]
    for k in range(150):
        t = T0 + 0.1 + k * 0.01
        P = true_pose(t)
        q = rot_to_quat(P[:3, :3])
        gt.append(f"{t:.4f} " + " ".join(f"{v:.9f}" for v in (*P[:3, 3], *q)))
    (root / "groundtruth.txt").write_text("\n".join(gt) + "\n")
    return root


@pytest.fixture
def tum(tmp_path):
    return make_tum(tmp_path / "rgbd_dataset_freiburg1_xyz")


def test_quaternion_convention_analytic():
    th = 0.7
    q = np.array([0.0, 0.0, np.sin(th / 2), np.cos(th / 2)])  # (qx, qy, qz, qw)
    Rz = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    assert np.allclose(quat_to_rot(q), Rz, atol=1e-12)
    qx = np.array([np.sin(th / 2), 0, 0, np.cos(th / 2)])
    Rx = np.array([[1, 0, 0], [0, np.cos(th), -np.sin(th)], [0, np.sin(th), np.cos(th)]])
    assert np.allclose(quat_to_rot(qx), Rx, atol=1e-12)
    R = quat_to_rot(np.array([0.1, -0.4, 0.3, 0.8]))
    assert np.allclose(quat_to_rot(rot_to_quat(R)), R, atol=1e-12)


def test_associate_nearest_one_to_one():
    a = np.array([0.0, 0.033, 0.066, 0.1])
    b = np.array([0.004, 0.030, 0.031, 0.2])
    m = associate(a, b, 0.02)
    assert m == {0: 0, 1: 2}  # 0.033 takes 0.031 (nearer); 0.066 and 0.1 have nothing within 0.02
    assert associate(a, b, 0.001) == {}


def test_pairs_poses_depth_and_intrinsics(tum):
    ds = TumRGBDPairs(tum, gap=2)
    rgb_t = [float(ln.split()[0]) for ln in (tum / "rgb.txt").read_text().splitlines() if not ln.startswith("#")]
    kept = [t for i, t in enumerate(rgb_t) if i != 3]  # frame 3 has no depth within 0.02 s
    names = sorted({it[1].name for it in ds.items})
    assert names == [f"{t:.6f}" for t in kept]
    s = ds[0]
    validate_pair_sample(s, "tum pair")
    assert tuple(s) == PAIR_KEYS
    assert s["meta"] == {"scene": tum.name, "ref": f"{kept[0]:.6f}", "src": f"{kept[2]:.6f}"}
    expect_T = np.linalg.inv(true_pose(kept[2])) @ true_pose(kept[0])
    assert np.allclose(s["T_ref_to_src"].double().numpy(), expect_T, atol=1e-5)
    fx, fy, cx, cy = TUM_DEFAULT_INTRINSICS
    assert (fx, fy, cx, cy) == (525.0, 525.0, 319.5, 239.5)
    assert torch.allclose(s["K_ref"], torch.tensor([[fx, 0, cx], [0, fy, cy], [0, 0, 1]]))
    d = s["depth_ref"][0]
    assert d.shape == (H, W) and torch.all(d[:10] == 0) and torch.all(d[10:] == 1.0)  # 5000 / 5000 m
    # resized: K scaled by the scale_intrinsics rule, depth nearest
    r = TumRGBDPairs(tum, width=160, height=120, gap=2, intrinsics=(500, 510, 320, 240))[1]
    assert torch.allclose(r["K_src"], torch.tensor([[125.0, 0, 80], [0, 127.5, 60], [0, 0, 1]]))
    assert r["ref"].shape == (3, 120, 160) and set(r["depth_ref"].unique().tolist()) <= {0.0, 1.25}
    validate_pair_sample(r, "tum resized")


def test_interpolated_pose_between_samples(tum):
    t, tr, q = read_groundtruth(tum / "groundtruth.txt")
    from featrecon_plugins.weerasekera.tum import interpolate_poses

    mid = T0 + 0.1 + 0.5 * 0.01 + 0.0031  # between two gt samples
    (P,) = interpolate_poses(t, tr, q, [mid])
    assert np.allclose(P, true_pose(mid), atol=1e-8)  # exact for constant-rate motion
    assert interpolate_poses(t, tr, q, [T0 - 5.0]) == [None]


def test_same_schema_as_posed_rgbd(tum, tmp_path):
    """The TUM pairs have exactly the keys, dtypes and shapes of PosedRGBDPairs samples."""
    from featrecon.data.posed_rgbd import View, write_scene

    rng = np.random.default_rng(1)
    views = [View(f"v{i}", rng.uniform(0, 1, (48, 64, 3)), np.full((48, 64), 2.0), np.array(
        [[50.0, 0, 32], [0, 50, 24], [0, 0, 1]]), true_pose(T0 + i)) for i in range(2)]
    write_scene(tmp_path / "p" / "s0", views)
    a, b = PosedRGBDPairs(tmp_path / "p")[0], TumRGBDPairs(tum, width=64, height=48)[0]
    assert list(a) == list(b) and list(a["meta"]) == list(b["meta"])
    for k in PAIR_KEYS[:-1]:
        assert a[k].shape == b[k].shape and a[k].dtype == b[k].dtype


def test_bad_input(tum):
    gt = tum / "groundtruth.txt"
    lines = gt.read_text().splitlines()
    gt.write_text("\n".join(lines[:5] + [" ".join(lines[5].split()[:7])] + lines[6:]) + "\n")
    with pytest.raises(DataError, match=f"{gt}:6: expected 8 numbers"):
        TumRGBDPairs(tum)
    gt.write_text("\n".join(lines) + "\n")
    with pytest.raises(DataError, match="no TUM RGB-D pairs"):
        TumRGBDPairs(tum, max_dt=0.001)
    first = tum / (tum / "rgb.txt").read_text().splitlines()[2].split()[1]
    first.unlink()
    with pytest.raises(DataError, match=f"{first}: file listed in .*rgb.txt not found"):
        TumRGBDPairs(tum)
    (tum / "depth.txt").unlink()
    with pytest.raises(DataError, match="depth.txt: file list not found"):
        TumRGBDPairs(tum)
