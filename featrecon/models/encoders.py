"""ResNet encoders that return a pyramid of skip blobs.

Every encoder maps images ``(B, 3, H, W)`` (already normalised by the caller) to a list
of five blobs at strides 2, 4, 8, 16, 32 (sizes ``ceil(H / s)`` for the standard
padding), with channel counts in ``encoder.channels`` and strides in ``encoder.strides``:

* ``"resnet50_1by2"`` (:class:`ResNet50Half`): ResNet-50 at half width, the depth
  encoder of the paper; channels ``[64, 128, 256, 512, 1024]``, about 6M parameters.
* ``"resnet18"``: torchvision ResNet-18 without its classifier; ``[64, 64, 128, 256, 512]``.
* ``"resnet50"``: torchvision ResNet-50 without its classifier; ``[64, 256, 512, 1024, 2048]``.

Blob 0 is taken after conv1/bn1/relu (stride 2), blob 1 after maxpool + layer1 (stride 4),
blobs 2..4 after layer2..layer4. Parameter names follow torchvision (``conv1``, ``bn1``,
``layer1.0.conv1`` ...), so a torchvision ResNet checkpoint fits after dropping ``fc.*``
(:func:`convert_torchvision_resnet50`).

ImageNet weights for the 1by2 net exist only as the authors' Caffe model; such weights
must be exported from Caffe and renamed onto these keys (Caffe's ResNets stride in the
first 1x1 conv of a block: build the encoder with ``stride_in_1x1=True`` for them, and
fold Caffe's BatchNorm ``scale_factor`` blob into mean/var). No converter for that
format is provided. Nothing is ever downloaded: torchvision models use ``weights=None``.
"""
from __future__ import annotations

import os
from collections import OrderedDict

import torch
import torchvision
from torch import nn
from torch.utils.checkpoint import checkpoint
from torchvision.models.resnet import Bottleneck

from featrecon.errors import CheckpointError

__all__ = [
    "ResNetEncoder",
    "ResNet50Half",
    "TorchvisionResNet",
    "ENCODER_NAMES",
    "build_encoder",
    "load_encoder_weights",
    "convert_torchvision_resnet50",
]

ENCODER_NAMES = ("resnet50_1by2", "resnet18", "resnet50")


class ResNetEncoder(nn.Module):
    """Base class: subclasses define ``conv1, bn1, relu, maxpool, layer1..layer4``.

    ``forward(x)`` -> list of 5 tensors ``(B, channels[i], ~H/strides[i], ~W/strides[i])``.
    With ``use_checkpoint`` set and gradients enabled, each stage runs under
    :func:`torch.utils.checkpoint.checkpoint` (memory for compute). Note that BatchNorm
    running statistics are then updated twice per training step (forward and recompute).
    """

    channels: list[int]
    strides = [2, 4, 8, 16, 32]

    def __init__(self) -> None:
        super().__init__()
        self.use_checkpoint = False

    def _stem(self, x: torch.Tensor) -> torch.Tensor:
        return self.relu(self.bn1(self.conv1(x)))

    def _layer1(self, x: torch.Tensor) -> torch.Tensor:
        return self.layer1(self.maxpool(x))

    def forward(self, x: torch.Tensor) -> list[torch.Tensor]:
        stages = [self._stem, self._layer1, self.layer2, self.layer3, self.layer4]
        ckpt = self.use_checkpoint and torch.is_grad_enabled()
        blobs = []
        for stage in stages:
            x = checkpoint(stage, x, use_reentrant=False) if ckpt else stage(x)
            blobs.append(x)
        return blobs


class ResNet50Half(ResNetEncoder):
    """ResNet50-1by2: ResNet-50 with every width halved (torchvision ``Bottleneck`` blocks).

    conv1 7x7/2, 64 ch, *with* bias -> BN -> ReLU -> maxpool 3x3/2; stages of
    3 x (32/32/128), 4 x (64/64/256), 6 x (128/128/512), 3 x (256/256/1024) with
    strides 1, 2, 2, 2; output stride 32 (5x19 at 160x608).

    ``stride_in_1x1=False`` (default) strides in the 3x3 conv like torchvision;
    ``True`` moves the stride into the first 1x1 conv like the original Caffe ResNets.
    """

    channels = [64, 128, 256, 512, 1024]

    def __init__(self, stride_in_1x1: bool = False) -> None:
        super().__init__()
        self.conv1 = nn.Conv2d(3, 64, kernel_size=7, stride=2, padding=3, bias=True)
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)
        self.maxpool = nn.MaxPool2d(kernel_size=3, stride=2, padding=1)
        inplanes = 64
        layers = []
        for planes, blocks, stride in ((32, 3, 1), (64, 4, 2), (128, 6, 2), (256, 3, 2)):
            layer, inplanes = _make_stage(inplanes, planes, blocks, stride, stride_in_1x1)
            layers.append(layer)
        self.layer1, self.layer2, self.layer3, self.layer4 = layers
        for m in self.modules():
            if isinstance(m, nn.Conv2d):
                nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
            elif isinstance(m, nn.BatchNorm2d):
                nn.init.ones_(m.weight)
                nn.init.zeros_(m.bias)


