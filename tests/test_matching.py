"""Stereo matching analysis: cost volume / WTA on analytic shifts, gt from depth, synthetic
stereo with and without an exposure change, PFM files, and the ``featrecon match`` command."""
import json

import cv2
import numpy as np
import pytest
import torch

from featrecon.checkpoint import save_checkpoint
from featrecon.cli import main
from featrecon.config import Config, to_dict
from featrecon.data.image_io import write_depth_png, write_rgb
from featrecon.data.kitti.files import write_calib
from featrecon.data.synthetic import SynthConfig, build_sequence, render_dataset, render_frame
from featrecon.data.disparity_files import read_disparity, read_pfm, stereo_from_calib, write_pfm
from featrecon.evaluation.matching import (cost_volume, disparity_quality, gt_disparity_from_depth,
                                           match_features, matchable_mask, occlusion_mask, upsample_to_image,
                                           wta_disparity)
from featrecon.features import FeatureContext, FeatureExtractor, build_feature
from featrecon.models import DepthNet
from featrecon.plugins import load_plugins
from featrecon_plugins.weerasekera.network import WeerasekeraDescriptor

H, W, D0 = 24, 64, 5


@pytest.fixture(scope="module")
def rgb():
    return build_feature(load_plugins(warn=False).features, "rgb", {}, FeatureContext())


def shifted_pair(seed=0, h=H, w=W, d0=D0, quantise=False):
    """(h, w, 3) random texture and a right view with right[:, x] = left[:, x + d0] (new texture at the end)."""
    rng = np.random.default_rng(seed)
    left = rng.random((h, w, 3), dtype=np.float32)
    right = np.empty_like(left)
    right[:, : w - d0] = left[:, d0:]
    right[:, w - d0:] = rng.random((h, d0, 3), dtype=np.float32)
    if quantise:
        left, right = (np.round(x * 255) / 255 for x in (left, right))
    return left, right


def test_cost_volume_matches_definition_and_shift_gives_exact_disparity(rgb):
    left, right = shifted_pair()
    L, R = (torch.from_numpy(x.transpose(2, 0, 1).copy()) for x in (left, right))
    cost = cost_volume(L, R, 16)
    assert cost.shape == (16, H, W)
    for d in (0, 3, D0, 15):  # independent per-pixel check at a few pixels
        for v, u in ((0, 20), (7, 63), (23, d)):
            assert cost[d, v, u].item() == pytest.approx(np.abs(left[v, u] - right[v, u - d]).mean(), abs=1e-6)
        assert torch.isinf(cost[d, :, :d]).all()
    assert (cost[D0, :, D0:] == 0).all()
    gt = np.full((H, W), float(D0), np.float32)
    valid = matchable_mask(gt, 16)
    assert not valid[:, :D0].any() and valid[:, D0:].all()
    q = disparity_quality(wta_disparity(cost), gt, valid)
    assert q["epe"] == 0.0 and q["within_1px"] == 100.0 and q["within_3px"] == 100.0 and q["n"] == H * (W - D0)
    res = match_features(left, right, {"rgb": rgb}, 16, gt_disp=gt)
    assert res["rgb"]["quality"]["epe"] == 0.0 and res["rgb"]["quality"]["within_1px"] == 100.0
    u, v = res["rgb"]["pixels"][0]
    assert int(np.argmin(res["rgb"]["curves"][0])) == D0 and u >= 15


def test_quality_rates_and_gt_from_depth():
    gt = np.array([[10.0, 10.0, 10.0, 10.0]])
    pred = np.array([[10, 11, 13, 20]])
    q = disparity_quality(pred, gt, np.ones_like(gt, bool))
    assert q["epe"] == pytest.approx((0 + 1 + 3 + 10) / 4)
    assert q["within_1px"] == pytest.approx(50.0) and q["within_3px"] == pytest.approx(75.0)
    depth = np.array([[2.0, 0.0, np.nan], [10.0, -1.0, 54.0]], np.float32)
    d = gt_disparity_from_depth(depth, fx=720.0, baseline=0.54)
    np.testing.assert_allclose(d, [[720 * 0.54 / 2, 0, 0], [720 * 0.54 / 10, 0, 7.2]], rtol=1e-6)


def test_occlusion_mask_flags_pixels_hidden_behind_a_closer_surface():
    gl = np.full((1, 10), 2.0)
    gr = np.full((1, 10), 2.0)
    gr[0, 4] = 6.0  # right view sees an occluder at column 4: left pixel 6 (6 - 2 = 4) is hidden
    m = occlusion_mask(gl, gr)
    assert not m[0, 6] and not m[0, :2].any() and m[0, [2, 3, 4, 5, 7, 8, 9]].all()


