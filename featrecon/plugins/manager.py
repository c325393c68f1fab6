"""Load plugins from entry points and collect their registrations.

Each hook implementation is called on its own so that the registry knows which
distribution registered what, and so that one broken plugin cannot stop the others.
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass, field
from importlib import metadata

import pluggy

from featrecon.plugins.hookspecs import PROJECT, FeatreconSpecs
from featrecon.plugins.registry import (CommandRegistry, ConfigSectionRegistry, DatasetRegistry, FeatureRegistry,
                                        LossTermRegistry)

ENTRY_POINT_GROUP = "featrecon"
DISABLE_ENV = "FEATRECON_DISABLE_PLUGIN_AUTOLOAD"
# Core modules registered directly: they are part of featrecon, not plugins.
CORE_MODULES = ("featrecon.data.builtin", "featrecon.losses")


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


def _autoload_enabled() -> bool:
    return os.environ.get(DISABLE_ENV, "").strip().lower() not in ("1", "true", "yes", "on")


def load_plugins(extra: list | None = None, autoload: bool | None = None, warn: bool = True) -> Plugins:
    """Build a plugin manager, load entry points and fill fresh registries.

    Args:
        extra: additional plugin objects/modules to register (e.g. in tests), as
            ``(name, obj)`` pairs or bare objects.
        autoload: load the ``featrecon`` entry-point group; default: unless
            ``FEATRECON_DISABLE_PLUGIN_AUTOLOAD`` is set.
        warn: print failures to stderr.
    """
    import importlib

    pm = pluggy.PluginManager(PROJECT)
    pm.add_hookspecs(FeatreconSpecs)
    failures: list[PluginFailure] = []
    sources: dict[str, str] = {}

    for mod_name in CORE_MODULES:
        mod = importlib.import_module(mod_name)
        pm.register(mod, name=mod_name)
        sources[mod_name] = "featrecon"

    if autoload is None:
        autoload = _autoload_enabled()
    if autoload:
        for ep in sorted(metadata.entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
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
    for hook, registry in ((pm.hook.featrecon_register_features, features),
                           (pm.hook.featrecon_register_datasets, datasets),
                           (pm.hook.featrecon_register_loss_terms, loss_terms),
                           (pm.hook.featrecon_register_commands, commands),
                           (pm.hook.featrecon_register_config_sections, config_sections)):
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
    return Plugins(pm, features, datasets, failures, sources, loss_terms, commands, config_sections)
