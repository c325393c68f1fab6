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

Run directory as ``featrecon train`` (the shared pieces of :mod:`featrecon.training.loop`):
config.yaml, run.json, metrics.jsonl, val.jsonl, atomic
``latest.pt`` (``kind="descriptor"``, ``models["descriptor"]``, resolved config, optimiser,
step, RNG states with the pixel-sampling generator, sampler position: ``resume=True``
continues exactly), summary.json + summary.md. Also used: ``train.log_every``,
``train.ckpt_every``, ``train.val_every`` (0 = off), ``train.max_bad_steps``,
``train.device``, ``train.deterministic``, ``data.num_workers``. Held-out pairs:
``val_root``, else the last scene when there are two or more, else none.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import torch
from torch.utils.data import Subset

from featrecon.checkpoint import seed_all
from featrecon.config import Config
from featrecon.data.loader import SignalSafeDataLoader
from featrecon.data.posed_rgbd import PosedRGBDPairs
from featrecon.data.tum import TumRGBDPairs
from featrecon.errors import ConfigError
from featrecon.io import atomic_write_text
from featrecon.runtime import flush_denormals
from featrecon.training.loop import (BufferSnapshot, SingleNetRun, append_jsonl, every, open_run, optimizer_step,
                                     run_step_loop, start_run)
from featrecon.training.run_dir import json_safe
from featrecon.training.sampler import ResumableBatchSampler
from featrecon_plugins.weerasekera.loss import (COSTS, descriptor_loss, inverse_depth_hypotheses, matching_loss,
                                                project_hypotheses, sample_at, sample_pixels)
from featrecon_plugins.weerasekera.network import WeerasekeraDescriptor

__all__ = ["COSTS", "sample_pixels", "inverse_depth_hypotheses", "project_hypotheses", "sample_at",
           "matching_loss", "descriptor_loss", "pair_datasets", "DescriptorTrainer"]

COMMAND = "train-descriptor"  # recorded in run.json


# ----------------------------------------------------------------------------- data

def _pair_dataset(fmt: str, root, width: int, height: int):
    if not root:
        raise ConfigError("data.root: set it to the descriptor training data (--data-root DIR)")
    if fmt == "tum":
        return TumRGBDPairs(root, width=width, height=height)
    return PosedRGBDPairs(root, width=width, height=height)  # posed_rgbd and kitti_pseudo (export-pseudo-gt)


def pair_datasets(cfg: Config, val_root=None) -> tuple:
    """(train, val or None) pair datasets of ``descriptor.format`` under ``data.root`` at the descriptor size.

    Held out: every pair of ``val_root`` when given, else the pairs of the last scene when
    there are two or more scenes (they are then left out of training), else none.
    """
    d = cfg.descriptor
    ds = _pair_dataset(d.format, cfg.data.root, d.width, d.height)
    if val_root:
        return ds, _pair_dataset(d.format, val_root, d.width, d.height)
    scenes = [item[0] for item in ds.items]
    if len(set(scenes)) < 2:
        return ds, None
    last = scenes[-1]
    return (Subset(ds, [i for i, s in enumerate(scenes) if s != last]),
            Subset(ds, [i for i, s in enumerate(scenes) if s == last]))


def _to_device(batch: dict, device) -> dict:
    return {k: (v.to(device) if torch.is_tensor(v) else v) for k, v in batch.items()}


# ----------------------------------------------------------------------------- trainer

