"""Photometric loss terms of later self-supervised methods, as loss-term plugins (:mod:`.terms`).

A hook module: it imports no torch, so ``featrecon --help`` does not either; the terms are
imported when a run builds its objective.
"""
from dataclasses import dataclass

from featrecon import hookimpl
from featrecon.defaults import one_of

ERRORS = ("ssim_l1", "l1")
WINDOWS = ("box", "gaussian")


@dataclass
class PhotometricOptions:
    """``loss.options.<term>`` of ssim_l1, min_reprojection and automask."""

    error: str = one_of("ssim_l1", ERRORS)  # per-pixel error: alpha * (1 - SSIM) / 2 + (1 - alpha) * L1, or L1
    alpha: float = 0.85  # the SSIM share, in [0, 1]
    window: str = one_of("box", WINDOWS)  # SSIM's 3x3 window


@dataclass
class MultiScaleOptions(PhotometricOptions):
    """``loss.options.multiscale``: the photometric options and how the views combine."""

    combine: str = one_of("min", ("sum", "min", "automask"))


def _lazy(name: str, combine: str):
    def build(options: dict, context):
        from featrecon_plugins.photometric.terms import term_factory  # lazy: torch only when a run builds it

        return term_factory(name, combine)(options, context)
    return build


@hookimpl
def featrecon_register_loss_terms(registry) -> None:
    registry.add("ssim_l1", _lazy("ssim_l1", "sum"), options=PhotometricOptions,
                 description="0.85 SSIM (3x3) + 0.15 L1 photometric error, summed over the views")
    registry.add("min_reprojection", _lazy("min_reprojection", "min"), options=PhotometricOptions,
                 description="per-pixel minimum photometric error over the views (occlusions)")
    registry.add("automask", _lazy("automask", "automask"), options=PhotometricOptions,
                 description="minimum reprojection that also competes with the unwarped views (masks static pixels)")
    registry.add("multiscale", _lazy("multiscale", "min"), options=MultiScaleOptions,
                 description="photometric error of the coarser depth outputs upsampled to full resolution "
                             "(model.scales=2..4)")
