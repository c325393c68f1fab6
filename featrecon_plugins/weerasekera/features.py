"""The feature registrations: ``weerasekera`` (+ presets), the frozen Weerasekera-style dense descriptor.

images ``(B, 3, H, W)`` RGB in [0, 1] -> descriptors ``(B, 32, H, W)`` (stride 1): the
full-resolution output of :class:`featrecon_plugins.weerasekera.network.WeerasekeraDescriptor`.

``feature.weights=PATH`` (required) is either

* a checkpoint written by ``featrecon train-descriptor``
  (:func:`featrecon.checkpoint.load_checkpoint` with ``kind="descriptor"``; the
  weights are ``models["descriptor"]``), or
* a bare state dict, ``torch.save(descriptor.state_dict(), PATH)`` (a ``module.`` prefix
  is stripped), or
* ``untrained`` / ``untrained:SEED``: a freshly initialised 32-ch net (torch seed SEED,
  default 0; the global RNG is left as it was) -- the "untrained network" baseline, e.g.
  ``featrecon match --weights LABEL=untrained:3``.

The number of channels and levels is read from the state dict itself (``blocks.{l}.0``
convs), so descriptors of any width load. Three names are registered, differing only
in their description: ``weerasekera`` and the paper's presets ``weerasekera_nyuv2``
("NYUv2 Feat.": trained with ground-truth depth and pose) and ``weerasekera_kitti``
("KITTI Feat.": trained on KITTI with the Temporal model's depth and pose as pseudo
ground truth). Which one you get is decided by the weights file you give.
"""
from __future__ import annotations

import os

import torch

from featrecon.checkpoint import FORMAT, load_checkpoint, load_state
from featrecon.errors import CheckpointError, PluginError
from featrecon.features import untrained_seed
from featrecon_plugins.weerasekera.network import WeerasekeraDescriptor

def _state_dict(path: str, name: str) -> dict:
    """The descriptor state dict in ``path`` (featrecon checkpoint or bare state dict)."""
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        msg = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise PluginError(f"feature.weights={path}: not a readable torch file ({msg}) (feature {name!r})") from None
    if isinstance(obj, dict) and obj.get("format") == FORMAT:
        try:
            obj = load_checkpoint(path, kind="descriptor")
        except CheckpointError as exc:
            raise PluginError(f"feature.weights={exc} (feature {name!r})") from None
        sd = obj.get("models", {}).get("descriptor")
        if not isinstance(sd, dict):
            raise PluginError(f"feature.weights={path}: descriptor checkpoint has no models['descriptor'] "
                              f"(feature {name!r})")
        obj = sd
    elif isinstance(obj, dict) and isinstance(obj.get("state_dict"), dict):
        obj = obj["state_dict"]
    if not isinstance(obj, dict) or not obj or not all(torch.is_tensor(v) for v in obj.values()):
        raise PluginError(f"feature.weights={path}: expected a descriptor checkpoint or a state dict "
                          f"(name -> tensor), got {type(obj).__name__} (feature {name!r})")
    return {k[len("module."):] if k.startswith("module.") else k: v for k, v in obj.items()}


def load_descriptor(path: str, name: str = "weerasekera") -> WeerasekeraDescriptor:
    """Build a :class:`WeerasekeraDescriptor` sized from, and loaded with, the weights in ``path``."""
    if not path:
        raise PluginError(f"feature {name!r} needs feature.weights=PATH: a checkpoint from "
                          "'featrecon train-descriptor' or a saved WeerasekeraDescriptor state dict")
    if not os.path.isfile(path):
        raise PluginError(f"feature.weights={path}: file not found (feature {name!r})")
    sd = _state_dict(path, name)
    first = sd.get("blocks.0.0.weight")
    if first is None or first.dim() != 4:
        raise PluginError(f"feature.weights={path}: not a WeerasekeraDescriptor state dict "
                          f"(missing key blocks.0.0.weight) (feature {name!r})")
    levels = 1
    while f"blocks.{levels}.0.weight" in sd:
        levels += 1
    model = WeerasekeraDescriptor(channels=int(first.shape[0]), levels=levels)
    try:
        load_state(model, sd, "descriptor", path)
    except CheckpointError as exc:
        raise PluginError(f"feature.weights={exc} (feature {name!r})") from None
    model.eval()
    model.requires_grad_(False)
    return model


def untrained_descriptor(seed: int) -> WeerasekeraDescriptor:
    """A fresh, frozen 32-ch net initialised under torch seed ``seed`` (the global RNG state is kept)."""
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(seed)
        model = WeerasekeraDescriptor()
    model.eval()
    model.requires_grad_(False)
    return model


def feature_factory(name: str):
    """``build(options, context)`` of feature ``name`` (one of the hook module's ``PRESETS``)."""
    def build(options: dict, context) -> WeerasekeraDescriptor:  # noqa: ARG001 - frozen: no context needed
        # options: weights only; other keys are refused by build_feature (registered with options=NoOptions)
        weights = str(options.get("weights") or "")
        seed = untrained_seed(weights, name)
        if seed is not None:
            return untrained_descriptor(seed)
        return load_descriptor(weights, name)
    return build
