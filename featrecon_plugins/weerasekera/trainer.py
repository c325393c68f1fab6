"""The trainer: the Weerasekera-style descriptor net from posed RGB-D pairs (true or pseudo ground truth).

LOSS (multi-view matching cost volume along the epipolar line, deeply supervised). Per pair
(:mod:`featrecon.data.posed_rgbd`), ``descriptor.pixels`` reference pixels are drawn among
those with depth whose true match lies in the source image. Each gets D =
``descriptor.hypotheses`` inverse depths: the true one (index 0) and D-1 stratified samples
(bin centres for validation) of ``[0, 1.25 q99(1/depth)]`` of that image: the whole line,
from the point at infinity to the nearest surface. At each level l of ``descriptor.levels``
(:meth:`.network.WeerasekeraDescriptor.forward_levels`, fine to coarse) pixels and K are scaled to the
level (:func:`featrecon.geometry.scale_intrinsics` rule, integer pixel centres), descriptors
are sampled bilinearly (``align_corners=True``) and ``cost_d = mean_c |f_ref - f_src,d| /
s_l`` (s_l = mean |f_ref| of the sampled pixels). Hypotheses behind the source camera or
outside it are dropped, negatives within ``descriptor.min_offset_px`` level-l pixels of the
true match excluded. Loss = cross-entropy of ``softmax(-cost / temperature)`` with the true
hypothesis as target, averaged over pixels, then levels, plus ``SCALE_WEIGHT *
mean_l log(mean |F_l|)^2``.

WHY. L1 on RAW (not L2-normalised) descriptors is the metric the feature reconstruction loss
and ``featrecon match`` use, so the net is trained where it is used. Dividing by s_l makes
the cross-entropy invariant to the level's scale (the net cannot sharpen the softmax by
inflating its output; the temperature keeps one meaning). Scale invariance alone lets the
coarse levels grow until the full-resolution map is a blurred copy of them
(docs/design_notes.md); the log-scale penalty pins every supervised level near unit
magnitude, which also keeps the feature loss's size predictable. ``cost="cosine"`` (1 - cosine of L2-normalised descriptors) is the
alternative. ACCURACY = fraction of pixels whose true hypothesis costs strictly less than
every negative (winner-take-all along the line), per level, on training batches and on
held-out pairs (``val.jsonl``; step 0 = the untrained net).

The loss itself is in :mod:`.loss`, the ``descriptor:`` config section in :mod:`.config`.

Run directory as ``featrecon train`` (the one run loop, :class:`~featrecon.training.run.Run`):
config.yaml, run.json, metrics.jsonl, val.jsonl, atomic ``latest.pt`` (``kind="descriptor"``,
``models["descriptor"]``, with the pixel-sampling generator's state; ``resume=True`` continues
exactly), summary.json + summary.md. ``descriptor.steps``, ``batch_size``, ``lr``, ``seed``,
``schedule`` and ``weight_decay`` replace those of ``train:``, whose other settings (cadence,
``train.val_every`` with 0 = off, AMP, clipping, non-finite steps, device) apply as to every task.
Held-out pairs: ``val_root``, else the last scene when there are two or more, else none.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import torch
from torch import nn
from torch.utils.data import Subset

from featrecon.config import Config
from featrecon.data.loader import SignalSafeDataLoader
from featrecon.errors import ConfigError
from featrecon.io import atomic_write_text
from featrecon.plugins import plugin_context
from featrecon.training.run import Run
from featrecon.training.task import Task
from featrecon_plugins.weerasekera.loss import (COSTS, descriptor_loss, inverse_depth_hypotheses, matching_loss,
                                                project_hypotheses, sample_at, sample_pixels)
from featrecon_plugins.weerasekera.network import WeerasekeraDescriptor

__all__ = ["COSTS", "sample_pixels", "inverse_depth_hypotheses", "project_hypotheses", "sample_at",
           "matching_loss", "descriptor_loss", "pair_datasets", "DescriptorTask", "DescriptorTrainer"]

COMMAND = "train-descriptor"  # recorded in run.json


# ----------------------------------------------------------------------------- data

def _pair_dataset(cfg: Config, fmt: str, root):
    """The registered pair dataset of ``descriptor.format`` (``kitti_pseudo``: export-pseudo-gt writes
    posed RGB-D) under ``root`` at the descriptor's size, built through the dataset registry."""
    if not root:
        raise ConfigError("data.root: set it to the descriptor training data (--data-root DIR)")
    name = "tum" if fmt == "tum" else "posed_rgbd"
    data = dataclasses.replace(cfg.data, root=str(root), dataset=name)
    d = cfg.descriptor
    return plugin_context().datasets.get(name).factory(data, "train", width=d.width, height=d.height)


