"""Execute ONE planned ablation step in this process (the body of ``featrecon ablate --step ID``).

Run steps (``run/<row>/seed<k>``, folder ``OUT/runs/<row>/seed<k>``):

1. train: skipped when ``summary.json`` says finished; RESUMED (``Trainer(resume=True)``)
   when ``latest.pt`` exists without it; else a new run. The config is the row's file <-
   the suite's ``set`` <- ``data.root`` (suite ``data_root``) <- ``data.cache_dir=OUT/cache``
   (a dataset that renders its own data, capability ``reads_root=False``: synthetic; unless
   set) <- the row's ``set`` <- ``train.seed``, ``train.device``, ``train.init_from``
   (``init_from`` row's run of the same seed), ``feature.weights``.
2. ``eval_depth/metrics.json`` (:func:`evaluate_depth_checkpoint`, the suite's caps) on the
   held-out test split, unless present;
3. ``eval_vo/result.json`` (:func:`evaluate_vo_checkpoint`) when the run has a VO net and
   the dataset has poses (``eval.vo: auto``: its registered capabilities declare ``poses``,
   e.g. synthetic, kitti_odometry), unless present.

A run is complete when summary.json, metrics.jsonl and the evaluation results exist. A run
folder whose ``config.yaml`` differs from the config the suite now gives that run
(:func:`stale_runs`: a row file or the suite edited since) is never taken for the suite's run:
``featrecon ablate`` stops and names it.
Artefact steps write into ``OUT/deps/<name>`` and finish with ``artifact.json`` (their
completion marker); an interrupted export or render is redone from scratch, an
interrupted command artefact (kind ``command``: a registered command such as a plugin's
trainer, :mod:`featrecon.ablation.command_artifact`) is resumed. Every stage appends an event to
``OUT/ablation_log.jsonl``. A step holds ``OUT/locks/<id>.lock`` (flock) while it works,
so two processes never build the same step at once.
"""
from __future__ import annotations

import contextlib
import json
import os
import shutil
import time
from pathlib import Path

import torch
import yaml

from featrecon.ablation.budget import explicit_steps, own_steps
from featrecon.ablation.command_artifact import build_command_artifact
from featrecon.ablation.log import LOG_NAME, log_event
from featrecon.ablation.planner import artifact_output, dep_dir, run_dir
from featrecon.ablation.suite import Suite
from featrecon.commands import run_command
from featrecon.config import difference_text, dump_yaml, first_difference, load_config
from featrecon.data.capabilities import capabilities
from featrecon.data.synthetic import SynthConfig, render_dataset
from featrecon.errors import ConfigError, FeatreconError
from featrecon.evaluation.depth_eval import evaluate_depth_checkpoint
from featrecon.evaluation.vo_eval import evaluate_vo_checkpoint
from featrecon.evaluation.vo_report import to_json
from featrecon.io import atomic_write_text
from featrecon.plugins import plugin_context
from featrecon.training.trainer import Trainer

__all__ = ["run_config", "run_overrides", "needs_vo", "run_state", "step_complete", "execute_step", "log_event",
           "LOG_NAME"]


def _capabilities(name: str):
    """The registered capabilities of dataset ``name``, or None for an unknown name (the training
    step then reports it)."""
    try:
        return capabilities(plugin_context().datasets, name)
    except FeatreconError:
        return None


def run_overrides(suite: Suite, out, row: str, seed: int) -> list[str]:
    """The ``--set`` strings of run ``row``/``seed`` on top of the row's config file."""
    spec = suite.rows[row]
    over = list(suite.set)
    if suite.data_root:
        over.append(f"data.root={suite.data_root}")
    probe = load_config(spec.config, over + spec.set)
    caps = _capabilities(probe.data.dataset)
    if caps is not None and not caps.reads_root and "data.cache_dir" not in probe.explicit_keys:
        over.append(f"data.cache_dir={Path(out).resolve() / 'cache'}")
    over += spec.set
    if suite.budget > 0 and explicit_steps(spec.set) is None:  # the budget's share of this row
        over.append(f"train.steps={own_steps(suite, row)}")
    over += [f"train.seed={seed}", f"train.device={suite.device}"]
    if spec.init_from:
        over.append(f"train.init_from={run_dir(out, spec.init_from, seed).resolve() / 'latest.pt'}")
    if spec.weights:
        over.append(f"feature.weights={artifact_output(suite, out, spec.weights).resolve()}")
    return over


