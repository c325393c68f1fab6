"""The Weerasekera-style dense descriptor plugin (entry point ``weerasekera``).

One module per concept:

* :mod:`.network` -- :class:`~.network.WeerasekeraDescriptor`, the multi-level descriptor net;
* :mod:`.loss` -- the epipolar matching cost-volume loss it is trained with;
* :mod:`.trainer` -- :class:`~.trainer.DescriptorTrainer` (run directory, resume, validation);
* :mod:`.config` -- the ``descriptor:`` config section (:class:`~.config.DescriptorConfig`);
* :mod:`.command` -- the ``featrecon train-descriptor`` command;
* :mod:`.pairs`, :mod:`.tum` -- its training pairs from posed RGB-D folders and TUM RGB-D sequences
  (the datasets ``posed_rgbd`` and ``tum``);
* :mod:`.pseudo_gt`, :mod:`.export_command` -- pseudo ground truth from a Temporal checkpoint
  (``featrecon export-pseudo-gt``), the KITTI Feat. row's training data;
* :mod:`.features` -- the features ``weerasekera``, ``weerasekera_nyuv2``, ``weerasekera_kitti``
  (the frozen net loaded from a checkpoint, or ``untrained[:SEED]``).

The hooks below register them; heavy modules (the trainer) are imported only when used.
"""
from __future__ import annotations

from featrecon import hookimpl
from featrecon.errors import ConfigError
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


def _export_command():
    # lazy: keeps featrecon --help free of torch (a hook module: each hook imports only what it registers)
    from featrecon_plugins.weerasekera import export_command

    return export_command


@hookimpl
def featrecon_register_commands(registry):
    # lazy: keeps featrecon --help free of torch (a hook module: each hook imports only what it registers)
    from featrecon_plugins.weerasekera import command, export_command  # light modules: run() imports the rest

    registry.add(command.NAME, _command, help=command.HELP)
    registry.add(export_command.NAME, _export_command, help=export_command.HELP)


def _pairs_dataset(fmt: str):
    def build(cfg, split: str, **kwargs):
        if split not in ("train", "val", "test"):
            raise ConfigError(f"dataset split must be train, val or test, got {split!r}")
        if not cfg.root:
            raise ConfigError(f"data.root: set it to the {fmt} dataset root (data.dataset={fmt})")
        kwargs.setdefault("width", cfg.width)
        kwargs.setdefault("height", cfg.height)
        if fmt == "tum":
            from featrecon_plugins.weerasekera.tum import TumRGBDPairs  # lazy: torch when a run reads it

            return TumRGBDPairs(cfg.root, **kwargs)
        from featrecon_plugins.weerasekera.pairs import PosedRGBDPairs  # lazy: torch when a run reads it

        return PosedRGBDPairs(cfg.root, **kwargs)
    return build


@hookimpl
def featrecon_register_datasets(registry):
    """The descriptor's training pairs (pair schema). Formats carry no split: every split reads every
    scene / sequence under ``data.root``; output size ``data.width x data.height`` unless
    ``width``/``height`` are given."""
    # lazy: keeps featrecon --help free of torch (a hook module: each hook imports only what it registers)
    from featrecon.data import detect
    from featrecon.data.capabilities import DatasetCapabilities

    registry.add("posed_rgbd", _pairs_dataset("posed_rgbd"), description="posed RGB-D pairs for descriptor training",
                 capabilities=DatasetCapabilities(schema="pair", metric_scale=True, detect=detect.looks_like_posed_rgbd,
                                                  layout=detect.LAYOUTS["posed_rgbd"]))
    registry.add("tum", _pairs_dataset("tum"), description="TUM RGB-D format pairs for descriptor training",
                 capabilities=DatasetCapabilities(schema="pair", metric_scale=True, detect=detect.looks_like_tum,
                                                  layout=detect.LAYOUTS["tum"]))


def _task(cfg):
    from featrecon_plugins.weerasekera.trainer import DescriptorTask  # lazy: torch only when a run builds the task

    return DescriptorTask(cfg)


@hookimpl
def featrecon_register_tasks(registry):
    registry.add("descriptor", _task, description="the Weerasekera descriptor from posed RGB-D pairs "
                                                  "(train-descriptor with cost l1; section descriptor)")
