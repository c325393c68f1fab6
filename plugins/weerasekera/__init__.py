"""The Weerasekera-style dense descriptor plugin (entry point ``weerasekera``).

One module per concept:

* :mod:`.network` -- :class:`~.network.WeerasekeraDescriptor`, the multi-level descriptor net;
* :mod:`.loss` -- the epipolar matching cost-volume loss it is trained with;
* :mod:`.trainer` -- :class:`~.trainer.DescriptorTrainer` (run directory, resume, validation);
* :mod:`.config` -- the ``descriptor:`` config section (:class:`~.config.DescriptorConfig`);
* :mod:`.command` -- the ``featrecon train-descriptor`` command;
* :mod:`.features` -- the features ``weerasekera``, ``weerasekera_nyuv2``, ``weerasekera_kitti``
  (the frozen net loaded from a checkpoint, or ``untrained[:SEED]``).

The hooks below register them; heavy modules (the trainer) are imported only when used.
"""
from __future__ import annotations

from featrecon import hookimpl


@hookimpl
def featrecon_register_features(registry):
    # lazy: keeps featrecon --help / plugins fast (a hook module: each hook imports only what it registers)
    from featrecon_plugins.weerasekera import features

    features.register(registry)


@hookimpl
def featrecon_register_config_sections(registry):
    # lazy: keeps featrecon --help / plugins fast (a hook module: each hook imports only what it registers)
    from featrecon_plugins.weerasekera import config

    config.register(registry)


def _command():
    # lazy: keeps featrecon --help / plugins fast (a hook module: each hook imports only what it registers)
    from featrecon_plugins.weerasekera import command

    return command


@hookimpl
def featrecon_register_commands(registry):
    # lazy: keeps featrecon --help / plugins fast (a hook module: each hook imports only what it registers)
    from featrecon_plugins.weerasekera.command import HELP, NAME  # a light module: its run() imports the trainer

    registry.add(NAME, _command, help=HELP)
