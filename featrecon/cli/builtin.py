"""Registers featrecon's own commands through ``featrecon_register_commands``, the door a plugin's
commands use (an entry point of featrecon's distribution, loaded even with autoload disabled).

Each command module defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``
(optionally ``EXAMPLE``, one line under ``--help``, and ``SET_HELP``, its own help for ``--set``);
the factory returns the module. Registration order is the order of ``featrecon --help``.
"""
from __future__ import annotations

from featrecon.cli import (ablate, config_cmd, eval_depth, eval_vo, export_model, match, odometry, plugins_cmd, predict,
                           prepare, synth, train, train_task)
from featrecon.plugins.hookspecs import hookimpl

#: the command modules, in the order of ``featrecon --help``
COMMANDS = (config_cmd, plugins_cmd, synth, train, train_task, eval_depth, eval_vo, predict, odometry, export_model,
            match, ablate, prepare)


def _module(mod):
    return lambda: mod


@hookimpl
def featrecon_register_commands(registry):
    for mod in COMMANDS:
        registry.add(mod.NAME, _module(mod), help=mod.HELP)
