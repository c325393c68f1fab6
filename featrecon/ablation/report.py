"""Ablation report: ``OUT/report.md``, ``report.csv``, ``report.json`` and ``abs_rel.png``.

Per row, every cap of ``eval.caps`` (the paper's ablation table is cap50; cap80 as
well): mean ± std over the seeds that finished (``runs/<row>/seed<k>/eval_depth/
metrics.json``), std = SAMPLE standard deviation (n - 1; omitted for a single seed).
The best mean per column is bold (lower is better, except a1-a3). Under each of our
rows the paper's own KITTI number (Zhan et al. 2018, Section 4), labelled as such, for
reference only. VO (``eval_vo/result.json``): t_err / r_err averaged over the evaluated
sequences per seed, then mean ± std over seeds. Per seed: every run's abs rel and t_err,
and per row the 95 % confidence interval of the mean (Student's t). Paired differences:
every row minus its reference row (``eval.reference``; by default the row it fine-tunes
from, else the first row) seed by seed, their mean, 95 % interval and how many seeds are
better. Rows that were not run are listed with
the reason (a missing artefact, a failed step from ``ablation_log.jsonl``, or no run
yet). The report depends only on the run folders and the log, so ``--report-only``
reproduces it. Every file is written atomically.

Convergence (:mod:`featrecon.ablation.convergence`): every run is judged on its held-out
validation curve (``val.jsonl``); a run that had not converged (or has no validation curve)
is shown in the per-seed table with the reason but kept out of the means, the bold best
values and the paired differences, as collapsed runs are; every row says how many of its
runs were left out. ``learning_curves.png``: per row the mean over its seeds of abs rel (and
VO t_err) against iterations from random initialisation, with the seeds' range shaded.
Starting models (rows with ``start: true``) are shown, marked, and never compared: no bold
value, no paired difference, never a reference.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from featrecon.ablation.budget import own_steps, total_steps
from featrecon.ablation.convergence import TOL, read_val, rule_text, run_convergence, series
from featrecon.ablation.log import read_log
from featrecon.ablation.paper import PAPER_DEPTH, PAPER_LABEL, PAPER_VO
from featrecon.ablation.planner import Plan, plan, row_command, run_dir, run_id
from featrecon.ablation.suite import Suite
from featrecon.errors import FeatreconError
from featrecon.evaluation.plots import new_figure, save_figure
from featrecon.io import atomic_write_text

__all__ = ["mean_std", "mean_ci", "t975", "paired_difference", "collect", "aggregate", "write_report",
           "run_curves", "curve_band", "HIGHER_IS_BETTER", "METRICS"]

METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")
HEADERS = ("abs rel", "sq rel", "rmse", "rmse log", "a1", "a2", "a3")
HIGHER_IS_BETTER = ("a1", "a2", "a3")
_CAP_TITLE = {"cap50": "cap 50 m (1-50 m; the paper's ablation table)", "cap80": "cap 80 m (1e-3-80 m)"}


def mean_std(values) -> tuple:
    """``(mean, sample std or None, n)`` of the finite values (None, None, 0 when empty)."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    n = len(v)
    if not n:
        return None, None, 0
    m = sum(v) / n
    s = math.sqrt(sum((x - m) ** 2 for x in v) / (n - 1)) if n > 1 else None
    return m, s, n


# two-sided 95 % quantiles of Student's t, t(0.975; df) for df = 1..30
_T975 = (12.706, 4.303, 3.182, 2.776, 2.571, 2.447, 2.365, 2.306, 2.262, 2.228, 2.201, 2.179, 2.160, 2.145, 2.131,
         2.120, 2.110, 2.101, 2.093, 2.086, 2.080, 2.074, 2.069, 2.064, 2.060, 2.056, 2.052, 2.048, 2.045, 2.042)


def t975(df: int) -> float:
    """t(0.975; df): the table to 30 degrees of freedom, then 1.96 + 2.4 / df (within 0.003)."""
    if df < 1:
        raise ValueError(f"degrees of freedom must be >= 1, got {df}")
    return _T975[df - 1] if df <= len(_T975) else 1.960 + 2.4 / df


def mean_ci(values) -> tuple:
    """``(mean, sample std, n, half-width of the 95 % t interval)`` of the finite values;
    std and half-width are None below two values."""
    m, s, n = mean_std(values)
    half = t975(n - 1) * s / math.sqrt(n) if s is not None else None
    return m, s, n, half


