"""The convergence rule of ablation runs on constructed validation curves, and the report that keeps
runs that had not converged out of its means and draws their learning curves (hand-made run folders)."""
import json
from pathlib import Path

import numpy as np
import pytest

from featrecon.ablation.budget import total_steps
from featrecon.ablation.convergence import NO_CURVE, check_series, fit_line, read_val, run_convergence, series
from featrecon.ablation.planner import run_dir
from featrecon.ablation.report import curve_band, write_report
from featrecon.ablation.suite import parse_suite

SUITES = Path(__file__).resolve().parents[1] / "configs" / "ablation"
N = 1000
PNG = b"\x89PNG\r\n\x1a\n"


# ------------------------------------------------------------------ the rule on one series


def _line(a, b, steps=range(750, 1001, 50)):
    """Points of the straight line from ``a`` at step 750 to ``b`` at step 1000."""
    return [(x, a + (b - a) * (x - 750) / 250) for x in steps]


def test_a_curve_still_falling_over_the_last_quarter_has_not_converged():
    early = [(250, 0.55), (500, 0.46)]  # points before the last quarter do not enter the fit
    ok, why = check_series(early + _line(0.40, 0.33), N)
    assert not ok and why == "still changing: fitted 0.400 -> 0.330 (-21.2 %) over the last quarter (6 points)"


def test_a_flat_curve_has_converged():
    flat = [(600, 0.5), (750, 0.300), (800, 0.302), (850, 0.299), (900, 0.301), (950, 0.298), (1000, 0.300)]
    ok, why = check_series(flat, N)
    assert ok and why.endswith("over the last quarter (6 points)")


def test_one_noisy_point_does_not_decide():
    # flat at 0.76 with a +-3 % zig-zag: the two end points alone differ by 6 %, the fitted line by < 1 %
    noisy = [(750, 0.74), (800, 0.78), (850, 0.74), (900, 0.78), (950, 0.74), (1000, 0.785)]
    assert abs(noisy[-1][1] - noisy[0][1]) / noisy[-1][1] > 0.05
    ok, why = check_series(noisy, N)
    assert ok, why
    # a steady fall of the same size as the noise is a trend, and is flagged
    assert not check_series(_line(0.80, 0.74), N)[0]


def test_the_fit_is_least_squares():
    pts = [(750, 1.0), (800, 3.0), (900, 2.0), (1000, 6.0)]
    slope, intercept = fit_line(pts)
    ref = np.polyfit([x for x, _ in pts], [y for _, y in pts], 1)
    assert slope == pytest.approx(ref[0]) and intercept == pytest.approx(ref[1])


@pytest.mark.parametrize("points", [[], [(1000, 0.3)], [(500, 0.3), (800, 0.3)],
                                    [(800, 0.3), (900, 0.3), (1000, 0.3)],  # 3 points in the quarter
                                    [(750, 0.3), (800, 0.3), (850, 0.3), (900, 0.3)]])  # none at the end
def test_too_few_validation_points_is_not_converged(points):
    ok, why = check_series(points, N)
    assert not ok and why.startswith("too few validation points")


def test_the_boundaries_and_tol():
    assert check_series([(750, 0.3), (800, 0.3), (900, 0.3), (950, 0.3)], N)[0]  # 0.75 N and 0.95 N count
    assert not check_series(_line(21.0, 20.0), N)[0]  # exactly 5 % of the end value
    assert not check_series(_line(19.0, 20.0), N)[0]
    assert check_series(_line(20.99, 20.0), N)[0]
    assert not check_series(_line(5.0, 4.0), N, tol=0.2)[0]  # 25 %
    assert check_series(_line(5.0, 4.0), N, tol=0.3)[0]
    # the change is over the whole quarter even when the points span less of it
    ok, why = check_series(_line(21.0, 20.0, steps=range(800, 1001, 50)), N)
    assert not ok and "fitted 21.000 -> 20.000 (-5.0 %)" in why


def _rec(step, abs_rel, t_err=None):
    rec = {"step": step, "loss": 0.1, "depth": {"cap50": {"abs_rel": abs_rel}, "cap80": {"abs_rel": 9.0}}}
    if t_err is not None:
        rec["vo"] = {"t_err": t_err, "r_err": 1.0}
    return rec


def loss_part(records):
    """The held-out-loss part of the reason of a run that has not converged."""
    ok, why = run_convergence(records, N, "cap50")
    assert not ok
    (part,) = [p for p in why.split("; ") if p.startswith("held-out loss (not part of the rule): ")]
    return part.removeprefix("held-out loss (not part of the rule): ")


