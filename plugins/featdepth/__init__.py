"""The FeatDepth feature plugin (entry point ``featdepth``; Shu et al., ECCV 2020).

A small auto-encoder is trained beforehand on the training images with a reconstruction, a
discriminative and a convergent loss; its frozen encoder is then the feature of the feature
reconstruction loss (``--feature featdepth --set feature.weights=RUN_DIR/latest.pt``).

* :mod:`.network` -- :class:`~.network.FeatDepthAutoencoder`;
* :mod:`.loss` -- its losses;
* :mod:`.trainer` -- :class:`~.trainer.FeatDepthTrainer` (run directory, resume, panel);
* :mod:`.config` -- the ``featdepth:`` config section;
* :mod:`.command` -- the ``featrecon train-featdepth`` command;
* :mod:`.features` -- the feature ``featdepth``.
"""
from __future__ import annotations

from featrecon import hookimpl


@hookimpl
def featrecon_register_features(registry):
    # lazy: keeps featrecon --help / plugins fast (a hook module: each hook imports only what it registers)
    from featrecon_plugins.featdepth import features

    features.register(registry)


@hookimpl
def featrecon_register_config_sections(registry):
    # lazy: keeps featrecon --help / plugins fast (a hook module: each hook imports only what it registers)
    from featrecon_plugins.featdepth import config

    config.register(registry)


def _command():
    # lazy: keeps featrecon --help / plugins fast (a hook module: each hook imports only what it registers)
    from featrecon_plugins.featdepth import command

    return command


@hookimpl
def featrecon_register_commands(registry):
    # lazy: keeps featrecon --help / plugins fast (a hook module: each hook imports only what it registers)
    from featrecon_plugins.featdepth.command import HELP, NAME  # a light module: its run() imports the trainer

    registry.add(NAME, _command, help=HELP)