def paired_difference(per_seed_row: dict, per_seed_ref: dict, cap: str, metric: str = "abs_rel") -> dict | None:
    """Seed-by-seed ``row - reference`` of ``metric`` over the seeds both finished without
    collapsing -> ``{"seeds", "diffs", "mean", "std", "n", "ci": (lo, hi) or None, "better", "worse"}``
    ("better" counts the seeds where the row is better: lower, or higher for a1-a3); None
    without a common seed."""
    diffs, seeds = [], []
    for seed in sorted(set(per_seed_row) & set(per_seed_ref)):
        a, b = per_seed_row[seed], per_seed_ref[seed]
        if a.get("collapsed") or b.get("collapsed"):
            continue
        x, y = a["depth"].get(cap, {}).get(metric), b["depth"].get(cap, {}).get(metric)
        if x is None or y is None:
            continue
        seeds.append(seed)
        diffs.append(float(x) - float(y))
    if not diffs:
        return None
    m, s, n, half = mean_ci(diffs)
    sign = 1 if metric in HIGHER_IS_BETTER else -1
    return {"seeds": seeds, "diffs": diffs, "mean": m, "std": s, "n": n,
            "ci": (m - half, m + half) if half is not None else None,
            "better": sum(1 for d in diffs if sign * d > 0), "worse": sum(1 for d in diffs if sign * d < 0)}


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def collect(suite: Suite, out, tol: float = TOL) -> dict:
    """``{row: {seed: {"depth": {cap: {metric: v}}, "vo": {"t_err", "r_err", "sequences"} | None,
    "collapsed": str | None, "converged": bool, "reason": str, "curve": [[x, abs_rel], ...]}}}`` over
    the finished, evaluated runs (:func:`run_curves` for the last three; ``tol`` of the rule)."""
    res: dict = {}
    for row in suite.rows:
        per = {}
        for seed in suite.seeds:
            rdir = run_dir(out, row, seed)
            summ = _read_json(rdir / "summary.json")
            depth = _read_json(rdir / "eval_depth" / "metrics.json")
            if not (summ and summ.get("finished") and depth):
                continue
            entry = {"depth": {c: {m: depth[c].get(m) for m in METRICS} for c in suite.eval.caps if c in depth},
                     "vo": None}
            vo = _read_json(rdir / "eval_vo" / "result.json")
            if vo:
                seqs = {s: r for s, r in vo.get("sequences", {}).items() if r.get("has_gt")}
                t = [r["t_err"] for r in seqs.values() if r.get("t_err") is not None]
                r_ = [r["r_err"] for r in seqs.values() if r.get("r_err") is not None]
                entry["vo"] = {"t_err": sum(t) / len(t) if t else None, "r_err": sum(r_) / len(r_) if r_ else None,
                               "sequences": sorted(seqs), "ate": [r["ate"]["rmse"] for r in seqs.values()
                                                                  if r.get("ate")], "lengths": vo.get("lengths")}
            entry["collapsed"] = _collapse_reason(summ, entry, suite.eval.caps, suite.eval.collapse_abs_rel)
            entry.update(run_curves(suite, row, rdir, summ, tol))
            per[seed] = entry
        res[row] = per
    return res


def _row_steps(suite: Suite, row: str, summ: dict) -> int | None:
    """The row's own iterations (``own_steps``), else the run's ``summary.json`` ``steps``."""
    try:
        return own_steps(suite, row)
    except (FeatreconError, OSError):
        return summ.get("steps")


def _offset(suite: Suite, row: str) -> int:
    """Iterations before the row's own first one: ``total_steps`` of the row it fine-tunes from, else 0."""
    start = suite.rows[row].init_from
    if not start:
        return 0
    try:
        return total_steps(suite, start)
    except (FeatreconError, OSError):
        return 0


def run_curves(suite: Suite, row: str, rdir: Path, summ: dict, tol: float = TOL) -> dict:
    """One run's validation -> ``{"converged": bool, "reason": str, "curve": [[x, abs_rel], ...]}``
    (plus ``"t_err_curve"`` when its validation has VO records), abs rel at the first cap, x =
    iterations from random initialisation (the run's step + :func:`_offset`); the convergence rule
    of :mod:`featrecon.ablation.convergence` with the row's own iterations."""
    records = read_val(rdir / "val.jsonl")
    cap = suite.eval.caps[0]
    ok, why = run_convergence(records, _row_steps(suite, row, summ), cap, tol)
    off = _offset(suite, row)
    res = {"converged": ok, "reason": why, "curve": [[s + off, v] for s, v in series(records or [], "abs_rel", cap)]}
    if records and any(r.get("vo") for r in records):
        res["t_err_curve"] = [[s + off, v] for s, v in series(records, "t_err", cap)]
    return res


