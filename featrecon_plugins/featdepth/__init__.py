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
from featrecon.plugins import NoOptions


def _build_feature(options: dict, context):
    from featrecon_plugins.featdepth.features import build  # lazy: torch only when a run builds the feature

    return build(options, context)


@hookimpl
def featrecon_register_features(registry):
    registry.add("featdepth", _build_feature, channels=32, stride=2, trainable=False, options=NoOptions,
                 description="FeatDepth auto-encoder feature, 32 ch at stride 2, from a train-featdepth checkpoint "
                             "(feature.weights=PATH)")


@hookimpl
def featrecon_register_config_sections(registry):
    # lazy: keeps featrecon --help free of torch (a hook module: each hook imports only what it registers)
    from featrecon_plugins.featdepth import config

    config.register(registry)


def _command():
    # lazy: keeps featrecon --help free of torch (a hook module: each hook imports only what it registers)
    from featrecon_plugins.featdepth import command

    return command


@hookimpl
def featrecon_register_commands(registry):
    # lazy: keeps featrecon --help free of torch (a hook module: each hook imports only what it registers)
    from featrecon_plugins.featdepth.command import HELP, NAME  # a light module: its run() imports the trainer

    registry.add(NAME, _command, help=HELP)


def _task(cfg):
    from featrecon_plugins.featdepth.trainer import FeatDepthTask  # lazy: torch only when a run builds the task

    return FeatDepthTask(cfg)


@hookimpl
def featrecon_register_tasks(registry):
    registry.add("featdepth", _task, description="the FeatDepth auto-encoder on the training images (train-featdepth; section featdepth)")
