"""``imagenet_conv1``: conv1+BN+ReLU of an ImageNet encoder as the feature (see :mod:`.feature`).

A hook module: it imports no torch, so ``featrecon --help`` does not either; the feature
(:mod:`.feature`) is imported when a run builds it.
"""
from dataclasses import dataclass

from featrecon import hookimpl
from featrecon.defaults import one_of


@dataclass
class ImageNetConv1Options:
    """``feature.<option>`` of ``imagenet_conv1`` (besides ``feature.weights``)."""

    arch: str = one_of("resnet50_1by2", ("resnet50_1by2", "resnet50"))  # the encoder the weights are of
    upsample: bool = False  # resample the stride-2 map to full resolution

NAME = "imagenet_conv1"


def _build(options, context):
    from featrecon_plugins.imagenet_conv1.feature import build  # lazy: torch only when a run builds the feature

    return build(options, context)


@hookimpl
def featrecon_register_features(registry):
    registry.add(NAME, _build, channels=64, stride=2, trainable=False, options=ImageNetConv1Options,
                 description="conv1+BN+ReLU of an ImageNet ResNet50-1by2/ResNet-50 (feature.weights=PATH; "
                             "stride 1 with feature.upsample=true)")
