"""The dense feature-extractor contract used by the feature reconstruction loss."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from featrecon.config import Config, get, set_value, typed_options
from featrecon.errors import ConfigError, PluginError


class FeatureExtractor(nn.Module):
    """A dense descriptor ``F``: images (B, 3, H, W) in [0, 1] -> (B, C, H/s, W/s).

    Subclasses set ``channels`` (C) and ``stride`` (s, feature map = input / s) and
    implement :meth:`forward`. ``trainable`` extractors (e.g. the depth decoder's own
    features) receive gradients from the feature loss; frozen ones run in eval mode
    under ``torch.no_grad``.
    """

    channels: int = 0
    stride: int = 1
    trainable: bool = False

    def forward(self, images: torch.Tensor) -> torch.Tensor:  # pragma: no cover - abstract
        raise NotImplementedError

    def from_depth_output(self, outputs: dict) -> torch.Tensor | None:
        """The reference view's features when the depth net's forward already computed them.

        ``outputs`` is the depth network's output dict for the reference batch. An extractor
        that *is* (part of) the depth network returns its ``(B, C, H/s, W/s)`` features from
        there, so the training system runs it only on the live views; every other extractor
        returns ``None`` (the default) and is run on all three images.
        """
        return None


@dataclass
class FeatureContext:
    """What a feature factory may use: the networks being trained and the config.

    Attributes:
        depth_net: the depth network under training (or ``None`` outside training).
        device: where the extractor will run.
        config: the resolved :class:`featrecon.config.Config` (or ``None``).
    """

    depth_net: nn.Module | None = None
    device: torch.device = field(default_factory=lambda: torch.device("cpu"))
    config: Any = None


def flag_option(options: dict, key: str, default: bool, feature: str) -> bool:
    """A boolean ``feature.KEY`` option for a factory: a bool, or the text true/false/1/0/yes/no
    (``--set feature.KEY=...`` may deliver either); anything else is a PluginError."""
    v = options.get(key, default)
    if isinstance(v, str) and v.lower() in ("true", "false", "1", "0", "yes", "no"):
        return v.lower() in ("true", "1", "yes")
    if isinstance(v, bool):
        return v
    raise PluginError(f"feature.{key}: expected true or false for feature {feature!r}, got {v!r}")


UNTRAINED = "untrained"


def untrained_seed(weights: str, feature: str) -> int | None:
    """``feature.weights`` = ``untrained`` / ``untrained:SEED`` -> SEED (default 0), the seed of a freshly
    initialised network (a feature's "untrained network" control); None for any other value (a path).
    ``untrained:`` followed by a non-integer is a PluginError."""
    head, _, seed_text = str(weights).partition(":")
    if head != UNTRAINED:
        return None
    try:
        return int(seed_text or "0")
    except ValueError:
        raise PluginError(f"feature.weights={weights}: expected {UNTRAINED} or {UNTRAINED}:SEED (an integer) "
                          f"(feature {feature!r})") from None


def build_feature(registry, name: str, options: dict, context: FeatureContext) -> FeatureExtractor:
    """Build feature ``name`` from a registry and check that it honours the contract."""
    entry = registry.get(name)
    options = dict(options)
    cls = entry.metadata.get("options")  # the feature's options dataclass: checked and typed here
    if cls is not None:
        weights = options.pop("weights", None)  # feature.weights is the core section's, every feature's
        try:
            typed = typed_options(cls, options, "feature", f" for feature {name!r}")
        except ConfigError as exc:
            raise PluginError(str(exc)) from None
        options = {**dataclasses.asdict(typed), **({} if weights is None else {"weights": weights})}
    try:
        fx = entry.factory(options, context)
    except PluginError:
        raise
    except (FileNotFoundError, ValueError, KeyError, RuntimeError) as exc:
        raise PluginError(f"feature {name!r} ({entry.source}) could not be built: {exc}") from exc
    if not isinstance(fx, FeatureExtractor):
        raise PluginError(f"feature {name!r} ({entry.source}): factory returned {type(fx).__name__}, "
                          "expected a featrecon.features.FeatureExtractor")
    if int(fx.channels) <= 0 or int(fx.stride) <= 0:
        raise PluginError(f"feature {name!r}: channels and stride must be positive, got {fx.channels}, {fx.stride}")
    return fx


def resolve_feature_requirements(cfg: Config, plugins) -> Config:
    """Apply the config values a feature plugin declares it needs (``requires`` metadata).

    A value the user set explicitly to something else is a ConfigError; a default is
    switched (e.g. ``--feature depth_decoder`` selects the learnable decoder).
    """
    if not cfg.feature.name:
        return cfg
    entry = plugins.features.get(cfg.feature.name)
    explicit = getattr(cfg, "explicit_keys", set())
    for key, value in entry.metadata.get("requires", {}).items():
        if get(cfg, key) == value:
            continue
        if key in explicit:
            raise ConfigError(f"feature {cfg.feature.name!r} needs {key}={value}, but the config sets "
                              f"{key}={get(cfg, key)} explicitly")
        set_value(cfg, key, value)
    return cfg
