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
"""
from __future__ import annotations

import json
import math
from pathlib import Path

from featrecon.ablation.log import read_log
from featrecon.ablation.paper import PAPER_DEPTH, PAPER_LABEL, PAPER_VO
from featrecon.ablation.planner import Plan, plan, row_command, run_dir, run_id
from featrecon.ablation.suite import Suite
from featrecon.evaluation.plots import _figure, _save
from featrecon.io import atomic_write_text

__all__ = ["mean_std", "mean_ci", "t975", "paired_difference", "collect", "aggregate", "write_report",
           "HIGHER_IS_BETTER", "METRICS"]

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


def collect(suite: Suite, out) -> dict:
    """``{row: {seed: {"depth": {cap: {metric: v}}, "vo": {"t_err", "r_err", "sequences"} | None}}}``."""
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
            per[seed] = entry
        res[row] = per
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
    """One row's per-seed results -> ``{"n", "seeds", "collapsed", cap: {metric: (mean, std, n)}, "vo": {...}}``.

    Collapsed runs (:func:`_collapse_reason`) are kept out of the means and listed under
    ``collapsed`` (seed -> reason).
    """
    collapsed = {seed: e["collapsed"] for seed, e in per_seed.items() if e.get("collapsed")}
    per_seed = {seed: e for seed, e in per_seed.items() if seed not in collapsed}
    out = {"n": len(per_seed), "seeds": sorted(per_seed), "collapsed": collapsed}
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
        if agg[row]["collapsed"]:
            reasons[row] = f"every finished run collapsed ({len(agg[row]['collapsed'])}; see Collapsed runs)"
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


def _per_seed_lines(suite: Suite, per: dict, agg: dict) -> list[str]:
    """abs rel (first cap) and VO t_err of every run, seed by seed, collapsed runs marked; then the
    row's abs rel mean, std and 95 % t interval over the runs that did not collapse."""
    cap = suite.eval.caps[0]
    head = " | ".join(f"seed {s}" for s in suite.seeds)
    lines = ["## Per seed", "", f"abs rel ({cap}) / VO t_err (%) of every run; *collapsed* runs (kept out of the "
             "means) are marked. Mean, sample std and the 95 % confidence interval of the mean "
             "(Student's t, n - 1 degrees of freedom) of abs rel over the other runs.", "",
             f"| row | {head} | mean | std | 95 % CI |", "|---|" + "---|" * (len(suite.seeds) + 3)]
    for row, spec in suite.rows.items():
        cells = []
        for seed in suite.seeds:
            e = per[row].get(seed)
            if e is None:
                cells.append("-")
                continue
            a = e["depth"].get(cap, {}).get("abs_rel")
            t = (e.get("vo") or {}).get("t_err")
            txt = ("-" if a is None else f"{a:.3f}") + ("" if t is None else f" / {t:.1f} %")
            cells.append(f"*{txt} collapsed*" if e.get("collapsed") else txt)
        m, sd, _ = agg[row][cap]["abs_rel"]
        half = agg[row][cap].get("abs_rel_ci")
        cells += ["-" if m is None else f"{m:.3f}", "-" if sd is None else f"{sd:.3f}",
                  "-" if half is None else f"[{m - half:.3f}, {m + half:.3f}]"]
        lines.append(f"| {spec.label} | " + " | ".join(cells) + " |")
    return lines + [""]


def _reference_of(suite: Suite, row: str) -> str:
    """The row ``row`` is compared with: its own ``reference``, else ``eval.reference``, else the
    row it fine-tunes from (``init_from``), else the first row."""
    spec = suite.rows[row]
    return spec.reference or suite.eval.reference or spec.init_from or next(iter(suite.rows))


def _paired_lines(suite: Suite, per: dict) -> list[str]:
    """Every row against its reference row, seed by seed (paired differences of abs rel)."""
    cap = suite.eval.caps[0]
    against = ("the row named in the table (a row's `reference`, else `eval.reference`, else the row it "
               "fine-tunes from, else the first row)")
    lines = ["## Paired differences", "",
             f"abs rel ({cap}) of the row minus that of its reference, {against}, in the same seed, over the seeds "
             "where neither run collapsed; negative = better than the reference. The 95 % interval is Student's t "
             "on the differences; *seeds better* counts the seeds in which the row is better.", "",
             "| row | against | seeds | mean difference | 95 % CI | seeds better | verdict |",
             "|---|---|---|---|---|---|---|"]
    for row, spec in suite.rows.items():
        ref = _reference_of(suite, row)
        if row == ref:
            continue
        d = paired_difference(per[row], per[ref], cap)
        head = f"| {spec.label} | {suite.rows[ref].label} |"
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