def test_upsample_follows_the_trainer_centre_convention():
    f = torch.arange(8, dtype=torch.float32).view(1, 1, 1, 8).expand(1, 1, 4, 8)  # value = feature column
    up = upsample_to_image(f.contiguous(), (8, 16))  # stride 2: image pixel x reads feature x * 8 / 16
    np.testing.assert_allclose(up[0, 0, 3, :15].numpy(), np.arange(15) / 2, atol=1e-5)


class Pool2(FeatureExtractor):
    """A stride-2 feature: 2x2 average of the RGB image."""

    channels, stride = 3, 2

    def forward(self, images):
        return torch.nn.functional.avg_pool2d(images, 2)


def test_stride_two_feature_is_matched_at_full_resolution():
    left, right = shifted_pair(seed=4, h=32, w=96, d0=6)
    res = match_features(left, right, {"pool": Pool2()}, 16, gt_disp=np.full((32, 96), 6.0, np.float32))
    disp = res["pool"]["disparity"]
    assert disp.shape == (32, 96)
    assert (disp[:, 8:88] == 6).mean() > 0.99  # even shift: both views sample identical feature coordinates


def _textured(img):
    gy, gx = np.gradient(img.mean(2).astype(np.float64))
    return np.hypot(gx, gy) > 0.025


def test_rgb_matching_on_clean_synthetic_stereo_is_fragile_to_exposure(rgb):
    seq = build_sequence(0, 0, frames=3, width=128, height=40, config=SynthConfig(clean=True))
    fr = render_frame(seq, 1)
    fx, b = seq.K[0, 0], seq.config.baseline
    gt = gt_disparity_from_depth(fr["depth_left"], fx, b)
    valid = matchable_mask(gt, 32) & occlusion_mask(gt, gt_disparity_from_depth(fr["depth_right"], fx, b))
    valid &= _textured(fr["left"])
    assert valid.sum() > 500
    clean = match_features(fr["left"], fr["right"], {"rgb": rgb}, 32, gt_disp=gt, valid=valid)["rgb"]["quality"]
    bright = np.clip(fr["right"] * 1.4, 0, 1)
    exposed = match_features(fr["left"], bright, {"rgb": rgb}, 32, gt_disp=gt, valid=valid)["rgb"]["quality"]
    # measured: 75.1 % (clean) and 37.8 % (right image x1.4) within 3 px, on 1485 textured pixels
    assert clean["within_3px"] > 60.0
    assert exposed["within_3px"] < clean["within_3px"] - 20.0
    assert exposed["epe"] > clean["epe"]


def test_pfm_round_trip_and_foreign_endianness(tmp_path):
    rng = np.random.default_rng(1)
    grey, colour = rng.random((5, 7), dtype=np.float32), rng.random((4, 3, 3), dtype=np.float32)
    write_pfm(tmp_path / "g.pfm", grey)
    write_pfm(tmp_path / "c.pfm", colour)
    np.testing.assert_array_equal(read_pfm(tmp_path / "g.pfm"), grey)
    np.testing.assert_array_equal(read_pfm(tmp_path / "c.pfm"), colour)
    raw = (tmp_path / "g.pfm").read_bytes()
    assert raw.startswith(b"Pf\n7 5\n-1.0\n")
    assert np.frombuffer(raw[-28:], "<f4").tolist() == grey[0].tolist()  # last stored row = top row
    big = b"Pf\n3 2\n1.0\n" + np.array([[4, 5, 6], [1, 2, 3]], ">f4").tobytes()  # big endian, bottom row first
    (tmp_path / "b.pfm").write_bytes(big)
    np.testing.assert_array_equal(read_pfm(tmp_path / "b.pfm"), [[1, 2, 3], [4, 5, 6]])
    (tmp_path / "inf.pfm").write_bytes(b"Pf\n2 1\n-1\n" + np.array([np.inf, 3.5], "<f4").tobytes())
    np.testing.assert_array_equal(read_disparity(tmp_path / "inf.pfm"), [[0.0, 3.5]])