def pair_datasets(cfg: Config, val_root=None) -> tuple:
    """(train, val or None) pair datasets of ``descriptor.format`` under ``data.root`` at the descriptor size.

    Held out: every pair of ``val_root`` when given, else the pairs of the last scene when
    there are two or more scenes (they are then left out of training), else none.
    """
    fmt = cfg.descriptor.format
    ds = _pair_dataset(cfg, fmt, cfg.data.root)
    if val_root:
        return ds, _pair_dataset(cfg, fmt, val_root)
    scenes = [item[0] for item in ds.items]
    if len(set(scenes)) < 2:
        return ds, None
    last = scenes[-1]
    return (Subset(ds, [i for i, s in enumerate(scenes) if s != last]),
            Subset(ds, [i for i, s in enumerate(scenes) if s == last]))


# ----------------------------------------------------------------------------- task

class DescriptorObjective(nn.Module):
    """``objective(batch, generator) -> (loss, stats, None)``: one forward pass of reference and source
    through the net -> :func:`descriptor_loss` (``generator``: the pixels' sampling; None: validation's
    fixed draw)."""

    def __init__(self, net: WeerasekeraDescriptor, cfg, cost: str, generator=None) -> None:
        super().__init__()
        self.net, self.cfg, self.cost, self.generator = net, cfg, cost, generator

    def forward(self, batch: dict, generator=...):
        generator = self.generator if generator is ... else generator
        f = self.net.forward_levels(torch.cat([batch["ref"], batch["src"]], 0))
        B = batch["ref"].shape[0]
        loss, stats = descriptor_loss([x[:B] for x in f], [x[B:] for x in f], batch, self.cfg, generator, self.cost)
        return loss, stats, None


