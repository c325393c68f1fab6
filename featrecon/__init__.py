"""featrecon: self-supervised depth and VO from stereo video with pluggable feature losses.

The core (geometry, losses, models, data, training, evaluation) knows nothing about
particular features; every feature extractor, built-in or third-party, is a plugin
registered through the ``featrecon`` entry-point group (see :mod:`featrecon.plugins`).
"""
from featrecon.plugins.hookspecs import hookimpl

__version__ = "0.1.0"
__all__ = ["hookimpl", "__version__"]
