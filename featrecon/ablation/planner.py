"""Ablation planner: (row, seed) runs plus the dependency steps they need, in topological order.

Step ids: ``run/<row>/seed<k>`` (train + evaluate one row for one seed, run folder
``OUT/runs/<row>/seed<k>``) and ``dep/<artefact>`` (build one artefact once, folder
``OUT/deps/<artefact>``). Edges:

* ``rows.R.init_from: B``  -> ``run/R/seed<k>`` needs ``run/B/seed<k>`` (same seed);
* ``rows.R.weights: A``    -> ``run/R/seed<k>`` needs ``dep/A``;
* ``artifacts.A`` of kind ``command`` with ``data: D`` needs ``dep/D``; of kind ``pseudo_gt``
  needs ``run/<its row>/seed<its seed>`` (default: the suite's first seed).

``file`` artefacts are not steps: they are checked when planning; a missing file blocks
every step that needs it (the row is reported as not run, with the artefact's reason).
Every step appears once however many rows/seeds need it.
"""
from __future__ import annotations

import shlex
from dataclasses import dataclass, field
from pathlib import Path

from featrecon.ablation.suite import Suite
from featrecon.errors import ConfigError

__all__ = ["Step", "Plan", "plan", "run_id", "dep_id", "run_dir", "dep_dir", "artifact_output", "file_reason",
           "select_rows", "select_seeds", "suite_set_args", "row_command"]


@dataclass
class Step:
    id: str
    kind: str  # "run" or an artefact kind
    deps: list[str] = field(default_factory=list)
    row: str = ""
    seed: int | None = None
    artifact: str = ""
    selected: bool = False  # asked for (a row x seed of the selection) vs pulled in as a dependency
    blocked: str = ""  # why it cannot run ("" = runnable)


@dataclass
class Plan:
    steps: list[Step]  # topological order: every step after the steps it needs
    rows: list[str]  # selected rows
    seeds: list[int]  # selected seeds
    not_run: dict[str, str]  # selected row -> reason, for rows none of whose runs can run

    def by_id(self) -> dict[str, Step]:
        return {s.id: s for s in self.steps}


def run_id(row: str, seed: int) -> str:
    return f"run/{row}/seed{seed}"


def dep_id(name: str) -> str:
    return f"dep/{name}"


def run_dir(out, row: str, seed: int) -> Path:
    return Path(out) / "runs" / row / f"seed{seed}"


def dep_dir(out, name: str) -> Path:
    return Path(out) / "deps" / name


def artifact_output(suite: Suite, out, name: str) -> Path:
    """What an artefact hands to its users: a file, a data folder or a checkpoint."""
    a = suite.artifacts[name]
    if a.kind == "file":
        return Path(a.options["path"])
    if a.kind == "command":
        return dep_dir(out, name) / a.options["output"]
    return dep_dir(out, name) / "data"


def file_reason(suite: Suite, name: str) -> str:
    """'' when the ``file`` artefact exists, else the one-line reason its users are not run."""
    a = suite.artifacts[name]
    path = a.options["path"]
    if path and Path(path).exists():
        return ""
    what = a.options.get("missing") or f"needs the file artifacts.{name}.path"
    return what if not path else f"{what}: {path} not found"


def select_rows(suite: Suite, rows: list[str] | None) -> list[str]:
    if not rows:
        return list(suite.rows)
    unknown = [r for r in rows if r not in suite.rows]
    if unknown:
        raise ConfigError(f"{suite.path}: --rows {','.join(unknown)}: not rows of this suite "
                          f"(rows: {', '.join(suite.rows)})")
    return [r for r in suite.rows if r in rows]


def select_seeds(suite: Suite, seeds: list[int] | None) -> list[int]:
    if not seeds:
        return list(suite.seeds)
    unknown = [s for s in seeds if s not in suite.seeds]
    if unknown:
        raise ConfigError(f"{suite.path}: --seeds {','.join(map(str, unknown))}: not seeds of this suite "
                          f"(seeds: {', '.join(map(str, suite.seeds))})")
    return [s for s in suite.seeds if s in seeds]