def test_a_run_converges_iff_every_checked_metric_does(tmp_path):
    assert run_convergence(None, N, "cap50") == (False, NO_CURVE)
    assert run_convergence([], N, "cap50") == (False, NO_CURVE)
    depth_only = [_rec(500, 0.3)] + [_rec(x, 0.3) for x in range(750, 1001, 50)]
    assert run_convergence(depth_only, N, "cap50")[0]
    vo_falling = [_rec(x, 0.3, t) for x, t in _line(20.0, 12.0)]
    ok, why = run_convergence(vo_falling, N, "cap50")
    assert not ok and why.startswith("t_err: still changing: fitted 20.000 -> 12.000") and "abs rel" not in why
    ok, why = run_convergence([_rec(x, 0.3, t) for x, t in _line(12.1, 12.0)], N, "cap50")
    assert ok and why.startswith("abs rel: ") and "; t_err: " in why and "loss" not in why
    # a run that has not converged also gets its held-out loss's change (context, not the verdict)
    assert loss_part(vo_falling) == "fitted 0.100 -> 0.100 (+0.0 %) over the last quarter (6 points)"
    falling_loss = [{**r, "loss": 2.0 - i / 10} for i, r in enumerate(vo_falling)]
    assert loss_part(falling_loss) == "fitted 2.000 -> 1.500 (-33.3 %) over the last quarter (6 points)"
    assert run_convergence([{k: v for k, v in r.items() if k != "loss"} for r in vo_falling], N, "cap50")[1] == \
        run_convergence(vo_falling, N, "cap50")[1].split("; held-out loss")[0]  # no loss records: no context
    # read back: a line cut short is skipped, a step validated twice keeps its last record
    path = tmp_path / "val.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in [_rec(750, 0.5), _rec(750, 0.3), _rec(1000, 0.3)])
                    + '{"step": 10')
    records = read_val(path)
    assert len(records) == 3 and series(records, "abs_rel", "cap50") == [(750, 0.3), (1000, 0.3)]
    assert read_val(tmp_path / "missing.jsonl") is None


def test_curve_band_aligns_the_seeds():
    seeds = [[[100, 1.0], [200, 2.0], [300, 3.0]], [[100, 3.0], [200, 4.0], [300, 5.0], [350, 1.0]]]
    xs, mean, lo, hi = curve_band(seeds)
    assert list(xs) == [100, 200, 300] and list(mean) == [2.0, 3.0, 4.0] and list(lo) == [1, 2, 3]
    assert list(hi) == [3, 4, 5]
    xs, mean, _, _ = curve_band([[[100, 1.0], [300, 3.0]], [[150, 2.0], [250, 2.0]]])  # no common step
    assert list(xs) == [150, 250] and np.allclose(mean, [1.75, 2.25])
    assert curve_band([[], []]) is None


# ------------------------------------------------------------------ the report on hand-made runs


