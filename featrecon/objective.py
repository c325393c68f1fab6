"""The training objective: a weighted sum of named loss terms (``loss.terms``).

``loss.terms`` maps a term's name to its weight, e.g. the paper's ``{ir: 1, fr: 0.1, ds: 10}``;
``loss.options.<name>`` holds a term's own options. Every term, the paper's three included, is
built by a factory registered through the ``featrecon_register_loss_terms`` hook::

    @featrecon.hookimpl
    def featrecon_register_loss_terms(registry):
        registry.add("census_ir", build, description="census-transform photometric error")

``factory(options: dict, context: TermContext) -> LossTerm | None``; ``None`` means the term
does not apply to this run (``fr`` without a feature). A :class:`LossTerm` is an
``nn.Module`` whose ``forward(step: StepData)`` returns a 0-d tensor, or a dict holding the
term under its own name plus any parts worth logging (``{"ir": ..., "ir_stereo": ...}``).

What a term sees (:class:`StepData`): the batch, the depth network's outputs, the
synthesised views (each live view warped into the reference frame, out-of-view rule
applied), the feature extractor and the warp the system uses.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any, Callable

import torch
from torch import nn

from featrecon.config import typed_options
from featrecon.errors import ConfigError, PluginError

__all__ = ["View", "StepData", "TermContext", "LossTerm", "Objective"]


@dataclass
class View:
    """One live view synthesised into the reference frame (all tensors float32).

    name: ``"stereo"`` or ``"temporal"``; live (B, 3, H, W) the live image; T (B, 4, 4)
    reference camera -> live camera; K_ref, K_live (B, 3, 3); warped (B, 3, H, W) the live
    image sampled at the reference pixels' projections; valid (B, 1, H, W) bool, the tap is
    inside the live view; synth (B, 3, H, W) ``warped`` with ``loss.out_of_view`` applied;
    mask (B, 1, H, W) bool or None, the pixels a reconstruction term counts.
    """

    name: str
    live: torch.Tensor
    T: torch.Tensor
    K_ref: torch.Tensor
    K_live: torch.Tensor
    warped: torch.Tensor
    valid: torch.Tensor
    synth: torch.Tensor
    mask: torch.Tensor | None


@dataclass
class StepData:
    """Everything of one training step a loss term may use.

    batch: the collated sample dict (:mod:`featrecon.data.schema`); ref (B, 3, H, W) float32
    reference image in [0, 1]; outputs: the depth network's outputs (``inv_depth``,
    ``depth`` (B, 1, H, W), ``features`` with the learnable decoder) plus ``T_temporal``;
    views: the synthesised views; warp(source, depth, T, K_ref, K_src, fill=None) ->
    (warped, valid), the system's float32 inverse warp (:func:`featrecon.geometry.inverse_warp`);
    out_of_view: ``loss.out_of_view``; feature: the run's feature extractor or None;
    image_fill: (1, 3, 1, 1) what an out-of-view tap of an image samples (``loss.fill_rgb``
    under ``loss.out_of_view=mean``), else None.
    """

    batch: dict
    ref: torch.Tensor
    outputs: dict
    views: list[View]
    warp: Callable[..., tuple]
    out_of_view: str
    feature: Any = None
    image_fill: torch.Tensor | None = None
    extra: dict = field(default_factory=dict)  # room for what one term computes for another


@dataclass
class TermContext:
    """What a term factory may use: the resolved config and the run's feature extractor."""

    config: Any
    feature: Any = None


class LossTerm(nn.Module):
    """A term of the objective: ``forward(step: StepData) -> 0-d tensor | dict[str, 0-d tensor]``."""

    def forward(self, step: StepData):  # pragma: no cover - the contract
        raise NotImplementedError


def _as_parts(name: str, value) -> dict[str, torch.Tensor]:
    if isinstance(value, torch.Tensor):
        return {name: value}
    if isinstance(value, dict) and name in value:
        return dict(value)
    raise PluginError(f"loss term {name!r} returned {type(value).__name__}; expected a 0-d tensor or a dict "
                      f"holding key {name!r}")


class Objective(nn.Module):
    """``L = sum_k w_k L_k`` over the terms of ``loss.terms`` that apply to this run.

    ``forward(step) -> (total, parts)``; ``parts`` holds every term unweighted under its name
    and the parts the terms report (``ir_stereo``, ``fr_temporal``, ...).
    """

    def __init__(self, registry, cfg, feature=None) -> None:
        super().__init__()
        self.weights: dict[str, float] = {}
        self.terms = nn.ModuleDict()
        options = cfg.loss.options
        unknown = sorted(set(options) - set(cfg.loss.terms))
        if unknown:
            raise ConfigError(f"loss.options.{unknown[0]}: options for a term that loss.terms does not use "
                              f"(terms: {', '.join(cfg.loss.terms)})")
        context = TermContext(config=cfg, feature=feature)
        for name, weight in cfg.loss.terms.items():
            try:
                entry = registry.get(name)
            except PluginError as exc:
                raise ConfigError(f"loss.terms.{name}: {exc}") from None
            opts = options.get(name, {})
            if not isinstance(opts, dict):
                raise ConfigError(f"loss.options.{name}: expected a mapping, got {type(opts).__name__}")
            cls = entry.metadata.get("options")  # a term's options dataclass: checked and typed here
            if cls is not None:
                opts = dataclasses.asdict(typed_options(cls, opts, f"loss.options.{name}"))
            term = entry.factory(dict(opts), context)
            if term is None:
                continue
            if not isinstance(term, nn.Module):
                raise PluginError(f"loss term {name!r}: its factory returned {type(term).__name__}, "
                                  "expected a featrecon.objective.LossTerm (an nn.Module)")
            self.terms[name] = term
            self.weights[name] = float(weight)

    def forward(self, step: StepData):
        parts: dict[str, torch.Tensor] = {}
        total = step.ref.new_zeros(())
        for name, term in self.terms.items():
            got = _as_parts(name, term(step))
            parts.update(got)
            total = total + self.weights[name] * got[name]
        return total, parts
