"""KITTI odometry loader on tiny fixtures in the real layout (real sequence-00 calibration, scaled)."""
from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
import torch

from featrecon.data.image_io import write_depth_png
from featrecon.data.kitti.files import write_calib, write_poses, write_times
from featrecon.data.kitti.odometry import KittiOdometry, find_sequences
from featrecon.data.schema import validate_sample
from featrecon.errors import DataError

# Real odometry values (fx 718.856, P2[0,3] 45.38225, P3[0,3] -337.2877) at 1241x376,
# scaled by 1/4 to keep the fixture small: the baseline is scale-invariant.
S = 0.25
W0, H0 = 310, 94


def _P(tx: float, ty: float = 0.0, tz: float = 0.0) -> np.ndarray:
    P = np.array([[718.856, 0, 607.1928, tx], [0, 718.856, 185.2157, ty], [0, 0, 1, tz]])
    return np.diag([S, S, 1.0]) @ P


P0, P1 = _P(0.0), _P(-386.1448)
P2, P3 = _P(45.38225, -0.1130887, 3.779761e-03), _P(-337.2877, 2.369057, 4.915215e-03)
BASELINE = (45.38225 + 337.2877) / 718.856


def smooth_image(seed: int, w: int = W0, h: int = H0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    small = rng.uniform(0, 255, (max(h // 8, 2), max(w // 8, 2), 3)).astype(np.float32)
    return np.clip(cv2.resize(small, (w, h), interpolation=cv2.INTER_CUBIC), 0, 255).astype(np.uint8)


def random_poses(n: int, seed: int = 0) -> np.ndarray:
    """Frame 0 at identity, then small random motions (T_world<-cam0)."""
    from featrecon.geometry import se3_exp

    g = torch.Generator().manual_seed(seed)
    steps = se3_exp((torch.randn(n - 1, 6, generator=g, dtype=torch.float64) * torch.tensor(
        [0.02, 0.05, 0.01, 0.1, 0.05, 1.0], dtype=torch.float64))).numpy()
    out = [np.eye(4)]
    for T in steps:
        out.append(out[-1] @ T)
    return np.stack(out)


def make_odometry(root: Path, seqs=(("00", 4), ("01", 3)), size=(W0, H0), depth=True, poses=True) -> Path:
    """Write a KITTI odometry fixture (sequences/NN/image_2|3, calib.txt, times.txt, depth_2, poses)."""
    for k, (name, n) in enumerate(seqs):
        d = root / "sequences" / name
        for cam in (2, 3):
            (d / f"image_{cam}").mkdir(parents=True, exist_ok=True)
        for f in range(n):
            for cam in (2, 3):
                cv2.imwrite(str(d / f"image_{cam}" / f"{f:06d}.png"),
                            cv2.cvtColor(smooth_image(1000 * k + 10 * f + cam, *size), cv2.COLOR_RGB2BGR))
            if depth:
                z = np.full((size[1], size[0]), 5.0 + f)
                z[: size[1] // 4] = 0.0  # no depth in the top rows (sky)
                z[-1, -1] = 1.0 / 256 * 1234
                write_depth_png(d / "depth_2" / f"{f:06d}.png", z)
        write_calib(d / "calib.txt", {"P0": P0, "P1": P1, "P2": P2, "P3": P3, "Tr": np.eye(4)[:3]})
        write_times(d / "times.txt", np.arange(n) * 0.1)
        if poses:
            write_poses(root / "poses" / f"{name}.txt", random_poses(n, k))
    return root


@pytest.fixture
def odo(tmp_path):
    return make_odometry(tmp_path / "odo")


def test_samples_intrinsics_baseline_and_order(odo):
    ds = KittiOdometry(odo, None, width=160, height=48)
    assert ds.sequences == ["00", "01"] == find_sequences(odo)
    assert len(ds) == 3 + 2 and ds.frame_count("00") == 4
    assert ds.sequence_indices("00") == [0, 1, 2] and ds.sequence_indices("01") == [3, 4]
    assert [ds[i]["meta"]["frame"] for i in ds.sequence_indices("00")] == [1, 2, 3]
    s = ds[0]
    validate_sample(s, "odometry sample")
    K = s["K"].double().numpy()
    sx, sy = 160 / W0, 48 / H0
    assert np.allclose(K, [[718.856 * S * sx, 0, 607.1928 * S * sx], [0, 718.856 * S * sy, 185.2157 * S * sy],
                           [0, 0, 1]], rtol=1e-6)
    assert torch.allclose(s["K_stereo"], s["K"])
    assert abs(BASELINE - 0.5323) < 1e-4
    assert s["T_ref_to_stereo"][0, 3].item() == pytest.approx(-BASELINE, abs=1e-6)
    assert s["meta"] == {"dataset": "kitti_odometry", "sequence": "00", "frame": 1, "size_orig": (H0, W0)}
    assert np.allclose(ds.times("00"), [0, 0.1, 0.2, 0.3])


def test_images_are_the_right_frames(odo):
    ds = KittiOdometry(odo, ["00"], width=W0, height=H0)  # target = original size: no resize at all
    s = ds[1]  # reference frame 2
    ref = smooth_image(10 * 2 + 2).astype(np.float32) / 255
    right = smooth_image(10 * 2 + 3).astype(np.float32) / 255
    prev = smooth_image(10 * 1 + 2).astype(np.float32) / 255
    for key, img in (("ref", ref), ("live_stereo", right), ("live_temporal", prev)):
        assert torch.equal(s[key], torch.from_numpy(img.transpose(2, 0, 1)))


def test_depth_gt_at_original_resolution(odo):
    s = KittiOdometry(odo, ["00"], width=160, height=48)[2]  # frame 3
    d = s["depth_gt"][0].numpy()
    assert d.shape == (H0, W0)
    assert np.all(d[: H0 // 4] == 0) and np.all(d[H0 // 4:-1] == 8.0) and d[-1, -1] == 1234 / 256
    assert "depth_gt" not in KittiOdometry(odo, ["00"], depth_gt=False)[0]


def test_poses_roundtrip_and_pose_gt_moves_points(odo):
    ds = KittiOdometry(odo, ["00", "01"], width=160, height=48)
    text = np.loadtxt(odo / "poses" / "00.txt").reshape(-1, 3, 4)
    P = ds.poses("00")
    assert P.shape == (4, 4, 4) and np.array_equal(P[:, :3], text)  # exactly the file's numbers
    assert np.allclose(P, random_poses(4, 0), atol=1e-8)
    # pose_gt maps camera-2 points of frame t+1 into camera 2 of frame t
    C = np.eye(4)
    C[0, 3] = 45.38225 / 718.856  # camera 0 -> camera 2 (rectified): x offset
    Xw = np.array([1.0, -0.5, 12.0, 1.0])
    for i in ds.sequence_indices("00"):
        s = ds[i]
        f = s["meta"]["frame"]
        x_t1 = C @ np.linalg.solve(P[f], Xw)
        x_t = C @ np.linalg.solve(P[f - 1], Xw)
        assert np.allclose(s["pose_gt"].double().numpy() @ x_t1, x_t, atol=1e-5)
    assert ds.poses("01") is not None
    nopose = make_odometry(odo.parent / "nopose", seqs=(("05", 2),), poses=False)
    ds2 = KittiOdometry(nopose, ["05"])
    assert ds2.poses("05") is None and "pose_gt" not in ds2[0]


# ------------------------------------------------------------------ bad input

def test_calib_missing_key(odo):
    c = odo / "sequences" / "00" / "calib.txt"
    c.write_text("\n".join(ln for ln in c.read_text().splitlines() if not ln.startswith("P3")))
    with pytest.raises(DataError, match=f"{c}.*'P3'"):
        KittiOdometry(odo, ["00"])


def test_sequence_with_one_frame(tmp_path):
    root = make_odometry(tmp_path / "o", seqs=(("07", 1),))
    with pytest.raises(DataError, match="sequence 07 has 1 frame"):
        KittiOdometry(root, ["07"])


def test_missing_unknown_and_truncated(odo):
    with pytest.raises(DataError, match=r"sequence\(s\) 42 not found .*found: 00, 01"):
        KittiOdometry(odo, ["42"])
    ds = KittiOdometry(odo, ["00"])
    img = odo / "sequences" / "00" / "image_2" / "000002.png"
    img.write_bytes(img.read_bytes()[:100])
    with pytest.raises(DataError, match=f"{img}.*truncated"):
        ds[1]
    img.unlink()
    with pytest.raises(DataError, match="000002.png"):
        KittiOdometry(odo, ["00"])  # frames must be contiguous
    right = odo / "sequences" / "01" / "image_3" / "000001.png"
    right.unlink()
    with pytest.raises(DataError, match="image_3"):
        KittiOdometry(odo, ["01"])


def test_image_size_disagrees(odo):
    img = odo / "sequences" / "00" / "image_3" / "000001.png"
    cv2.imwrite(str(img), smooth_image(0, W0 - 2, H0))
    ds = KittiOdometry(odo, ["00"])
    with pytest.raises(DataError, match=f"{img}: image is {W0 - 2}x{H0} but the calibration"):
        ds[0]


def test_poses_count_mismatch(odo):
    p = odo / "poses" / "01.txt"
    p.write_text(p.read_text().splitlines()[0] + "\n")
    with pytest.raises(DataError, match=f"{p}: 1 poses for 3 frames"):
        KittiOdometry(odo, ["01"])


# ------------------------------------------------------- the synthetic renderer's output

def test_reads_synthetic_renderer_output(tmp_path):
    """The renderer's files load unchanged; its depth + stereo/temporal geometry agree with the images."""
    from featrecon.data.synthetic import SynthConfig, ensure_synthetic_dataset
    from featrecon.geometry import inverse_warp

    root = ensure_synthetic_dataset(tmp_path / "cache", sequences=2, frames=3, width=128, height=48,
                                    config=SynthConfig(clean=True))
    ds = KittiOdometry(root, None, width=128, height=48, name="synthetic")
    assert ds.sequences == ["00", "01"] and len(ds) == 4
    s = ds[0]
    validate_sample(s, "synthetic")
    assert s["depth_gt"].shape == (1, 48, 128) and s["meta"]["size_orig"] == (48, 128)
    assert s["T_ref_to_stereo"][0, 3].item() == pytest.approx(-SynthConfig().baseline, abs=1e-6)
    b = {k: v[None] for k, v in s.items() if k != "meta"}
    depth = b["depth_gt"].clamp_min(1e-3)

    def err(live, T):
        warped, valid = inverse_warp(live, depth, T, b["K"])
        m = valid & (b["depth_gt"] > 0)
        return ((warped - b["ref"]).abs().mean(1, keepdim=True)[m]).mean().item()

    flipped = b["T_ref_to_stereo"].clone()
    flipped[:, 0, 3] *= -1
    assert err(b["live_stereo"], b["T_ref_to_stereo"]) < 0.5 * err(b["live_stereo"], flipped)
    assert err(b["live_temporal"], b["pose_gt"]) < 0.5 * err(b["live_temporal"], torch.eye(4)[None])
    assert err(b["live_temporal"], b["pose_gt"]) < 0.5 * err(b["live_temporal"], torch.linalg.inv(b["pose_gt"]))
