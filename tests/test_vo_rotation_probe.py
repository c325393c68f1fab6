"""docs/probes/vo_rotation.py, the script behind docs/results.md's "What the VO learns"."""
from __future__ import annotations

import importlib.util
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from featrecon.models import VONet

_PATH = Path(__file__).resolve().parents[1] / "docs" / "probes" / "vo_rotation.py"
_spec = importlib.util.spec_from_file_location("vo_rotation_probe", _PATH)
probe = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(probe)


def _poses(yaws_deg, step_m=1.0):
    """Camera poses T_world<-cam of a drive that turns by yaws_deg[k] (about y) and moves step_m along z."""
    T = [np.eye(4)]
    for y in yaws_deg:
        a = math.radians(y)
        rel = np.eye(4)
        rel[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
        rel[2, 3] = step_m
        T.append(T[-1] @ rel)
    return np.stack(T)


def test_frame_yaw_recovers_the_turns_and_reads_kitti_files(tmp_path):
    yaws = np.array([0.0, 0.5, -1.2, 2.0, 0.0])
    T = _poses(yaws)
    assert np.allclose(probe.frame_yaw(T), yaws, atol=1e-9)
    np.savetxt(tmp_path / "00.txt", T[:, :3, :].reshape(len(T), 12))
    assert np.allclose(probe.frame_yaw(probe.read_poses(tmp_path / "00.txt")), yaws, atol=1e-6)


def test_yaw_fit_slope_tells_a_follower_from_a_constant():
    gt = np.array([0.0, 0.5, -1.2, 2.0, 0.1])
    fit = probe.yaw_fit(gt, 0.5 * gt + 0.2)
    assert fit["slope"] == pytest.approx(0.5)
    assert fit["gt_total"] == pytest.approx(1.4) and fit["est_total"] == pytest.approx(0.5 * 1.4 + 5 * 0.2)
    noisy_constant = 0.2 + 1e-3 * np.array([1.0, -1.0, 1.0, -1.0, 0.0])
    assert abs(probe.yaw_fit(gt, noisy_constant)["slope"]) < 1e-3


def test_alive_shares_against_forced_units():
    net = VONet()
    pairs = [{"live_temporal": torch.rand(3, 48, 96), "ref": torch.rand(3, 48, 96)} for _ in range(5)]
    with torch.no_grad():
        net.fc1.bias[:128] = -1e6  # a quarter of fc1 off on every input
        net.fc1.bias[128:] = 1e6
    shares = probe.alive_shares(net, pairs)
    assert shares["fc1"] == 0.75 and net.training  # eval inside, training mode restored
    assert 0.0 < shares["conv6"] <= 1.0 and 0.0 <= shares["fc2"] <= 1.0
