"""Whether an ablation run had converged, judged on its held-out validation curve (``val.jsonl``).

The rule, for one run and one metric series ``[(step, value), ...]`` of its validation, ``step``
counting the run's own iterations and ``N`` its own total steps (``own_steps``): the run has
*converged* on that metric iff

- at least ``MIN_POINTS`` validation points lie in its last quarter (steps ``>= 0.75 N``) and the
  last of them at its end (step ``>= 0.95 N``), and
- the least-squares line through those points changes by less than ``tol`` of its end value over
  the quarter: ``|slope * N / 4| / |fit(step_end)| < tol`` (``tol = 0.05`` by default),

else it has not ("too few validation points", or "still changing: fit(0.75 N) -> fit(end)
(change in % of the end value) over the last quarter"). A fitted line, not two points: at the
final learning rate of a short run a single validation point of the bilinear decoder moves by
about +-3 % between rounds 10 iterations apart (docs/results.md), so two points judge that noise
rather than a trend. ``train.val_tail_every`` gives a run the validation points of its last quarter.
The metrics checked are abs rel at the first cap of ``eval.caps`` and, for a run whose validation
has VO records (``"vo"``), VO t_err; a run has converged iff every checked metric has. A run
without ``val.jsonl`` (or with no record in it) has no validation curve and counts as not converged.
The reason given for a run that has not converged also states how its held-out loss changed over
the same quarter (:func:`loss_context`; context, not part of the rule).
"""
from __future__ import annotations

import json
import math
from pathlib import Path

__all__ = ["TOL", "QUARTER", "END", "MIN_POINTS", "NO_CURVE", "rule_text", "read_val", "series",
           "fit_line", "check_series", "run_convergence", "loss_context"]

TOL = 0.05  # default relative change over the last quarter below which a metric has converged
QUARTER = 0.75  # the last quarter: validation points at steps >= QUARTER * N
END = 0.95  # the last validation point lies at or after END * N
MIN_POINTS = 4  # validation points the last quarter needs for a fitted line
NO_CURVE = "no validation curve"


def rule_text(cap: str, tol: float = TOL) -> str:
    """The rule in one sentence, for the report (``cap``: the first cap of ``eval.caps``)."""
    return (f"a run has converged when, for abs rel ({cap}) of its held-out validation and, for a run with a VO "
            f"net, VO t_err, the least-squares line through its validation points of the last quarter (steps "
            f">= {QUARTER:g} N, N = the run's own iterations; at least {MIN_POINTS}, the last at step >= {END:g} N) "
            f"changes by less than {100 * tol:g} % of its end value over that quarter "
            f"(|slope x N/4| / |fit(end)| < {tol:g}); a run without val.jsonl has {NO_CURVE} and counts as "
            f"not converged")


