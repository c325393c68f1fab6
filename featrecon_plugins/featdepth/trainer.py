"""The FeatDepth auto-encoder task (:mod:`.network`, trained with :mod:`.loss`) on the training images.

Each step takes ``featdepth.batch_size`` training samples of ``data.dataset`` (the split
``train``, at ``data.width x data.height``) and trains on their three views (reference, stereo
and temporal live view). Adam with ``featdepth.lr`` on ``featdepth.schedule``, ``featdepth.steps``
steps; the rest of ``train:`` (cadence, AMP, clipping, non-finite steps, device) as for any task of
the one run loop (:class:`~featrecon.training.run.Run`).

Run directory as ``featrecon train``: config.yaml, run.json, metrics.jsonl (and TensorBoard
events), atomic ``latest.pt`` (``kind="featdepth"``, ``models["featdepth"]``; ``resume=True``
continues exactly), and when finished summary.json, summary.md and ``panel.png`` (an image, its
reconstruction, the feature's first three principal components and its gradient magnitude).
"""
from __future__ import annotations

import math
import sys

import numpy as np
import torch
from torch import nn

from featrecon.config import Config
from featrecon.data.loader import build_dataset
from featrecon.errors import ConfigError
from featrecon.io import atomic_write_text
from featrecon.training.panels import colorize, label_tile, rgb_u8, write_png
from featrecon.training.run import Run
from featrecon.training.task import Task
from featrecon_plugins.featdepth.loss import autoencoder_loss
from featrecon_plugins.featdepth.network import FeatDepthAutoencoder

COMMAND = "train-featdepth"  # recorded in run.json
KIND = "featdepth"  # checkpoint kind
VIEWS = ("ref", "live_stereo", "live_temporal")


class AutoencoderObjective(nn.Module):
    """``objective(batch) -> (loss, stats, None)``: the auto-encoder's losses on a batch's three views."""

    def __init__(self, net: FeatDepthAutoencoder, cfg) -> None:
        super().__init__()
        self.net, self.cfg = net, cfg

    def forward(self, batch: dict):
        images = torch.cat([batch[k] for k in VIEWS if k in batch], 0)
        features, recon = self.net(images)
        loss, stats = autoencoder_loss(features, recon, images, self.cfg)
        return loss, stats, None


class FeatDepthTask(Task):
    """``FeatDepthTask(cfg, dataset=None)``; ``dataset``: a dataset of the training-sample schema
    (default: ``build_dataset(cfg, "train")``)."""

    KIND = SECTION = "featdepth"
    COMMAND = COMMAND
    RESUME_SECTIONS = ("featdepth",)  # a resume may only raise featdepth.steps
    WHAT = "auto-encoder loss"

    def __init__(self, cfg: Config, dataset=None) -> None:
        super().__init__(cfg)
        self.dataset = build_dataset(cfg, "train") if dataset is None else dataset
        if len(self.dataset) == 0:
            raise ConfigError(f"data.dataset={cfg.data.dataset}: the training split has no samples")

    def settings(self):
        return self.with_own(self.cfg.featdepth, lr_mult=False)

    def build(self, device):
        self.device = device
        self.net = FeatDepthAutoencoder(self.cfg.featdepth.channels).to(device)
        return AutoencoderObjective(self.net, self.cfg.featdepth)

    def checkpoint_modules(self) -> dict:
        return {KIND: self.net}

    def datasets(self) -> tuple:
        return self.dataset, None

    def on_log(self, run, record: dict) -> None:
        if math.isfinite(record["loss"]):  # the losses of the last logged finite step
            run.metrics = {k: v for k, v in record.items() if k not in ("step", "lr", "samples_per_s", "bad_steps")}

    def progress(self, r: dict) -> dict:
        return {"rec": _f(r.get("rec")), "dis": _f(r.get("dis"), ".3f"), "cvt": _f(r.get("cvt"), ".3f"),
                "s": _f(r.get("samples_per_s"), ".1f")}

    def on_finish(self, run, summary: dict) -> None:
        write_png(run.out / "panel.png", self.panel_of(self.dataset[0]))
        atomic_write_text(run.out / "summary.md", _summary_md(summary))
        if not run.quiet:
            print(f"{COMMAND}: {run.step} steps, reconstruction L1 {run.metrics.get('rec', float('nan')):.4f}; "
                  f"{run.out / 'panel.png'}", file=sys.stderr)

    @torch.no_grad()
    def panel_of(self, sample: dict) -> np.ndarray:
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


class FeatDepthTrainer(Run):
    """``FeatDepthTrainer(cfg, out_dir, resume=False, dataset=None).run() -> summary dict``:
    :class:`~featrecon.training.run.Run` of a :class:`FeatDepthTask`."""

    def __init__(self, cfg: Config, out_dir, resume: bool = False, dataset=None, quiet: bool = False):
        super().__init__(FeatDepthTask(cfg, dataset), out_dir, resume=resume, quiet=quiet)
        self.net = self.task.net

    def panel(self, sample: dict) -> np.ndarray:
        return self.task.panel_of(sample)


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


def _f(x, spec: str = ".4f") -> str:
    return "-" if x is None else format(x, spec)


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
