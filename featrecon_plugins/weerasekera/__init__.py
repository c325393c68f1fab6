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
from featrecon.plugins import NoOptions


#: the three feature names: the same net and metadata, their descriptions differ
PRESETS = {
    "weerasekera": "Weerasekera dense descriptor, 32 ch, from a train-descriptor checkpoint (feature.weights=PATH)",
    "weerasekera_nyuv2": "Weerasekera descriptor trained with ground-truth depth+pose (paper's NYUv2 Feat.; "
                         "feature.weights=PATH)",
    "weerasekera_kitti": "Weerasekera descriptor trained on KITTI pseudo ground truth (paper's KITTI Feat.; "
                         "feature.weights=PATH)",
}


def _feature(name: str):
    def build(options: dict, context):
        from featrecon_plugins.weerasekera.features import feature_factory  # lazy: torch when a run builds it

        return feature_factory(name)(options, context)
    return build


@hookimpl
def featrecon_register_features(registry):
    for name, description in PRESETS.items():
        registry.add(name, _feature(name), channels=32, stride=1, trainable=False, options=NoOptions,
                     description=description)


@hookimpl
def featrecon_register_config_sections(registry):
    # lazy: keeps featrecon --help free of torch (a hook module: each hook imports only what it registers)
    from featrecon_plugins.weerasekera import config

    config.register(registry)


def _command():
    # lazy: keeps featrecon --help free of torch (a hook module: each hook imports only what it registers)
    from featrecon_plugins.weerasekera import command

    return command


@hookimpl
def featrecon_register_commands(registry):
    # lazy: keeps featrecon --help free of torch (a hook module: each hook imports only what it registers)
    from featrecon_plugins.weerasekera.command import HELP, NAME  # a light module: its run() imports the trainer

    registry.add(NAME, _command, help=HELP)


def _task(cfg):
    from featrecon_plugins.weerasekera.trainer import DescriptorTask  # lazy: torch only when a run builds the task

    return DescriptorTask(cfg)


@hookimpl
def featrecon_register_tasks(registry):
    registry.add("descriptor", _task, description="the Weerasekera descriptor from posed RGB-D pairs (train-descriptor with cost l1; section descriptor)")
