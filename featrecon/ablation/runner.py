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


class _Steps:
    """The state of a suite's steps while it runs: ``status`` (complete | done | failed | not run |
    interrupted), ``reason`` and ``elapsed`` per step id, the ``running`` processes."""

    def __init__(self, suite: Suite, out: Path, p, threads: int, echo) -> None:
        self.suite, self.out, self.p, self.threads, self.echo = suite, out, p, threads, echo
        self.status: dict[str, str] = {}
        self.reason: dict[str, str] = {}
        self.elapsed: dict[str, float] = {}
        self.running: dict[str, tuple] = {}
        self.by_id = p.by_id()
        self.done_count = 0
        for st in p.steps:
            if st.blocked:
                self.status[st.id], self.reason[st.id] = "not run", st.blocked
            elif step_complete(suite, out, st):
                self.status[st.id] = "complete"
                log_event(out, st.id, "skip", reason="complete")
        self.n_todo = sum(1 for st in p.steps if st.id not in self.status)

    def block_dependents(self) -> None:
        """A step whose dependency failed or could not run is not run either (with the reason)."""
        for st in self.p.steps:
            if st.id not in self.status:
                bad = [d for d in st.deps if self.status.get(d) in ("failed", "not run")]
                if bad:
                    self.status[st.id] = "not run"
                    self.reason[st.id] = f"dependency {bad[0]} " + \
                        ("failed" if self.status[bad[0]] == "failed" else f"not run ({self.reason[bad[0]]})")
                    log_event(self.out, st.id, "blocked", reason=self.reason[st.id])

    def ready(self) -> list:
        return [st for st in self.p.steps if st.id not in self.status and st.id not in self.running
                and all(self.status.get(d) in ("complete", "done") for d in st.deps)]

    def start(self, st) -> None:
        """Run step ``st`` in a child process (its log in ``OUT/logs``)."""
        logf = open(self.out / "logs" / (st.id.replace("/", "__") + ".log"), "ab")
        proc = subprocess.Popen(step_command(self.suite, self.out, st.id, self.threads), stdout=logf,
                                stderr=subprocess.STDOUT,
                                env={**os.environ, "OMP_NUM_THREADS": str(self.threads),
                                     "MKL_NUM_THREADS": str(self.threads)},
                                preexec_fn=_child_setup if sys.platform.startswith("linux") else None)
        self.running[st.id] = (proc, time.time(), logf)
        log_event(self.out, st.id, "start", child=proc.pid)
        self.echo(f"[{self.done_count + len(self.running)}/{self.n_todo}] start {st.id} (pid {proc.pid}, "
                  f"log {logf.name})")

    def reap(self) -> None:
        """Record every child that has exited."""
        for sid, (proc, t0, logf) in list(self.running.items()):
            rc = proc.poll()
            if rc is None:
                continue
            logf.close()
            del self.running[sid]
            self.done_count += 1
            self.elapsed[sid] = time.time() - t0
            n = f"[{self.done_count}/{self.n_todo}]"
            if rc == 0:
                self.status[sid] = "done"
                log_event(self.out, sid, "done", seconds=self.elapsed[sid])
                self.echo(f"{n} done {sid} in {_fmt_time(self.elapsed[sid])}{_result_line(self.out, self.by_id[sid])}")
            else:
                self.status[sid], self.reason[sid] = "failed", f"exit status {rc}, log {logf.name}"
                log_event(self.out, sid, "failed", rc=rc, log=logf.name)
                why = _error_line(Path(logf.name))
                self.echo(f"{n} FAILED {sid} (exit {rc}){': ' + why if why else ''}; see {logf.name}")

    def interrupt(self) -> None:
        """Pass SIGTERM on to the running children and wait for them (they save and stop)."""
        for proc, _, _ in self.running.values():
            proc.send_signal(signal.SIGTERM)
        for sid, (proc, _, logf) in self.running.items():
            proc.wait()
            logf.close()
            self.status[sid], self.reason[sid] = "interrupted", "interrupted"
        self.running.clear()

    def summary(self, seconds: float) -> None:
        self.echo(f"summary ({_fmt_time(seconds)}):")
        for st in self.p.steps:
            s = self.status.get(st.id, "not run")
            extra = f" in {_fmt_time(self.elapsed[st.id])}" if st.id in self.elapsed else ""
            why = f": {self.reason[st.id]}" if st.id in self.reason and s != "done" else ""
            self.echo(f"  {st.id:<32} {s}{extra}{why}")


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
    steps = _Steps(suite, out, p, threads, echo)
    status = steps.status
    echo(f"ablate {suite.name}: {len(p.steps)} steps ({len(p.rows)} rows x {len(p.seeds)} seeds + dependencies): "
         f"{sum(v == 'complete' for v in status.values())} already complete, "
         f"{sum(v == 'not run' for v in status.values())} not runnable, {steps.n_todo} to run with {jobs} job(s) x "
         f"{threads} thread(s)")
    echo(f"single runs: {cmds} (e.g. {row_command(suite, out, p.rows[0], p.seeds[0])})")
    for st in p.steps:
        if status.get(st.id) == "not run" and st.selected:
            echo(f"  not run {st.id}: {steps.reason[st.id]}")
    stop: list[int] = []
    old = {s: signal.signal(s, lambda signum, frame: stop.append(signum)) for s in (signal.SIGINT, signal.SIGTERM)}
    (out / "logs").mkdir(exist_ok=True)
    t_suite = last_progress = time.time()
    try:
        while True:
            steps.block_dependents()
            ready = steps.ready()
            while ready and len(steps.running) < jobs and not stop:
                steps.start(ready.pop(0))
            if not steps.running:
                break
            time.sleep(0.3)
            steps.reap()
            if stop:
                steps.interrupt()
                break
            if steps.running and time.time() - last_progress >= progress_every:
                last_progress = time.time()
                for sid, (_, t0, _) in steps.running.items():
                    echo(f"  running {sid}: {_progress(suite, out, steps.by_id[sid])}, {_fmt_time(time.time() - t0)}")
    finally:
        for s, h in old.items():
            signal.signal(s, h)
    steps.summary(time.time() - t_suite)
    if report:
        for f in write_report(suite, out, p):
            echo(f"wrote {f}")
    log_event(out, "suite", "suite_end", status=status)
    if stop:
        return 128 + stop[0]
    return 1 if any(v == "failed" for v in status.values()) else 0


def _error_line(log: Path) -> str:
    """The last ``error: ...`` line a failed step printed (its one-line reason), or ``""``."""
    try:
        lines = log.read_text(errors="replace").splitlines()
    except OSError:
        return ""
    return next((ln.strip()[len("error: "):] for ln in reversed(lines) if ln.strip().startswith("error: ")), "")
