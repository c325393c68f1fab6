"""Per-parameter learning-rate and weight-decay multipliers, declared by the networks.

Caffe gives every parameter blob an ``lr_mult`` and a ``decay_mult``; the released
Depth-VO-Feat nets rely on them (``experiments/depth_odometry/train.prototxt``):

* every Convolution / InnerProduct layer: weights ``lr_mult 1, decay_mult 1``, biases
  ``lr_mult 2, decay_mult 0`` (the "bias rule", ``train.bias_lr_mult``);
* the VO net's last layer ``temporal_pose_0`` (zero-initialised): weights 0.1, biases 0.2;
* the depth decoder's skip ``Scale`` layers (``scale_pool4`` ... ``scale_pool1``): 0.01.

A network declares an exception with :func:`declare_lr_mult` on the submodule that owns
the parameters, or scales whatever the rules give a submodule's parameters with
:func:`scale_lr_mult`; :func:`param_groups` turns a model into Adam parameter groups. Nothing
in the trainer names a layer.
"""
from __future__ import annotations

from torch import nn

__all__ = ["declare_lr_mult", "scale_lr_mult", "lr_mult_of", "param_groups", "BIAS_LAYERS"]

_ATTR = "_featrecon_lr_mult"
_SCALE = "_featrecon_lr_scale"
# layers whose ``bias`` follows the bias rule (Caffe's Convolution / Deconvolution / InnerProduct)
BIAS_LAYERS = (nn.Conv1d, nn.Conv2d, nn.Conv3d, nn.ConvTranspose2d, nn.Linear)


def declare_lr_mult(module: nn.Module, **mults) -> nn.Module:
    """Attach multipliers to ``module``'s own parameters; returns ``module``.

    Keyword = local parameter name (``weight``, ``bias``, ``"0"`` for a ParameterList entry)
    or ``all``; value = ``lr_mult`` or ``(lr_mult, decay_mult)`` (decay_mult defaults to 1,
    as in Caffe). Example: ``declare_lr_mult(fc, weight=0.1, bias=(0.2, 0.0))``.
    """
    table = dict(getattr(module, _ATTR, {}))
    for name, value in mults.items():
        lr, decay = (value, 1.0) if isinstance(value, (int, float)) else value
        table[name] = (float(lr), float(decay))
    setattr(module, _ATTR, table)
    return module


def scale_lr_mult(module: nn.Module, factor: float) -> nn.Module:
    """Multiply the ``lr_mult`` of each of ``module``'s own parameters, as the rules above give it
    (a declared value or the bias rule), by ``factor``; ``decay_mult`` is kept. Returns ``module``.
    Example: a conv scaled by 0.01 trains its weight at 0.01 and its bias at 0.01 x the bias rule."""
    if not factor > 0:
        raise ValueError(f"lr_mult scale must be positive, got {factor}")
    setattr(module, _SCALE, float(factor))
    return module


def lr_mult_of(module: nn.Module, name: str, bias_lr_mult: float) -> tuple[float, float]:
    """``(lr_mult, decay_mult)`` of ``module``'s own parameter ``name`` under the rules above."""
    table = getattr(module, _ATTR, {})
    scale = getattr(module, _SCALE, 1.0)
    if name in table:
        lr, decay = table[name]
    elif "all" in table:
        lr, decay = table["all"]
    elif name == "bias" and isinstance(module, BIAS_LAYERS):
        lr, decay = float(bias_lr_mult), 0.0
    else:
        lr, decay = 1.0, 1.0
    return lr * scale, decay


def param_groups(model: nn.Module, lr: float, weight_decay: float, bias_lr_mult: float = 2.0,
                 use_multipliers: bool = True) -> list[dict]:
    """Adam parameter groups of ``model``'s trainable parameters, one per distinct multiplier pair.

    Each group holds ``params``, ``lr = lr * lr_mult``, ``weight_decay = weight_decay *
    decay_mult`` and the multipliers themselves (``lr_mult``, ``decay_mult``), so a report can
    recover the base rate. ``use_multipliers=False`` gives one group at ``lr`` for every
    parameter (plain Adam, the reading that ignores the released code's multipliers).
    Shared parameters are counted once; the group order is deterministic (first appearance).
    """
    seen: set[int] = set()
    groups: dict[tuple[float, float], list] = {}
    for module in model.modules():
        for name, p in module.named_parameters(recurse=False):
            if not p.requires_grad or id(p) in seen:
                continue
            seen.add(id(p))
            key = lr_mult_of(module, name, bias_lr_mult) if use_multipliers else (1.0, 1.0)
            groups.setdefault(key, []).append(p)
    return [{"params": ps, "lr": lr * m, "weight_decay": weight_decay * d, "lr_mult": m, "decay_mult": d}
            for (m, d), ps in groups.items()]
