"""Name -> factory registries filled by plugin hooks."""
from __future__ import annotations

import difflib
from dataclasses import dataclass, field
from typing import Any, Callable

from featrecon.errors import PluginError


@dataclass
class RegistryEntry:
    """One registered factory and where it came from."""

    name: str
    factory: Callable[..., Any]
    source: str  # distribution (package) that registered it, e.g. "featrecon"
    plugin: str  # entry-point / plugin name
    metadata: dict = field(default_factory=dict)


class _Registry:
    kind = "entry"

    def __init__(self) -> None:
        self._entries: dict[str, RegistryEntry] = {}
        self._source = ("<direct>", "<direct>")  # set by the manager around each hook call

    def add(self, name: str, factory: Callable[..., Any], **metadata: Any) -> None:
        """Register ``factory`` under ``name``; a duplicate name is an error."""
        if not isinstance(name, str) or not name:
            raise PluginError(f"{self.kind} name must be a non-empty string, got {name!r}")
        if not callable(factory):
            raise PluginError(f"{self.kind} {name!r}: factory must be callable")
        if name in self._entries:
            other = self._entries[name]
            raise PluginError(f"{self.kind} {name!r} registered twice (by {other.source} and {self._source[0]})")
        self._entries[name] = RegistryEntry(name, factory, self._source[0], self._source[1], dict(metadata))

    def get(self, name: str) -> RegistryEntry:
        if name not in self._entries:
            known = ", ".join(sorted(self._entries)) or "none"
            close = difflib.get_close_matches(name, list(self._entries), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise PluginError(f"unknown {self.kind} {name!r}{hint}; known: {known}")
        return self._entries[name]

    def names(self) -> list[str]:
        return sorted(self._entries)

    def entries(self) -> list[RegistryEntry]:
        return [self._entries[n] for n in self.names()]

    def __contains__(self, name: str) -> bool:
        return name in self._entries


class FeatureRegistry(_Registry):
    """Dense feature extractors: ``factory(options: dict, context) -> FeatureExtractor``."""

    kind = "feature"


class DatasetRegistry(_Registry):
    """Datasets: ``factory(cfg: DataConfig, split: str, **kwargs) -> Dataset``."""

    kind = "dataset"


class LossTermRegistry(_Registry):
    """Loss terms of the objective: ``factory(options: dict, context) -> LossTerm``
    (see :mod:`featrecon.objective`)."""

    kind = "loss term"


class CommandRegistry(_Registry):
    """``featrecon <name>`` sub-commands: ``factory()`` -> an object (or module) with ``HELP``,
    ``add_arguments(parser)`` and ``run(args) -> int`` (the contract of :mod:`featrecon.cli`)."""

    kind = "command"
