"""Descriptor training: the Weerasekera-style net from posed RGB-D pairs (true or pseudo ground truth).

LOSS (multi-view matching cost volume along the epipolar line, deeply supervised). Per pair
(:mod:`featrecon.data.posed_rgbd`), ``descriptor.pixels`` reference pixels are drawn among
those with depth whose true match lies in the source image. Each gets D =
``descriptor.hypotheses`` inverse depths: the true one (index 0) and D-1 stratified samples
(bin centres for validation) of ``[0, 1.25 q99(1/depth)]`` of that image: the whole line,
from the point at infinity to the nearest surface. At each level l of ``descriptor.levels``
(:meth:`WeerasekeraDescriptor.forward_levels`, fine to coarse) pixels and K are scaled to the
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
coarse levels grow (measured: mean |F| x20 at 1/16 in 40 steps) until the top-down sum makes
the full-resolution map a blurred copy of them, and fine matching got WORSE; the log-scale
penalty pins every supervised level near unit magnitude, which also keeps the feature loss's
size predictable. ``cost="cosine"`` (1 - cosine of L2-normalised descriptors) is the
alternative. ACCURACY = fraction of pixels whose true hypothesis costs strictly less than
every negative (winner-take-all along the line), per level, on training batches and on
held-out pairs (``val.jsonl``; step 0 = the untrained net).

Run directory as ``featrecon train``: config.yaml, run.json, metrics.jsonl, val.jsonl, atomic
``latest.pt`` (``kind="descriptor"``, ``models["descriptor"]``, resolved config, optimiser,
step, RNG states with the pixel-sampling generator, sampler position: ``resume=True``
continues exactly), summary.json + summary.md. Also used: ``train.log_every``,
``train.ckpt_every``, ``train.val_every`` (0 = off), ``train.max_bad_steps``,
``train.device``, ``train.deterministic``, ``data.num_workers``. Held-out pairs:
``val_root``, else the last scene when there are two or more, else none.
"""
from __future__ import annotations

import json
import signal
import sys
import threading
import time
from pathlib import Path

import torch
import torch.nn.functional as F
from torch.utils.data import DataLoader, Subset

from featrecon.config import Config, to_dict
from featrecon.errors import ConfigError, FeatreconError
from featrecon.geometry import scale_intrinsics
from featrecon.io import atomic_write_text
from featrecon.models.descriptor_net import WeerasekeraDescriptor
from featrecon.training.checkpoint import (LATEST, checkpoint_config, load_checkpoint, load_state, rng_state,
                                           save_checkpoint, set_rng_state)
from featrecon.training.run_info import write_run_info
from featrecon.training.sampler import ResumableBatchSampler
from featrecon.training.trainer import _json_safe, _truncate_jsonl

__all__ = ["COSTS", "sample_pixels", "inverse_depth_hypotheses", "project_hypotheses", "sample_at",
           "matching_loss", "descriptor_loss", "pair_datasets", "DescriptorTrainer"]

COSTS = ("l1", "cosine")
SCALE_WEIGHT = 0.1  # weight of the log-scale penalty that keeps every supervised level at mean |F| ~ 1
_EPS = 1e-6


# ----------------------------------------------------------------------------- loss pieces

def sample_at(feat: torch.Tensor, pix: torch.Tensor) -> torch.Tensor:
    """Bilinear samples: feat (B, C, h, w), pix (B, N, 2) pixel coords (u, v) -> (B, C, N)."""
    h, w = feat.shape[-2:]
    g = torch.stack([2 * pix[..., 0] / max(w - 1, 1) - 1, 2 * pix[..., 1] / max(h - 1, 1) - 1], -1)
    return F.grid_sample(feat, g[:, None].to(feat.dtype), mode="bilinear", padding_mode="border",
                         align_corners=True)[:, :, 0]


def project_hypotheses(uv: torch.Tensor, rho: torch.Tensor, K_ref: torch.Tensor, K_src: torch.Tensor,
                       T_ref_to_src: torch.Tensor):
    """Source pixels of reference pixels at inverse depths.

    uv (B, P, 2) reference pixels, rho (B, P, D) inverse depths (1/m, 0 = infinity), K (B, 3, 3)
    at the resolution of uv / of the source, T (B, 4, 4) -> (pix (B, P, D, 2), in_front (B, P, D)).
    Uses ``X_src / depth = R K_ref^-1 [u, v, 1] + rho t`` (exact at rho = 0).
    """
    rays = torch.cat([uv, torch.ones_like(uv[..., :1])], -1) @ torch.linalg.inv(K_ref).transpose(-1, -2)
    a = rays @ T_ref_to_src[:, :3, :3].transpose(-1, -2)  # (B, P, 3)
    X = a[:, :, None, :] + rho[..., None] * T_ref_to_src[:, None, None, :3, 3]  # (B, P, D, 3)
    p = X @ K_src.transpose(-1, -2)[:, None]
    z = p[..., 2]
    return p[..., :2] / z.clamp_min(_EPS)[..., None], z > _EPS