class DescriptorTrainer(SingleNetRun):
    """``DescriptorTrainer(cfg, out_dir, resume=False, dataset=None).run() -> summary dict``.

    ``dataset``: a pair dataset or ``(train, val_or_None)``; default :func:`pair_datasets`.
    ``cost``: ``"l1"`` (default) or ``"cosine"``; ``val_pairs``: held-out pairs evaluated
    every ``train.val_every`` steps (evenly spread over the held-out set).
    """

    KIND = SECTION = "descriptor"  # checkpoint kind and config section

    def __init__(self, cfg: Config, out_dir, resume: bool = False, dataset=None, quiet: bool = False,
                 cost: str = "l1", val_root=None, val_pairs: int = 16):
        if cost not in COSTS:
            raise ConfigError(f"descriptor cost must be one of {', '.join(COSTS)}, got {cost!r}")
        self.cfg, self.out, self.quiet, self.cost = cfg, Path(out_dir), quiet, cost
        self.device, resume_from = open_run(cfg, self.out, resume)
        if dataset is None:
            dataset = pair_datasets(cfg, val_root)
        self.train_ds, self.val_ds = dataset if isinstance(dataset, (tuple, list)) else (dataset, None)
        if self.val_ds is not None and len(self.val_ds):
            n = len(self.val_ds)
            k = min(int(val_pairs), n)
            self.val_ds = Subset(self.val_ds, sorted({round(i * (n - 1) / max(k - 1, 1)) for i in range(k)}))
        flush_denormals(cfg.train.flush_denormal)
        seed_all(cfg.descriptor.seed)  # torch, numpy and random, as the depth-VO trainer
        self.net = WeerasekeraDescriptor().to(self.device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=cfg.descriptor.lr)
        self.gen = torch.Generator().manual_seed(cfg.descriptor.seed)  # the training pixels' sampling
        self._init_run(resume_from)

    def _resume_extra(self, ckpt: dict, path: Path) -> None:
        if ckpt.get("cost", "l1") != self.cost:
            raise ConfigError(f"{path}: cannot resume: the run used cost {ckpt.get('cost')!r}, not {self.cost!r}")
        self.gen.set_state(ckpt["rng"]["sampling"])

    def _extra_state(self) -> dict:
        return {"cost": self.cost, "rng": {"sampling": self.gen.get_state()}}

    def _loss(self, batch: dict, generator):
        """One forward pass of reference and source through the net -> :func:`descriptor_loss`."""
        batch = _to_device(batch, self.device)
        f = self.net.forward_levels(torch.cat([batch["ref"], batch["src"]], 0))
        B = batch["ref"].shape[0]
        return descriptor_loss([x[:B] for x in f], [x[B:] for x in f], batch, self.cfg.descriptor, generator,
                               self.cost)

    @torch.no_grad()
    def evaluate(self, dataset=None) -> dict:
        """Loss and accuracy per level on ``dataset`` (default: the held-out pairs), reproducibly."""
        ds = self.val_ds if dataset is None else dataset
        was = self.net.training
        self.net.eval()
        lv = self.cfg.descriptor.levels
        tot = {k: [0.0, 0.0, 0] for k in lv}  # sum of loss * n, acc * n, n per level
        for batch in SignalSafeDataLoader(ds, batch_size=self.cfg.descriptor.batch_size, shuffle=False, num_workers=0):
            _, st = self._loss(batch, None)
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

    def _validate(self) -> None:
        res = {"step": self.step, **self.evaluate()}
        if self.step == 0:
            self.metrics["val_initial"] = res
        self.metrics["val"] = res
        append_jsonl(self.out / "val.jsonl", res)
        if self.events is not None:
            self.events.scalars(self.step, res, prefix="val/")
        if not self.quiet:
            print(f"\n[val step {self.step}] loss {_fmt(res['loss'])} acc {_fmt(res['acc'])}", file=sys.stderr)

    def run(self) -> dict:
        cfg, d = self.cfg, self.cfg.descriptor
        start_run(self.out, cfg, COMMAND, self.step, d.steps, {"cost": self.cost})
        val_on = self.val_ds is not None and len(self.val_ds) > 0 and cfg.train.val_every > 0
        if val_on and self.step == 0:
            self._validate()
        sampler = ResumableBatchSampler(len(self.train_ds), d.batch_size, seed=d.seed, start_sample=self.samples,
                                        num_steps=max(d.steps - self.step, 0))
        workers = cfg.data.num_workers
        loader = SignalSafeDataLoader(self.train_ds, batch_sampler=sampler, num_workers=workers,
                            pin_memory=self.device.type == "cuda")
        self.net.train()

        def step_fn(batch):
            loss, st = self._loss(batch, self.gen)
            ok = optimizer_step(loss, self.optimizer, self.net.parameters())
            return ok, {"loss": float(loss.detach()), **st}

        def after_step():
            if val_on and every(self.step, cfg.train.val_every):
                self._validate()

        interrupted = run_step_loop(
            self, loader, total=d.steps, command=COMMAND, samples_per_step=d.batch_size, buffers=BufferSnapshot(self.net),
            log_every=cfg.train.log_every, ckpt_every=cfg.train.ckpt_every, step_fn=step_fn,
            record_fn=lambda st, rate: {**st, "lr": d.lr, "pairs_per_s": rate}, after_step=after_step,
            postfix_fn=lambda r: {"loss": f"{r['loss']:.4g}", "acc": _fmt(r[f"acc_l{d.levels[0]}"]),
                                  "pairs_s": f"{r['pairs_per_s']:.1f}"},
            what="descriptor loss")
        if val_on and not interrupted and self.step % cfg.train.val_every != 0:
            self._validate()
        path = self.save()
        summary = {"step": self.step, "steps": d.steps, "finished": self.step >= d.steps and not interrupted,
                   "interrupted_by": self.stop.signum if interrupted else None, "bad_steps": self.skipped.total,
                   "checkpoint": str(path), "cost": self.cost, "metrics": self.metrics}
        if summary["finished"]:
            text = json.dumps(json_safe(summary), indent=2, default=str)
            atomic_write_text(self.out / "summary.json", text + "\n")
            atomic_write_text(self.out / "summary.md", _summary_md(summary, d.levels))
        return summary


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
