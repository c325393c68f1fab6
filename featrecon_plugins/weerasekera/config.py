"""The ``descriptor:`` config section of descriptor training (``featrecon train-descriptor``).

Registered through the ``featrecon_register_config_sections`` hook, so that YAML files,
``--set descriptor.KEY=VALUE`` and ``cfg.descriptor`` work as for the core sections, and
stored in every checkpoint's config. ``steps``, ``batch_size``, ``lr``, ``seed``, ``schedule`` and
``weight_decay`` replace those of ``train:``; the rest of ``train:`` (cadence, ``val_every``,
device, AMP, clipping, non-finite steps, the schedule's decay) applies as to every task of the run loop
(:mod:`featrecon.training.run`), and so do ``data.root`` and ``data.num_workers``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

from featrecon.defaults import non_negative, one_of, positive
from featrecon.errors import ConfigError

SECTION = "descriptor"
FORMATS = ("posed_rgbd", "tum", "kitti_pseudo")


@dataclass
class DescriptorConfig:
    format: str = one_of("posed_rgbd", FORMATS)  # posed_rgbd | tum | kitti_pseudo
    steps: int = non_negative(2000)  # training iterations
    batch_size: int = positive(4)
    lr: float = positive(1e-3)
    # learning-rate schedule (the decay and plateau settings are train.*'s): none (constant) | step | plateau
    schedule: str = one_of("none", ("none", "step", "plateau"))
    weight_decay: float = non_negative(0.0)  # L2 weight decay of this training (train.weight_decay: the depth / VO nets')
    width: int = positive(256)  # training resolution
    height: int = positive(80)
    hypotheses: int = positive(32)  # depth hypotheses sampled along the epipolar line
    pixels: int = positive(512)  # reference pixels sampled per image
    min_offset_px: float = 3.0  # negatives at least this far (pixels) from the true match
    temperature: float = positive(0.1)  # softmax temperature of the matching cost cross-entropy
    levels: list[int] = field(default_factory=lambda: [0, 1, 2])  # supervised levels (0 = full res)
    seed: int = non_negative(0)




def validate(section: DescriptorConfig) -> None:
    for lvl in section.levels:
        if not 0 <= lvl <= 4:
            raise ConfigError(f"{SECTION}.levels: levels must be in 0..4, got {lvl}")


def register(registry) -> None:
    """``registry.add("descriptor", DescriptorConfig, ...)`` (its checks are on the fields)."""
    registry.add(SECTION, DescriptorConfig, validate=validate, description="descriptor training (train-descriptor)")