def run_config(suite: Suite, out, row: str, seed: int):
    return load_config(suite.rows[row].config, run_overrides(suite, out, row, seed))


def needs_vo(suite: Suite, cfg) -> bool:
    """Whether a run of ``cfg`` gets an eval-vo: it has a VO net and (auto) the data has poses."""
    if suite.eval.vo is False or not cfg.loss.temporal:
        return False
    if suite.eval.vo is True:
        return True
    caps = _capabilities(cfg.data.dataset)
    return caps is not None and caps.poses


def run_state(rdir, vo: bool, depth: bool = True) -> str:
    """``"complete"`` | ``"evaluate"`` (trained, evaluation missing) | ``"resume"`` | ``"new"``."""
    rdir = Path(rdir)
    if _finished(rdir / "summary.json") and (rdir / "metrics.jsonl").exists():
        done = (not depth or (rdir / "eval_depth" / "metrics.json").exists()) and \
            (not vo or (rdir / "eval_vo" / "result.json").exists())
        return "complete" if done else "evaluate"
    return "resume" if (rdir / "latest.pt").exists() else "new"


def _finished(path: Path) -> bool:
    try:
        return bool(json.loads(path.read_text()).get("finished"))
    except (OSError, ValueError):
        return False


def stale_runs(suite: Suite, out, steps) -> list[str]:
    """For each run step whose folder holds a run of another config: ``"<folder>: <first difference>"``.

    Compared: the folder's ``config.yaml`` and the config the suite gives the run now, key by key
    (a key the run lacks counts as its default: a section added to featrecon since is no difference).
    """
    found, defaults = [], yaml.safe_load(dump_yaml(load_config(None)))
    for step in steps:
        if step.kind != "run" or step.blocked:
            continue
        path = run_dir(out, step.row, step.seed) / "config.yaml"
        if not path.exists():
            continue
        try:
            planned = yaml.safe_load(dump_yaml(run_config(suite, out, step.row, step.seed)))
        except FeatreconError:
            continue  # not runnable now: reported as such
        diff = first_difference(yaml.safe_load(path.read_text()) or {}, planned, defaults)
        if diff:
            found.append(f"{path.parent}: {difference_text(diff, 'in the run')}")
    return found


def step_complete(suite: Suite, out, step) -> bool:
    """Cheap completion check (no training/evaluation), used to skip finished steps."""
    if step.kind == "run":
        try:
            cfg = run_config(suite, out, step.row, step.seed)
        except FeatreconError:
            return False
        return run_state(run_dir(out, step.row, step.seed), needs_vo(suite, cfg), suite.eval.depth) == "complete"
    return (dep_dir(out, step.artifact) / "artifact.json").exists()


@contextlib.contextmanager
def _step_lock(out, sid: str):
    import fcntl

    path = Path(out) / "locks" / (sid.replace("/", "__") + ".lock")
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


def execute_step(suite: Suite, out, step, threads: int | None = None) -> int:
    """Do ``step`` (a :class:`~featrecon.ablation.planner.Step`) here; 0 on success."""
    if threads:
        torch.set_num_threads(int(threads))
    if step.blocked:
        raise ConfigError(f"{step.id}: not run: {step.blocked}")
    with _step_lock(out, step.id):
        if step.kind == "run":
            return _run(suite, out, step)
        if (dep_dir(out, step.artifact) / "artifact.json").exists():
            log_event(out, step.id, "skip", reason="complete")
            return 0
        t0 = time.time()
        log_event(out, step.id, "build_start", kind=step.kind)
        info = _BUILDERS[step.kind](suite, out, step.artifact)
        if info is None:
            return 3
        info = {"artifact": step.artifact, "kind": step.kind, "output": str(artifact_output(suite, out, step.artifact)),
                "seconds": time.time() - t0, **info}
        atomic_write_text(dep_dir(out, step.artifact) / "artifact.json", json.dumps(info, indent=2, default=str) + "\n")
        log_event(out, step.id, "build_done", seconds=info["seconds"])
        return 0


