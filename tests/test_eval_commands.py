"""``featrecon eval-depth`` / ``eval-vo --checkpoint`` end to end on a tiny rendered sequence.

One sequence (30 frames, 160x48, ~5 m per frame so that 100 m KITTI segments exist)
is rendered once; a resnet18 Temporal model (128x40 input, so predictions must be
resized to the 160x48 ground truth) is trained for 2 steps. Independent checks recompute
the metrics from the saved predictions and the on-disk ground truth with torch/cv2/numpy,
and the trajectory from direct VO-net calls.
"""
import json
import math

import cv2
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from featrecon.cli import main
from featrecon.config import Config
from featrecon.data.kitti.files import read_poses
from featrecon.data.synthetic import render_dataset
from tiny_checkpoint import tiny_temporal_checkpoint

FRAMES = 30
PAPER_COLUMNS = ["AbsRel", "SqRel", "RMSE", "RMSElog", "d<1.25", "d<1.25^2", "d<1.25^3"]
METRICS = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    return tiny_temporal_checkpoint(tmp_path_factory.mktemp("evalcmd"), FRAMES, grid_frames=3)


def _gt_depth(root, frame):
    """depth_2 PNG read with cv2 alone: uint16 metres * 256, 0 = invalid."""
    d = cv2.imread(str(root / "sequences" / "00" / "depth_2" / f"{frame:06d}.png"), cv2.IMREAD_UNCHANGED)
    return d.astype(np.float64) / 256.0


def _to_gt_size(depth, hw):
    """Bilinear (half-pixel centres) resize of inverse depth with torch, inverted back."""
    inv = torch.from_numpy(1.0 / depth.astype(np.float64))[None, None]
    return 1.0 / F.interpolate(inv, size=hw, mode="bilinear", align_corners=False)[0, 0].numpy()


def _garg(h, w):
    m = np.zeros((h, w), bool)
    m[int(0.40810811 * h):int(0.99189189 * h), int(0.03594771 * w):int(0.96405229 * w)] = True
    return m


