"""Registers the core datasets through ``featrecon_register_datasets``.

Factories import their modules lazily so that listing plugins stays cheap.
"""
from featrecon.plugins.hookspecs import hookimpl


@hookimpl
def featrecon_register_datasets(registry):
    pass  # filled in by the data loaders
