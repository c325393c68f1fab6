"""``depth_decoder``: the learnable depth decoder's own 32-channel feature map (see :mod:`.feature`).

A hook module: it imports no torch, so ``featrecon --help`` does not either; the feature
(:mod:`.feature`) is imported when a run builds it.
"""
from featrecon import hookimpl

NAME = "depth_decoder"


def _build(options, context):
    from featrecon_plugins.depth_decoder.feature import build  # lazy: torch only when a run builds the feature

    return build(options, context)


@hookimpl
def featrecon_register_features(registry):
    registry.add(NAME, _build, channels=32, stride=1, trainable=True, requires={"model.decoder": "learnable"},
                 description="32-ch feature map of the learnable depth decoder under training (detached by "
                             "default; feature.detach=false lets the feature loss train it too)")
