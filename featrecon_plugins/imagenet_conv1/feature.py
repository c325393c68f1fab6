"""``imagenet_conv1``: conv1 + BN + ReLU of an ImageNet-trained ResNet (the paper's "ImageNet Feat.").

images ``(B, 3, H, W)`` RGB in [0, 1] -> features ``(B, 64, ceil(H/2), ceil(W/2))``
(stride 2), or ``(B, 64, H, W)`` with ``upsample: true`` (stride 1). Images are
normalised with the ImageNet mean/std first, as in :class:`featrecon.models.DepthNet`.

Options (``--set feature.X=...``):

* ``weights`` (``feature.weights=PATH``, required): a local torch state dict. Accepted:
  a whole encoder or network (our :class:`~featrecon.models.ResNet50Half` /
  torchvision ResNet-50 key names, optionally under ``module.``, ``encoder.``,
  ``depth_net.encoder.`` or ``backbone.``; wrapped in ``state_dict``/``model`` or a
  featrecon checkpoint's ``models.depth_net``), or just the ``conv1.*`` and ``bn1.*``
  keys. Nothing is ever downloaded.
* ``arch``: ``"resnet50_1by2"`` (default; conv1 has a bias) or ``"resnet50"``
  (torchvision; conv1 has no bias). The two conv1 layers differ only in that bias.
* ``upsample``: ``false`` (default) or ``true``.

Why stride 2 by default: conv1 (7x7, stride 2, padding 3) computes output pixel ``j``
centred on input pixel ``2j``. The trainer scales K by ``w/W`` for a feature map of
width ``w`` (integer pixel centres: ``cx' = cx * w/W``), which for even ``W`` is exactly
this ``j -> 2j`` map, so the stride-2 map warps without resampling and costs 4x less
than a full-resolution one. (For odd sizes ``w/W`` differs from 1/2 by ``1/(2W)``.)
``upsample: true`` resamples to full resolution with the *same* centre convention:
input pixel ``x`` reads feature coordinate ``x / 2`` (bilinear, align_corners=True onto
``2h-1`` rows, the last row of an even ``H`` replicated).

Frozen: BN uses its running statistics (the trainer keeps frozen extractors in eval mode).
"""
from __future__ import annotations

import os

import torch
import torch.nn.functional as F
from torch import nn

from featrecon.errors import PluginError
from featrecon.features import FeatureExtractor, flag_option
from featrecon.models.depth_net import ImageNormalizer

NAME = "imagenet_conv1"
ARCHS = ("resnet50_1by2", "resnet50")
OPTIONS = ("weights", "arch", "upsample")
PREFIXES = ("", "module.", "encoder.", "module.encoder.", "depth_net.encoder.", "backbone.", "module.backbone.")
BN_KEYS = ("bn1.weight", "bn1.bias", "bn1.running_mean", "bn1.running_var")


def upsample_centres_x2(f: torch.Tensor, size) -> torch.Tensor:
    """(B, C, h, w) at stride 2 (pixel j centred on input 2j) -> (B, C, *size) at stride 1.

    Input pixel ``x`` samples feature coordinate ``x / 2``; an even size's last row/column
    (``x / 2 = h - 1/2``) repeats the last sampled one.
    """
    H, W = int(size[0]), int(size[1])
    h, w = f.shape[-2:]
    up = F.interpolate(f, size=(2 * h - 1, 2 * w - 1), mode="bilinear", align_corners=True) if h > 1 and w > 1 \
        else F.interpolate(f, size=(2 * h - 1, 2 * w - 1), mode="nearest")
    up = F.pad(up, (0, max(W - up.shape[-1], 0), 0, max(H - up.shape[-2], 0)), mode="replicate")
    return up[..., :H, :W]


class ImageNetConv1(FeatureExtractor):
    """conv1 7x7/2 (64 ch) -> BN -> ReLU on ImageNet-normalised images; see the module docstring."""

    channels = 64
    trainable = False

    def __init__(self, arch: str = "resnet50_1by2", upsample: bool = False) -> None:
        super().__init__()
        self.arch = arch
        self.upsample = bool(upsample)
        self.stride = 1 if self.upsample else 2
        self.normalize = ImageNormalizer()
        self.conv1 = nn.Conv2d(3, 64, kernel_size=7, stride=2, padding=3, bias=(arch == "resnet50_1by2"))
        self.bn1 = nn.BatchNorm2d(64)
        self.relu = nn.ReLU(inplace=True)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        f = self.relu(self.bn1(self.conv1(self.normalize(images))))
        return upsample_centres_x2(f, images.shape[-2:]) if self.upsample else f


