"""``rgb``: the identity feature (3 channels, stride 1): the photometric loss itself.

A hook module: it imports no torch, so ``featrecon --help`` does not either; the feature
(:mod:`.feature`) is imported when a run builds it.
"""
from featrecon import hookimpl
from featrecon.plugins import NoOptions


def _build(options, context):
    from featrecon_plugins.rgb.feature import RGBFeature  # lazy: torch only when a run builds the feature

    return RGBFeature()


@hookimpl
def featrecon_register_features(registry):
    registry.add("rgb", _build, channels=3, stride=1, trainable=False, options=NoOptions,
                 description="identity (raw RGB)")
