"""``depth_decoder``: the learnable depth decoder's own 32-channel feature map (see :mod:`.feature`).

A hook module: it imports no torch, so ``featrecon --help`` does not either; the feature
(:mod:`.feature`) is imported when a run builds it.
"""
from dataclasses import dataclass

from featrecon import hookimpl
from featrecon.defaults import one_of, positive


@dataclass
class DepthDecoderOptions:
    """``feature.<option>`` of ``depth_decoder``."""

    normalize: bool = True  # divide each pixel's feature vector by its norm
    center: str = one_of("position", ("position", "none"))  # subtract a running per-position mean
    center_momentum: float = positive(0.5)  # that mean's update rate, in (0, 1]

NAME = "depth_decoder"


def _build(options, context):
    from featrecon_plugins.depth_decoder.feature import build  # lazy: torch only when a run builds the feature

    return build(options, context)


@hookimpl
def featrecon_register_features(registry):
    registry.add(NAME, _build, channels=32, stride=1, trainable=True, requires={"model.decoder": "learnable"},
                 options=DepthDecoderOptions,
                 description="32-ch feature map of the learnable depth decoder under training (detached by "
                             "default; feature.detach=false lets the feature loss train it too)")
