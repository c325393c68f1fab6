"""The depth-VO task (``featrecon train``): depth + VO with any feature reconstruction loss.

:class:`DepthVOTask` supplies the networks (:class:`~featrecon.training.system.DepthVOSystem`),
the per-layer learning-rate multipliers, the training and held-out datasets of ``data:``,
validation (depth metrics, and VO t_err on whole held-out sequences), the health statistics and
collapse flags of every log step, and the training panels; :class:`~featrecon.training.run.Run`
does the rest (run directory, resume, signals, non-finite steps, logs). :class:`Trainer` is
``Run(DepthVOTask(cfg))``. The config sections ``model``, ``loss`` and ``feature`` may not change
on resume. The checkpoint also records the training camera (``camera``: fx, fy, cx, cy of the
first logged batch's K at the network size, with that size), which ``featrecon predict``
compares with a user's intrinsics (:mod:`featrecon.inference.camera`).
"""
from __future__ import annotations

import sys

import torch

from featrecon.checkpoint import load_checkpoint, load_state
from featrecon.config import Config
from featrecon.data import schema
from featrecon.data.loader import SignalSafeDataLoader, build_dataset
from featrecon.evaluation.vo_eval import dataset_vo_errors, has_sequences
from featrecon.features import FeatureContext, build_feature, resolve_feature_requirements
from featrecon.models.loading import build_networks
from featrecon.models.lr_mult import param_groups
from featrecon.plugins import plugin_context
from featrecon.training.health import CollapseMonitor, training_health
from featrecon.training.panels import training_panel
from featrecon.training.run import NumericalFault, Run, unwrapped
from featrecon.training.system import DepthVOSystem
from featrecon.training.task import Task
from featrecon.training.validation import validate

__all__ = ["DepthVOTask", "Trainer", "NumericalFault", "unwrapped", "resolve_feature_requirements"]


