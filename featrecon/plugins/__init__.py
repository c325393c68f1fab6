"""Plugin system (pluggy). Third parties and built-ins register the same way.

A plugin is a module named by an entry point in the ``featrecon`` group::

    [project.entry-points.featrecon]
    census = "featrecon_census"

whose module defines hook implementations marked with :data:`featrecon.hookimpl`
(see :mod:`featrecon.plugins.hookspecs`). ``FEATRECON_DISABLE_PLUGIN_AUTOLOAD=1``
turns entry-point loading off.
"""
from featrecon.plugins.hookspecs import hookimpl, hookspec
from featrecon.plugins.manager import PluginFailure, Plugins, load_plugins
from featrecon.plugins.registry import (CommandRegistry, ConfigSectionRegistry, DatasetRegistry, FeatureRegistry,
                                        LossTermRegistry, RegistryEntry)

__all__ = [
    "hookimpl", "hookspec", "load_plugins", "Plugins", "PluginFailure",
    "FeatureRegistry", "DatasetRegistry", "LossTermRegistry", "CommandRegistry", "ConfigSectionRegistry",
    "RegistryEntry",
]