def _new_step(suite: Suite, sid: str) -> Step:
    """The step of id ``sid`` (``run/ROW/seedN`` or ``dep/ARTIFACT``), not yet planned."""
    if sid.startswith("run/"):
        _, row, seed = sid.split("/")
        return Step(id=sid, kind="run", row=row, seed=int(seed[4:]))
    name = sid[4:]
    return Step(id=sid, kind=suite.artifacts[name].kind, artifact=name)


def _needs(suite: Suite, step: Step) -> list[str]:
    """The ids of the steps ``step`` needs first: the run it fine-tunes from, the artefacts it uses."""
    out: list[str] = []
    if step.kind == "run":
        spec = suite.rows[step.row]
        if spec.init_from:
            out.append(run_id(spec.init_from, step.seed))
        if spec.weights:
            out += _artifact_needs(suite, spec.weights)
    else:
        a = suite.artifacts[step.artifact]
        if a.kind == "command" and a.options["data"]:
            out += _artifact_needs(suite, a.options["data"])
        elif a.kind == "pseudo_gt":
            seed = a.options["seed"] if a.options["seed"] is not None else suite.seeds[0]
            out.append(run_id(a.options["row"], int(seed)))
    return out


def _artifact_needs(suite: Suite, name: str) -> list[str]:
    return [] if suite.artifacts[name].kind == "file" else [dep_id(name)]


def plan(suite: Suite, rows: list[str] | None = None, seeds: list[int] | None = None) -> Plan:
    """Steps for the selected rows x seeds and everything they need (see the module docstring)."""
    rows, seeds = select_rows(suite, rows), select_seeds(suite, seeds)
    steps: dict[str, Step] = {}
    order: list[str] = []
    visiting: set = set()

    def visit(sid: str, chain: tuple) -> Step:
        if sid in steps:
            return steps[sid]
        if sid in visiting:
            raise ConfigError(f"{suite.path}: dependency cycle: {' -> '.join(chain + (sid,))}")
        visiting.add(sid)
        step = _new_step(suite, sid)
        for d in _needs(suite, step):
            dep = visit(d, chain + (sid,))
            if dep.blocked and not step.blocked:
                step.blocked = dep.blocked
        step.deps = _needs(suite, step)
        visiting.discard(sid)
        steps[sid] = step
        order.append(sid)
        return step

    for row in rows:
        for seed in seeds:
            visit(run_id(row, seed), ())
            steps[run_id(row, seed)].selected = True
    # file artefacts: block their users (and everything downstream)
    for sid in order:
        st = steps[sid]
        files = _file_needs(suite, st)
        reasons = [file_reason(suite, f) for f in files]
        reasons = [r for r in reasons if r]
        if reasons and not st.blocked:
            st.blocked = reasons[0]
        for d in st.deps:
            if steps[d].blocked and not st.blocked:
                st.blocked = steps[d].blocked
    not_run = {}
    for row in rows:
        blocked = [steps[run_id(row, s)].blocked for s in seeds]
        if all(blocked):
            not_run[row] = blocked[0]
    return Plan(steps=[steps[s] for s in order], rows=rows, seeds=seeds, not_run=not_run)


def _file_needs(suite: Suite, step: Step) -> list[str]:
    names = []
    if step.kind == "run" and suite.rows[step.row].weights:
        names.append(suite.rows[step.row].weights)
    elif step.kind == "command" and suite.artifacts[step.artifact].options["data"]:
        names.append(suite.artifacts[step.artifact].options["data"])
    return [n for n in names if suite.artifacts[n].kind == "file"]


def suite_set_args(suite: Suite) -> list[str]:
    """The suite's ``--set`` strings as ``featrecon ablate`` arguments."""
    return [a for s in suite.overrides for a in ("--set", s)]


def row_command(suite: Suite, out, row: str, seed: int) -> str:
    """The shell command that runs (row, seed) on its own (its missing dependencies first)."""
    argv = ["featrecon", "ablate", "--suite", str(suite.path), "--out", str(out), "--rows", row,
            "--seeds", str(seed)] + suite_set_args(suite)
    return shlex.join(argv)
