"""Run a planned suite: every step in its own ``python -m featrecon ablate --step ID`` process.

Up to ``jobs`` steps run at once, each as a subprocess (a crash or kill of one never
takes down the others; a failed step only blocks the steps that need it), with
``torch`` threads = CPU count // jobs (``--threads``, ``OMP_NUM_THREADS``). Output of a
step goes to ``OUT/logs/<step>.log``; the runner prints one line per started/finished
step, a progress line per running step every ``progress_every`` seconds (training step
counts from its ``metrics.jsonl``, elapsed time) and a final summary. Finished steps are
skipped without starting a process. On Linux each child gets SIGTERM when the runner
dies (even by SIGKILL): the trainer then saves ``latest.pt`` and the next invocation
resumes it. ``OUT/commands.txt`` lists the command that runs each (row, seed) on its own
(for a cluster scheduler); a step whose dependencies are missing builds them first.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from featrecon.ablation.log import log_event, read_log
from featrecon.ablation.planner import Plan, dep_dir, plan, row_command, run_dir, suite_set_args
from featrecon.ablation.report import write_report
from featrecon.ablation.steps import stale_runs, step_complete
from featrecon.ablation.suite import Suite
from featrecon.errors import FeatreconError
from featrecon.io import atomic_write_text

__all__ = ["run_suite", "step_command", "row_command", "threads_per_job", "read_log"]


def threads_per_job(jobs: int) -> int:
    return max(1, (os.cpu_count() or 1) // max(int(jobs), 1))


def step_command(suite: Suite, out, sid: str, threads: int) -> list[str]:
    """argv of the subprocess that executes step ``sid`` only."""
    return [sys.executable, "-m", "featrecon", "ablate", "--suite", str(suite.path), "--out", str(out),
            "--step", sid, "--threads", str(threads)] + suite_set_args(suite)


def _fmt_time(s: float) -> str:
    s = int(round(s))
    return f"{s // 3600}h{s % 3600 // 60:02d}m{s % 60:02d}s" if s >= 3600 else f"{s // 60}m{s % 60:02d}s"


def _tail_json(path: Path) -> dict | None:
    try:
        with open(path, "rb") as f:
            f.seek(0, os.SEEK_END)
            f.seek(max(f.tell() - 4096, 0))
            lines = f.read().decode(errors="replace").splitlines()
        for line in reversed(lines):
            try:
                return json.loads(line)
            except ValueError:
                continue
    except OSError:
        pass
    return None


def _total_steps(folder: Path, step) -> int | None:
    """The step budget a training folder records: ``total_steps`` of its latest run.json invocation
    (written by every trainer, :func:`featrecon.training.loop.start_run`), else, for a training run,
    ``train.steps`` of its config.yaml."""
    try:
        inv = json.loads((folder / "run.json").read_text())["invocations"][-1]
        if inv.get("total_steps") is not None:
            return int(inv["total_steps"])
    except (OSError, ValueError, KeyError, IndexError, TypeError):
        pass
    if step.kind != "run":
        return None
    import yaml

    try:
        return int(yaml.safe_load((folder / "config.yaml").read_text())["train"]["steps"])
    except (OSError, ValueError, KeyError, TypeError, AttributeError, yaml.YAMLError):
        return None


def _progress(suite: Suite, out, step) -> str:
    folder = run_dir(out, step.row, step.seed) if step.kind == "run" else dep_dir(out, step.artifact)
    rec = _tail_json(folder / "metrics.jsonl")
    total = _total_steps(folder, step)
    if rec and "step" in rec:
        return f"step {rec['step']}/{total if total is not None else '?'}"
    return "starting" if step.kind in ("run", "command") else "building"


def _child_setup() -> None:  # pragma: no cover - runs in the child before exec
    try:
        import ctypes

        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        pass


def _result_line(out, step) -> str:
    if step.kind != "run":
        try:
            info = json.loads((dep_dir(out, step.artifact) / "artifact.json").read_text())
            return f" -> {info['output']}"
        except (OSError, ValueError, KeyError):
            return ""
    try:
        m = json.loads((run_dir(out, step.row, step.seed) / "eval_depth" / "metrics.json").read_text())
        cap = next(c for c in ("cap50", "cap80") if c in m)
        return f": abs_rel ({cap}) {m[cap]['abs_rel']:.4f}"
    except (OSError, ValueError, KeyError, StopIteration, TypeError):
        return ""


def _write_commands(suite: Suite, out, p: Plan) -> Path:
    lines = [f"# one (row, seed) per line; each builds its missing dependencies first ({suite.path})"]
    lines += [row_command(suite, out, r, s) for r in p.rows for s in p.seeds]
    path = Path(out) / "commands.txt"
    atomic_write_text(path, "\n".join(lines) + "\n")
    return path


def refuse_stale(suite: Suite, out, steps) -> None:
    """FeatreconError when a run folder holds a run of another config than the suite now gives it."""
    stale = stale_runs(suite, out, steps)
    if stale:
        more = f" (and {len(stale) - 1} more)" if len(stale) > 1 else ""
        raise FeatreconError(f"{stale[0]}{more}: this folder holds a run of another config than the suite now "
                             "gives it; delete the folder to train it again, or use another --out")


def run_suite(suite: Suite, out, rows=None, seeds=None, jobs: int = 1, progress_every: float = 15.0,
              echo=print, report: bool = True) -> int:
    """Plan, skip finished steps, run the rest with ``jobs`` processes, write the report.

    Returns 0 when every runnable step finished, 1 when some failed (their dependents are
    reported as not run), 130/143 when interrupted.
    """
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    p = plan(suite, rows, seeds)
    refuse_stale(suite, out, p.steps)
    threads = threads_per_job(jobs)
    log_event(out, "suite", "suite_start", suite=str(suite.path), overrides=suite.overrides, rows=p.rows,
              seeds=p.seeds, jobs=jobs)
    cmds = _write_commands(suite, out, p)
    status: dict[str, str] = {}
    reason: dict[str, str] = {}
    elapsed: dict[str, float] = {}
    for st in p.steps:
        if st.blocked:
            status[st.id], reason[st.id] = "not run", st.blocked
        elif step_complete(suite, out, st):
            status[st.id] = "complete"
            log_event(out, st.id, "skip", reason="complete")
    n_todo = sum(1 for st in p.steps if st.id not in status)
    echo(f"ablate {suite.name}: {len(p.steps)} steps ({len(p.rows)} rows x {len(p.seeds)} seeds + dependencies): "
         f"{sum(v == 'complete' for v in status.values())} already complete, "
         f"{sum(v == 'not run' for v in status.values())} not runnable, {n_todo} to run with {jobs} job(s) x "
         f"{threads} thread(s)")
    echo(f"single runs: {cmds} (e.g. {row_command(suite, out, p.rows[0], p.seeds[0])})")
    for st in p.steps:
        if status.get(st.id) == "not run" and st.selected:
            echo(f"  not run {st.id}: {reason[st.id]}")
    running: dict[str, tuple] = {}
    stop: list[int] = []
    old = {s: signal.signal(s, lambda signum, frame: stop.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    (out / "logs").mkdir(exist_ok=True)
    done_count, t_suite, last_progress = 0, time.time(), time.time()
    by_id = p.by_id()
    try:
        while True:
            for st in p.steps:  # propagate failures to dependents
                if st.id not in status:
                    bad = [d for d in st.deps if status.get(d) in ("failed", "not run")]
                    if bad:
                        status[st.id], reason[st.id] = "not run", f"dependency {bad[0]} " + \
                            ("failed" if status[bad[0]] == "failed" else f"not run ({reason[bad[0]]})")
                        log_event(out, st.id, "blocked", reason=reason[st.id])
            ready = [st for st in p.steps if st.id not in status and st.id not in running
                     and all(status.get(d) in ("complete", "done") for d in st.deps)]
            while ready and len(running) < jobs and not stop:
                st = ready.pop(0)
                logf = open(out / "logs" / (st.id.replace("/", "__") + ".log"), "ab")
                proc = subprocess.Popen(step_command(suite, out, st.id, threads), stdout=logf, stderr=subprocess.STDOUT,
                                        env={**os.environ, "OMP_NUM_THREADS": str(threads),
                                             "MKL_NUM_THREADS": str(threads)},
                                        preexec_fn=_child_setup if sys.platform.startswith("linux") else None)
                running[st.id] = (proc, time.time(), logf)
                log_event(out, st.id, "start", child=proc.pid)
                echo(f"[{done_count + len(running)}/{n_todo}] start {st.id} (pid {proc.pid}, log {logf.name})")
            if not running:
                break
            time.sleep(0.3)
            for sid, (proc, t0, logf) in list(running.items()):
                rc = proc.poll()
                if rc is None:
                    continue
                logf.close()
                del running[sid]
                done_count += 1
                elapsed[sid] = time.time() - t0
                if rc == 0:
                    status[sid] = "done"
                    log_event(out, sid, "done", seconds=elapsed[sid])
                    echo(f"[{done_count}/{n_todo}] done {sid} in {_fmt_time(elapsed[sid])}"
                         f"{_result_line(out, by_id[sid])}")
                else:
                    status[sid], reason[sid] = "failed", f"exit status {rc}, log {logf.name}"
                    log_event(out, sid, "failed", rc=rc, log=logf.name)
                    echo(f"[{done_count}/{n_todo}] FAILED {sid} (exit {rc}); see {logf.name}")
            if stop:
                for proc, _, _ in running.values():
                    proc.send_signal(signal.SIGTERM)
                for sid, (proc, _, logf) in running.items():
                    proc.wait()
                    logf.close()
                    status[sid], reason[sid] = "interrupted", "interrupted"
                running.clear()
                break
            if running and time.time() - last_progress >= progress_every:
                last_progress = time.time()
                for sid, (_, t0, _) in running.items():
                    echo(f"  running {sid}: {_progress(suite, out, by_id[sid])}, {_fmt_time(time.time() - t0)}")
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    echo(f"summary ({_fmt_time(time.time() - t_suite)}):")
    for st in p.steps:
        s = status.get(st.id, "not run")
        extra = f" in {_fmt_time(elapsed[st.id])}" if st.id in elapsed else ""
        why = f": {reason[st.id]}" if st.id in reason and s != "done" else ""
        echo(f"  {st.id:<32} {s}{extra}{why}")
    if report:
        for f in write_report(suite, out, p):
            echo(f"wrote {f}")
    log_event(out, "suite", "suite_end", status=status)
    if stop:
        return 128 + stop[0]
    return 1 if any(v == "failed" for v in status.values()) else 0