def _markdown(suite: Suite, agg: dict, reasons: dict, per: dict | None = None) -> str:
    src = f"ours ({suite.dataset or 'this suite'})"
    lines = [f"# Ablation: {suite.name}", ""]
    if suite.description:
        lines += [suite.description.strip(), ""]
    lines += [f"Suite `{suite.path}`; seeds {', '.join(map(str, suite.seeds))}. Our rows: mean ± std over the "
              "finished seeds (sample std, n - 1; no std for one seed); **bold** = best of our rows per column "
              "(lower is better, except a1-a3). The paper's rows are its own KITTI numbers (Zhan et al. "
              "2018, Section 4), for reference only: they are not comparable with another dataset.", ""]
    if suite.overrides:
        lines += ["Suite overrides of this report: " + " ".join(f"`--set {o}`" for o in suite.overrides) + ".", ""]
    for cap in suite.eval.caps:
        lines += [f"## Depth, {_CAP_TITLE.get(cap, cap)}", "",
                  "| row | source | n | " + " | ".join(HEADERS) + " |", "|---|---|---|" + "---|" * len(HEADERS)]
        best = {m: _best(agg, cap, m) for m in METRICS}
        for row, spec in suite.rows.items():
            a = agg[row]
            if a["n"]:
                cells = [_fmt(a[cap][m], best[m] is not None and a[cap][m][0] == best[m]) for m in METRICS]
                lines.append(f"| {spec.label} | {src} | {a['n']} | " + " | ".join(cells) + " |")
            else:
                status = f"all {len(a['collapsed'])} collapsed" if a["collapsed"] else "not run"
                lines.append(f"| {spec.label} | {src} | 0 | {status} | " + " | ".join([""] * (len(METRICS) - 1)) + " |")
            paper = PAPER_DEPTH.get(cap, {}).get(row)
            if paper:
                lines.append(f"| | *{PAPER_LABEL[cap]}* | | " + " | ".join(f"*{v:.3f}*" for v in paper) + " |")
        lines.append("")
    vo_rows = [r for r in suite.rows if agg[r].get("vo")]
    if vo_rows:
        info = agg[vo_rows[0]]["vo_info"]
        lengths = info["lengths"]
        lines += ["## Visual odometry", "",
                  f"Held-out sequences {', '.join(info['sequences'])}; KITTI segment metric over "
                  f"{'lengths ' + ', '.join(f'{x:g}' for x in lengths) + ' m' if isinstance(lengths, list) else '100-800 m'}"
                  "; t_err / r_err averaged over sequences per seed, then mean ± std over seeds.", "",
                  f"| row | n | t_err (%) | r_err (deg/100 m) | ATE rmse (m) | {PAPER_LABEL['vo']} |", "|---|---|---|---|---|---|"]
        bt = min((agg[r]["vo"]["t_err"][0] for r in vo_rows if agg[r]["vo"]["t_err"][0] is not None), default=None)
        br = min((agg[r]["vo"]["r_err"][0] for r in vo_rows if agg[r]["vo"]["r_err"][0] is not None), default=None)
        for r in vo_rows:
            v = agg[r]["vo"]
            p = PAPER_VO.get(r)
            ptxt = " / ".join(f"{a:.2f} % {b:.2f}" for a, b in p.values()) if p else ""
            lines.append(f"| {suite.rows[r].label} | {agg[r]['vo_info']['n_runs']} | "
                         f"{_fmt(v['t_err'], v['t_err'][0] is not None and v['t_err'][0] == bt)} | "
                         f"{_fmt(v['r_err'], v['r_err'][0] is not None and v['r_err'][0] == br)} | "
                         f"{_fmt(v['ate'], False)} | {ptxt} |")
        lines.append("")
    if per is not None:
        lines += _per_seed_lines(suite, per, agg)
        if len(suite.rows) > 1:
            lines += _paired_lines(suite, per)
    collapsed = [(r, seed, why) for r in suite.rows for seed, why in agg[r]["collapsed"].items()]
    if collapsed:
        lines += ["## Collapsed runs", "", "Kept out of the means and standard deviations above:", ""]
        lines += [f"- {suite.rows[r].label} (`{r}`), seed {seed}: {why}" for r, seed, why in collapsed] + [""]
    if reasons:
        lines += ["## Rows without a result", ""]
        lines += [f"- {suite.rows[r].label} (`{r}`): " + ("" if agg[r]["collapsed"] else "not run: ") + why
                  for r, why in reasons.items()]
        lines.append("")
    lines += ["![abs rel per row](abs_rel.png)", ""]
    return "\n".join(lines)


