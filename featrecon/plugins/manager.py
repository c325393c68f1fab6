"""Load plugins from entry points and collect their registrations.

Built-ins and third parties come in through the same door, the ``featrecon`` entry-point group:
featrecon's own entry points (its datasets, loss terms and commands, then the built-in plugins
of ``featrecon_plugins``) always load; ``FEATRECON_DISABLE_PLUGIN_AUTOLOAD=1`` skips only those of
other distributions. Each hook implementation is called on its own so that the registry knows
which distribution registered what, and so that one broken plugin cannot stop the others.

:func:`plugin_context` is the process's one :class:`Plugins`, built at its first use;
:func:`load_plugins` builds a fresh one (tests, ``extra`` plugins).
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from importlib import metadata

import pluggy

from featrecon.plugins.hookspecs import PROJECT, FeatreconSpecs
from featrecon.plugins.registry import (CommandRegistry, ConfigSectionRegistry, DatasetRegistry, FeatureRegistry,
                                        LossTermRegistry, TaskRegistry)

ENTRY_POINT_GROUP = "featrecon"
DISABLE_ENV = "FEATRECON_DISABLE_PLUGIN_AUTOLOAD"
#: the distribution whose entry points are the built-ins (loaded even with autoload disabled)
BUILTIN_DISTRIBUTION = "featrecon"

_builds = 0  # plugin managers built in this process (a test checks that one command builds one)


@dataclass
class PluginFailure:
    """A plugin that failed to import or to register."""

    name: str
    source: str
    error: str

    def __str__(self) -> str:
        return f"plugin {self.name!r} ({self.source}) failed: {self.error}"


@dataclass
class Plugins:
    """The loaded plugin manager and the registries it filled."""

    manager: pluggy.PluginManager
    features: FeatureRegistry
    datasets: DatasetRegistry
    failures: list[PluginFailure] = field(default_factory=list)
    sources: dict[str, str] = field(default_factory=dict)  # plugin name -> distribution
    loss_terms: LossTermRegistry = field(default_factory=LossTermRegistry)
    commands: CommandRegistry = field(default_factory=CommandRegistry)
    config_sections: ConfigSectionRegistry = field(default_factory=ConfigSectionRegistry)
    tasks: TaskRegistry = field(default_factory=TaskRegistry)


def _autoload_enabled() -> bool:
    return os.environ.get(DISABLE_ENV, "").strip().lower() not in ("1", "true", "yes", "on")


def _entry_points(third_party: bool) -> list:
    """The ``featrecon`` group's entry points: featrecon's own first (its core modules, then the
    built-in plugins; each by name), then, when ``third_party``, the other distributions' by name."""
    def dist(ep) -> str:
        return ep.dist.name if ep.dist is not None else "?"

    eps = list(metadata.entry_points(group=ENTRY_POINT_GROUP))
    own = sorted((ep for ep in eps if dist(ep) == BUILTIN_DISTRIBUTION),
                 key=lambda ep: (not ep.value.startswith("featrecon."), ep.name))
    others = sorted((ep for ep in eps if dist(ep) != BUILTIN_DISTRIBUTION), key=lambda ep: ep.name)
    return own + (others if third_party else [])


def load_plugins(extra: list | None = None, autoload: bool | None = None, warn: bool = True) -> Plugins:
    """Build a plugin manager, load entry points and fill fresh registries.

    Args:
        extra: additional plugin objects/modules to register (e.g. in tests), as
            ``(name, obj)`` pairs or bare objects.
        autoload: also load other distributions' entry points (featrecon's own always load);
            default: unless ``FEATRECON_DISABLE_PLUGIN_AUTOLOAD`` is set.
        warn: print failures to stderr.
    """
    global _builds
    _builds += 1
    pm = pluggy.PluginManager(PROJECT)
    pm.add_hookspecs(FeatreconSpecs)
    failures: list[PluginFailure] = []
    sources: dict[str, str] = {}

    if autoload is None:
        autoload = _autoload_enabled()
    for ep in _entry_points(third_party=autoload):
        dist = ep.dist.name if ep.dist is not None else "?"
        if pm.get_plugin(ep.name) is not None or pm.is_blocked(ep.name):
            continue
        try:
            obj = ep.load()
            pm.register(obj, name=ep.name)
        except Exception as exc:  # a broken plugin must not stop the others
            failures.append(PluginFailure(ep.name, dist, f"{type(exc).__name__}: {exc}"))
            continue
        sources[ep.name] = dist
    for item in extra or []:
        name, obj = item if isinstance(item, tuple) else (getattr(item, "__name__", repr(item)), item)
        pm.register(obj, name=name)
        sources[name] = "<direct>"
    try:
        pm.check_pending()
    except pluggy.PluginValidationError as exc:
        failures.append(PluginFailure(getattr(exc, "plugin_name", "?"), "?", str(exc)))

    features, datasets = FeatureRegistry(), DatasetRegistry()
    loss_terms, commands, config_sections = LossTermRegistry(), CommandRegistry(), ConfigSectionRegistry()
    tasks = TaskRegistry()
    for hook, registry in ((pm.hook.featrecon_register_features, features),
                           (pm.hook.featrecon_register_datasets, datasets),
                           (pm.hook.featrecon_register_loss_terms, loss_terms),
                           (pm.hook.featrecon_register_commands, commands),
                           (pm.hook.featrecon_register_config_sections, config_sections),
                           (pm.hook.featrecon_register_tasks, tasks)):
        for impl in hook.get_hookimpls():
            registry._source = (sources.get(impl.plugin_name, "?"), impl.plugin_name)
            try:
                impl.function(registry=registry)
            except Exception as exc:
                failures.append(PluginFailure(impl.plugin_name, registry._source[0], f"{type(exc).__name__}: {exc}"))
        registry._source = ("<direct>", "<direct>")
    if warn:
        for f in failures:
            print(f"warning: {f}", file=sys.stderr)
    return Plugins(pm, features, datasets, failures, sources, loss_terms, commands, config_sections, tasks)


_context: Plugins | None = None  # the process's plugins (plugin_context)


def plugin_context() -> Plugins:
    """The process's plugins: built at the first call (its failures printed once), then shared."""
    global _context
    if _context is None:
        _context = load_plugins(warn=True)
    return _context


def reset_plugin_context() -> None:
    """Forget the process's plugins (the next :func:`plugin_context` builds them anew)."""
    global _context
    _context = None