def read_val(path) -> list[dict] | None:
    """The records of a ``val.jsonl`` (dicts with an integer ``step``; unreadable lines skipped,
    e.g. one cut short by a crash), or None when the file does not exist."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError:
        return None
    out = []
    for line in text.splitlines():
        try:
            rec = json.loads(line)
        except ValueError:
            continue
        if isinstance(rec, dict) and isinstance(rec.get("step"), (int, float)):
            out.append(rec)
    return out


def _value(rec: dict, metric: str, cap: str):
    if metric == "loss":
        return rec.get("loss")
    if metric == "t_err":
        return (rec.get("vo") or {}).get("t_err")
    return ((rec.get("depth") or {}).get(cap) or {}).get(metric)


def series(records: list[dict], metric: str = "abs_rel", cap: str = "cap50") -> list[tuple[int, float]]:
    """``[(step, value), ...]`` of one metric, sorted by step, one point per step (the last record
    of a step wins), finite values only. ``metric``: a depth metric at ``cap`` (``"abs_rel"``),
    ``"t_err"`` (VO) or ``"loss"`` (the held-out loss)."""
    by_step = {}
    for rec in records:
        v = _value(rec, metric, cap)
        if isinstance(v, (int, float)) and math.isfinite(v):
            by_step[int(rec["step"])] = float(v)
    return sorted(by_step.items())


def fit_line(points) -> tuple[float, float]:
    """Least-squares line through ``[(step, value), ...]`` (two or more distinct steps) ->
    ``(slope, intercept)``."""
    n = len(points)
    mx = sum(x for x, _ in points) / n
    my = sum(y for _, y in points) / n
    sxx = sum((x - mx) ** 2 for x, _ in points)
    slope = sum((x - mx) * (y - my) for x, y in points) / sxx
    return slope, my - slope * mx


def _tail_fit(points, n_steps: int) -> tuple[float | None, str]:
    """The fitted line through the last quarter of ``points`` -> ``(change, text)``: its change over
    the quarter as a fraction of the end value and ``"fitted a -> b (x %) over the last quarter (n
    points)"``, or ``(None, why the curve is too short to tell)``."""
    pts = sorted(points)
    if not pts or not n_steps or n_steps <= 0:
        return None, "too few validation points"
    tail = [p for p in pts if p[0] >= QUARTER * n_steps]
    if len(tail) < MIN_POINTS:
        return None, (f"too few validation points ({len(tail)} at step >= {math.ceil(QUARTER * n_steps)}, "
                      f"{MIN_POINTS} needed)")
    end = tail[-1][0]
    if end < END * n_steps:
        return None, f"too few validation points (the last at step {end}, before {END:g} x {n_steps})"
    slope, intercept = fit_line(tail)
    start_step = QUARTER * n_steps
    v0, ve = slope * start_step + intercept, slope * end + intercept
    delta = slope * (n_steps - start_step)
    change = delta / abs(ve) if ve != 0 else (0.0 if delta == 0 else math.copysign(math.inf, delta))
    return change, f"fitted {v0:.3f} -> {ve:.3f} ({100 * change:+.1f} %) over the last quarter ({len(tail)} points)"


def check_series(points, n_steps: int, tol: float = TOL) -> tuple[bool, str]:
    """The rule on one series ``[(step, value), ...]`` of a run with ``n_steps`` own iterations ->
    ``(converged, reason)``; the reason gives the fitted values at ``0.75 N`` and at the last
    point and their change in % of the end value, or why the curve is too short to tell."""
    change, text = _tail_fit(points, n_steps)
    if change is None:
        return False, text
    if abs(change) < tol:
        return True, text
    return False, "still changing: " + text


def run_convergence(records: list[dict] | None, n_steps: int | None, cap: str,
                    tol: float = TOL) -> tuple[bool, str]:
    """The rule on one run: ``records`` from :func:`read_val` (None: no file), ``n_steps`` its own
    iterations -> ``(converged, reason)``. Checks abs rel at ``cap`` and, when any record has
    ``"vo"``, t_err; the reason names each metric (``"abs rel: ..."``, ``"t_err: ..."``), only the
    failing ones for a run that has not converged."""
    if not records:
        return False, NO_CURVE
    if not n_steps:
        return False, "its number of iterations is unknown"
    checks = [("abs rel", series(records, "abs_rel", cap))]
    if any(rec.get("vo") for rec in records):
        checks.append(("t_err", series(records, "t_err", cap)))
    results = [(name, *check_series(pts, n_steps, tol)) for name, pts in checks]
    ok = all(good for _, good, _ in results)
    why = "; ".join(f"{name}: {text}" for name, good, text in results if ok or not good)
    if not ok:
        context = loss_context(records, n_steps)
        if context:
            why += "; " + context
    return ok, why


def loss_context(records: list[dict], n_steps: int) -> str | None:
    """The held-out loss's fitted change over the same last quarter, as context for a run that
    has not converged (not part of the rule): whether the objective still moves where a metric
    does. ``None`` when the records hold too few ``"loss"`` points for a fitted line."""
    change, text = _tail_fit(series(records, "loss"), n_steps)
    return None if change is None else "held-out loss (not part of the rule): " + text
