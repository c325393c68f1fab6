"""The ``featdepth:`` config section of auto-encoder training (``featrecon train-featdepth``).

Registered through the ``featrecon_register_config_sections`` hook, so that YAML files,
``--set featdepth.KEY=VALUE`` and ``cfg.featdepth`` work as for the core sections. The images
come from the core ``data:`` section (the training split of ``data.dataset`` at
``data.width x data.height``: the same images ``featrecon train`` uses). The trainer also reads
``train.log_every``, ``train.ckpt_every``, ``train.max_bad_steps``, ``train.device``,
``train.deterministic`` and ``train.flush_denormal``.
"""
from __future__ import annotations

from dataclasses import dataclass

SECTION = "featdepth"


@dataclass
class FeatDepthConfig:
    steps: int = 1000  # training iterations
    batch_size: int = 4  # training samples per step (each gives its 3 views)
    lr: float = 1e-3
    channels: int = 32  # feature channels C
    reconstruction: float = 1.0  # weight of L_rec
    discriminative: float = 1e-3  # weight of L_dis (FeatDepth's alpha)
    convergent: float = 1e-3  # weight of L_cvt (FeatDepth's beta)
    scale: float = 0.01  # weight of log(mean |F|)^2 (not in FeatDepth; see loss.py)
    seed: int = 0


POSITIVE = ("batch_size", "lr", "channels")
NON_NEGATIVE = ("steps", "reconstruction", "discriminative", "convergent", "scale")


def register(registry) -> None:
    """``registry.add("featdepth", FeatDepthConfig, ...)`` with the section's checks."""
    registry.add(SECTION, FeatDepthConfig, positive=POSITIVE, non_negative=NON_NEGATIVE,
                 description="FeatDepth auto-encoder training (train-featdepth)")