def _one_line_error(err, name):
    lines = [ln for ln in err.strip().splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and str(name) in lines[0], err
    return lines[0]


@pytest.mark.slow
def test_eval_depth_cli(setup, capsys):
    root, out = setup["root"], setup["base"] / "depth"
    rc = main(["eval-depth", "--checkpoint", str(setup["ckpt"]), "--out", str(out), "--save-predictions"])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    res = json.loads((out / "metrics.json").read_text())
    n = FRAMES - 1  # one sample per pair (t, t+1): frames 1..29 are evaluated
    assert res["n_images"] == n and res["crop"] == "garg" and res["median_scaling"] is False
    for cap in ("cap50", "cap80"):
        assert all(math.isfinite(res[cap][m]) for m in METRICS) and res[cap]["n_images"] == n

    md = (out / "metrics.md").read_text()
    header = next(ln for ln in md.splitlines() if ln.startswith("| row"))
    assert [c.strip() for c in header.strip("|").split("|")][1:8] == PAPER_COLUMNS
    rows = [ln.split("|")[1].strip() for ln in md.splitlines() if ln.startswith("| cap")]
    assert rows == ["cap50", "cap80"]
    assert header in captured.out and str(out / "metrics.json") in captured.out
    grid = cv2.imread(str(out / "depth_grid.png"), cv2.IMREAD_COLOR)
    assert grid is not None and grid.ndim == 3 and min(grid.shape[:2]) > 50

    # independent recomputation from the saved network-resolution predictions
    pred = np.load(out / "predictions.npz")
    assert pred["depth"].shape == (n, 40, 128) and list(pred["frame"]) == list(range(1, FRAMES))
    lo, hi = 1e-3, 80.0
    abs_rels, a1s = [], []
    for i, f in enumerate(pred["frame"]):
        gt = _gt_depth(root, int(f))
        p = _to_gt_size(pred["depth"][i], gt.shape)
        m = _garg(*gt.shape) & (gt > lo) & (gt < hi)
        g, q = gt[m], np.clip(p[m], lo, hi)
        abs_rels.append(np.mean(np.abs(g - q) / g))
        a1s.append(np.mean(np.maximum(g / q, q / g) < 1.25))
    assert res["cap80"]["abs_rel"] == pytest.approx(np.mean(abs_rels), rel=1e-6)
    assert res["cap80"]["a1"] == pytest.approx(np.mean(a1s), abs=1e-9)
    csv = [ln.split(",") for ln in (out / "per_image.csv").read_text().splitlines()]
    row = next(r for r in csv[1:] if r[2] == "15" and r[3] == "cap80")  # one image: frame 15
    assert float(row[4]) == pytest.approx(abs_rels[14], rel=1e-7)  # float32 evaluation vs float64 here

    # the saved prediction of frame 1 is the depth net's output on that frame
    from featrecon.data.kitti.odometry import KittiOdometry
    from featrecon.models.loading import load_trained

    depth_net = load_trained(setup["ckpt"]).depth_net
    sample = KittiOdometry(root, ["00"], 128, 40)[0]
    with torch.no_grad():
        d0 = depth_net(sample["ref"][None])["depth"][0, 0].numpy()
    np.testing.assert_allclose(pred["depth"][0], d0, rtol=1e-4)


@pytest.mark.slow
def test_eval_depth_median_scaling_no_crop(setup):
    from featrecon.evaluation.depth_eval import evaluate_depth_checkpoint

    out = setup["base"] / "depth_ms"
    res = evaluate_depth_checkpoint(setup["ckpt"], out_dir=out, median_scaling=True, crop="none",
                                    save_predictions=True, progress=False)
    pred = np.load(out / "predictions.npz")
    ratios = []
    for i, f in enumerate(pred["frame"]):
        gt = _gt_depth(setup["root"], int(f))
        p = _to_gt_size(pred["depth"][i], gt.shape)
        m = (gt > 1.0) & (gt < 50.0)  # first cap (cap50), whole image
        ratios.append(np.median(gt[m]) / np.median(p[m]))
    assert res["crop"] == "none" and res["median_scaling"] is True
    assert res["scale_ratio"]["cap"] == "cap50"
    assert res["scale_ratio"]["median"] == pytest.approx(np.median(ratios), rel=1e-4)
    assert res["scale_ratio"]["std"] == pytest.approx(np.std(ratios), rel=1e-3, abs=1e-6)
    assert "scale ratio" in (out / "metrics.md").read_text()


def test_eval_vo_cli(setup, capsys):
    from featrecon.evaluation.odometry import kitti_odometry_errors_loop, trajectory_distances
    from featrecon.models.loading import load_trained

    root, out = setup["root"], setup["base"] / "vo"
    rc = main(["eval-vo", "--checkpoint", str(setup["ckpt"]), "--out", str(out)])
    captured = capsys.readouterr()
    assert rc == 0, captured.err
    poses = read_poses(out / "00.txt")
    assert len(poses) == len(list((root / "sequences" / "00" / "image_2").glob("*.png"))) == FRAMES
    np.testing.assert_allclose(poses[0], np.eye(4), atol=1e-12)

    # direct VO-net calls on pairs (0,1), (1,2): T_1->0 and T_1->0 @ T_2->1 (P0 = P2 here, C = I)
    from featrecon.data.kitti.odometry import KittiOdometry

    vo_net = load_trained(setup["ckpt"]).vo_net
    ds = KittiOdometry(root, ["00"], 128, 40, depth_gt=False)
    with torch.no_grad():
        T = [vo_net(ds[i]["live_temporal"][None], ds[i]["ref"][None])["T"][0].double().numpy() for i in (0, 1)]
    np.testing.assert_allclose(poses[1], T[0], atol=1e-5)
    np.testing.assert_allclose(poses[2], T[0] @ T[1], atol=1e-5)

    gt = read_poses(root / "poses" / "00.txt")
    dist = trajectory_distances(gt)
    expect_segments = sum(1 for f in range(0, FRAMES, 10) if dist[-1] > dist[f] + 100)
    assert expect_segments >= 1
    rep = json.loads((out / "vo_metrics.json").read_text())["00"]
    assert rep["n_segments"] == expect_segments and rep["n_frames"] == FRAMES
    oracle = kitti_odometry_errors_loop(gt, poses)
    assert rep["t_err"] == pytest.approx(oracle["t_err"], rel=1e-6)
    assert rep["r_err"] == pytest.approx(oracle["r_err"], rel=1e-6, abs=1e-9)
    assert rep["ate"]["rmse"] == pytest.approx(np.sqrt(np.mean(np.sum((gt[:, :3, 3] - poses[:, :3, 3]) ** 2, 1))))
    pngs = ["00_trajectory.png"]
    if sum(1 for v in rep["per_length"].values() if v["n"]) >= 2:  # one length is a table row, not a plot
        pngs.append("00_errors_by_length.png")
    else:
        assert not (out / "00_errors_by_length.png").exists()
    for png in pngs:
        img = cv2.imread(str(out / png), cv2.IMREAD_COLOR)
        assert img is not None and img.size > 0
    line = next(ln for ln in captured.out.splitlines() if ln.startswith("00:"))
    for word in ("t_err", "r_err", "ATE", f"segments {expect_segments}"):
        assert word in line
    assert "vo_metrics.md" in captured.out


def test_eval_vo_short_segments_library(setup):
    from featrecon.evaluation.odometry import kitti_odometry_errors_loop
    from featrecon.evaluation.vo_eval import evaluate_vo_checkpoint

    out = setup["base"] / "vo_short"
    res = evaluate_vo_checkpoint(setup["ckpt"], sequences=["00"], out_dir=out, lengths=(10, 20), step=2,
                                 progress=False)
    r = res["sequences"]["00"]
    oracle = kitti_odometry_errors_loop(read_poses(setup["root"] / "poses" / "00.txt"), read_poses(out / "00.txt"),
                                        lengths=(10, 20), step=2)
    assert r["n_segments"] == oracle["n_segments"] > 10
    assert r["t_err"] == pytest.approx(oracle["t_err"], rel=1e-6)
    assert set(json.loads((out / "vo_metrics.json").read_text())["00"]["per_length"]) == {"10", "20"}


@pytest.fixture(scope="module")
def bad_checkpoints(setup):
    from featrecon.checkpoint import save_checkpoint

    d = setup["base"] / "bad"
    d.mkdir()
    data = setup["ckpt"].read_bytes()
    (d / "truncated.pt").write_bytes(data[: len(data) // 2])
    save_checkpoint(d / "descriptor.pt", {"kind": "descriptor", "step": 0, "config": {}, "models": {}})
    ck = torch.load(setup["ckpt"], weights_only=True)
    ck["config"]["loss"]["temporal"] = False
    del ck["models"]["vo_net"]
    ck = {k: v for k, v in ck.items() if k not in ("format", "version", "featrecon_version")}
    save_checkpoint(d / "stereo_only.pt", ck)
    return d


@pytest.mark.parametrize("command", ["eval-depth", "eval-vo"])
@pytest.mark.parametrize("which", ["missing.pt", "truncated.pt", "descriptor.pt"])
def test_bad_checkpoint(bad_checkpoints, capsys, command, which):
    path = bad_checkpoints / which
    rc = main([command, "--checkpoint", str(path), "--out", str(bad_checkpoints / "out")])
    assert rc == 2
    _one_line_error(capsys.readouterr().err, path)


def test_eval_vo_stereo_only_checkpoint(bad_checkpoints, capsys):
    path = bad_checkpoints / "stereo_only.pt"
    assert main(["eval-vo", "--checkpoint", str(path), "--out", str(bad_checkpoints / "out")]) == 2
    assert "temporal" in _one_line_error(capsys.readouterr().err, path)


def test_eval_vo_modes_and_overrides(setup, capsys):
    ck = str(setup["ckpt"])
    assert main(["eval-vo", "--checkpoint", ck, "--pred", "a.txt", "--gt", "b.txt"]) == 2
    assert "not both" in _one_line_error(capsys.readouterr().err, "--checkpoint")
    assert main(["eval-vo"]) == 2
    assert "--checkpoint" in _one_line_error(capsys.readouterr().err, "--pred")
    assert main(["eval-depth", "--checkpoint", ck, "--set", "model.encoder=resnet50"]) == 2
    _one_line_error(capsys.readouterr().err, ck)


def test_default_crop():
    from featrecon.evaluation.depth_eval import default_crop

    cfg = Config()
    for name, want in (("synthetic", "none"), ("kitti_raw", "garg"), ("kitti_odometry", "garg")):
        cfg.data.dataset = name
        assert default_crop(cfg) == want
    cfg.data.dataset = "synthetic"
    assert default_crop(cfg, {"eval.crop"}) == "garg"  # an explicit --set eval.crop wins


def _write_raw_date(root, date, drive, frames, size, rng):
    """A KITTI raw date folder with simple calibration (R_rect = I, P_rect = K [I | t], velo x fwd,
    y left, z up) and, per frame, an image_02 PNG plus Velodyne points placed on known pixels.
    Returns {frame: [(u, v, z), ...]} (the ground truth, independent of the loader)."""
    W, H = size
    fx, cx, cy = 0.58 * W, W / 2.0, H / 2.0
    d = root / date
    d.mkdir(parents=True)
    K = f"{fx} 0 {cx}"
    p2, p3 = f"{K} 0 0 {fx} {cy} 0 0 0 1 0", f"{K} {-0.54 * fx} 0 {fx} {cy} 0 0 0 1 0"
    (d / "calib_cam_to_cam.txt").write_text(
        f"S_rect_02: {W} {H}\nS_rect_03: {W} {H}\nR_rect_00: 1 0 0 0 1 0 0 0 1\n"
        f"P_rect_02: {p2}\nP_rect_03: {p3}\n")
    (d / "calib_velo_to_cam.txt").write_text("R: 0 -1 0 0 0 -1 1 0 0\nT: 0 0 0\n")
    truth = {}
    for f in frames:
        sub = d / f"{drive}_sync"
        img = (rng.uniform(0, 255, (H // 8, W // 8, 3))).astype(np.float32)
        (sub / "image_02" / "data").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(sub / "image_02" / "data" / f"{f:010d}.png"),
                    cv2.resize(img, (W, H), interpolation=cv2.INTER_LINEAR).astype(np.uint8))
        us = rng.choice(np.arange(60, W - 60), 40, replace=False)
        vs = rng.integers(int(0.45 * H), int(0.95 * H), 40)
        zs = rng.uniform(3.0, 60.0, 40)
        pix = [(int(u), int(v), float(z)) for u, v, z in zip(us, vs, zs)] + [(W // 2, 10, 20.0)]  # last: above crop
        cam = np.array([[(u - cx) / fx * z, (v - cy) / fx * z, z] for u, v, z in pix])
        velo = np.c_[cam[:, 2], -cam[:, 0], -cam[:, 1], np.full(len(cam), 0.5)].astype(np.float32)
        (sub / "velodyne_points" / "data").mkdir(parents=True, exist_ok=True)
        velo.tofile(sub / "velodyne_points" / "data" / f"{f:010d}.bin")
        truth[f] = [(u, v, float(np.float32(z))) for u, v, z in pix]
    return truth


@pytest.mark.slow
def test_eval_depth_kitti_raw_garg_crop_mixed_sizes(setup, capsys, tmp_path):
    """Eigen-split evaluation on a KITTI-raw layout with two gt sizes in one batch."""
    rng = np.random.default_rng(5)
    root = tmp_path / "raw"
    truth = {("2011_09_26_drive_0002", f): t for f, t in
             _write_raw_date(root, "2011_09_26", "2011_09_26_drive_0002", (69, 70), (1242, 375), rng).items()}
    truth.update({("2011_10_03_drive_0047", f): t for f, t in
                  _write_raw_date(root, "2011_10_03", "2011_10_03_drive_0047", (5,), (1241, 376), rng).items()})
    split = tmp_path / "eigen_test_files.txt"
    split.write_text("".join(f"{d[:10]}/{d}_sync {f:010d} l\n" for d, f in truth))
    sizes = {"2011_09_26": (375, 1242), "2011_10_03": (376, 1241)}
    results = {}
    for crop in ("garg", "none"):
        out = tmp_path / f"out_{crop}"
        args = ["eval-depth", "--checkpoint", str(setup["ckpt"]), "--dataset", "kitti_raw", "--data-root", str(root),
                "--split-file", str(split), "--out", str(out), "--batch-size", "4", "--save-predictions"]
        rc = main(args + ([] if crop == "garg" else ["--crop", "none"]))
        assert rc == 0, capsys.readouterr().err
        results[crop] = (json.loads((out / "metrics.json").read_text()), np.load(out / "predictions.npz"))
    res, pred = results["garg"]
    assert res["crop"] == "garg" and res["dataset"] == "kitti_raw" and res["n_images"] == 3
    for crop, (res, pred) in results.items():
        per = []
        for i, key in enumerate(truth):
            h, w = sizes[key[0][:10]]
            p = _to_gt_size(pred["depth"][i], (h, w))
            keep = [(u, v, z) for u, v, z in truth[key] if crop == "none" or _garg(h, w)[v, u]]
            g = np.array([z for _, _, z in keep])
            q = np.clip(np.array([p[v, u] for u, v, _ in keep]), 1e-3, 80.0)
            per.append(np.mean(np.abs(g - q) / g))
            assert (len(keep) == 41) == (crop == "none")  # the point above the crop only counts without it
        assert res["cap80"]["abs_rel"] == pytest.approx(np.mean(per), rel=1e-6)


def test_trajectory_from_relative_matches_gt_with_camera_offset(setup, tmp_path):
    """The loader's pose_gt (camera 2, T_k->k-1) turned back into camera-0 poses gives poses/00.txt,
    also with a KITTI-like calib.txt where camera 2 sits 6 cm from camera 0 (C != I)."""
    import shutil

    from featrecon.data.kitti.files import read_calib, write_calib
    from featrecon.data.kitti.odometry import KittiOdometry
    from featrecon.evaluation.vo_eval import camera_offset, trajectory_from_relative

    root = tmp_path / "odo"
    shutil.copytree(setup["root"], root)
    calib = root / "sequences" / "00" / "calib.txt"
    c = read_calib(calib)
    fx = c["P2"][0]
    c["P2"] = c["P2"].copy()
    c["P2"][3] = 0.06 * fx  # P2 = K [I | (0.06, 0, 0)]: camera-2 centre 6 cm left of camera 0
    c["P3"] = c["P3"].copy()
    c["P3"][3] = (0.06 - 0.54) * fx
    write_calib(calib, c)
    C = camera_offset(root, "00")
    np.testing.assert_allclose(C[:3, 3], [0.06, 0, 0], atol=1e-9)
    ds = KittiOdometry(root, ["00"], 128, 40, depth_gt=False)
    rel = np.stack([ds[i]["pose_gt"].double().numpy() for i in ds.sequence_indices("00")])
    gt = read_poses(root / "poses" / "00.txt")
    traj = trajectory_from_relative(rel, C)
    np.testing.assert_allclose(traj, np.linalg.inv(gt[0]) @ gt, atol=1e-5)
    wrong = trajectory_from_relative(rel)  # without the conjugation the positions drift off
    assert np.abs(wrong[:, :3, 3] - gt[:, :3, 3]).max() > 10 * np.abs(traj[:, :3, 3] - gt[:, :3, 3]).max()


@pytest.mark.slow
def test_synthetic_registry_defaults(setup, capsys):
    """--dataset synthetic renders into data.cache_dir: no crop by default, the held-out sequence for VO,
    segment lengths that fit its short trajectory; exit 1 when explicit lengths leave no segment."""
    base = setup["base"] / "syn"
    sets = [f"data.cache_dir={base / 'cache'}", "data.synthetic.sequences=2", "data.synthetic.frames=6",
            "data.synthetic.test_sequences=1"]
    over = [a for s in sets for a in ("--set", s)]
    ck = str(setup["ckpt"])
    assert main(["eval-depth", "--checkpoint", ck, "--dataset", "synthetic", "--out", str(base / "d"), *over]) == 0
    res = json.loads((base / "d" / "metrics.json").read_text())
    assert res["dataset"] == "synthetic" and res["crop"] == "none" and res["n_images"] == 5
    capsys.readouterr()
    assert main(["eval-vo", "--checkpoint", ck, "--dataset", "synthetic", "--out", str(base / "v"), *over]) == 0
    cap = capsys.readouterr()
    assert "segments 0" not in cap.out
    assert "chosen to fit the shortest test sequence" in (base / "v" / "vo_metrics.md").read_text()
    assert len(read_poses(base / "v" / "01.txt")) == 6 and not (base / "v" / "00.txt").exists()
    assert main(["eval-vo", "--checkpoint", ck, "--dataset", "synthetic", "--out", str(base / "v100"), *over,
                 "--set", "eval.vo_lengths=[100]"]) == 1
    cap = capsys.readouterr()
    assert "01: no evaluation segment" in cap.err and "segments 0" in cap.out


@pytest.mark.slow
def test_vo_lengths_fit_short_sequences(setup, tmp_path):
    """A sequence shorter than KITTI's shortest segment gets lengths that fit, said in the report;
    eval.vo_lengths is a config key; the report is headed by the dataset, not KITTI."""
    from featrecon.evaluation.odometry import KITTI_LENGTHS
    from featrecon.evaluation.vo_eval import fitting_lengths, path_length

    assert fitting_lengths(150.0) == KITTI_LENGTHS
    assert fitting_lengths(59.0) == (5.0, 10.0, 15.0, 20.0, 25.0)  # a round step <= 59 / 6
    assert fitting_lengths(130.0 / 2) == (10.0, 20.0, 30.0, 40.0, 50.0)
    assert max(fitting_lengths(7.0)) <= 7.0 * 5 / 6 + 1e-9
    short = tmp_path / "short"
    short_root = render_dataset(short, sequences=1, frames=12, width=160, height=48, seed=4)
    gt = read_poses(short_root / "poses" / "00.txt")
    assert path_length(gt) < 100
    out = tmp_path / "vo"
    rc = main(["eval-vo", "--checkpoint", str(setup["ckpt"]), "--data-root", str(short_root), "--out", str(out)])
    assert rc == 0
    rep = json.loads((out / "vo_metrics.json").read_text())["00"]
    assert rep["n_segments"] > 0 and rep["t_err"] is not None
    assert [float(x) for x in rep["per_length"]] == list(fitting_lengths(path_length(gt)))
    md = (out / "vo_metrics.md").read_text()
    assert md.startswith("### Odometry: kitti_odometry") and "chosen to fit the shortest test sequence" in md
    out2 = tmp_path / "vo2"
    assert main(["eval-vo", "--checkpoint", str(setup["ckpt"]), "--data-root", str(short_root), "--out", str(out2),
                 "--set", "eval.vo_lengths=[4, 8]", "--set", "eval.vo_step=2"]) == 0
    assert set(json.loads((out2 / "vo_metrics.json").read_text())["00"]["per_length"]) == {"4", "8"}


@pytest.mark.slow
def test_results_are_written_before_pictures(setup, tmp_path, monkeypatch, capsys):
    """A picture that cannot be drawn costs nothing else: metrics.json is written, one line names it."""
    import featrecon.evaluation.plots as plots
    from featrecon.errors import FeatreconError

    def broken(*a, **k):
        raise FeatreconError("plotting needs matplotlib (a dependency of featrecon): pip install matplotlib")

    monkeypatch.setattr(plots, "plot_depth_grid", broken)
    monkeypatch.setattr(plots, "plot_trajectories", broken)
    assert main(["eval-depth", "--checkpoint", str(setup["ckpt"]), "--out", str(tmp_path / "d")]) == 0
    assert json.loads((tmp_path / "d" / "metrics.json").read_text())["cap50"]["abs_rel"] > 0
    assert not (tmp_path / "d" / "depth_grid.png").exists()
    assert main(["eval-vo", "--checkpoint", str(setup["ckpt"]), "--out", str(tmp_path / "v")]) == 0
    assert (tmp_path / "v" / "vo_metrics.json").is_file()
    err = capsys.readouterr().err
    assert "picture skipped (results written): depth_grid.png" in err and "00_trajectory.png" in err


def test_eval_set_reads_text_as_train_set_does(setup):
    """One --set grammar: ``data.test_sequences=[00]`` is sequence "00" for eval-depth as for train, not
    the number 0 ("sequence(s) 0 not found")."""
    from featrecon.config import load_config
    from featrecon.evaluation.depth_eval import load_for_eval

    text = "data.test_sequences=[00]"
    cfg, *_ = load_for_eval(setup["ckpt"], overrides=[text, "eval.grid_frames=2"])
    assert cfg.data.test_sequences == ["00"] == load_config(None, [text]).data.test_sequences
    assert cfg.eval.grid_frames == 2
    rc = main(["eval-depth", "--checkpoint", str(setup["ckpt"]), "--out", str(setup["base"] / "seq_set"),
               "--set", text])
    assert rc == 0