def _collapse_reason(summ: dict, entry: dict, caps, limit: float = 1.0) -> str | None:
    """Why a finished run counts as collapsed: the trainer's health verdict (summary.json
    ``collapsed``, featrecon/training/health.py) or abs rel >= ``limit`` (the suite's
    ``eval.collapse_abs_rel``; 0 = off) at the first cap; else None."""
    verdict = summ.get("collapsed")
    if verdict:
        return f"training health: {verdict.get('reason')} (since step {verdict.get('step')})"
    cap = next((c for c in caps if c in entry["depth"]), None)
    a = entry["depth"][cap].get("abs_rel") if cap else None
    if limit > 0 and a is not None and (not math.isfinite(a) or a >= limit):
        return f"abs rel {a:.3f} >= {limit:g} ({cap})"
    return None


def aggregate(per_seed: dict, caps) -> dict:
    """One row's per-seed results -> ``{"n", "seeds", "collapsed", "not_converged", cap: {metric:
    (mean, std, n)}, "vo": {...}}``.

    Collapsed runs (:func:`_collapse_reason`) and runs that had not converged (``converged``
    False, :func:`run_curves`; an entry without the key counts as converged) are kept out of the
    means and listed under ``collapsed`` / ``not_converged`` (seed -> reason; a run can be in both).
    """
    collapsed = {seed: e["collapsed"] for seed, e in per_seed.items() if e.get("collapsed")}
    not_conv = {seed: e.get("reason", "") for seed, e in per_seed.items() if not e.get("converged", True)}
    per_seed = {seed: e for seed, e in per_seed.items() if seed not in collapsed and seed not in not_conv}
    out = {"n": len(per_seed), "seeds": sorted(per_seed), "collapsed": collapsed, "not_converged": not_conv}
    for cap in caps:
        out[cap] = {m: mean_std([e["depth"].get(cap, {}).get(m) for e in per_seed.values()]) for m in METRICS}
        out[cap]["abs_rel_ci"] = mean_ci([e["depth"].get(cap, {}).get("abs_rel") for e in per_seed.values()])[3]
    vos = [e["vo"] for e in per_seed.values() if e.get("vo")]
    out["vo"] = {k: mean_std([v[k] for v in vos]) for k in ("t_err", "r_err")} if vos else None
    if vos:
        out["vo"]["ate"] = mean_std([sum(v["ate"]) / len(v["ate"]) for v in vos if v["ate"]])
        out["vo_info"] = {"sequences": vos[0]["sequences"], "lengths": vos[0]["lengths"], "n_runs": len(vos)}
    return out


def _reasons(suite: Suite, out, agg: dict) -> dict:
    """row -> why it has no result: a blocked step, a failed step in the log, or not run yet."""
    full = plan(suite)
    blocked = {s.id: s.blocked for s in full.steps if s.blocked}
    last: dict = {}
    for ev in read_log(out):
        if ev.get("event") in ("failed", "done", "blocked", "run_complete", "skip"):
            last[ev["step"]] = ev
    reasons = {}
    for row in suite.rows:
        if agg[row]["n"]:
            continue
        bad, unconv = agg[row]["collapsed"], agg[row]["not_converged"]
        if bad and not unconv:
            reasons[row] = f"every finished run collapsed ({len(bad)}; see Collapsed runs)"
            continue
        if unconv:
            also = f", {len(bad)} collapsed" if bad else ""
            reasons[row] = f"no converged run ({len(unconv)} not converged{also}; see Per seed)"
            continue
        ids = [run_id(row, s) for s in suite.seeds]
        why = next((blocked[i] for i in ids if i in blocked), None)
        if why is None:
            ev = next((last[i] for i in ids if last.get(i, {}).get("event") in ("failed", "blocked")), None)
            if ev is not None:
                why = f"{ev['step']} failed (see {ev.get('log', 'the log')})" if ev["event"] == "failed" \
                    else ev.get("reason", "blocked")
        reasons[row] = why or f"no finished run yet (run: {row_command(suite, out, row, suite.seeds[0])})"
    return reasons


