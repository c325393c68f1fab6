"""The hook specifications: the whole plugin API in one place."""
from __future__ import annotations

from typing import TYPE_CHECKING

import pluggy

if TYPE_CHECKING:  # pragma: no cover
    from featrecon.plugins.registry import DatasetRegistry, FeatureRegistry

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