def sample_pixels(depth: torch.Tensor, K_ref, K_src, T_ref_to_src, src_hw: tuple, n: int,
                  generator: torch.Generator):
    """Draw ``n`` reference pixels per image among those with depth > 0 whose true match lies in the source.

    depth (B, 1, H, W) -> (uv (B, n, 2) float pixel coords, depth (B, n), valid (B, n) bool).
    Uniform without replacement (``valid`` is False for fillers when fewer pixels qualify).
    """
    B, _, H, W = depth.shape
    n = min(int(n), H * W)
    v, u = torch.meshgrid(torch.arange(H, dtype=depth.dtype, device=depth.device),
                          torch.arange(W, dtype=depth.dtype, device=depth.device), indexing="ij")
    uv_all = torch.stack([u.reshape(-1), v.reshape(-1)], -1).expand(B, -1, -1)
    d_all = depth.reshape(B, -1)
    pix, front = project_hypotheses(uv_all, (1.0 / d_all.clamp_min(_EPS))[..., None], K_ref, K_src, T_ref_to_src)
    hs, ws = src_hw
    inside = front[..., 0] & (pix[..., 0, 0] >= 0) & (pix[..., 0, 0] <= ws - 1) & (pix[..., 0, 1] >= 0) \
        & (pix[..., 0, 1] <= hs - 1) & (d_all > 0)
    score = torch.rand(B, H * W, generator=generator).to(depth.device)
    idx = torch.where(inside, score, torch.full_like(score, -1.0)).topk(n, dim=1).indices
    gather = lambda t: torch.gather(t, 1, idx)  # noqa: E731
    uv = torch.stack([gather(uv_all[..., 0]), gather(uv_all[..., 1])], -1)
    return uv, gather(d_all), gather(inside)


def inverse_depth_hypotheses(depth: torch.Tensor, valid: torch.Tensor, n_hyp: int,
                             generator: torch.Generator | None = None) -> torch.Tensor:
    """(B, P) true depths -> (B, P, n_hyp) inverse depths: index 0 the truth, then D-1 bins of [0, rho_max].

    ``rho_max = 1.25 * q99`` of the valid inverse depths of each image; within each bin a
    uniform sample (``generator`` given) or the bin centre (None).
    """
    rho = 1.0 / depth.clamp_min(_EPS)
    rmax = torch.stack([torch.quantile(r[m], 0.99) if m.any() else r.new_tensor(1.0) for r, m in zip(rho, valid)])
    k = n_hyp - 1
    if generator is None:
        off = torch.full(rho.shape + (k,), 0.5)
    else:
        off = torch.rand(rho.shape + (k,), generator=generator)
    off = off.to(rho.device, rho.dtype)
    bins = (torch.arange(k, dtype=rho.dtype, device=rho.device) + off) / k * (1.25 * rmax)[:, None, None]
    return torch.cat([rho[..., None], bins], -1)


