"""The ``featdepth:`` config section of auto-encoder training (``featrecon train-featdepth``).

Registered through the ``featrecon_register_config_sections`` hook, so that YAML files,
``--set featdepth.KEY=VALUE`` and ``cfg.featdepth`` work as for the core sections. The images
come from the core ``data:`` section (the training split of ``data.dataset`` at
``data.width x data.height``: the same images ``featrecon train`` uses). Everything else of a run
(cadence, device, AMP, clipping, non-finite steps, the schedule's decay) is ``train:``'s, as for
every task of the run loop (:mod:`featrecon.training.run`); ``steps``, ``batch_size``, ``lr``,
``seed``, ``schedule`` and ``weight_decay`` here replace those of ``train:``.
"""
from __future__ import annotations

from dataclasses import dataclass

from featrecon.defaults import non_negative, one_of, positive

SECTION = "featdepth"


@dataclass
class FeatDepthConfig:
    steps: int = non_negative(1000)  # training iterations
    batch_size: int = positive(4)  # training samples per step (each gives its 3 views)
    lr: float = positive(1e-3)
    # learning-rate schedule (the decay and plateau settings are train.*'s): none (constant) | step | plateau
    schedule: str = one_of("none", ("none", "step", "plateau"))
    weight_decay: float = non_negative(0.0)  # L2 weight decay of this training (train.weight_decay: the depth / VO nets')
    channels: int = positive(32)  # feature channels C
    reconstruction: float = non_negative(1.0)  # weight of L_rec
    discriminative: float = non_negative(1e-3)  # weight of L_dis (FeatDepth's alpha)
    convergent: float = non_negative(1e-3)  # weight of L_cvt (FeatDepth's beta)
    scale: float = non_negative(0.01)  # weight of log(mean |F|)^2 (not in FeatDepth; see loss.py)
    seed: int = non_negative(0)




def register(registry) -> None:
    """``registry.add("featdepth", FeatDepthConfig, ...)`` (its checks are on the fields)."""
    registry.add(SECTION, FeatDepthConfig, description="FeatDepth auto-encoder training (train-featdepth)")