def _fmt(ms: tuple, best: bool) -> str:
    m, s, n = ms
    if m is None:
        return "-"
    text = f"{m:.3f}" + (f" ± {s:.3f}" if s is not None else "")
    return f"**{text}**" if best else text


def _best(agg: dict, cap: str, metric: str):
    vals = [a[cap][metric][0] for a in agg.values() if a["n"] and a[cap][metric][0] is not None]
    if not vals:
        return None
    return max(vals) if metric in HIGHER_IS_BETTER else min(vals)


def _label(suite: Suite, row: str) -> str:
    """The row's label, ``(starting model)`` added for a row with ``start: true``."""
    spec = suite.rows[row]
    return spec.label + (" (starting model)" if spec.start else "")


def _left_out(a: dict) -> str:
    """Depth-table status of a row none of whose runs counts: all collapsed, or none converged."""
    bad, unconv = a["collapsed"], a["not_converged"]
    if bad and not unconv:
        return f"all {len(bad)} collapsed"
    if unconv:
        return f"none converged ({len(unconv)} not converged" + (f", {len(bad)} collapsed)" if bad else ")")
    return "not run"


def _short(reason: str) -> str:
    return reason.replace(" over the last quarter", "")


def _converged_cell(suite: Suite, per_row: dict) -> str:
    """``yes`` / ``no (reason)`` of the row's runs, seed by seed (``-`` for a seed without a result)."""
    cells = []
    for seed in suite.seeds:
        e = per_row.get(seed)
        if e is None:
            cells.append("-")
        else:
            cells.append("yes" if e.get("converged", True) else f"no ({_short(e.get('reason', ''))})")
    return " / ".join(cells)


def _per_seed_lines(suite: Suite, per: dict, agg: dict) -> list[str]:
    """abs rel (first cap) and VO t_err of every run, seed by seed, collapsed runs and runs that had
    not converged marked, whether each converged (and why not); then the row's abs rel mean, std and
    95 % t interval over the runs that converged and did not collapse."""
    cap = suite.eval.caps[0]
    head = " | ".join(f"seed {s}" for s in suite.seeds)
    lines = ["## Per seed", "", f"abs rel ({cap}) / VO t_err (%) of every run; *collapsed* runs and runs that had "
             "*not converged* (kept out of the means) are marked; *converged* gives each seed's verdict of the "
             "convergence rule. Mean, sample std and the 95 % confidence interval of the mean "
             "(Student's t, n - 1 degrees of freedom) of abs rel over the other runs.", "",
             f"| row | {head} | converged | mean | std | 95 % CI |", "|---|" + "---|" * (len(suite.seeds) + 4)]
    for row in suite.rows:
        cells = []
        for seed in suite.seeds:
            e = per[row].get(seed)
            if e is None:
                cells.append("-")
                continue
            a = e["depth"].get(cap, {}).get("abs_rel")
            t = (e.get("vo") or {}).get("t_err")
            txt = ("-" if a is None else f"{a:.3f}") + ("" if t is None else f" / {t:.1f} %")
            if e.get("collapsed"):
                txt = f"*{txt} collapsed*"
            elif not e.get("converged", True):
                txt = f"*{txt} not converged*"
            cells.append(txt)
        m, sd, _ = agg[row][cap]["abs_rel"]
        half = agg[row][cap].get("abs_rel_ci")
        cells += [_converged_cell(suite, per[row]), "-" if m is None else f"{m:.3f}",
                  "-" if sd is None else f"{sd:.3f}", "-" if half is None else f"[{m - half:.3f}, {m + half:.3f}]"]
        lines.append(f"| {_label(suite, row)} | " + " | ".join(cells) + " |")
    return lines + [""]


def _reference_of(suite: Suite, row: str) -> str:
    """The row ``row`` is compared with: the first of its own ``reference``, ``eval.reference``, the
    row it fine-tunes from (``init_from``) and the first compared row that is not a starting model
    (``start: true``; those are never compared); ``row`` itself when there is none."""
    spec = suite.rows[row]
    compared = suite.compared_rows()
    for cand in (spec.reference, suite.eval.reference, spec.init_from, compared[0] if compared else ""):
        if cand and not suite.rows[cand].start:
            return cand
    return row