def matching_loss(f_ref, f_src, uv, rho, valid, K_ref, K_src, T, image_hw: tuple, src_hw: tuple,
                  temperature: float, min_offset_px: float, cost: str = "l1") -> dict:
    """Cost-volume cross-entropy at one level (module docstring).

    f_ref (B, C, h, w), f_src (B, C, hs, ws) descriptors; uv (B, P, 2) FULL-resolution reference
    pixels, rho (B, P, D) inverse depths (index 0 true), valid (B, P); K at full resolution;
    ``image_hw`` / ``src_hw`` the full-resolution sizes. Returns {"loss" 0-d, "correct" (N,) bool,
    "logits" (B, P, D) (-inf = excluded hypothesis), "ok" (B, P) pixels that count}.
    """
    if cost not in COSTS:
        raise ConfigError(f"descriptor cost must be one of {', '.join(COSTS)}, got {cost!r}")
    (h, w), (hs, ws) = f_ref.shape[-2:], f_src.shape[-2:]
    sx, sy, sxs, sys_ = w / image_hw[1], h / image_hw[0], ws / src_hw[1], hs / src_hw[0]
    uv_l = uv * uv.new_tensor([sx, sy])
    pix, front = project_hypotheses(uv_l, rho, scale_intrinsics(K_ref, sx, sy), scale_intrinsics(K_src, sxs, sys_), T)
    inside = front & (pix[..., 0] >= 0) & (pix[..., 0] <= ws - 1) & (pix[..., 1] >= 0) & (pix[..., 1] <= hs - 1)
    true_ok = valid & inside[..., 0]
    far = (pix - pix[..., :1, :]).norm(dim=-1) >= min_offset_px
    allowed = torch.cat([true_ok[..., None], (inside & far)[..., 1:]], -1)
    ok = true_ok & allowed[..., 1:].any(-1)
    B, P, D = rho.shape
    a = sample_at(f_ref, uv_l)  # (B, C, P)
    b = sample_at(f_src, pix.reshape(B, P * D, 2)).reshape(B, -1, P, D)
    if cost == "l1":
        scale = (a.abs().mean(1) * ok).sum() / ok.sum().clamp_min(1) + 1e-8
        c = (a[..., None] - b).abs().mean(1) / scale
    else:
        c = 1 - (F.normalize(a, dim=1)[..., None] * F.normalize(b, dim=1)).sum(1)
    logits = (-c / temperature).masked_fill(~allowed, float("-inf"))
    sel = logits[ok]  # (N, D)
    loss = -torch.log_softmax(sel, -1)[:, 0].mean() if len(sel) else logits.new_zeros(()) + 0 * a.sum()
    correct = sel[:, 0] > sel[:, 1:].max(-1).values
    return {"loss": loss, "correct": correct, "logits": logits, "ok": ok}


def descriptor_loss(levels_ref: list, levels_src: list, batch: dict, cfg, generator: torch.Generator | None,
                    cost: str = "l1", scale_weight: float = SCALE_WEIGHT):
    """Deeply supervised loss over ``cfg.levels`` (DescriptorConfig) -> (loss 0-d, stats {name: float}).

    ``levels_ref`` / ``levels_src``: fine-to-coarse maps (``forward_levels``); ``batch``: a
    collated pair batch. ``generator`` draws pixels and jitters hypotheses (None: a fixed
    generator and bin centres, for reproducible validation). loss = mean over the levels that
    have countable pixels of the matching cross-entropy + ``scale_weight`` * mean over levels of ``log(mean |F_l|)^2``.
    Stats: ``match``, ``scale_reg`` and per supervised level ``loss_l{k}`` (cross-entropy),
    ``acc_l{k}`` (None without pixels), ``n_l{k}`` (pixels counted), ``scale_l{k}`` (mean |F_l|).
    """
    depth, K_ref, K_src, T = batch["depth_ref"], batch["K_ref"], batch["K_src"], batch["T_ref_to_src"]
    hw, src_hw = tuple(batch["ref"].shape[-2:]), tuple(batch["src"].shape[-2:])
    g = generator if generator is not None else torch.Generator().manual_seed(int(cfg.seed) + 7919)
    uv, d, valid = sample_pixels(depth, K_ref, K_src, T, src_hw, cfg.pixels, g)
    rho = inverse_depth_hypotheses(d, valid, cfg.hypotheses, generator)
    match, reg, used, stats = 0.0, 0.0, 0, {}
    for lvl in cfg.levels:
        fr, fs = levels_ref[lvl], levels_src[lvl]
        r = matching_loss(fr, fs, uv, rho, valid, K_ref, K_src, T, hw, src_hw, cfg.temperature,
                          cfg.min_offset_px, cost)
        mag = 0.5 * (fr.abs().mean() + fs.abs().mean())
        n = int(r["correct"].numel())
        match, reg, used = match + r["loss"], reg + torch.log(mag + 1e-12) ** 2, used + (n > 0)
        stats.update({f"loss_l{lvl}": float(r["loss"].detach()), f"n_l{lvl}": n, f"scale_l{lvl}": float(mag.detach()),
                      f"acc_l{lvl}": float(r["correct"].float().mean()) if n else None})
    match, reg = match / max(used, 1), reg / len(cfg.levels)  # levels without a countable pixel add 0
    stats.update({"match": float(match.detach()), "scale_reg": float(reg.detach())})
    return match + scale_weight * reg, stats


# ----------------------------------------------------------------------------- data

