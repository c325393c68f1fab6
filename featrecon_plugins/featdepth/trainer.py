"""The trainer of the FeatDepth auto-encoder (:mod:`.network`) on the training images (:mod:`.loss`).

Each step takes ``featdepth.batch_size`` training samples of ``data.dataset`` (the split
``train``, at ``data.width x data.height``) and trains on their three views (reference, stereo
and temporal live view). Adam with ``featdepth.lr``, ``featdepth.steps`` steps.

Run directory, as ``featrecon train`` (the shared pieces of :mod:`featrecon.training.loop`):
config.yaml, run.json, metrics.jsonl (and TensorBoard events), atomic ``latest.pt``
(``kind="featdepth"``, ``models["featdepth"]``, resolved config, optimiser, step, RNG state,
sampler position: ``resume=True`` continues exactly), and when finished summary.json,
summary.md and ``panel.png`` (an image, its reconstruction, the feature's first three
principal components and its gradient magnitude).
"""
from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import torch

from featrecon.checkpoint import seed_all
from featrecon.config import Config
from featrecon.data.loader import SignalSafeDataLoader, build_dataset
from featrecon.errors import ConfigError
from featrecon.io import atomic_write_text
from featrecon.runtime import flush_denormals
from featrecon.training.loop import BufferSnapshot, SingleNetRun, open_run, optimizer_step, run_step_loop, start_run
from featrecon.training.panels import colorize, label_tile, rgb_u8, write_png
from featrecon.training.run_dir import json_safe
from featrecon.training.sampler import ResumableBatchSampler
from featrecon_plugins.featdepth.loss import autoencoder_loss
from featrecon_plugins.featdepth.network import FeatDepthAutoencoder

COMMAND = "train-featdepth"  # recorded in run.json
KIND = "featdepth"  # checkpoint kind
VIEWS = ("ref", "live_stereo", "live_temporal")


class FeatDepthTrainer(SingleNetRun):
    """``FeatDepthTrainer(cfg, out_dir, resume=False, dataset=None).run() -> summary dict``.

    ``dataset``: a dataset of the training-sample schema (default: ``build_dataset(cfg, "train")``).
    """

    KIND = SECTION = "featdepth"  # checkpoint kind and config section

    def __init__(self, cfg: Config, out_dir, resume: bool = False, dataset=None, quiet: bool = False):
        self.cfg, self.out, self.quiet = cfg, Path(out_dir), quiet
        self.device, resume_from = open_run(cfg, self.out, resume)
        self.dataset = build_dataset(cfg, "train") if dataset is None else dataset
        if len(self.dataset) == 0:
            raise ConfigError(f"data.dataset={cfg.data.dataset}: the training split has no samples")
        flush_denormals(cfg.train.flush_denormal)
        f = cfg.featdepth
        seed_all(f.seed)  # torch, numpy and random, as the depth-VO trainer
        self.net = FeatDepthAutoencoder(f.channels).to(self.device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=f.lr)
        self._init_run(resume_from)

    def _images(self, batch: dict) -> torch.Tensor:
        return torch.cat([batch[k] for k in VIEWS if k in batch], 0).to(self.device)

    def _train_step(self, batch: dict) -> tuple[bool, float, dict]:
        images = self._images(batch)
        features, recon = self.net(images)
        loss, stats = autoencoder_loss(features, recon, images, self.cfg.featdepth)
        return optimizer_step(loss, self.optimizer, self.net.parameters()), float(loss.detach()), stats

    def run(self) -> dict:
        cfg, f = self.cfg, self.cfg.featdepth
        start_run(self.out, cfg, COMMAND, self.step, f.steps)
        sampler = ResumableBatchSampler(len(self.dataset), f.batch_size, seed=f.seed, start_sample=self.samples,
                                        num_steps=max(f.steps - self.step, 0))
        loader = SignalSafeDataLoader(self.dataset, batch_sampler=sampler, num_workers=cfg.data.num_workers,
                            pin_memory=self.device.type == "cuda")
        self.net.train()

        def step_fn(batch):
            ok, loss, stats = self._train_step(batch)
            if ok:
                self.metrics = {"loss": loss, **stats}
            return ok, {"loss": loss, **stats}

        interrupted = run_step_loop(
            self, loader, total=f.steps, command=COMMAND, samples_per_step=f.batch_size, buffers=BufferSnapshot(self.net),
            log_every=cfg.train.log_every, ckpt_every=cfg.train.ckpt_every, step_fn=step_fn,
            record_fn=lambda stats, rate: {**stats, "lr": f.lr, "samples_per_s": rate},
            postfix_fn=lambda r: {"rec": f"{r['rec']:.4f}", "dis": f"{r['dis']:.3f}", "cvt": f"{r['cvt']:.3f}",
                                  "s": f"{r['samples_per_s']:.1f}"},
            what="auto-encoder loss")
        path = self.save()
        summary = {"step": self.step, "steps": f.steps, "finished": self.step >= f.steps and not interrupted,
                   "interrupted_by": self.stop.signum if interrupted else None, "bad_steps": self.skipped.total,
                   "checkpoint": str(path), "metrics": self.metrics}
        if summary["finished"]:
            write_png(self.out / "panel.png", self.panel(self.dataset[0]))
            atomic_write_text(self.out / "summary.json", json.dumps(json_safe(summary), indent=2) + "\n")
            atomic_write_text(self.out / "summary.md", _summary_md(summary))
            if not self.quiet:
                print(f"{COMMAND}: {self.step} steps, reconstruction L1 {self.metrics.get('rec', float('nan')):.4f}; "
                      f"{self.out / 'panel.png'}", file=sys.stderr)
        return summary

    @torch.no_grad()
    def panel(self, sample: dict) -> np.ndarray:
        """[image | reconstruction] over [feature PCA (3 components as RGB) | feature gradient magnitude]."""
        was = self.net.training
        self.net.eval()
        image = sample["ref"][None].to(self.device)
        features, recon = self.net(image)
        self.net.train(was)
        h, w = image.shape[-2:]
        feats = torch.nn.functional.interpolate(features, size=(h, w), mode="bilinear", align_corners=False)[0]
        top = [label_tile(rgb_u8(image[0]), "image"), label_tile(rgb_u8(recon[0]), "reconstruction")]
        bottom = [label_tile(pca_rgb(feats), "feature (3 principal components)"),
                  label_tile(colorize(gradient_magnitude(feats).cpu().numpy()), "|grad feature|")]
        return np.concatenate([np.concatenate(top, 1), np.concatenate(bottom, 1)], 0)