def _pairs(suite: Suite) -> list[tuple[str, str]]:
    """``(row, reference)`` of every compared row that has a reference other than itself."""
    return [(r, _reference_of(suite, r)) for r in suite.compared_rows() if _reference_of(suite, r) != r]


def _counted(per_row: dict) -> dict:
    """The runs of a row that enter comparisons: those that converged (see :func:`aggregate`)."""
    return {seed: e for seed, e in per_row.items() if e.get("converged", True)}


def _paired_lines(suite: Suite, per: dict) -> list[str]:
    """Every compared row against its reference row, seed by seed (paired differences of abs rel)."""
    cap = suite.eval.caps[0]
    against = ("the row named in the table (a row's `reference`, else `eval.reference`, else the row it "
               "fine-tunes from, else the first row; never a starting model)")
    lines = ["## Paired differences", "",
             f"abs rel ({cap}) of the row minus that of its reference, {against}, in the same seed, over the seeds "
             "where both runs converged and neither collapsed; negative = better than the reference. The 95 % "
             "interval is Student's t on the differences; *seeds better* counts the seeds in which the row is "
             "better.", "",
             "| row | against | seeds | mean difference | 95 % CI | seeds better | verdict |",
             "|---|---|---|---|---|---|---|"]
    for row, ref in _pairs(suite):
        d = paired_difference(_counted(per[row]), _counted(per[ref]), cap)
        head = f"| {suite.rows[row].label} | {suite.rows[ref].label} |"
        if d is None:
            lines.append(f"{head} 0 | - | - | - | no common seed |")
            continue
        ci = d["ci"]
        if ci is None:
            verdict = "one seed: no interval"
        elif ci[1] < 0:
            verdict = "better (interval below 0)"
        elif ci[0] > 0:
            verdict = "worse (interval above 0)"
        else:
            verdict = "not distinguishable (interval contains 0)"
        lines.append(f"{head} {d['n']} | {d['mean']:+.3f} | "
                     f"{'-' if ci is None else f'[{ci[0]:+.3f}, {ci[1]:+.3f}]'} | {d['better']}/{d['n']} | {verdict} |")
    return lines + [""]


def _convergence_lines(suite: Suite, per: dict, tol: float) -> list[str]:
    """The one-sentence count of runs that had not converged, with the rule; the starting-model note."""
    runs = [e for r in suite.rows for e in per[r].values()]
    bad = sum(1 for e in runs if not e.get("converged", True))
    lines = [f"{bad} of {len(runs)} runs had not converged (rule: {rule_text(suite.eval.caps[0], tol)}). "
             "They are kept out of the means, the bold best values and the paired differences; *Per seed* "
             "says why; the column *not conv.* counts them per row.", ""]
    if any(spec.start for spec in suite.rows.values()):
        lines += ["Rows marked *(starting model)* are the models other rows start from, with fewer iterations "
                  "than the budget: shown, never compared (no bold value, no paired difference).", ""]
    return lines


def _vo_lines(suite: Suite, agg: dict) -> list[str]:
    """The visual odometry table (empty without a row with VO results); best of the compared rows bold."""
    vo_rows = [r for r in suite.rows if agg[r].get("vo")]
    if not vo_rows:
        return []
    info = agg[vo_rows[0]]["vo_info"]
    lengths = info["lengths"]
    lines = ["## Visual odometry", "",
             f"Held-out sequences {', '.join(info['sequences'])}; KITTI segment metric over "
             f"{'lengths ' + ', '.join(f'{x:g}' for x in lengths) + ' m' if isinstance(lengths, list) else '100-800 m'}"
             "; t_err / r_err averaged over sequences per seed, then mean ± std over seeds.", "",
             f"| row | n | t_err (%) | r_err (deg/100 m) | ATE rmse (m) | {PAPER_LABEL['vo']} |",
             "|---|---|---|---|---|---|"]
    ranked = [r for r in vo_rows if not suite.rows[r].start]
    bt = min((agg[r]["vo"]["t_err"][0] for r in ranked if agg[r]["vo"]["t_err"][0] is not None), default=None)
    br = min((agg[r]["vo"]["r_err"][0] for r in ranked if agg[r]["vo"]["r_err"][0] is not None), default=None)
    for r in vo_rows:
        v = agg[r]["vo"]
        p = PAPER_VO.get(r)
        ptxt = " / ".join(f"{a:.2f} % {b:.2f}" for a, b in p.values()) if p else ""
        rank = r in ranked
        lines.append(f"| {_label(suite, r)} | {agg[r]['vo_info']['n_runs']} | "
                     f"{_fmt(v['t_err'], rank and v['t_err'][0] is not None and v['t_err'][0] == bt)} | "
                     f"{_fmt(v['r_err'], rank and v['r_err'][0] is not None and v['r_err'][0] == br)} | "
                     f"{_fmt(v['ate'], False)} | {ptxt} |")
    return lines + [""]