def test_stereo_from_kitti_calibration_files(tmp_path):
    raw = tmp_path / "calib_cam_to_cam.txt"
    raw.write_text("calib_time: 09-Jan-2012 13:57:47\nS_rect_02: 1.242000e+03 3.750000e+02\n"
                   "P_rect_02: 7.215377e+02 0 6.095593e+02 4.485728e+01 0 7.215377e+02 1.728540e+02 2.163791e-01 "
                   "0 0 1 2.745884e-03\nP_rect_03: 7.215377e+02 0 6.095593e+02 -3.395242e+02 0 7.215377e+02 "
                   "1.728540e+02 2.199936e+00 0 0 1 2.729905e-03\n")
    fx, b, off = stereo_from_calib(raw)
    assert fx == pytest.approx(721.5377) and b == pytest.approx(0.5327, abs=1e-4) and off == 0.0
    assert stereo_from_calib(raw, width=621)[0] == pytest.approx(721.5377 / 2)
    K = np.array([[100.0, 0, 32], [0, 100, 12], [0, 0, 1]])
    write_calib(tmp_path / "calib.txt", {"P2": np.hstack([K, np.zeros((3, 1))]),
                                         "P3": K @ np.hstack([np.eye(3), [[-0.5], [0], [0]]])})
    assert stereo_from_calib(tmp_path / "calib.txt") == pytest.approx((100.0, 0.5, 0.0))


def test_depth_to_disparity_with_different_principal_points(tmp_path):
    """Right principal point 31 px to the right: a point's disparity u_L - u_R, projected
    with P2 and P3, is fx b / Z + (cx_L - cx_R)."""
    KL = np.array([[100.0, 0, 32], [0, 100, 12], [0, 0, 1]])
    KR = np.array([[100.0, 0, 63], [0, 100, 12], [0, 0, 1]])
    P2, P3 = np.hstack([KL, np.zeros((3, 1))]), KR @ np.hstack([np.eye(3), [[-0.5], [0], [0]]])
    write_calib(tmp_path / "calib.txt", {"P2": P2, "P3": P3})
    fx, b, off = stereo_from_calib(tmp_path / "calib.txt")
    assert off == pytest.approx(-31.0)
    X = np.array([1.2, 0.3, 8.0, 1.0])  # a point in the left camera frame
    uL = (P2 @ X)[0] / (P2 @ X)[2]
    uR = (P3 @ X)[0] / (P3 @ X)[2]
    d = gt_disparity_from_depth(np.array([[8.0]]), fx, b, off)[0, 0]
    assert d == pytest.approx(uL - uR, abs=1e-4)


def _run(capsys, *argv):
    rc = main(["match", *map(str, argv)])
    out, err = capsys.readouterr()
    return rc, out, err


def _rows(md_path):
    return [ln for ln in md_path.read_text().splitlines() if ln.startswith("| ") and not ln.startswith("| feature")]


def test_cli_pair_with_disparity_depth_and_descriptor_weights(tmp_path, capsys):
    left, right = shifted_pair(seed=2, h=32, w=96, d0=7, quantise=True)
    write_rgb(tmp_path / "L.png", left)
    write_rgb(tmp_path / "R.png", right)
    gt = np.full((32, 96), 7.0, np.float32)
    np.save(tmp_path / "gt.npy", gt)
    write_pfm(tmp_path / "gt.pfm", gt)
    torch.manual_seed(0)
    torch.save(WeerasekeraDescriptor().state_dict(), tmp_path / "desc.pt")
    descriptors = ["--features", "rgb,desc=weerasekera,fresh=weerasekera", "--weights", f"desc={tmp_path / 'desc.pt'}",
                   "--weights", "fresh=untrained:3"]
    for gt_file, feats, labels in (("gt.npy", descriptors, ["rgb", "desc (weerasekera)", "fresh (weerasekera)"]),
                                   ("gt.pfm", ["--features", "rgb"], ["rgb"])):
        out = tmp_path / f"out_{gt_file}"
        rc, text, err = _run(capsys, "--left", tmp_path / "L.png", "--right", tmp_path / "R.png", "--disparity",
                             tmp_path / gt_file, *feats, "--max-disp", 24, "--pixels", "40,10;90,30", "--out", out)
        assert rc == 0, err
        rows = _rows(out / "matching.md")
        assert [r.split("|")[1].strip() for r in rows] == labels
        assert all(len(r.strip("|").split("|")) == 4 for r in rows)
        assert "EPE [px] | within 1 px [%] | within 3 px [%]" in (out / "matching.md").read_text()
        res = json.loads((out / "matching.json").read_text())
        assert res["features"]["rgb"]["epe"] == 0.0 and res["features"]["rgb"]["within_1px"] == 100.0
        assert res["pixels"] == [[40, 10], [90, 30]] and res["gt_at_pixels"] == [7.0, 7.0]
        assert int(np.argmin(res["curves"]["rgb"][0])) == 7
        for png in ("cost_curves.png", "disparity_maps.png"):
            assert cv2.imread(str(out / png)) is not None
        assert "| rgb |" in text
    # depth + calib: d = fx b / Z with fx = 140, b = 0.5, Z = 10 m -> 7 px
    K = np.array([[140.0, 0, 48], [0, 140, 16], [0, 0, 1]])
    write_calib(tmp_path / "calib.txt", {"P2": np.hstack([K, np.zeros((3, 1))]),
                                         "P3": K @ np.hstack([np.eye(3), [[-0.5], [0], [0]]])})
    write_depth_png(tmp_path / "depth.png", np.full((32, 96), 10.0))
    rc, _, err = _run(capsys, "--left", tmp_path / "L.png", "--right", tmp_path / "R.png", "--depth",
                      tmp_path / "depth.png", "--calib", tmp_path / "calib.txt", "--features", "rgb",
                      "--max-disp", 16, "--out", tmp_path / "out_depth")
    assert rc == 0, err
    res = json.loads((tmp_path / "out_depth" / "matching.json").read_text())
    assert res["gt_at_pixels"] == pytest.approx([7.0] * len(res["pixels"]))
    assert res["features"]["rgb"]["within_1px"] == 100.0


