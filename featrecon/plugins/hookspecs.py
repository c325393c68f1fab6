"""The hook specifications: the whole plugin API in one place."""
from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:  # pragma: no cover
    from featrecon.plugins.registry import (CommandRegistry, ConfigSectionRegistry, DatasetRegistry, FeatureRegistry,
                                            LossTermRegistry, TaskRegistry)

PROJECT = "featrecon"
hookspec = pluggy.HookspecMarker(PROJECT)
#: Marker for hook implementations: ``@featrecon.hookimpl``.
hookimpl = pluggy.HookimplMarker(PROJECT)


class FeatreconSpecs:
    """Hooks a plugin may implement. Each receives a registry and adds entries to it."""

    @hookspec
    def featrecon_register_features(self, registry: "FeatureRegistry") -> None:
        """Register dense feature extractors.

        Call ``registry.add(name, factory, **metadata)`` where
        ``factory(options: dict, context: FeatureContext) -> FeatureExtractor``.
        Optional metadata: ``channels``, ``stride``, ``trainable`` (shown by
        ``featrecon plugins`` without building the extractor), ``description``, and
        ``requires`` -- a dict of config values the feature needs (e.g.
        ``{"model.decoder": "learnable"}``), applied to the resolved config.
        """

    @hookspec
    def featrecon_register_datasets(self, registry: "DatasetRegistry") -> None:
        """Register datasets.

        Call ``registry.add(name, factory, description=..., capabilities=...)`` where
        ``factory(cfg: DataConfig, split: str, **kwargs) -> torch.utils.data.Dataset``
        returns samples in the batch schema of :mod:`featrecon.data.schema`.

        ``capabilities``: a :class:`featrecon.data.capabilities.DatasetCapabilities` (or a
        dict of its fields) saying what the commands may do with the dataset: ``splits``,
        ``schema`` (``"triplet"`` training samples or ``"pair"`` descriptor pairs),
        ``poses`` (sequences with ground-truth poses: ``eval-vo``), ``stereo``
        (``export-pseudo-gt``), ``depth_gt`` (``eval-depth``), ``eval_crop``
        (``"garg"`` | ``"none"``), ``metric_scale``, ``detect(root: Path) -> bool`` (does
        a ``--data-root`` folder have this layout? lets ``train --data-root DIR`` pick the
        dataset), ``layout`` (text for messages) and ``reads_root``. Without it the
        dataset gets the conservative default: triplet schema, train/val/test, nothing
        else (trainable with ``--set data.dataset=NAME``; the evaluation commands refuse it).
        """

    @hookspec
    def featrecon_register_loss_terms(self, registry: "LossTermRegistry") -> None:
        """Register terms of the training objective.

        Call ``registry.add(name, factory, description=...)`` where
        ``factory(options: dict, context: TermContext) -> LossTerm`` (:mod:`featrecon.objective`).
        The objective is the weighted sum of the terms named in ``loss.terms``; a term sees
        the batch, the networks' outputs and the synthesised views.
        """

    @hookspec
    def featrecon_register_commands(self, registry: "CommandRegistry") -> None:
        """Register ``featrecon <name>`` sub-commands.

        Call ``registry.add(name, factory, help=...)`` where ``factory()`` returns an object or
        module with ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``. ``factory`` is
        only called when the command line is built, so registering stays cheap (import heavy
        modules inside ``run``). A name that a built-in command already has is an error.
        """

    @hookspec
    def featrecon_register_config_sections(self, registry: "ConfigSectionRegistry") -> None:
        """Register top-level config sections that a plugin's own code reads.

        Call ``registry.add(name, cls, validate=...)`` (checks on ``cls``'s fields, or ``choices=...``,
        ``positive=...``, ``non_negative=...``)
        where ``cls`` is a dataclass with a typed default for every field. The core config
        (:mod:`featrecon.config`) then accepts ``NAME:`` in YAML files and ``--set NAME.KEY=VALUE``
        with the strictness of its own sections (unknown keys rejected, types coerced), stores
        the section in checkpoints and exposes it as ``cfg.NAME``. A name that a core section
        already has is skipped with a warning.
        """

    @hookspec
    def featrecon_register_tasks(self, registry: "TaskRegistry") -> None:
        """Register training tasks of the one run loop.

        Call ``registry.add(name, factory, description=...)`` where ``factory(cfg: Config) -> Task``
        (:class:`featrecon.training.task.Task`: the task's modules, data, loss and reports).
        ``featrecon train-task NAME --out RUN_DIR`` then trains it with the run directory, resume,
        stop signals, non-finite-step policy, schedule, AMP, clipping, DDP and logs of every
        featrecon run. Import torch inside ``factory``, not at module level.
        """