def _depth_lines(suite: Suite, agg: dict, cap: str) -> list[str]:
    """One depth table: per row mean ± std of the runs that count, how many were left out as not
    converged, the best compared row per column bold, the paper's number under its row."""
    src = f"ours ({suite.dataset or 'this suite'})"
    lines = [f"## Depth, {_CAP_TITLE.get(cap, cap)}", "",
             "| row | source | n | not conv. | " + " | ".join(HEADERS) + " |",
             "|---|---|---|---|" + "---|" * len(HEADERS)]
    ranked = {r: agg[r] for r in suite.compared_rows()}
    best = {m: _best(ranked, cap, m) for m in METRICS}
    for row in suite.rows:
        a = agg[row]
        head = f"| {_label(suite, row)} | {src} | {a['n']} | {len(a['not_converged'])} |"
        if a["n"]:
            cells = [_fmt(a[cap][m], row in ranked and best[m] is not None and a[cap][m][0] == best[m])
                     for m in METRICS]
            lines.append(f"{head} " + " | ".join(cells) + " |")
        else:
            lines.append(f"{head} {_left_out(a)} | " + " | ".join([""] * (len(METRICS) - 1)) + " |")
        paper = PAPER_DEPTH.get(cap, {}).get(row)
        if paper:
            lines.append(f"| | *{PAPER_LABEL[cap]}* | | | " + " | ".join(f"*{v:.3f}*" for v in paper) + " |")
    return lines + [""]


def _markdown(suite: Suite, agg: dict, reasons: dict, per: dict | None = None, tol: float = TOL) -> str:
    lines = [f"# Ablation: {suite.name}", ""]
    if suite.description:
        lines += [suite.description.strip(), ""]
    lines += [f"Suite `{suite.path}`; seeds {', '.join(map(str, suite.seeds))}. Our rows: mean ± std over the "
              "finished seeds that converged (sample std, n - 1; no std for one seed); **bold** = best of our rows per column "
              "(lower is better, except a1-a3). The paper's rows are its own KITTI numbers (Zhan et al. "
              "2018, Section 4), for reference only: they are not comparable with another dataset.", ""]
    if suite.overrides:
        lines += ["Suite overrides of this report: " + " ".join(f"`--set {o}`" for o in suite.overrides) + ".", ""]
    if per is not None:
        lines += _convergence_lines(suite, per, tol)
    for cap in suite.eval.caps:
        lines += _depth_lines(suite, agg, cap)
    lines += _vo_lines(suite, agg)
    if per is not None:
        lines += _per_seed_lines(suite, per, agg)
        if _pairs(suite):
            lines += _paired_lines(suite, per)
    collapsed = [(r, seed, why) for r in suite.rows for seed, why in agg[r]["collapsed"].items()]
    if collapsed:
        lines += ["## Collapsed runs", "", "Kept out of the means and standard deviations above:", ""]
        lines += [f"- {suite.rows[r].label} (`{r}`), seed {seed}: {why}" for r, seed, why in collapsed] + [""]
    if reasons:
        lines += ["## Rows without a result", ""]
        lines += [f"- {suite.rows[r].label} (`{r}`): " +
                  ("" if agg[r]["collapsed"] or agg[r]["not_converged"] else "not run: ") + why
                  for r, why in reasons.items()]
        lines.append("")
    lines += ["![abs rel per row](abs_rel.png)", "", "![learning curves](learning_curves.png)", ""]
    return "\n".join(lines)


