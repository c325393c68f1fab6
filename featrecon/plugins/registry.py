"""Name -> factory registries filled by plugin hooks."""
from __future__ import annotations

import difflib
import dataclasses
import keyword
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


@dataclass
class NoOptions:
    """The ``options=`` of a feature or loss term that takes no options of its own: any is refused."""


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


class TaskRegistry(_Registry):
    """Training tasks of the one run loop: ``factory(cfg) -> Task``
    (:class:`featrecon.training.task.Task`); ``featrecon train-task NAME`` trains one."""

    kind = "task"


class CommandRegistry(_Registry):
    """``featrecon <name>`` sub-commands: ``factory()`` -> an object (or module) with ``HELP``,
    ``add_arguments(parser)`` and ``run(args) -> int`` (the contract of :mod:`featrecon.commands`).

    Entries keep their registration order (featrecon's own first: the order of ``featrecon
    --help``). A command of another distribution named like one of featrecon's is not an error
    that stops its plugin's other commands: it is kept in :attr:`shadowed` (the command line warns
    and skips it)."""

    kind = "command"
    BUILTIN_SOURCE = "featrecon"

    def __init__(self) -> None:
        super().__init__()
        self.shadowed: list[RegistryEntry] = []

    def add(self, name: str, factory: Callable[..., Any], **metadata: Any) -> None:
        other = self._entries.get(name) if isinstance(name, str) else None
        if other is not None and other.source == self.BUILTIN_SOURCE and self._source[0] != self.BUILTIN_SOURCE:
            if callable(factory):
                self.shadowed.append(RegistryEntry(name, factory, self._source[0], self._source[1], dict(metadata)))
                return
        super().add(name, factory, **metadata)

    def entries(self) -> list[RegistryEntry]:
        return list(self._entries.values())


class ConfigSectionRegistry(_Registry):
    """Top-level config sections owned by plugins: ``add(name, cls, **checks)``.

    ``cls`` is a dataclass whose every field has a typed default (nested dataclasses
    allowed); :mod:`featrecon.config` then treats ``NAME:`` in YAML files, ``--set NAME.KEY=V``,
    ``cfg.NAME`` and the stored config exactly like its own sections. Checks, run by
    :func:`featrecon.config.validate` with the same messages as the core's: on the fields, as the
    core declares its own (``featrecon.defaults.one_of`` / ``positive`` / ``non_negative``), and
    optionally here: ``choices={"key": (allowed, ...)}``, ``positive=("key", ...)`` (> 0),
    ``non_negative=("key", ...)`` (>= 0), and ``validate=fn`` (``fn(section)`` raises
    :class:`featrecon.errors.ConfigError` naming ``NAME.key``). Keys are relative to the section.
    """

    kind = "config section"

    def add(self, name: str, factory: Callable[..., Any], **metadata: Any) -> None:
        if not isinstance(name, str) or not name.isidentifier() or keyword.iskeyword(name):
            raise PluginError(f"{self.kind} name must be a Python identifier, got {name!r}")
        if not (isinstance(factory, type) and dataclasses.is_dataclass(factory)):
            raise PluginError(f"{self.kind} {name!r}: expected a dataclass, got {factory!r}")
        try:
            factory()
        except TypeError as exc:
            raise PluginError(f"{self.kind} {name!r}: every field of {factory.__name__} needs a default ({exc})") \
                from None
        unknown = sorted(set(metadata) - {"choices", "positive", "non_negative", "validate", "description"})
        if unknown:
            raise PluginError(f"{self.kind} {name!r}: unknown option {unknown[0]!r} (options: choices, positive, "
                              "non_negative, validate, description)")
        if metadata.get("validate") is not None and not callable(metadata["validate"]):
            raise PluginError(f"{self.kind} {name!r}: validate must be callable")
        super().add(name, factory, **metadata)
