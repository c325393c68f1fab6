"""The ablation report's statistics against scipy and hand-computed cases."""
import math

import pytest
from scipy import stats

from featrecon.ablation.report import mean_ci, paired_difference, t975


@pytest.mark.parametrize("df", [1, 2, 3, 4, 9, 29, 30, 31, 60, 200])
def test_t_quantile_matches_scipy(df):
    assert t975(df) == pytest.approx(stats.t.ppf(0.975, df), abs=3e-3)


def test_mean_ci_is_the_t_interval():
    values = [0.30, 0.25, 0.28]
    m, s, n, half = mean_ci(values)
    lo, hi = stats.t.interval(0.95, df=2, loc=sum(values) / 3, scale=stats.sem(values))
    assert n == 3 and m == pytest.approx(sum(values) / 3) and s == pytest.approx(stats.tstd(values))
    assert (m - half, m + half) == pytest.approx((lo, hi), abs=1e-4)
    assert mean_ci([0.3])[3] is None and mean_ci([])[0] is None
    assert mean_ci([0.3, float("nan"), 0.5])[2] == 2  # non-finite values are left out


def _run(abs_rel, collapsed=None):
    return {"depth": {"cap50": {"abs_rel": abs_rel}}, "collapsed": collapsed}


def test_paired_difference_uses_common_healthy_seeds():
    ref = {0: _run(0.30), 1: _run(0.28), 2: _run(0.35), 3: _run(0.31)}
    row = {0: _run(0.25), 1: _run(0.26), 2: _run(0.36), 3: _run(2.0, collapsed="abs rel 2.0 >= 1")}
    d = paired_difference(row, ref, "cap50")
    assert d["seeds"] == [0, 1, 2] and d["n"] == 3
    assert d["diffs"] == pytest.approx([-0.05, -0.02, 0.01])
    assert d["mean"] == pytest.approx(-0.02) and d["better"] == 2 and d["worse"] == 1
    half = stats.t.ppf(0.975, 2) * stats.sem([-0.05, -0.02, 0.01])
    assert d["ci"] == pytest.approx((-0.02 - half, -0.02 + half), abs=1e-4)
    assert d["ci"][0] < 0 < d["ci"][1]  # this gain is within the noise
    # higher is better for a1: a larger a1 counts as better
    up = paired_difference({0: {"depth": {"cap50": {"a1": 0.9}}}}, {0: {"depth": {"cap50": {"a1": 0.8}}}},
                           "cap50", "a1")
    assert up["better"] == 1 and up["ci"] is None and math.isclose(up["mean"], 0.1)
    assert paired_difference({5: _run(0.2)}, ref, "cap50") is None
