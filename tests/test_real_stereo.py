"""End to end on a real photographed stereo pair: the Baseline row learns metric depth.

The pair is Middlebury 2014 "Motorcycle" as scikit-image ships it (741x500, its documented
calibration, ground-truth disparity), written as a KITTI-odometry sequence with a
``calib.txt`` and a ``depth_2`` ground-truth PNG, and trained through ``featrecon train``
exactly as a user would with their own pair.
"""
from __future__ import annotations

import json

import cv2
import numpy as np
import pytest
import torch

from featrecon.cli import main
from featrecon.data.image_io import read_depth_png
from featrecon.data.kitti.odometry import KittiOdometry
from featrecon.evaluation.depth_metrics import CAPS, evaluate_depth
from stereo_pair import MOTORCYCLE_CALIB, skimage_motorcycle, write_stereo_pair_sequence
from featrecon.geometry import inverse_warp
from featrecon.models.loading import load_trained

W, H = 256, 176
STEPS = 80


def _abs_rel(ckpt, root):
    net = load_trained(ckpt).depth_net
    sample = KittiOdometry(root, ["00"], W, H)[0]
    with torch.no_grad():
        depth = net(sample["ref"][None])["depth"][0, 0].numpy()
    gt = sample["depth_gt"][0].numpy()
    pred = cv2.resize(depth, gt.shape[::-1], interpolation=cv2.INTER_LINEAR)
    m = gt > 0
    return float(np.mean(np.abs(pred[m] - gt[m]) / gt[m])), float(np.median(pred[m]) / np.median(gt[m]))


def test_the_pair_and_its_calibration_agree(tmp_path):
    """Independent check of the written calibration, through the real loader: warping the right image
    with the ground-truth depth and the K, K_stereo, T_ref_to_stereo read back from calib.txt
    reproduces the left image far better than the unwarped right image does."""
    left, right, depth, c = skimage_motorcycle()
    assert left.shape == right.shape == (500, 741, 3) and c == MOTORCYCLE_CALIB
    valid = depth > 0
    assert valid.mean() > 0.9 and 1.0 < np.median(depth[valid]) < 5.0  # an indoor scene, metres
    root = write_stereo_pair_sequence(tmp_path / "pair", left, right, c["fx"], c["cx"], c["cy"], c["baseline"],
                                      cx_right=c["cx"] + c["doffs"], depth=depth)
    s = KittiOdometry(root, ["00"], 741, 500)[0]
    assert float(s["T_ref_to_stereo"][0, 3]) == pytest.approx(-c["baseline"], rel=1e-6)
    assert float(s["K_stereo"][0, 2] - s["K"][0, 2]) == pytest.approx(c["doffs"], rel=1e-6)
    gt = s["depth_gt"][None]
    warped, inside = inverse_warp(s["live_stereo"][None], gt.clamp_min(1e-3), s["T_ref_to_stereo"][None],
                                  s["K"][None], s["K_stereo"][None])
    m = (gt > 0) & inside
    err = lambda a: float((a - s["ref"][None]).abs().mean(1, keepdim=True)[m].mean())  # noqa: E731
    assert err(warped) < 0.35 * err(s["live_stereo"][None]), (err(warped), err(s["live_stereo"][None]))
    # the same with the right camera's principal point left at the left one's: the check can fail
    bad = KittiOdometry(write_stereo_pair_sequence(tmp_path / "bad", left, right, c["fx"], c["cx"], c["cy"],
                                                   c["baseline"], depth=depth), ["00"], 741, 500)[0]
    warped_bad, _ = inverse_warp(bad["live_stereo"][None], gt.clamp_min(1e-3), bad["T_ref_to_stereo"][None],
                                 bad["K"][None], bad["K_stereo"][None])
    assert err(warped_bad) > 3 * err(warped)


@pytest.mark.slow
def test_baseline_row_learns_metric_depth_on_a_real_pair(tmp_path, capsys):
    left, right, depth, c = skimage_motorcycle()
    root = write_stereo_pair_sequence(tmp_path / "pair", left, right, c["fx"], c["cx"], c["cy"], c["baseline"],
                                      cx_right=c["cx"] + c["doffs"], depth=depth)
    out = tmp_path / "run"
    rc = main(["train", "--config", "configs/rows/baseline.yaml", "--out", str(out),
               "--set", "data.dataset=kitti_odometry", "--set", f"data.root={root}", "--set", "data.train_sequences=[00]",
               "--set", f"data.width={W}", "--set", f"data.height={H}", "--set", "data.num_workers=0",
               "--set", "train.batch_size=1", "--set", f"train.steps={STEPS}", "--set", "train.log_every=5",
               "--set", "train.val_every=0", "--set", "train.panel_every=0", "--set", "train.schedule=none"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert "collapsed" not in err
    log = [json.loads(x) for x in (out / "metrics.jsonl").read_text().splitlines()]
    assert log[-1]["step"] == STEPS
    first, last = log[0]["ir"], np.mean([r["ir"] for r in log[-4:]])
    assert last < 0.75 * first, (first, last)  # the photometric loss falls
    assert all(r["health/live_grad_frac"] > 0.5 for r in log) and log[-1]["ds"] > 0  # the depth map lives
    abs_rel, scale = _abs_rel(out / "latest.pt", root)
    print(f"real pair: ir {first:.0f} -> {last:.0f}, abs rel {abs_rel:.3f}, median ratio {scale:.2f}")
    # untrained: 588 m everywhere (abs rel ~200); trained: metric, from the known baseline alone
    assert abs_rel < 0.45 and 0.7 < scale < 1.4, (abs_rel, scale)

    # featrecon predict on the pair's image file (741x500) gives what eval-depth reports for the frame
    ckpt = str(out / "latest.pt")
    assert main(["eval-depth", "--checkpoint", ckpt, "--data-root", str(root), "--set", "data.test_sequences=[00]",
                 "--out", str(tmp_path / "eval")]) == 0
    ev = json.loads((tmp_path / "eval" / "metrics.json").read_text())
    assert ev["n_images"] == 1
    image = root / "sequences" / "00" / "image_2" / "000001.png"  # the frame with ground truth
    assert main(["predict", "--checkpoint", ckpt, str(image), "--out", str(tmp_path / "pred")]) == 0
    capsys.readouterr()
    pred = np.load(tmp_path / "pred" / "000001_depth.npy")
    gt = read_depth_png(root / "sequences" / "00" / "depth_2" / "000001.png")
    assert pred.shape == gt.shape == (500, 741)
    mine = evaluate_depth([gt.astype(np.float64)], [pred], {"cap50": CAPS["cap50"]},
                          crop=None if ev["crop"] == "none" else ev["crop"])["cap50"]["abs_rel"]
    assert mine == pytest.approx(ev["cap50"]["abs_rel"], abs=1e-3), (mine, ev["cap50"]["abs_rel"])
