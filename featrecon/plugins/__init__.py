"""Plugin system (pluggy). Third parties and built-ins register the same way.

A plugin is a module named by an entry point in the ``featrecon`` group::

    [project.entry-points.featrecon]
    census = "featrecon_census"

whose module defines hook implementations marked with :data:`featrecon.hookimpl`
(see :mod:`featrecon.plugins.hookspecs`); featrecon's own built-ins are entry points of the same
group. ``FEATRECON_DISABLE_PLUGIN_AUTOLOAD=1`` skips the entry points of other distributions.
:func:`plugin_context` is the process's one set of registries.
"""
from featrecon.plugins.hookspecs import hookimpl, hookspec
from featrecon.plugins.manager import PluginFailure, Plugins, load_plugins, plugin_context, reset_plugin_context
from featrecon.plugins.registry import (CommandRegistry, ConfigSectionRegistry, DatasetRegistry, FeatureRegistry,
                                        LossTermRegistry, NoOptions, RegistryEntry, TaskRegistry)

__all__ = [
    "hookimpl", "hookspec", "load_plugins", "plugin_context", "reset_plugin_context", "Plugins", "PluginFailure",
    "FeatureRegistry", "DatasetRegistry", "LossTermRegistry", "CommandRegistry", "ConfigSectionRegistry",
    "TaskRegistry", "RegistryEntry", "NoOptions",
]