@pytest.mark.slow
def test_cli_dataset_mode_and_depth_decoder_checkpoint(tmp_path, capsys):
    root = render_dataset(tmp_path / "ds", sequences=2, frames=3, width=96, height=32, config=SynthConfig(clean=True),
                          workers=1)
    cfg = Config()
    cfg.model.encoder, cfg.model.decoder = "resnet18", "learnable"
    torch.manual_seed(0)
    save_checkpoint(tmp_path / "dv.pt", {"kind": "depth_vo", "step": 0, "config": to_dict(cfg),
                                         "models": {"depth_net": DepthNet("resnet18", "learnable").state_dict()}})
    rc, text, err = _run(capsys, "--data-root", root, "--frames", 2, "--features", "rgb,depth_decoder",
                         "--weights", f"depth_decoder={tmp_path / 'dv.pt'}", "--max-disp", 16, "--out", tmp_path / "o")
    assert rc == 0, err
    res = json.loads((tmp_path / "o" / "matching.json").read_text())
    assert res["mode"] == "dataset" and [p["pair"] for p in res["per_pair"]] == ["01/000000", "01/000002"]
    mean = np.mean([p["quality"]["rgb"]["within_3px"] for p in res["per_pair"]])
    assert res["features"]["rgb"]["within_3px"] == pytest.approx(mean)
    assert len(_rows(tmp_path / "o" / "matching.md")) == 2


def test_cli_errors_are_one_line_and_name_the_input(tmp_path, capsys):
    left, right = shifted_pair(h=16, w=40)
    write_rgb(tmp_path / "L.png", left)
    write_rgb(tmp_path / "R.png", right)
    write_rgb(tmp_path / "small.png", left[:, :30])
    np.save(tmp_path / "bad.npy", np.zeros((16, 41), np.float32))
    (tmp_path / "bad.pfm").write_bytes(b"Pf\n40 16\n-1\n" + b"\0" * 10)
    base = ["--left", tmp_path / "L.png", "--right", tmp_path / "R.png", "--out", tmp_path / "o"]
    cases = [
        (["--left", tmp_path / "nope.png", "--right", tmp_path / "R.png", "--features", "rgb", "--out", tmp_path],
         "nope.png"),
        (["--left", tmp_path / "L.png", "--right", tmp_path / "small.png", "--features", "rgb", "--out", tmp_path],
         "small.png"),
        (base + ["--disparity", tmp_path / "bad.npy", "--features", "rgb"], "bad.npy"),
        (base + ["--disparity", tmp_path / "bad.pfm", "--features", "rgb"], "bad.pfm"),
        (base + ["--features", "rgb,sift"], "known: "),
        (base + ["--features", "weerasekera"], "--weights weerasekera=PATH"),
        (base + ["--features", "w=weerasekera", "--weights", f"w={tmp_path / 'missing.pt'}"], "missing.pt"),
        (base + ["--features", "rgb", "--weights", "x=a.pt"], "--weights x=a.pt"),
        (base + ["--features", "rgb", "--pixels", "1,2,3"], "--pixels"),
        (["--data-root", tmp_path / "none", "--features", "rgb", "--out", tmp_path / "o"], "none"),
    ]
    for argv, needle in cases:
        rc, _, err = _run(capsys, *argv)
        assert rc == 2, (argv, err)
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1 and lines[0].startswith("error: ") and needle in lines[0], (needle, err)
