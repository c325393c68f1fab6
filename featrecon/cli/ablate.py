"""``featrecon ablate``: train and evaluate every row x seed of an ablation suite, then report.

``featrecon ablate --suite configs/ablation/SUITE.yaml --out DIR [--rows a,b] [--seeds 0,1] [--jobs N]
[--report-only] [--set SUITE.KEY=VALUE ...]``

Runs go to ``DIR/runs/<row>/seed<k>/``, dependency artefacts (descriptors, pseudo ground
truth, rendered ground truth) to ``DIR/deps/<name>/``, step logs to ``DIR/logs/``, the event
log to ``DIR/ablation_log.jsonl`` and the report to ``DIR/report.md|csv|json``,
``DIR/abs_rel.png`` and ``DIR/learning_curves.png``. Finished runs are skipped, interrupted ones
resumed; ``--rows R --seeds K`` runs one (row, seed) on its own (``DIR/commands.txt`` lists them
all). ``--set`` changes dotted keys of the SUITE file (e.g. ``--set
artifacts.imagenet.path=W.pt``), not of a run config; ``KEY+=VALUE`` appends to a list, so
``--set set+=loss.out_of_view=live`` adds a run config override to every run. ``--step ID``
(internal) executes one planned step in this process.
"""
from __future__ import annotations
from featrecon.commands import positive_float, positive_int
from featrecon.errors import ConfigError

NAME = "ablate"
HELP = "run an ablation suite (rows x seeds + dependencies), evaluate every run, write the report"


EXAMPLE = "featrecon ablate --suite configs/ablation/synthetic_quick.yaml --out runs/ablation_quick --jobs 2"
SET_HELP = ("override a key of the SUITE file, e.g. --set seeds=[0] or --set set+=train.steps=20 (a run config "
            "value for every row); repeatable")


def add_arguments(p) -> None:
    p.add_argument("--suite", required=True, metavar="SUITE.yaml", help="suite file (configs/ablation/*.yaml)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder (runs, deps, logs, report)")
    p.add_argument("--rows", metavar="A,B", help="only these rows (comma-separated; default: all rows of the suite)")
    p.add_argument("--seeds", metavar="S,T",
                   help="only these seeds (comma-separated seed values of the suite; default: all)")
    p.add_argument("--jobs", type=positive_int, default=1, metavar="N", help="steps run in parallel processes (default 1)")
    p.add_argument("--report-only", action="store_true", help="only gather the existing results into the report")
    p.add_argument("--progress-every", type=positive_float, default=15.0, metavar="S",
                   help="seconds between progress lines of running steps (default 15)")
    p.add_argument("--step", metavar="ID", help=argparse_suppress())
    p.add_argument("--threads", type=positive_int, default=None, metavar="K", help=argparse_suppress())


def argparse_suppress():
    import argparse

    return argparse.SUPPRESS


def _list(text: str | None, what: str, cast=str) -> list | None:
    if not text:
        return None
    try:
        return [cast(x.strip()) for x in text.split(",") if x.strip()]
    except ValueError:
        raise ConfigError(f"--{what} {text}: expected a comma-separated list of integers") from None


def run(args) -> int:
    # lazy: keeps featrecon --help free of torch (the ablation steps import torch and the trainer)
    from featrecon.ablation.planner import plan
    from featrecon.ablation.suite import load_suite

    suite = load_suite(args.suite, args.overrides)
    if args.jobs < 1:
        raise ConfigError(f"--jobs {args.jobs}: must be >= 1")
    if args.step:
        from featrecon.ablation.steps import execute_step

        full = plan(suite).by_id()
        if args.step not in full:
            raise ConfigError(f"--step {args.step}: not a step of {suite.path} (e.g. {next(iter(full))})")
        return execute_step(suite, args.out, full[args.step], threads=args.threads)
    rows, seeds = _list(args.rows, "rows"), _list(args.seeds, "seeds", int)
    if args.report_only:
        from featrecon.ablation.report import write_report

        from featrecon.ablation.runner import refuse_stale

        refuse_stale(suite, args.out, plan(suite, rows, seeds).steps)  # plan() also validates --rows/--seeds
        for f in write_report(suite, args.out):
            print(f"wrote {f}")
        return 0
    from featrecon.ablation.runner import run_suite

    return run_suite(suite, args.out, rows, seeds, jobs=args.jobs, progress_every=args.progress_every,
                     echo=lambda s: print(s, flush=True))
