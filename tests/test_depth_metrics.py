"""Depth metrics (Eigen protocol): hand-computed values, crop, caps, scaling, averaging."""
import math
import sys

import numpy as np
import pytest

from featrecon.errors import DataError, FeatreconError
from featrecon.evaluation.depth_metrics import (
    CAPS, DEPTH_METRICS, depth_errors, evaluate_depth, garg_crop_mask, metrics_markdown,
    resize_prediction,
)


def test_depth_errors_by_hand():
    m = depth_errors(np.array([2.0, 4.0]), np.array([1.0, 4.0]))
    # |2-1|/2 = 0.5 and 0 -> 0.25; (2-1)^2/2 = 0.5 and 0 -> 0.25; sqrt((1 + 0) / 2)
    assert m["abs_rel"] == pytest.approx(0.25)
    assert m["sq_rel"] == pytest.approx(0.25)
    assert m["rmse"] == pytest.approx(math.sqrt(0.5))
    assert m["rmse_log"] == pytest.approx(math.log(2.0) / math.sqrt(2.0))
    # ratios 2 and 1: only the exact pixel is under any threshold (1.25^3 = 1.953 < 2)
    assert (m["a1"], m["a2"], m["a3"]) == (0.5, 0.5, 0.5)
    assert tuple(m) == DEPTH_METRICS


def test_depth_thresholds_symmetric():
    gt = np.ones(4)
    pred = np.array([1.2, 1.5, 1.9, 2.5])  # ratios under 1.25, 1.5625, 1.953, none
    m = depth_errors(gt, pred)
    assert (m["a1"], m["a2"], m["a3"]) == (0.25, 0.5, 0.75)
    m2 = depth_errors(pred, gt)  # max(g/p, p/g) is symmetric
    assert (m2["a1"], m2["a2"], m2["a3"]) == (0.25, 0.5, 0.75)


def test_garg_crop_kitti_size():
    mask = garg_crop_mask(375, 1242)
    rows = np.nonzero(mask.any(axis=1))[0]
    cols = np.nonzero(mask.any(axis=0))[0]
    assert (rows[0], rows[-1] + 1) == (153, 371)
    assert (cols[0], cols[-1] + 1) == (44, 1197)
    assert mask.sum() == (371 - 153) * (1197 - 44)
    assert mask.dtype == bool and mask.shape == (375, 1242)


def test_caps_mask_and_clamp():
    gt = np.array([[0.0, 0.5, 30.0, 60.0, 90.0]])
    pred = np.array([[5.0, 0.5, 33.0, 200.0, 90.0]])
    res = evaluate_depth([gt], [pred], crop=None)
    # cap50 (1, 50): only gt=30 counts (0 invalid, 0.5 below min, 60 and 90 above max)
    assert res["cap50"]["abs_rel"] == pytest.approx(3.0 / 30.0)
    assert res["cap50"]["rmse"] == pytest.approx(3.0)
    # cap80 (1e-3, 80): gt 0.5, 30, 60; the prediction 200 is clamped to 80
    expected = np.mean([0.0, 3.0 / 30.0, 20.0 / 60.0])
    assert res["cap80"]["abs_rel"] == pytest.approx(expected)
    assert res["cap80"]["rmse"] == pytest.approx(math.sqrt((0 + 9 + 400) / 3))
    assert res["cap80"]["n_images"] == 1 and "scale_ratio" not in res


def test_prediction_below_min_is_clamped():
    gt = np.array([[2.0, 2.0]])
    pred = np.array([[0.0, 2.0]])  # 0 would give inf in rmse_log without the clamp to 1 m
    m = evaluate_depth([gt], [pred], caps={"c": (1.0, 50.0)}, crop=None)["c"]
    assert m["abs_rel"] == pytest.approx(0.25)
    assert m["rmse_log"] == pytest.approx(math.log(2.0) / math.sqrt(2.0))


def test_median_scaling_recovers_scale():
    rng = np.random.default_rng(0)
    gts = [rng.uniform(2.0, 40.0, (12, 20)) for _ in range(3)]
    preds = [g / 2.0 for g in gts]
    unscaled = evaluate_depth(gts, preds, crop=None)
    assert unscaled["cap50"]["abs_rel"] == pytest.approx(0.5)
    res = evaluate_depth(gts, preds, crop=None, median_scaling=True)
    for cap in CAPS:
        assert res[cap]["abs_rel"] == pytest.approx(0.0, abs=1e-12)
        assert res[cap]["rmse"] == pytest.approx(0.0, abs=1e-10)
        assert res[cap]["a1"] == 1.0
    assert res["scale_ratio"]["median"] == pytest.approx(2.0)
    assert res["scale_ratio"]["std"] == pytest.approx(0.0, abs=1e-12)