def _make_stage(inplanes: int, planes: int, blocks: int, stride: int, stride_in_1x1: bool):
    """A stage of ``blocks`` Bottlenecks (out = 4 * planes); returns (Sequential, out channels)."""
    out = planes * Bottleneck.expansion
    downsample = None
    if stride != 1 or inplanes != out:
        downsample = nn.Sequential(
            nn.Conv2d(inplanes, out, kernel_size=1, stride=stride, bias=False), nn.BatchNorm2d(out)
        )
    first = Bottleneck(inplanes, planes, stride=stride, downsample=downsample)
    if stride_in_1x1 and stride != 1:
        first.conv1.stride = (stride, stride)
        first.conv2.stride = (1, 1)
    mods = [first] + [Bottleneck(out, planes) for _ in range(blocks - 1)]
    return nn.Sequential(*mods), out


class TorchvisionResNet(ResNetEncoder):
    """torchvision ``resnet18`` / ``resnet50`` (``weights=None``) without avgpool and fc."""

    _CHANNELS = {"resnet18": [64, 64, 128, 256, 512], "resnet50": [64, 256, 512, 1024, 2048]}

    def __init__(self, arch: str = "resnet50") -> None:
        super().__init__()
        if arch not in self._CHANNELS:
            raise ValueError(f"arch must be one of {sorted(self._CHANNELS)}, got {arch!r}")
        net = getattr(torchvision.models, arch)(weights=None)
        self.arch = arch
        self.channels = list(self._CHANNELS[arch])
        for name in ("conv1", "bn1", "relu", "maxpool", "layer1", "layer2", "layer3", "layer4"):
            setattr(self, name, getattr(net, name))


def _strip_prefixes(state_dict: dict) -> "OrderedDict[str, torch.Tensor]":
    """Drop a leading ``module.`` (DataParallel/DDP) from every key."""
    out = OrderedDict()
    for k, v in state_dict.items():
        out[k[len("module."):] if k.startswith("module.") else k] = v
    return out


def convert_torchvision_resnet50(state_dict: dict) -> "OrderedDict[str, torch.Tensor]":
    """Map a torchvision ResNet-50 state dict onto the ``"resnet50"`` encoder's keys.

    Our encoder keeps torchvision's module names, so the mapping strips a ``module.``
    prefix and drops the classifier (``fc.weight``, ``fc.bias``); all other tensors are
    passed through unchanged. Also works for ResNet-18 checkpoints and ``"resnet18"``.
    """
    return OrderedDict((k, v) for k, v in _strip_prefixes(state_dict).items() if not k.startswith("fc."))


def _unwrap(obj, path: str) -> dict:
    """Accept a bare state dict or a checkpoint dict holding one under a usual key."""
    if isinstance(obj, dict):
        for key in ("state_dict", "model", "encoder"):
            if key in obj and isinstance(obj[key], dict):
                obj = obj[key]
                break
    if not isinstance(obj, dict) or not all(isinstance(v, torch.Tensor) for v in obj.values()):
        raise CheckpointError(f"{path}: expected a torch state dict (name -> tensor), got {type(obj).__name__}")
    return obj


def load_encoder_weights(encoder: ResNetEncoder, path: str) -> None:
    """Load a local state dict file into ``encoder`` (strict) or raise CheckpointError.

    The file is read with ``torch.load(weights_only=True)``. A ``module.`` prefix is
    stripped; for torchvision encoders ``fc.*`` keys are dropped. Missing, unexpected or
    wrongly-shaped keys are named (the first few) in the one-line error.
    """
    if not os.path.isfile(path):
        raise CheckpointError(f"{path}: encoder weights file not found")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # unreadable / not a torch file / unsafe pickle
        raise CheckpointError(f"{path}: cannot read encoder weights ({type(exc).__name__}: {exc})".splitlines()[0]) from exc
    sd = _unwrap(obj, path)
    sd = convert_torchvision_resnet50(sd) if isinstance(encoder, TorchvisionResNet) else _strip_prefixes(sd)
    own = encoder.state_dict()
    missing = [k for k in own if k not in sd]
    unexpected = [k for k in sd if k not in own]
    shape = [f"{k} {tuple(sd[k].shape)} vs {tuple(own[k].shape)}" for k in own if k in sd and sd[k].shape != own[k].shape]
    problems = []
    for label, keys in (("missing keys", missing), ("unexpected keys", unexpected), ("shape mismatch", shape)):
        if keys:
            more = f" (+{len(keys) - 3} more)" if len(keys) > 3 else ""
            problems.append(f"{label}: {', '.join(keys[:3])}{more}")
    if problems:
        name = type(encoder).__name__
        raise CheckpointError(f"{path}: state dict does not fit the {name} encoder; " + "; ".join(problems))
    encoder.load_state_dict(sd, strict=True)


def build_encoder(name: str, weights_path: str = "", **kwargs) -> ResNetEncoder:
    """Build encoder ``name`` (one of :data:`ENCODER_NAMES`); optionally load local weights.

    ``kwargs`` go to :class:`ResNet50Half` (e.g. ``stride_in_1x1``). Unknown names raise
    ``ValueError``; bad weight files raise :class:`featrecon.errors.CheckpointError`.
    """
    if name == "resnet50_1by2":
        enc: ResNetEncoder = ResNet50Half(**kwargs)
    elif name in ("resnet18", "resnet50"):
        enc = TorchvisionResNet(name)
    else:
        raise ValueError(f"encoder must be one of {', '.join(ENCODER_NAMES)}, got {name!r}")
    if weights_path:
        load_encoder_weights(enc, str(weights_path))
    return enc