class DescriptorTask(Task):
    """``DescriptorTask(cfg, dataset=None, cost="l1", val_root=None, val_pairs=16)``.

    ``dataset``: a pair dataset or ``(train, val_or_None)``; default :func:`pair_datasets`.
    ``cost``: ``"l1"`` (default) or ``"cosine"``; ``val_pairs``: held-out pairs evaluated
    every ``train.val_every`` steps and before the first (evenly spread over the held-out set).
    """

    KIND = SECTION = "descriptor"
    COMMAND = COMMAND
    RESUME_SECTIONS = ("descriptor",)  # a resume may only raise descriptor.steps
    VALIDATE_AT_START = True  # step 0: the untrained net, the summary's reference
    RATE_KEY = "pairs_per_s"
    WHAT = "descriptor loss"

    def __init__(self, cfg: Config, dataset=None, cost: str = "l1", val_root=None, val_pairs: int = 16) -> None:
        super().__init__(cfg)
        if cost not in COSTS:
            raise ConfigError(f"descriptor cost must be one of {', '.join(COSTS)}, got {cost!r}")
        self.cost = cost
        if dataset is None:
            dataset = pair_datasets(cfg, val_root)
        self.train_ds, self.val_ds = dataset if isinstance(dataset, (tuple, list)) else (dataset, None)
        if self.val_ds is not None and len(self.val_ds):
            n = len(self.val_ds)
            k = min(int(val_pairs), n)
            self.val_ds = Subset(self.val_ds, sorted({round(i * (n - 1) / max(k - 1, 1)) for i in range(k)}))
        self.gen = torch.Generator().manual_seed(cfg.descriptor.seed)  # the training pixels' sampling

    def settings(self):
        return self.with_own(self.cfg.descriptor, lr_mult=False)

    def build(self, device):
        self.device = device
        self.net = WeerasekeraDescriptor().to(device)
        return DescriptorObjective(self.net, self.cfg.descriptor, self.cost, self.gen)

    def checkpoint_modules(self) -> dict:
        return {self.KIND: self.net}

    def datasets(self) -> tuple:
        return self.train_ds, self.val_ds

    def extra_state(self) -> dict:
        return {"cost": self.cost}

    def rng_state(self) -> dict:
        return {"sampling": self.gen.get_state()}

    def load_extra_state(self, ckpt: dict, path: Path) -> None:
        if ckpt.get("cost", "l1") != self.cost:
            raise ConfigError(f"{path}: cannot resume: the run used cost {ckpt.get('cost')!r}, not {self.cost!r}")
        self.gen.set_state(ckpt["rng"]["sampling"])

    def run_info(self) -> dict:
        return {"cost": self.cost}

    def summary_extra(self) -> dict:
        return {"cost": self.cost}

    @torch.no_grad()
    def evaluate(self, dataset=None) -> dict:
        """Loss and accuracy per level on ``dataset`` (default: the held-out pairs), reproducibly."""
        ds = self.val_ds if dataset is None else dataset
        was = self.net.training
        self.net.eval()
        lv = self.cfg.descriptor.levels
        tot = {k: [0.0, 0.0, 0] for k in lv}  # sum of loss * n, acc * n, n per level
        for batch in SignalSafeDataLoader(ds, batch_size=self.cfg.descriptor.batch_size, shuffle=False, num_workers=0):
            batch = {k: (v.to(self.device) if torch.is_tensor(v) else v) for k, v in batch.items()}
            _, st, _ = self.module(batch, None)
            for k in lv:
                n = st[f"n_l{k}"]
                if n:
                    tot[k] = [tot[k][0] + st[f"loss_l{k}"] * n, tot[k][1] + st[f"acc_l{k}"] * n, tot[k][2] + n]
        self.net.train(was)
        out = {}
        for k, (loss, acc, n) in tot.items():  # None where a level had no countable pixel
            out.update({f"n_l{k}": n, f"loss_l{k}": loss / n if n else None, f"acc_l{k}": acc / n if n else None})
        used = [out[f"loss_l{k}"] for k in lv if tot[k][2]]
        out["loss"] = sum(used) / len(used) if used else None
        out["acc"] = out[f"acc_l{lv[0]}"]
        return out

    def validate(self, run, dataset) -> dict:
        return self.evaluate(dataset)

    def validation_line(self, res: dict) -> str:
        return f"loss {_fmt(res['loss'])} acc {_fmt(res['acc'])}"

    def progress(self, r: dict) -> dict:
        return {"loss": f"{r['loss']:.4g}", "acc": _fmt(r.get(f"acc_l{self.cfg.descriptor.levels[0]}")),
                "pairs_s": f"{r['pairs_per_s']:.1f}"}

    def on_finish(self, run, summary: dict) -> None:
        atomic_write_text(run.out / "summary.md", _summary_md(summary, self.cfg.descriptor.levels))


class DescriptorTrainer(Run):
    """``DescriptorTrainer(cfg, out_dir, resume=False, dataset=None, quiet=False, cost="l1", val_root=None,
    val_pairs=16).run() -> summary dict``: :class:`~featrecon.training.run.Run` of a :class:`DescriptorTask`."""

    def __init__(self, cfg: Config, out_dir, resume: bool = False, dataset=None, quiet: bool = False,
                 cost: str = "l1", val_root=None, val_pairs: int = 16):
        super().__init__(DescriptorTask(cfg, dataset, cost, val_root, val_pairs), out_dir, resume=resume, quiet=quiet)
        self.net, self.cost = self.task.net, self.task.cost

    def evaluate(self, dataset=None) -> dict:
        return self.task.evaluate(dataset)


def _summary_md(summary: dict, levels) -> str:
    lines = [f"# Descriptor training ({summary['step']} steps, cost {summary['cost']})", "",
             f"checkpoint: `{summary['checkpoint']}`", ""]
    rows = [("untrained (step 0)", summary["metrics"].get("val_initial")), ("final", summary["metrics"].get("val"))]
    if any(r for _, r in rows):
        lines += ["Held-out winner-take-all matching accuracy along the epipolar line:", "",
                  "| net | loss | " + " | ".join(f"acc level {k}" for k in levels) + " |",
                  "|---|---|" + "---|" * len(levels)]
        for name, r in rows:
            if r:
                lines.append(f"| {name} | {_fmt(r['loss'])} | " + " | ".join(_fmt(r[f"acc_l{k}"]) for k in levels)
                             + " |")
    else:
        lines.append("No held-out pairs (a single scene and no --val-root, or train.val_every=0).")
    return "\n".join(lines) + "\n"


def _fmt(x) -> str:
    return "-" if x is None else f"{x:.3f}"