def _conv1_state(obj, path: str) -> dict:
    """Find the conv1/bn1 tensors in a loaded object; returns {conv1.weight, ..., bn1.*}."""
    if isinstance(obj, dict) and isinstance(obj.get("models"), dict):  # featrecon checkpoint
        obj = obj["models"].get("depth_net", obj["models"])
    if isinstance(obj, dict):
        for key in ("state_dict", "model", "encoder"):
            if isinstance(obj.get(key), dict):
                obj = obj[key]
                break
    if not isinstance(obj, dict) or not any(torch.is_tensor(v) for v in obj.values()):
        raise PluginError(f"feature.weights={path}: expected a torch state dict (name -> tensor), "
                          f"got {type(obj).__name__}")
    for prefix in PREFIXES:
        if prefix + "conv1.weight" in obj:
            return {k[len(prefix):]: v for k, v in obj.items()
                    if k.startswith(prefix) and k[len(prefix):].split(".")[0] in ("conv1", "bn1")}
    return {}


def load_conv1(model: ImageNetConv1, path: str) -> None:
    """Load conv1/bn1 from the weights file ``path`` into ``model``; PluginError names what is wrong."""
    if not path:
        raise PluginError(f"feature {NAME!r} needs feature.weights=PATH: a local ImageNet {model.arch} state dict "
                          "(conv1/bn1 or the whole network; nothing is downloaded)")
    if not os.path.isfile(path):
        raise PluginError(f"feature.weights={path}: file not found (feature {NAME!r})")
    try:
        obj = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:
        msg = str(exc).strip().splitlines()[0][:160] if str(exc).strip() else type(exc).__name__
        raise PluginError(f"feature.weights={path}: not a readable torch state dict ({msg})") from None
    sd = _conv1_state(obj, path)
    own = model.state_dict()
    needed = [k for k in own if not k.endswith("num_batches_tracked")]
    missing = [k for k in needed if k not in sd]
    shape = [f"{k} {tuple(sd[k].shape)} vs {tuple(own[k].shape)}" for k in needed
             if k in sd and sd[k].shape != own[k].shape]
    extra = [k for k in sd if k not in own]
    problems = []
    if missing:
        hint = " (a torchvision ResNet-50? set feature.arch=resnet50)" if missing == ["conv1.bias"] else ""
        problems.append(f"missing keys {', '.join(missing)}{hint}")
    if extra:
        hint = " (a ResNet50-1by2? set feature.arch=resnet50_1by2)" if "conv1.bias" in extra else ""
        problems.append(f"unexpected keys {', '.join(extra)}{hint}")
    if shape:
        problems.append(f"shape mismatch {', '.join(shape)}")
    if problems:
        raise PluginError(f"feature.weights={path}: does not fit conv1/bn1 of {model.arch} "
                          f"(feature {NAME!r}): " + "; ".join(problems))
    sd.setdefault("bn1.num_batches_tracked", own["bn1.num_batches_tracked"])
    model.load_state_dict(sd, strict=True)


def build(options: dict, context) -> ImageNetConv1:  # noqa: ARG001 - context unused: a frozen feature
    """Factory: ``options`` = {weights, arch?, upsample?}."""
    unknown = sorted(set(options) - set(OPTIONS))
    if unknown:
        raise PluginError(f"feature.{unknown[0]}: unknown option for feature {NAME!r} "
                          f"(options: {', '.join(OPTIONS)})")
    arch = str(options.get("arch", "resnet50_1by2"))
    if arch not in ARCHS:
        raise PluginError(f"feature.arch: must be one of {', '.join(ARCHS)} for feature {NAME!r}, got {arch!r}")
    model = ImageNetConv1(arch, upsample=flag_option(options, "upsample", False, NAME))
    load_conv1(model, str(options.get("weights") or ""))
    model.eval()
    model.requires_grad_(False)
    return model
