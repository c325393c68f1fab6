"""KITTI odometry metric, ATE, pose chaining, pose files and ``featrecon eval-vo``."""
import json
import math

import numpy as np
import pytest

from featrecon.cli import main
from featrecon.data.kitti.files import read_poses, write_poses
from featrecon.errors import DataError
from featrecon.evaluation.odometry import (
    KITTI_LENGTHS, ate, chain_relative_poses, kitti_odometry_errors, kitti_odometry_errors_loop,
    trajectory_distances,
)
from featrecon.evaluation.vo_report import evaluate_trajectory

DEG100 = 180.0 / math.pi * 100.0


def rot_y(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def rot_x(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def straight_line(n, speed=1.0):
    """Camera driving along +z at constant speed, identity rotations: (n, 4, 4)."""
    p = np.tile(np.eye(4), (n, 1, 1))
    p[:, 2, 3] = np.arange(n) * speed
    return p


def smooth_trajectory(n, rng):
    """A random smooth car-like path (yaw and pitch wander), about 1 m per frame."""
    k = np.arange(n)
    yaw = np.cumsum(0.01 * np.sin(2 * np.pi * k / rng.uniform(80, 300)) + rng.normal(0, 1e-3, n))
    pitch = 0.02 * np.sin(2 * np.pi * k / rng.uniform(50, 200))
    speed = rng.uniform(0.7, 1.3) + 0.2 * np.sin(2 * np.pi * k / rng.uniform(40, 150))
    p = np.tile(np.eye(4), (n, 1, 1))
    for i in range(n):
        p[i, :3, :3] = rot_y(yaw[i]) @ rot_x(pitch[i])
        if i:
            p[i, :3, 3] = p[i - 1, :3, 3] + speed[i] * p[i - 1, :3, 2]
    return p


def n_segments_straight(n, L, step=10):
    """Starts f = 0, 10, ... with end frame f + L + 1 (strict '>' at 1 m/frame) inside n."""
    return len(range(0, n - L - 1, step))


# ---------------------------------------------------------------- KITTI metric


@pytest.mark.parametrize("s", [0.9, 1.05])
def test_scaled_straight_line(s):
    n = 1001
    gt = straight_line(n)
    pred = gt.copy()
    pred[:, :3, 3] *= s
    res = kitti_odometry_errors(gt, pred)
    # at exactly 1 m/frame the strict '>' makes every segment L + 1 m long
    counts = {L: n_segments_straight(n, L) for L in KITTI_LENGTHS}
    expected = sum(c * abs(1 - s) * (L + 1) / L for L, c in counts.items()) / sum(counts.values()) * 100
    assert res["n_segments"] == sum(counts.values())
    assert res["t_err"] == pytest.approx(expected, rel=1e-12)
    assert res["t_err"] == pytest.approx(abs(1 - s) * 100, rel=0.01)
    assert res["r_err"] == pytest.approx(0.0, abs=1e-9)
    for L, c in counts.items():
        assert res["per_length"][L]["n"] == c
        assert res["per_length"][L]["t_err"] == pytest.approx(abs(1 - s) * (L + 1) / L * 100, rel=1e-12)


def test_constant_yaw_drift_per_metre():
    n, w = 1001, 1e-3  # estimate turns w rad per metre while the gt drives straight
    gt = straight_line(n)
    pred = np.tile(np.eye(4), (n, 1, 1))
    th = w * np.arange(n)
    for i in range(n):
        pred[i, :3, :3] = rot_y(th[i])
    pred[:, 0, 3] = (1 - np.cos(th)) / w  # the arc the turning camera drives
    pred[:, 2, 3] = np.sin(th) / w
    res = kitti_odometry_errors(gt, pred)
    counts = {L: n_segments_straight(n, L) for L in KITTI_LENGTHS}
    expected = sum(c * w * (L + 1) / L for L, c in counts.items()) / sum(counts.values()) * DEG100
    assert res["r_err"] == pytest.approx(expected, rel=1e-9)
    assert res["per_length"][800]["r_err"] == pytest.approx(w * 801 / 800 * DEG100, rel=1e-9)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_vectorised_equals_loop(seed):
    rng = np.random.default_rng(seed)
    gt = smooth_trajectory(int(rng.integers(500, 900)), rng)
    rel = np.linalg.inv(gt[:-1]) @ gt[1:]
    for i in range(len(rel)):
        rel[i, :3, :3] = rot_y(rng.normal(0, 3e-3)) @ rot_x(rng.normal(0, 1e-3)) @ rel[i, :3, :3]
        rel[i, :3, 3] *= 1 + rng.normal(0.02, 0.05)
    pred = chain_relative_poses(rel)
    step = int(rng.choice([1, 5, 10]))
    lengths = (50, 100, 200, 300, 400)
    a = kitti_odometry_errors(gt, pred, lengths=lengths, step=step, return_segments=True)
    b = kitti_odometry_errors_loop(gt, pred, lengths=lengths, step=step, return_segments=True)
    assert a["n_segments"] == b["n_segments"] > 0
    np.testing.assert_array_equal(a["segments"]["first"], b["segments"]["first"])
    np.testing.assert_array_equal(a["segments"]["last"], b["segments"]["last"])
    np.testing.assert_allclose(a["segments"]["t_err"], b["segments"]["t_err"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(a["segments"]["r_err"], b["segments"]["r_err"], rtol=0, atol=1e-9)
    assert a["t_err"] == pytest.approx(b["t_err"], abs=1e-9)
    assert a["r_err"] == pytest.approx(b["r_err"], abs=1e-9)
    for L in lengths:
        assert a["per_length"][L]["n"] == b["per_length"][L]["n"]
        if a["per_length"][L]["n"]:
            assert a["per_length"][L]["t_err"] == pytest.approx(b["per_length"][L]["t_err"], abs=1e-9)


def test_end_frame_is_first_strictly_beyond():
    gt = straight_line(400)
    res = kitti_odometry_errors(gt, gt, lengths=(100,), return_segments=True)
    seg = res["segments"]
    np.testing.assert_array_equal(seg["last"] - seg["first"], 101)
    assert res["t_err"] == pytest.approx(0.0, abs=1e-12)


def test_short_trajectory_has_no_segment():
    gt = straight_line(60)
    for fn in (kitti_odometry_errors, kitti_odometry_errors_loop):
        res = fn(gt, gt)
        assert res["n_segments"] == 0 and res["t_err"] is None and res["r_err"] is None
        assert "100 m" in res["message"] and "59.0 m" in res["message"]


def test_distances():
    gt = straight_line(5, speed=2.0)
    gt[:, 0, 3] = [0, 1, 1, 1, 1]
    np.testing.assert_allclose(trajectory_distances(gt), [0, math.sqrt(5), 2 + math.sqrt(5), 4 + math.sqrt(5),
                                                          6 + math.sqrt(5)])


def test_se3_alignment_does_not_change_kitti_errors():
    rng = np.random.default_rng(3)
    gt = smooth_trajectory(400, rng)
    pred = gt.copy()
    pred[:, :3, 3] *= 1.03
    A = np.eye(4)
    A[:3, :3] = rot_y(0.4) @ rot_x(0.1)
    A[:3, 3] = [3, -1, 7]
    moved = A @ pred
    r0 = evaluate_trajectory(gt, pred, "none")
    r1 = evaluate_trajectory(gt, moved, "se3")
    assert r1["t_err"] == pytest.approx(r0["t_err"], rel=1e-9)
    r2 = evaluate_trajectory(gt, moved, "sim3")
    assert r2["scale"] == pytest.approx(1 / 1.03, rel=1e-9)
    assert r2["t_err"] == pytest.approx(0.0, abs=1e-6)


# ---------------------------------------------------------------- input validation


def test_invalid_inputs():
    gt = straight_line(20)
    with pytest.raises(DataError, match="20 poses but the estimate has 19"):
        kitti_odometry_errors(gt, gt[:19])
    bad = gt.copy()
    bad[4, 0, 3] = np.nan
    with pytest.raises(DataError, match="NaN or Inf in pose 4"):
        kitti_odometry_errors(gt, bad)
    bad = gt.copy()
    bad[7, :3, :3] *= 1.1
    with pytest.raises(DataError, match="pose 7 .*not orthonormal"):
        ate(bad, gt)
    bad = gt.copy()
    bad[2, :3, :3] = np.diag([1.0, 1.0, -1.0])  # a reflection
    with pytest.raises(DataError, match="not orthonormal"):
        kitti_odometry_errors(gt, bad)


# ---------------------------------------------------------------- ATE and chaining


def test_ate_sim3_recovers_transform():
    rng = np.random.default_rng(4)
    gt = smooth_trajectory(200, rng)
    s, R, t = 2.5, rot_y(0.7) @ rot_x(-0.2), np.array([10.0, -2.0, 5.0])
    pred = gt.copy()
    pred[:, :3, :3] = R @ gt[:, :3, :3]
    pred[:, :3, 3] = s * gt[:, :3, 3] @ R.T + t
    res = ate(gt, pred, "sim3")
    assert res["rmse"] == pytest.approx(0.0, abs=1e-8)
    assert res["scale"] == pytest.approx(1 / s, rel=1e-10)
    assert res["align"] == "sim3"
    assert ate(gt, pred, "se3")["rmse"] > 1.0
    assert ate(gt, pred, "none")["rmse"] > 1.0


def test_ate_none_constant_offset():
    gt = straight_line(30)
    pred = gt.copy()
    pred[:, :3, 3] += [1.0, 2.0, 2.0]
    res = ate(gt, pred)
    assert res["rmse"] == pytest.approx(3.0) and res["scale"] == 1.0 and res["align"] == "none"
    assert ate(gt, pred, "se3")["rmse"] == pytest.approx(0.0, abs=1e-9)


def test_chain_relative_poses():
    rng = np.random.default_rng(5)
    gt = smooth_trajectory(50, rng)
    gt = np.linalg.inv(gt[0]) @ gt
    rel = np.stack([np.linalg.inv(gt[k - 1]) @ gt[k] for k in range(1, 50)])  # T_k->k-1
    chained = chain_relative_poses(rel)
    assert chained.shape == (50, 4, 4)
    np.testing.assert_allclose(chained[0], np.eye(4))
    np.testing.assert_allclose(chained, gt, atol=1e-9)


# ---------------------------------------------------------------- pose files and CLI


def test_pose_file_round_trip(tmp_path):
    rng = np.random.default_rng(6)
    poses = smooth_trajectory(120, rng)
    write_poses(tmp_path / "p.txt", poses)
    back = read_poses(tmp_path / "p.txt")
    assert back.shape == poses.shape
    np.testing.assert_allclose(back, poses, rtol=1e-9, atol=1e-12)  # %.9e: 10 significant digits
    write_poses(tmp_path / "q.txt", back)
    assert (tmp_path / "q.txt").read_text() == (tmp_path / "p.txt").read_text()


@pytest.fixture
def pose_files(tmp_path):
    rng = np.random.default_rng(7)
    gt = smooth_trajectory(400, rng)
    pred = gt.copy()
    pred[:, :3, 3] *= 1.02
    write_poses(tmp_path / "gt.txt", gt)
    write_poses(tmp_path / "09.txt", pred)
    return tmp_path, gt, pred


def test_cli_eval_vo(pose_files, capsys):
    d, gt, pred = pose_files
    rc = main(["eval-vo", "--pred", str(d / "09.txt"), "--gt", str(d / "gt.txt"), "--json", str(d / "r.json"),
               "--out", str(d / "report")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "t_err" in out and "ATE" in out
    r = json.loads((d / "r.json").read_text())
    expected = kitti_odometry_errors(read_poses(d / "gt.txt"), read_poses(d / "09.txt"))
    assert r["t_err"] == pytest.approx(expected["t_err"], rel=1e-12)
    assert r["t_err"] == pytest.approx(2.0, rel=0.05)  # 2 % scale error
    assert r["n_segments"] == expected["n_segments"] > 0
    assert r["ate"]["rmse"] > 0 and r["align"] == "none"
    rep = d / "report"
    for f in ("vo_metrics.md", "vo_metrics.json", "09_trajectory.png", "09_errors_by_length.png"):
        assert (rep / f).stat().st_size > 0, f
    assert (rep / "09_trajectory.png").read_bytes()[:4] == b"\x89PNG"
    assert "| 09 |" in (rep / "vo_metrics.md").read_text()
    assert json.loads((rep / "vo_metrics.json").read_text())["09"]["n_segments"] == r["n_segments"]


def test_cli_eval_vo_sim3(pose_files, capsys):
    d, _, _ = pose_files
    rc = main(["eval-vo", "--pred", str(d / "09.txt"), "--gt", str(d / "gt.txt"), "--align", "sim3",
               "--json", str(d / "s.json")])
    assert rc == 0
    r = json.loads((d / "s.json").read_text())
    assert r["scale"] == pytest.approx(1 / 1.02, rel=1e-6) and r["t_err"] < 1e-3


def _mangle(path, lineno, fn):
    lines = path.read_text().splitlines()
    lines[lineno] = fn(lines[lineno])
    path.write_text("\n".join(lines) + "\n")


@pytest.mark.parametrize("kind", ["eleven", "length", "nan", "nonrigid"])
def test_cli_eval_vo_bad_files(pose_files, capsys, kind):
    d, gt, _ = pose_files
    bad = d / "bad.txt"
    if kind == "length":
        write_poses(bad, gt[:-3])
    else:
        write_poses(bad, gt)
        if kind == "eleven":
            _mangle(bad, 5, lambda ln: " ".join(ln.split()[:11]))
        elif kind == "nan":
            _mangle(bad, 5, lambda ln: " ".join(["nan"] + ln.split()[1:]))
        else:
            _mangle(bad, 5, lambda ln: " ".join(["2.0"] + ln.split()[1:]))
    rc = main(["eval-vo", "--pred", str(bad), "--gt", str(d / "gt.txt"), "--json", str(d / "x.json")])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("error:") and err.count("\n") == 1
    assert str(bad) in err
    if kind != "length":
        assert f"{bad}:6" in err  # file and 1-based line
    assert not (d / "x.json").exists()


def test_cli_eval_vo_too_short(tmp_path, capsys):
    gt = straight_line(40)
    write_poses(tmp_path / "gt.txt", gt)
    write_poses(tmp_path / "pred.txt", gt)
    rc = main(["eval-vo", "--pred", str(tmp_path / "pred.txt"), "--gt", str(tmp_path / "gt.txt")])
    assert rc == 1
    assert "no evaluation segment" in capsys.readouterr().err


def test_cli_eval_vo_needs_both_files(capsys):
    assert main(["eval-vo", "--gt", "gt.txt"]) == 2
    assert "--pred" in capsys.readouterr().err