def _pair_dataset(fmt: str, root, width: int, height: int):
    if not root:
        raise ConfigError("data.root: set it to the descriptor training data (--data-root DIR)")
    if fmt == "tum":
        from featrecon.data.tum import TumRGBDPairs
        return TumRGBDPairs(root, width=width, height=height)
    from featrecon.data.posed_rgbd import PosedRGBDPairs  # posed_rgbd and kitti_pseudo (export-pseudo-gt)
    return PosedRGBDPairs(root, width=width, height=height)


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

class DescriptorTrainer:
    """``DescriptorTrainer(cfg, out_dir, resume=False, dataset=None).run() -> summary dict``.

    ``dataset``: a pair dataset or ``(train, val_or_None)``; default :func:`pair_datasets`.
    ``cost``: ``"l1"`` (default) or ``"cosine"``; ``val_pairs``: held-out pairs evaluated
    every ``train.val_every`` steps (evenly spread over the held-out set).
    """

    def __init__(self, cfg: Config, out_dir, resume: bool = False, dataset=None, quiet: bool = False,
                 cost: str = "l1", val_root=None, val_pairs: int = 16):
        if cost not in COSTS:
            raise ConfigError(f"descriptor cost must be one of {', '.join(COSTS)}, got {cost!r}")
        self.cfg, self.out, self.quiet, self.cost = cfg, Path(out_dir), quiet, cost
        dev = cfg.train.device
        if dev.startswith("cuda") and not torch.cuda.is_available():
            raise ConfigError(f"train.device={dev}: CUDA is not available on this machine")
        self.device = torch.device(dev)
        latest = self.out / LATEST
        if latest.exists() and not resume:
            raise FeatreconError(f"{self.out}: run directory already holds a checkpoint; "
                                 "pass --resume to continue it or choose another --out")
        if cfg.train.deterministic:
            torch.use_deterministic_algorithms(True)
        if dataset is None:
            dataset = pair_datasets(cfg, val_root)
        self.train_ds, self.val_ds = dataset if isinstance(dataset, (tuple, list)) else (dataset, None)
        if self.val_ds is not None and len(self.val_ds):
            n = len(self.val_ds)
            k = min(int(val_pairs), n)
            self.val_ds = Subset(self.val_ds, sorted({round(i * (n - 1) / max(k - 1, 1)) for i in range(k)}))
        torch.manual_seed(cfg.descriptor.seed)
        self.net = WeerasekeraDescriptor().to(self.device)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=cfg.descriptor.lr)
        self.gen = torch.Generator().manual_seed(cfg.descriptor.seed)
        self.step, self.samples, self.bad_steps, self.metrics = 0, 0, 0, {}
        self._stop: int | None = None
        if resume and latest.exists():
            self._load_resume(latest)

    def _load_resume(self, path: Path) -> None:
        ckpt = load_checkpoint(path, kind="descriptor")
        stored = to_dict(checkpoint_config(ckpt, path))["descriptor"]
        now = to_dict(self.cfg)["descriptor"]
        for key in now:
            if key != "steps" and stored[key] != now[key]:
                raise ConfigError(f"{path}: cannot resume: descriptor.{key} differs from the stored run "
                                  f"({stored[key]!r} there, {now[key]!r} now)")
        if ckpt.get("cost", "l1") != self.cost:
            raise ConfigError(f"{path}: cannot resume: the run used cost {ckpt.get('cost')!r}, not {self.cost!r}")
        load_state(self.net, ckpt["models"]["descriptor"], "descriptor", path)
        self.optimizer.load_state_dict(ckpt["optimizer"])
        set_rng_state(ckpt["rng"])
        self.gen.set_state(ckpt["rng"]["sampling"])
        self.step, self.samples = int(ckpt["step"]), int(ckpt["sampler"]["samples"])
        self.bad_steps, self.metrics = int(ckpt.get("bad_steps", 0)), dict(ckpt.get("metrics", {}))
        for name in ("metrics.jsonl", "val.jsonl"):
            _truncate_jsonl(self.out / name, self.step)

    def state(self) -> dict:
        return {"kind": "descriptor", "step": self.step, "config": to_dict(self.cfg), "cost": self.cost,
                "models": {"descriptor": self.net.state_dict()}, "optimizer": self.optimizer.state_dict(),
                "rng": {**rng_state(), "sampling": self.gen.get_state()},
                "sampler": {"samples": self.samples, "world_size": 1}, "bad_steps": self.bad_steps,
                "metrics": self.metrics}

    def save(self) -> Path:
        save_checkpoint(self.out / LATEST, self.state())
        return self.out / LATEST

    def _signal(self, signum, frame):  # noqa: ARG002
        self._stop = signum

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
        for batch in DataLoader(ds, batch_size=self.cfg.descriptor.batch_size, shuffle=False, num_workers=0):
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
        with open(self.out / "val.jsonl", "a") as f:
            f.write(json.dumps(_json_safe(res)) + "\n")
        if not self.quiet:
            print(f"\n[val step {self.step}] loss {_fmt(res['loss'])} acc {_fmt(res['acc'])}", file=sys.stderr)

    def run(self) -> dict:
        cfg, d = self.cfg, self.cfg.descriptor
        self.out.mkdir(parents=True, exist_ok=True)
        write_run_info(self.out, cfg, "train-descriptor", {"resumed_at_step": self.step, "cost": self.cost})
        val_on = self.val_ds is not None and len(self.val_ds) > 0 and cfg.train.val_every > 0
        if val_on and self.step == 0:
            self._validate()
        sampler = ResumableBatchSampler(len(self.train_ds), d.batch_size, seed=d.seed, start_sample=self.samples,
                                        num_steps=max(d.steps - self.step, 0))
        workers = cfg.data.num_workers
        loader = DataLoader(self.train_ds, batch_sampler=sampler, num_workers=workers,
                            pin_memory=self.device.type == "cuda")
        main = threading.current_thread() is threading.main_thread()
        old = {s: signal.signal(s, self._signal) for s in (signal.SIGINT, signal.SIGTERM)} if main else {}
        bar = None
        if not self.quiet:
            from tqdm import tqdm
            bar = tqdm(total=d.steps, initial=self.step, desc="train-descriptor", unit="step", dynamic_ncols=True,
                       file=sys.stderr)
        log_f = open(self.out / "metrics.jsonl", "a")
        t_last, s_last, consecutive = time.perf_counter(), self.step, 0
        self.net.train()
        try:
            for batch in loader:
                loss, st = self._loss(batch, self.gen)
                self.optimizer.zero_grad(set_to_none=True)
                ok = bool(torch.isfinite(loss))
                if ok:
                    loss.backward()
                    ok = all(torch.isfinite(p.grad).all() for p in self.net.parameters() if p.grad is not None)
                if ok:
                    self.optimizer.step()
                    consecutive = 0
                else:
                    self.bad_steps, consecutive = self.bad_steps + 1, consecutive + 1
                    if consecutive >= cfg.train.max_bad_steps:
                        raise FeatreconError(f"{consecutive} consecutive steps with a non-finite descriptor loss or "
                                             f"gradient (step {self.step + 1}); last checkpoint: {self.out / LATEST}")
                self.step += 1
                self.samples += d.batch_size
                if self.step % cfg.train.log_every == 0 or self.step == d.steps:
                    now = time.perf_counter()
                    rate = (self.step - s_last) * d.batch_size / max(now - t_last, 1e-9)
                    t_last, s_last = now, self.step
                    rec = {"step": self.step, "loss": float(loss.detach()), **st, "lr": d.lr,
                           "pairs_per_s": rate, "bad_steps": self.bad_steps}
                    log_f.write(json.dumps(_json_safe(rec)) + "\n")
                    log_f.flush()
                    if bar is not None:
                        bar.set_postfix(loss=f"{rec['loss']:.4g}", acc=_fmt(st[f"acc_l{d.levels[0]}"]),
                                        pairs_s=f"{rate:.1f}")
                if bar is not None:
                    bar.update(1)
                if val_on and self.step % cfg.train.val_every == 0:
                    self._validate()
                if self.step % cfg.train.ckpt_every == 0 and self.step < d.steps:
                    self.save()
                if self._stop is not None:
                    break
        finally:
            if bar is not None:
                bar.close()
            log_f.close()
            for s, h in old.items():
                signal.signal(s, h)
        interrupted = self._stop is not None and self.step < d.steps
        if val_on and not interrupted and self.step % cfg.train.val_every != 0:
            self._validate()
        path = self.save()
        summary = {"step": self.step, "steps": d.steps, "finished": self.step >= d.steps and not interrupted,
                   "interrupted_by": self._stop if interrupted else None, "bad_steps": self.bad_steps,
                   "checkpoint": str(path), "cost": self.cost, "metrics": self.metrics}
        if summary["finished"]:
            text = json.dumps(_json_safe(summary), indent=2, default=str)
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