def _csv(suite: Suite, agg: dict, reasons: dict) -> str:
    cols = ["table", "row", "label", "source", "n"] + [c for m in METRICS for c in (m, m + "_std")] + \
        ["t_err", "t_err_std", "r_err", "r_err_std", "status", "not_converged"]
    lines = [",".join(cols)]

    def num(x):
        return "" if x is None else repr(float(x))

    for cap in suite.eval.caps:
        for row, spec in suite.rows.items():
            a = agg[row]
            vals = [num(v) for m in METRICS for v in a[cap][m][:2]]
            status = "ok" if a["n"] else "not run: " + reasons.get(row, "")
            lines.append(",".join([cap, row, _q(spec.label), "ours", str(a["n"])] + vals + [""] * 4 +
                                  [_q(status), str(len(a["not_converged"]))]))
            paper = PAPER_DEPTH.get(cap, {}).get(row)
            if paper:
                lines.append(",".join([cap, row, _q(spec.label), _q(PAPER_LABEL[cap]), ""] +
                                      [c for v in paper for c in (num(v), "")] + [""] * 4 + ["reference", ""]))
    for row, spec in suite.rows.items():
        v = agg[row].get("vo")
        if v:
            lines.append(",".join(["vo", row, _q(spec.label), "ours", str(agg[row]["vo_info"]["n_runs"])] +
                                  [""] * (2 * len(METRICS)) + [num(v["t_err"][0]), num(v["t_err"][1]),
                                                               num(v["r_err"][0]), num(v["r_err"][1]), "ok",
                                                               str(len(agg[row]["not_converged"]))]))
    return "\n".join(lines) + "\n"


def _q(text: str) -> str:
    text = str(text)
    return '"' + text.replace('"', '""') + '"' if any(c in text for c in ',"\n') else text


def _plot(suite: Suite, agg: dict, path: Path) -> None:
    cap = "cap50" if "cap50" in suite.eval.caps else suite.eval.caps[0]
    rows = list(suite.rows)
    means = [agg[r][cap]["abs_rel"][0] for r in rows]
    stds = [agg[r][cap].get("abs_rel_ci") or 0.0 for r in rows]  # 95 % interval half-widths
    fig = new_figure(max(6.0, 0.9 * len(rows)), 4.0)
    ax = fig.add_subplot(1, 1, 1)
    xs = list(range(len(rows)))
    ax.bar(xs, [m if m is not None else 0.0 for m in means], yerr=stds, capsize=4, color="tab:blue", alpha=0.8)
    top = max([m + s for m, s in zip(means, stds) if m is not None] or [1.0])
    for x, m, r in zip(xs, means, rows):
        n_bad, n_unconv = len(agg[r]["collapsed"]), len(agg[r]["not_converged"])
        if m is None:
            text = "all runs collapsed" if n_bad and not n_unconv else "none converged" if n_unconv else "not run"
            ax.text(x, 0.02 * top, text, rotation=90, ha="center", va="bottom", fontsize=8)
        elif n_bad or n_unconv:  # the bar is the mean of the other runs
            text = ", ".join(t for t in (f"{n_bad} collapsed" if n_bad else "",
                                         f"{n_unconv} not converged" if n_unconv else "") if t)
            ax.text(x, 0.02 * top, text, rotation=90, ha="center", va="bottom", fontsize=8, color="white")
    ax.set_xticks(xs)
    ax.set_xticklabels([_label(suite, r) for r in rows], rotation=35, ha="right")
    ax.set_ylabel(f"abs rel ({cap})")
    ax.set_title(f"{suite.name}: abs rel per row, mean and 95 % CI over the converged seeds that did not collapse",
                 fontsize=10)
    ax.grid(True, axis="y", alpha=0.3)
    save_figure(fig, path)


def curve_band(curves) -> tuple | None:
    """The seeds' curves of one row, each ``[[x, value], ...]`` sorted by x -> ``(xs, mean, lo, hi)``
    (1-D arrays): on the x common to every seed when there are at least two, else on every seed's x
    inside the range all of them cover (else on all of them), each curve interpolated linearly
    (held constant past its ends); lo / hi = the seeds' minimum / maximum. None without a point."""
    curves = [np.asarray(c, dtype=float) for c in curves if len(c)]
    if not curves:
        return None
    common = sorted(set.intersection(*[set(c[:, 0]) for c in curves]))
    if len(common) >= 2 or len(curves) == 1:
        xs = np.asarray(common if len(curves) > 1 else curves[0][:, 0])
    else:
        every = np.unique(np.concatenate([c[:, 0] for c in curves]))
        lo, hi = max(c[0, 0] for c in curves), min(c[-1, 0] for c in curves)
        inside = every[(every >= lo) & (every <= hi)]
        xs = inside if len(inside) else every
    vals = np.stack([np.interp(xs, c[:, 0], c[:, 1]) for c in curves])
    return xs, vals.mean(axis=0), vals.min(axis=0), vals.max(axis=0)


