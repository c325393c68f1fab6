"""Photometric loss terms of later self-supervised methods, as loss-term plugins (:mod:`.terms`).

A hook module: it imports no torch, so ``featrecon --help`` does not either; the terms are
imported when a run builds its objective.
"""
from featrecon import hookimpl


def _lazy(name: str, combine: str):
    def build(options: dict, context):
        from featrecon_plugins.photometric.terms import term_factory  # lazy: torch only when a run builds it

        return term_factory(name, combine)(options, context)
    return build


@hookimpl
def featrecon_register_loss_terms(registry) -> None:
    registry.add("ssim_l1", _lazy("ssim_l1", "sum"),
                 description="0.85 SSIM (3x3) + 0.15 L1 photometric error, summed over the views")
    registry.add("min_reprojection", _lazy("min_reprojection", "min"),
                 description="per-pixel minimum photometric error over the views (occlusions)")
    registry.add("automask", _lazy("automask", "automask"),
                 description="minimum reprojection that also competes with the unwarped views (masks static pixels)")
    registry.add("multiscale", _lazy("multiscale", "min"),
                 description="photometric error of the coarser depth outputs upsampled to full resolution "
                             "(model.scales=2..4)")