def _run(out, row, seed, steps, curve, final, t_err=None):
    """A finished, evaluated run of ``steps`` own iterations whose validation gives ``curve``
    (abs rel at evenly spaced steps ending at ``steps``; None: no val.jsonl) and final eval abs rel
    ``final``."""
    d = run_dir(out, row, seed)
    (d / "eval_depth").mkdir(parents=True)
    (d / "summary.json").write_text(json.dumps({"finished": True, "steps": steps}))
    (d / "eval_depth" / "metrics.json").write_text(json.dumps(
        {cap: {"abs_rel": final + off, "a1": 0.8} for cap, off in (("cap50", 0.0), ("cap80", 0.1))}))
    if curve is not None:
        k = len(curve)
        (d / "val.jsonl").write_text("".join(json.dumps(_rec(steps * (i + 1) // k, v, t_err)) + "\n"
                                             for i, v in enumerate(curve)))


def test_report_leaves_out_runs_that_had_not_converged(tmp_path):
    doc = {"suite": "conv", "dataset": "fixture", "seeds": [0, 1],
           "rows": {"baseline": {"set": ["train.steps=40"]},
                    "temporal": {"init_from": "baseline", "set": ["train.steps=60"]}}}
    s = parse_suite(doc, SUITES / "conv.yaml")
    out = tmp_path / "out"
    # 12 validation points each, 4 of them in the last quarter
    _run(out, "baseline", 0, 40, [0.36, 0.351] + [0.350] * 10, 0.350)
    _run(out, "baseline", 1, 40, [0.37, 0.361] + [0.360] * 10, 0.360)
    _run(out, "temporal", 0, 60, [0.301] + [0.300] * 11, 0.300, t_err=12.0)
    _run(out, "temporal", 1, 60, [0.50 - 0.17 * i / 11 for i in range(12)], 0.330, t_err=12.0)  # still falling
    files = write_report(s, out)
    assert {Path(f).name for f in files} >= {"report.md", "report.json", "learning_curves.png"}
    rep = json.loads((out / "report.json").read_text())
    flags = {(r, k): e["converged"] for r, v in rep["per_seed"].items() for k, e in v.items()}
    assert flags == {("baseline", "0"): True, ("baseline", "1"): True, ("temporal", "0"): True,
                     ("temporal", "1"): False}
    assert rep["per_seed"]["temporal"]["1"]["reason"].startswith("abs rel: still changing: fitted 0.376 -> 0.330")
    agg = rep["aggregate"]["temporal"]
    assert agg["n"] == 1 and agg["cap50"]["abs_rel"][0] == pytest.approx(0.300) and list(agg["not_converged"]) == ["1"]
    assert rep["aggregate"]["baseline"]["cap50"]["abs_rel"][0] == pytest.approx(0.355)
    assert rep["paired"]["rows"]["temporal"]["seeds"] == [0]  # the falling seed takes no part in the verdict
    # x = iterations from random init: the fine-tuned row continues where its starting model ends
    offset = total_steps(s, "baseline")
    assert offset == 40
    assert [x for x, _ in rep["per_seed"]["temporal"]["0"]["curve"]] == [5 * i + offset for i in range(1, 13)]
    assert [x for x, _ in rep["per_seed"]["baseline"]["0"]["curve"]] == [40 * i // 12 for i in range(1, 13)]
    assert rep["per_seed"]["temporal"]["0"]["t_err_curve"][-1] == [100, 12.0]
    png = (out / "learning_curves.png").read_bytes()
    assert png[:8] == PNG and png[12:16] == b"IHDR" and png[-8:-4] == b"IEND"
    from matplotlib.image import imread
    assert imread(str(out / "learning_curves.png")).ndim == 3
    md = (out / "report.md").read_text()
    assert "1 of 4 runs had not converged (rule: a run has converged when" in md
    assert "![learning curves](learning_curves.png)" in md
    assert "*0.330 not converged*" in md
    assert ("yes / no (abs rel: still changing: fitted 0.376 -> 0.330 (-14.0 %) (4 points); "
            "held-out loss (not part of the rule): fitted 0.100 -> 0.100 (+0.0 %) (4 points))") in md
    assert "| Temporal | ours (fixture) | 1 | 1 |" in md and "| Baseline | ours (fixture) | 2 | 0 |" in md
    # no val.jsonl: no validation curve, not converged, its final numbers still shown
    (run_dir(out, "baseline", 1) / "val.jsonl").unlink()
    write_report(s, out)
    rep = json.loads((out / "report.json").read_text())
    e = rep["per_seed"]["baseline"]["1"]
    assert (e["converged"], e["reason"], e["curve"]) == (False, NO_CURVE, [])
    assert rep["aggregate"]["baseline"]["cap50"]["abs_rel"][0] == pytest.approx(0.350)
    md = (out / "report.md").read_text()
    assert "2 of 4 runs had not converged" in md and "*0.360 not converged*" in md and "no (no validation curve)" in md


def test_starting_models_are_shown_but_never_compared(tmp_path):
    doc = {"suite": "conv", "seeds": [0], "budget": 100,
           "rows": {"baseline": {"start": True, "set": ["train.steps=40"]}, "temporal": {"init_from": "baseline"},
                    "baseline2": {}}}
    s = parse_suite(doc, SUITES / "conv.yaml")
    out = tmp_path / "out"
    _run(out, "baseline", 0, 40, [0.2] * 12, 0.20)  # the lowest abs rel, yet never bold
    _run(out, "temporal", 0, 60, [0.3] * 12, 0.30)
    _run(out, "baseline2", 0, 100, [0.4] * 12, 0.40)
    write_report(s, out)
    md = (out / "report.md").read_text()
    assert "| Baseline (starting model) | ours (this suite) | 1 | 0 | 0.200 |" in md
    assert "| Temporal | ours (this suite) | 1 | 0 | **0.300** |" in md
    rep = json.loads((out / "report.json").read_text())
    assert rep["paired"]["rows"] == {"baseline2": {**rep["paired"]["rows"]["baseline2"], "against": "temporal"}}
    assert rep["per_seed"]["temporal"]["0"]["curve"][0][0] == 5 + 40
