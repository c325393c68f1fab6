"""Whether an ablation run had converged, judged on its held-out validation curve (``val.jsonl``).

The rule, for one run and one metric series ``[(step, value), ...]`` of its validation, ``step``
counting the run's own iterations and ``N`` its own total steps (``own_steps``): the run has
*converged* on that metric iff

- there is a validation point at or before step ``0.75 N`` (the last such one is ``v_q``),
- the run's last point ``v_end`` lies at its end (step ``>= 0.95 N``), and
- ``|v_end - v_q| / |v_end| < tol`` (``tol = 0.05`` by default),

else it has not ("too few validation points", or "still changing: v_q -> v_end (change in %
of v_end) over the last quarter"). The metrics checked are abs rel at the first cap of
``eval.caps`` and, for a run whose validation has VO records (``"vo"``), VO t_err; a run has
converged iff every checked metric has. A run without ``val.jsonl`` (or with no record in it)
has no validation curve and counts as not converged.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

__all__ = ["TOL", "QUARTER", "END", "NO_CURVE", "rule_text", "read_val", "series", "check_series",
           "run_convergence"]

TOL = 0.05  # default relative change over the last quarter below which a metric has converged
QUARTER = 0.75  # v_q: the last validation point at or before QUARTER * N
END = 0.95  # v_end: the last validation point, at or after END * N
NO_CURVE = "no validation curve"


def rule_text(cap: str, tol: float = TOL) -> str:
    """The rule in one sentence, for the report (``cap``: the first cap of ``eval.caps``)."""
    return (f"a run has converged when, for abs rel ({cap}) of its held-out validation and, for a run with a VO "
            f"net, VO t_err, its last validation point v_end (at step >= {END:g} N, N = the run's own "
            f"iterations) differs from its last point v_q at or before step {QUARTER:g} N by less than "
            f"{100 * tol:g} % of v_end (|v_end - v_q| / |v_end| < {tol:g}); a run without val.jsonl has "
            f"{NO_CURVE} and counts as not converged")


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
    if metric == "t_err":
        return (rec.get("vo") or {}).get("t_err")
    return ((rec.get("depth") or {}).get(cap) or {}).get(metric)


def series(records: list[dict], metric: str = "abs_rel", cap: str = "cap50") -> list[tuple[int, float]]:
    """``[(step, value), ...]`` of one metric, sorted by step, one point per step (the last record
    of a step wins), finite values only. ``metric``: a depth metric at ``cap`` (``"abs_rel"``) or
    ``"t_err"`` (VO)."""
    by_step = {}
    for rec in records:
        v = _value(rec, metric, cap)
        if isinstance(v, (int, float)) and math.isfinite(v):
            by_step[int(rec["step"])] = float(v)
    return sorted(by_step.items())


def check_series(points, n_steps: int, tol: float = TOL) -> tuple[bool, str]:
    """The rule on one series ``[(step, value), ...]`` of a run with ``n_steps`` own iterations ->
    ``(converged, reason)``; the reason gives ``v_q -> v_end`` and their change in % of ``v_end``,
    or why the curve is too short to tell."""
    pts = sorted(points)
    if not pts or not n_steps or n_steps <= 0:
        return False, "too few validation points"
    before = [p for p in pts if p[0] <= QUARTER * n_steps]
    if not before:
        return False, f"too few validation points (none at step <= {math.floor(QUARTER * n_steps)})"
    end = pts[-1]
    if end[0] < END * n_steps:
        return False, f"too few validation points (the last at step {end[0]}, before {END:g} x {n_steps})"
    vq, ve = before[-1][1], end[1]
    change = (ve - vq) / abs(ve) if ve != 0 else (0.0 if vq == ve else math.copysign(math.inf, ve - vq))
    text = f"{vq:.3f} -> {ve:.3f} ({100 * change:+.1f} %) over the last quarter"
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
    return ok, "; ".join(f"{name}: {why}" for name, good, why in results if ok or not good)
