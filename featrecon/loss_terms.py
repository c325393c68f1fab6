"""Registers the paper's loss terms (:mod:`featrecon.losses`: ``ir``, ``fr``, ``ds``) through
``featrecon_register_loss_terms``, the door a third party's terms use.

A hook module: it imports no torch, so ``featrecon --help`` does not either; the terms are
imported when a run builds its objective.
"""
from __future__ import annotations

from featrecon.defaults import FeatureReconstructionOptions
from featrecon.plugins.hookspecs import hookimpl


def _lazy(builder: str):
    def build(options: dict, context):
        from featrecon import losses  # lazy: torch only when a run builds its objective

        return getattr(losses, builder)(options, context)
    return build


@hookimpl
def featrecon_register_loss_terms(registry) -> None:
    registry.add("ir", _lazy("build_ir"), description="L1 image reconstruction over the synthesised views (paper L_ir)")
    registry.add("fr", _lazy("build_fr"), options=FeatureReconstructionOptions, description="L1 feature reconstruction with the run's feature (paper L_fr; "
                                              "only when a feature is set; options: views=mean|sum (code: mean), "
                                              "fill=zeros|mean (out-of-view features; code: zeros), combine=sum|min "
                                              "(min: minimum over the views)")
    registry.add("ds", _lazy("build_ds"), description="edge-aware smoothness of inverse depth (paper L_ds)")