class DepthVOTask(Task):
    """``DepthVOTask(cfg, plugins=None, datasets=None)``; ``datasets``: ``(train, val or None)``
    instead of those of ``data:`` (tests)."""

    KIND = "depth_vo"
    COMMAND = "train"
    RESUME_SECTIONS = ("model", "loss", "feature")
    CHANNELS_LAST = True

    def __init__(self, cfg: Config, plugins=None, datasets: tuple | None = None) -> None:
        super().__init__(cfg)
        self.plugins = plugins or plugin_context()
        resolve_feature_requirements(cfg, self.plugins)
        self._datasets = datasets
        self.collapse_monitor = CollapseMonitor()
        self._val_loader = None
        self.camera: dict | None = None  # the training camera (checkpoint "camera"; featrecon predict reads it)

    def build(self, device):
        cfg = self.cfg
        depth_net, vo_net = build_networks(cfg)
        feature = None
        if cfg.feature.name:
            opts = {"weights": cfg.feature.weights, **cfg.feature.options}
            feature = build_feature(self.plugins.features, cfg.feature.name, opts,
                                    FeatureContext(depth_net=depth_net, device=device, config=cfg))
        self.device = device
        return DepthVOSystem(cfg, depth_net, vo_net, feature, self.plugins.loss_terms).to(device)

    def param_groups(self, settings) -> list[dict]:
        return param_groups(self.module, settings.lr, settings.weight_decay, settings.bias_lr_mult,
                            use_multipliers=settings.lr_mult)

    def checkpoint_modules(self) -> dict:
        system = self.module
        models = {"depth_net": system.depth_net}
        if system.vo_net is not None:
            models["vo_net"] = system.vo_net
        fx = system.feature
        if fx is not None and fx.trainable and any(True for _ in fx.parameters()):
            models["feature"] = fx
        return models

    def load_models(self, ckpt: dict, path) -> None:
        system = self.module
        load_state(unwrapped(system.depth_net), ckpt["models"]["depth_net"], "depth network", path)
        if system.vo_net is not None:
            load_state(unwrapped(system.vo_net), ckpt["models"]["vo_net"], "VO network", path)
        if "feature" in ckpt["models"] and system.feature is not None:
            load_state(system.feature, ckpt["models"]["feature"], "feature", path)

    def compile(self) -> None:
        system = self.module
        system.depth_net = torch.compile(system.depth_net)
        if system.vo_net is not None:
            system.vo_net = torch.compile(system.vo_net)

    def init_weights(self, path: str, verbose: bool = True) -> None:
        ckpt = load_checkpoint(path, kind="depth_vo")
        net = unwrapped(self.module.depth_net)
        fresh = load_state(net, ckpt["models"]["depth_net"], "depth network", path, may_lack=net.new_on_fine_tune)
        if fresh and verbose:
            print(f"train.init_from={path}: {len(fresh)} depth-network tensors it lacks keep their initialisation "
                  f"({', '.join(sorted({k.rsplit('.', 2)[0] for k in fresh}))})", file=sys.stderr)
        if self.module.vo_net is not None and "vo_net" in ckpt["models"]:
            load_state(self.module.vo_net, ckpt["models"]["vo_net"], "VO network", path)

    def datasets(self) -> tuple:
        if self._datasets is not None:
            train_ds, val_ds = self._datasets
        else:
            train_ds = build_dataset(self.cfg, "train", plugins=self.plugins)
            val_ds = build_dataset(self.cfg, "val", plugins=self.plugins) if self.cfg.train.val_every else None
        return train_ds, val_ds

    def extra_state(self) -> dict:
        return {"camera": self.camera} if self.camera is not None else {}

    def load_extra_state(self, ckpt: dict, path) -> None:
        self.camera = ckpt.get("camera", self.camera)

    # ------------------------------------------------------------------ reports
    def validate(self, run, dataset) -> dict:
        cfg = self.cfg
        if self._val_loader is None or self._val_loader.dataset is not dataset:
            self._val_loader = SignalSafeDataLoader(dataset, batch_size=1, shuffle=False, num_workers=0)
        res = validate(self.module, self._val_loader, run.device, cfg.train.val_batches * cfg.train.batch_size,
                       caps=cfg.eval.caps, crop=None if cfg.eval.crop == "none" else cfg.eval.crop)
        vo_net = unwrapped(self.module.vo_net) if self.module.vo_net is not None else None
        if vo_net is not None and has_sequences(dataset):  # the VO net on whole held-out sequences
            vo = dataset_vo_errors(vo_net, dataset, run.device, cfg.eval.vo_lengths or None, cfg.eval.vo_step,
                                   cfg.train.batch_size)
            if vo is not None:
                res["vo"] = vo
        return res

    def validation_line(self, res: dict) -> str:
        d = res.get("depth", {})
        first = next(iter(d.values()), None) if d else None
        text = f"loss {res['loss']:.4g}"
        if first and first.get("abs_rel") is not None:
            text += f" abs_rel {first['abs_rel']:.3f} scale {res.get('scale_ratio', float('nan')):.3f}"
        if "vo" in res:
            text += f" t_err {res['vo']['t_err']:.1f}%"
        return text

    def log_extra(self, batch, total, terms, out) -> dict:
        if self.camera is None:  # the training camera, from the first logged batch (a log step syncs anyway)
            self.camera = _camera_of(batch[schema.K][0], self.cfg.data.width, self.cfg.data.height)
        return training_health(batch, out, unwrapped(self.module.depth_net))

    def on_log(self, run, record: dict) -> str | None:
        return self.collapse_monitor.update(record["step"], record)

    def progress(self, record: dict) -> dict:
        return {"loss": f"{record['loss']:.4g}", "img_s": f"{record['samples_per_s']:.1f}"}

    def panel(self, batch, out, step: int):
        return training_panel(batch, out, step)

    def summary_extra(self) -> dict:
        return {"collapsed": self.collapse_monitor.verdict, "collapse_episodes": self.collapse_monitor.episodes}


def _camera_of(K, width: int, height: int) -> dict:
    """The checkpoint's ``camera``: a training sample's K (at the network size ``width x height``)."""
    K = K.detach().double().cpu()
    return {"fx": float(K[0, 0]), "fy": float(K[1, 1]), "cx": float(K[0, 2]), "cy": float(K[1, 2]),
            "width": int(width), "height": int(height)}


class Trainer(Run):
    """``Trainer(cfg, out_dir, resume=False).run() -> summary dict``: :class:`Run` of a :class:`DepthVOTask`."""

    def __init__(self, cfg: Config, out_dir, resume: bool = False, plugins=None, quiet: bool = False,
                 datasets: tuple | None = None):
        super().__init__(DepthVOTask(cfg, plugins, datasets), out_dir, resume=resume, quiet=quiet)
        self.plugins = self.task.plugins

    @property
    def collapse_monitor(self) -> CollapseMonitor:
        return self.task.collapse_monitor