def _curve_groups(suite: Suite) -> list[list[str]]:
    """The rows in suite order, a new group opened by every compared row trained from random init
    (a baseline and the rows that follow it share a panel of ``learning_curves.png``)."""
    groups: list[list[str]] = []
    for row, spec in suite.rows.items():
        if not groups or (not spec.init_from and not spec.start):
            groups.append([])
        groups[-1].append(row)
    return groups


def _plot_curves(suite: Suite, per: dict, path: Path) -> None:
    """``learning_curves.png``: abs rel (first cap) and, when any run has VO records, t_err of the
    validation against iterations from random initialisation, one column of panels per group of
    rows (:func:`_curve_groups`); per row the mean over its seeds (starting models dashed; one
    colour per row in both panels) and the seeds' range shaded."""
    metrics = [("curve", f"abs rel ({suite.eval.caps[0]})")]
    if any("t_err_curve" in e for r in per for e in per[r].values()):
        metrics.append(("t_err_curve", "VO t_err (%)"))
    groups = _curve_groups(suite)
    fig = new_figure(6.5 * len(groups), 3.6 * len(metrics) + 1.2)
    for j, group in enumerate(groups):
        for i, (key, ylabel) in enumerate(metrics):
            ax = fig.add_subplot(len(metrics), len(groups), i * len(groups) + j + 1)
            drawn = 0
            for k, row in enumerate(group):
                runs = [e.get(key) or [] for e in per[row].values()]
                band = curve_band(runs)
                if band is None:
                    continue
                xs, mean, lo, hi = band
                color = f"C{k % 10}"
                ax.plot(xs, mean, "--" if suite.rows[row].start else "-", color=color,
                        marker="." if len(xs) < 3 else None, lw=1.5,
                        label=f"{_label(suite, row)} ({sum(1 for c in runs if c)} seeds)")
                ax.fill_between(xs, lo, hi, color=color, alpha=0.15, lw=0)
                drawn += 1
            if drawn:
                ax.legend(fontsize=7, loc="upper right")
            else:
                ax.text(0.5, 0.5, "no validation curve", transform=ax.transAxes, ha="center", va="center")
            ax.set_xlabel("iterations from random initialisation")
            ax.set_ylabel(ylabel)
            ax.grid(True, alpha=0.3)
    fig.suptitle(f"{suite.name}: held-out validation, mean over the seeds and their range (min..max)", fontsize=10)
    save_figure(fig, path)


def _paired_json(suite: Suite, per: dict) -> dict:
    cap = suite.eval.caps[0]
    return {"cap": cap, "metric": "abs_rel",
            "rows": {r: {"against": ref, **(paired_difference(_counted(per[r]), _counted(per[ref]), cap) or {"n": 0})}
                     for r, ref in _pairs(suite)}}


def write_report(suite: Suite, out, p: Plan | None = None, tol: float = TOL) -> list[str]:  # noqa: ARG001
    """Gather the results under ``out`` and write the report files (report.md / .csv / .json,
    abs_rel.png, learning_curves.png); returns their paths. ``tol``: the convergence rule's
    tolerance (:mod:`featrecon.ablation.convergence`); ``p`` is kept for callers."""
    out = Path(out)
    per = collect(suite, out, tol)
    agg = {row: aggregate(per[row], suite.eval.caps) for row in suite.rows}
    reasons = _reasons(suite, out, agg)
    paths = [out / "report.md", out / "report.csv", out / "report.json", out / "abs_rel.png",
             out / "learning_curves.png"]
    atomic_write_text(paths[0], _markdown(suite, agg, reasons, per, tol))
    atomic_write_text(paths[1], _csv(suite, agg, reasons))
    atomic_write_text(paths[2], json.dumps({"suite": str(suite.path), "name": suite.name, "seeds": suite.seeds,
                                            "per_seed": {r: {str(s): e for s, e in v.items()} for r, v in per.items()},
                                            "aggregate": agg, "not_run": reasons,
                                            "paired": _paired_json(suite, per),
                                            "convergence": {"tol": tol, "rule": rule_text(suite.eval.caps[0], tol)}},
                                           indent=2, default=str) + "\n")
    _plot(suite, agg, paths[3])
    _plot_curves(suite, per, paths[4])
    return [str(x) for x in paths]