def test_average_per_image_not_per_pixel():
    gt_a = np.array([[2.0, 0.0, 0.0, 0.0]])
    pred_a = np.array([[1.0, 9.0, 9.0, 9.0]])  # one valid pixel, abs_rel 0.5
    gt_b = np.array([[4.0, 4.0, 4.0, 0.0]])
    pred_b = np.array([[4.0, 4.0, 4.0, 9.0]])  # three valid pixels, abs_rel 0
    res = evaluate_depth([gt_a, gt_b], [pred_a, pred_b], crop=None)
    assert res["cap50"]["abs_rel"] == pytest.approx(0.25)  # per pixel it would be 0.125
    assert res["cap50"]["n_images"] == 2


def test_images_without_valid_pixels_are_skipped():
    good = np.full((4, 4), 10.0)
    empty = np.zeros((4, 4))
    res = evaluate_depth([good, empty], [good * 1.1, good], crop=None)
    assert res["cap80"]["n_images"] == 1 and res["cap80"]["n_skipped"] == 1
    assert res["cap80"]["abs_rel"] == pytest.approx(0.1)


def test_garg_crop_excludes_outside_pixels():
    gt = np.full((375, 1242), 10.0)
    pred = np.full((375, 1242), 10.0)
    pred[:153] = 20.0  # all wrong above the crop: ignored
    res = evaluate_depth([gt], [pred], crop="garg")
    assert res["cap50"]["abs_rel"] == 0.0
    res_full = evaluate_depth([gt], [pred], crop=None)
    assert res_full["cap50"]["abs_rel"] == pytest.approx(153 / 375)


def test_shape_mismatch_and_length_errors():
    with pytest.raises(DataError, match="resize"):
        evaluate_depth([np.ones((4, 4))], [np.ones((2, 2))])
    with pytest.raises(DataError, match="2 ground-truth"):
        evaluate_depth([np.ones((4, 4))] * 2, [np.ones((4, 4))])


def test_resize_prediction():
    pred = np.full((8, 16), 3.5, dtype=np.float32)
    out = resize_prediction(pred, 375, 1242)
    assert out.shape == (375, 1242) and out.dtype == np.float32
    np.testing.assert_allclose(out, 3.5)
    ramp = np.tile(np.arange(16, dtype=np.float32), (4, 1))
    half = resize_prediction(ramp, 4, 8)  # bilinear 2x downsample averages neighbour pairs
    np.testing.assert_allclose(half[0], np.arange(8) * 2 + 0.5)


def test_metrics_markdown_columns_and_rows():
    res = evaluate_depth([np.full((3, 3), 10.0)], [np.full((3, 3), 12.0)], crop=None)
    md = metrics_markdown(res, title="demo")
    lines = [ln for ln in md.splitlines() if ln.startswith("|")]
    assert lines[0] == "| row | AbsRel | SqRel | RMSE | RMSElog | d<1.25 | d<1.25^2 | d<1.25^3 | images |"
    assert lines[2].startswith("| cap50 | 0.200 | 0.400 | 2.000 |")
    assert len(lines) == 4 and md.startswith("### demo")
    md2 = metrics_markdown([("Temporal (paper)", {"abs_rel": 0.135, "a1": 0.818})])
    assert "| Temporal (paper) | 0.135 | - | - | - | 0.818 | - | - |" in md2


def test_plot_depth_grid_writes_png(tmp_path):
    from featrecon.evaluation.plots import plot_depth_grid

    rng = np.random.default_rng(1)
    img = rng.uniform(0, 1, (24, 80, 3))
    pred = rng.uniform(2, 50, (24, 80))
    sparse = np.zeros((24, 80))
    sparse[rng.integers(0, 24, 100), rng.integers(0, 80, 100)] = 20.0
    dense = rng.uniform(2, 50, (24, 80))
    path = tmp_path / "grid.png"
    plot_depth_grid([img, img], [pred, pred], [sparse, dense], path)
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    plot_depth_grid([img], [pred], None, tmp_path / "nogt.png")
    assert (tmp_path / "nogt.png").stat().st_size > 0
    assert not list(tmp_path.glob(".*.tmp"))


def test_plots_without_matplotlib(tmp_path, monkeypatch):
    from featrecon.evaluation.plots import plot_depth_grid

    monkeypatch.setitem(sys.modules, "matplotlib.figure", None)
    with pytest.raises(FeatreconError, match=r"plotting needs matplotlib \(a dependency of featrecon\)"):
        plot_depth_grid([np.zeros((4, 4, 3))], [np.ones((4, 4))], None, tmp_path / "x.png")
    assert not (tmp_path / "x.png").exists()
