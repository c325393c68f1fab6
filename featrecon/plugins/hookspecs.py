"""The hook specifications: the whole plugin API in one place."""
from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:  # pragma: no cover
    from featrecon.plugins.registry import CommandRegistry, DatasetRegistry, FeatureRegistry, LossTermRegistry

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

        Call ``registry.add(name, factory, description=...)`` where
        ``factory(cfg: DataConfig, split: str, **kwargs) -> torch.utils.data.Dataset``
        returns samples in the batch schema of :mod:`featrecon.data.schema`.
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