def _run(suite: Suite, out, step) -> int:
    rdir = run_dir(out, step.row, step.seed)
    cfg = run_config(suite, out, step.row, step.seed)
    vo = needs_vo(suite, cfg)
    state = run_state(rdir, vo, suite.eval.depth)
    if state == "complete":
        log_event(out, step.id, "skip", reason="complete")
        return 0
    if state in ("new", "resume"):
        if cfg.train.init_from and not Path(cfg.train.init_from).exists():
            raise FeatreconError(f"{step.id}: train.init_from={cfg.train.init_from} does not exist "
                                 f"(run {suite.rows[step.row].init_from} first)")
        t0 = time.time()
        log_event(out, step.id, "train_resume" if state == "resume" else "train_new", steps=cfg.train.steps)
        summary = Trainer(cfg, rdir, resume=state == "resume").run()
        if not summary["finished"]:
            log_event(out, step.id, "train_interrupted", at=summary["step"])
            return 128 + int(summary["interrupted_by"] or 1)
        log_event(out, step.id, "train_done", seconds=time.time() - t0, steps=summary["step"])
    ckpt = rdir / "latest.pt"
    dev = "cpu" if suite.device == "cpu" else suite.device
    if suite.eval.depth and not (rdir / "eval_depth" / "metrics.json").exists():
        t0 = time.time()
        evaluate_depth_checkpoint(ckpt, out_dir=rdir / "eval_depth", overwrite=True, device=dev, overrides=_eval_overrides(suite),
                                  split_file=suite.eval.split_file or None, batch_size=suite.eval.batch_size,
                                  progress=False)
        log_event(out, step.id, "eval_depth", seconds=time.time() - t0)
    if vo and not (rdir / "eval_vo" / "result.json").exists():
        t0 = time.time()
        res = evaluate_vo_checkpoint(ckpt, out_dir=rdir / "eval_vo", overwrite=True, device=dev,
                                     overrides=[s for s in suite.eval.set if s.startswith(("data.", "eval."))],
                                     sequences=suite.eval.vo_sequences or None,
                                     lengths=suite.eval.vo_lengths or None, step=suite.eval.vo_step,
                                     progress=False)
        res["lengths"] = suite.eval.vo_lengths or "kitti"
        atomic_write_text(rdir / "eval_vo" / "result.json", to_json(res))
        log_event(out, step.id, "eval_vo", seconds=time.time() - t0)
    log_event(out, step.id, "run_complete")
    return 0


def _eval_overrides(suite: Suite) -> list[str]:
    caps = ",".join(suite.eval.caps)
    return [f"eval.caps=[{caps}]"] + list(suite.eval.set)


# ------------------------------------------------------------------ artefact builders

def _fresh(folder: Path) -> Path:
    if folder.exists():
        shutil.rmtree(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    return folder


def _build_render(suite: Suite, out, name: str) -> dict:
    o = suite.artifacts[name].options
    final = artifact_output(suite, out, name)
    tmp = _fresh(final.parent / "data.tmp")
    if final.exists():
        shutil.rmtree(final)
    render_dataset(tmp, sequences=o["sequences"], frames=o["frames"], width=o["width"], height=o["height"],
                   seed=o["seed"], config=SynthConfig(clean=bool(o["clean"])), format="posed_rgbd")
    os.replace(tmp, final)
    return {"sequences": o["sequences"], "frames": o["frames"], "size": [o["width"], o["height"]]}


#: the registered command a ``pseudo_gt`` artefact runs (the descriptor plugin's)
PSEUDO_GT_COMMAND = "export-pseudo-gt"


def _build_pseudo_gt(suite: Suite, out, name: str) -> dict:
    o = suite.artifacts[name].options
    seed = o["seed"] if o["seed"] is not None else suite.seeds[0]
    ckpt = run_dir(out, o["row"], int(seed)) / "latest.pt"
    if not ckpt.exists():
        raise FeatreconError(f"dep/{name}: {ckpt} does not exist (run/{o['row']}/seed{seed} first)")
    final = artifact_output(suite, out, name)
    _fresh(final)
    # through the command registry: the export belongs to the descriptor plugin
    argv = ["--checkpoint", ckpt, "--out", final, "--device", suite.device, "--batch-size", o["batch_size"],
            "--max-depth", float(o["max_depth"]), "--set", "data.num_workers=0"]
    if o["max_frames"]:
        argv += ["--max-frames", o["max_frames"]]
    run_command(PSEUDO_GT_COMMAND, argv)
    info = json.loads((final / "export.json").read_text())
    return {"checkpoint": str(ckpt), "frames": info["frames"], "views": info["views"]}


_BUILDERS = {"render_posed_rgbd": _build_render, "pseudo_gt": _build_pseudo_gt, "command": build_command_artifact}