def pca_rgb(features: torch.Tensor) -> np.ndarray:
    """(C, H, W) -> (H, W, 3) uint8: the first three principal components, each stretched to 0..255."""
    C, H, W = features.shape
    x = features.reshape(C, -1).T.float()
    x = x - x.mean(0)
    _, _, v = torch.linalg.svd(x, full_matrices=False)
    comps = x @ v[: min(3, C)].T
    if comps.shape[1] < 3:
        comps = torch.cat([comps, comps[:, :1].expand(-1, 3 - comps.shape[1])], 1)
    lo, hi = comps.quantile(0.01, dim=0), comps.quantile(0.99, dim=0)
    comps = ((comps - lo) / (hi - lo).clamp_min(1e-12)).clamp(0, 1)
    return (comps.reshape(H, W, 3).cpu().numpy() * 255).astype(np.uint8)


def gradient_magnitude(features: torch.Tensor) -> torch.Tensor:
    """(C, H, W) -> (H, W): channel mean of |dx F| + |dy F| (forward differences, last row/column 0)."""
    g = torch.zeros(features.shape[1:], dtype=features.dtype, device=features.device)
    g[:, :-1] += (features[:, :, 1:] - features[:, :, :-1]).abs().mean(0)
    g[:-1, :] += (features[:, 1:, :] - features[:, :-1, :]).abs().mean(0)
    return g


def _summary_md(summary: dict) -> str:
    m = summary["metrics"]

    def fmt(k):
        return "-" if m.get(k) is None else f"{m[k]:.4f}"

    return "\n".join([
        f"# FeatDepth auto-encoder ({summary['step']} steps)", "", f"checkpoint: `{summary['checkpoint']}`", "",
        "Last training batch:", "",
        "| reconstruction L1 | discriminative | convergent | log(mean abs F)^2 | mean abs F |", "|---|---|---|---|---|",
        f"| {fmt('rec')} | {fmt('dis')} | {fmt('cvt')} | {fmt('scale')} | {fmt('feature_abs')} |",
        "", "![panel](panel.png)", ""])