def _csv(suite: Suite, agg: dict, reasons: dict) -> str:
    cols = ["table", "row", "label", "source", "n"] + [c for m in METRICS for c in (m, m + "_std")] + \
        ["t_err", "t_err_std", "r_err", "r_err_std", "status"]
    lines = [",".join(cols)]

    def num(x):
        return "" if x is None else repr(float(x))

    for cap in suite.eval.caps:
        for row, spec in suite.rows.items():
            a = agg[row]
            vals = [num(v) for m in METRICS for v in a[cap][m][:2]]
            status = "ok" if a["n"] else "not run: " + reasons.get(row, "")
            lines.append(",".join([cap, row, _q(spec.label), "ours", str(a["n"])] + vals + [""] * 4 + [_q(status)]))
            paper = PAPER_DEPTH.get(cap, {}).get(row)
            if paper:
                lines.append(",".join([cap, row, _q(spec.label), _q(PAPER_LABEL[cap]), ""] +
                                      [c for v in paper for c in (num(v), "")] + [""] * 4 + ["reference"]))
    for row, spec in suite.rows.items():
        v = agg[row].get("vo")
        if v:
            lines.append(",".join(["vo", row, _q(spec.label), "ours", str(agg[row]["vo_info"]["n_runs"])] +
                                  [""] * (2 * len(METRICS)) + [num(v["t_err"][0]), num(v["t_err"][1]),
                                                               num(v["r_err"][0]), num(v["r_err"][1]), "ok"]))
    return "\n".join(lines) + "\n"


def _q(text: str) -> str:
    text = str(text)
    return '"' + text.replace('"', '""') + '"' if any(c in text for c in ',"\n') else text


def _plot(suite: Suite, agg: dict, path: Path) -> None:
    cap = "cap50" if "cap50" in suite.eval.caps else suite.eval.caps[0]
    rows = list(suite.rows)
    means = [agg[r][cap]["abs_rel"][0] for r in rows]
    stds = [agg[r][cap].get("abs_rel_ci") or 0.0 for r in rows]  # 95 % interval half-widths
    fig = _figure(max(6.0, 0.9 * len(rows)), 4.0)
    ax = fig.add_subplot(1, 1, 1)
    xs = list(range(len(rows)))
    ax.bar(xs, [m if m is not None else 0.0 for m in means], yerr=stds, capsize=4, color="tab:blue", alpha=0.8)
    top = max([m + s for m, s in zip(means, stds) if m is not None] or [1.0])
    for x, m, r in zip(xs, means, rows):
        n_bad = len(agg[r]["collapsed"])
        if m is None:
            ax.text(x, 0.02 * top, "all runs collapsed" if n_bad else "not run", rotation=90, ha="center",
                    va="bottom", fontsize=8)
        elif n_bad:  # the bar is the mean of the other runs
            ax.text(x, 0.02 * top, f"{n_bad} collapsed", rotation=90, ha="center", va="bottom", fontsize=8,
                    color="white")
    ax.set_xticks(xs)
    ax.set_xticklabels([suite.rows[r].label for r in rows], rotation=35, ha="right")
    ax.set_ylabel(f"abs rel ({cap})")
    ax.set_title(f"{suite.name}: abs rel per row, mean and 95 % CI over the seeds that did not collapse",
                 fontsize=10)
    ax.grid(True, axis="y", alpha=0.3)
    _save(fig, path)


def _paired_json(suite: Suite, per: dict) -> dict:
    cap = suite.eval.caps[0]
    return {"cap": cap, "metric": "abs_rel",
            "rows": {r: {"against": _reference_of(suite, r),
                         **(paired_difference(per[r], per[_reference_of(suite, r)], cap) or {"n": 0})}
                     for r in suite.rows if _reference_of(suite, r) != r}}


def write_report(suite: Suite, out, p: Plan | None = None) -> list[str]:  # noqa: ARG001 - plan kept for callers
    """Gather the results under ``out`` and write the four report files; returns their paths."""
    out = Path(out)
    per = collect(suite, out)
    agg = {row: aggregate(per[row], suite.eval.caps) for row in suite.rows}
    reasons = _reasons(suite, out, agg)
    paths = [out / "report.md", out / "report.csv", out / "report.json", out / "abs_rel.png"]
    atomic_write_text(paths[0], _markdown(suite, agg, reasons, per))
    atomic_write_text(paths[1], _csv(suite, agg, reasons))
    atomic_write_text(paths[2], json.dumps({"suite": str(suite.path), "name": suite.name, "seeds": suite.seeds,
                                            "per_seed": {r: {str(s): e for s, e in v.items()} for r, v in per.items()},
                                            "aggregate": agg, "not_run": reasons,
                                            "paired": _paired_json(suite, per)}, indent=2, default=str) + "\n")
    _plot(suite, agg, paths[3])
    return [str(x) for x in paths]
