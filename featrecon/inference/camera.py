"""Which intrinsics ``featrecon predict`` uses, and the depth scale they imply.

A network trained with one camera predicts metric depth for that camera's focal length at the
training image size (``data.width x data.height``): it has learnt "an object this many pixels
tall is this far". An image from another camera, resized to the network size, has focal lengths
``f_net = f_image * W_net / W_image`` (and the same in y, the loaders' rule:
:func:`featrecon.geometry.scale_intrinsics`), so a pinhole camera sees the same scene at
``Z_true = Z_predicted * f_net / f_train``. With ``f_net`` and ``f_train`` known the depth is
multiplied by ``s = sqrt((fx_net / fx_train) * (fy_net / fy_train))`` (the geometric mean of the
two axes' ratios: an anisotropic resize has two), and the output's JSON says so.

The intrinsics, in order of precedence: ``--fx --fy --cx --cy`` (pixels of the input image at
its own size), ``--fov`` (horizontal field of view in degrees, square pixels, principal point at
the image centre), else the checkpoint's training camera (``camera`` of a ``featrecon train``
checkpoint: K at the network size) scaled to the image: the user's camera is then assumed to be
the training camera, and the depth is not rescaled.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from featrecon.errors import ConfigError

__all__ = ["Camera", "Intrinsics", "training_camera", "resolve_intrinsics"]


@dataclass(frozen=True)
class Camera:
    """Pinhole intrinsics (pixels) of images of ``width x height``."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def scaled(self, width: int, height: int) -> "Camera":
        """The same camera for the image resized to ``width x height`` (fx, cx by sx; fy, cy by sy)."""
        sx, sy = width / self.width, height / self.height
        return Camera(self.fx * sx, self.fy * sy, self.cx * sx, self.cy * sy, int(width), int(height))

    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def as_dict(self) -> dict:
        return {"fx": self.fx, "fy": self.fy, "cx": self.cx, "cy": self.cy, "width": self.width, "height": self.height}


@dataclass(frozen=True)
class Intrinsics:
    """The intrinsics of one input size: ``camera`` at the image's own size, where they came from
    (``source``), the depth scale ``depth_scale`` and a one-line ``note``."""

    camera: Camera
    source: str
    depth_scale: float
    note: str


def training_camera(ckpt: dict) -> Camera | None:
    """The training camera a ``featrecon train`` checkpoint records (K at the network size), or None."""
    cam = ckpt.get("camera")
    if not isinstance(cam, dict):
        return None
    try:
        return Camera(*(float(cam[k]) for k in ("fx", "fy", "cx", "cy")), int(cam["width"]), int(cam["height"]))
    except (KeyError, TypeError, ValueError):
        return None


def _given(fx, fy, cx, cy, fov, width: int, height: int) -> tuple[Camera | None, str]:
    values = {"--fx": fx, "--fy": fy, "--cx": cx, "--cy": cy}
    given = [k for k, v in values.items() if v is not None]
    if given and fov is not None:
        raise ConfigError(f"--fov and {given[0]}: give the focal length one way (--fx --fy --cx --cy, or --fov)")
    if given and len(given) < 4:
        missing = [k for k in values if k not in given]
        raise ConfigError(f"{given[0]}: --fx, --fy, --cx and --cy go together (missing {', '.join(missing)})")
    if given:
        for k, v in values.items():
            if not math.isfinite(v) or (k in ("--fx", "--fy") and v <= 0):
                raise ConfigError(f"{k}={v}: expected a finite number{' > 0' if k in ('--fx', '--fy') else ''}")
        return Camera(float(fx), float(fy), float(cx), float(cy), width, height), "--fx/--fy/--cx/--cy"
    if fov is not None:
        if not (math.isfinite(fov) and 0 < fov < 180):
            raise ConfigError(f"--fov={fov}: expected a horizontal field of view in degrees, 0 < fov < 180")
        f = (width / 2.0) / math.tan(math.radians(fov) / 2.0)
        return Camera(f, f, width / 2.0, height / 2.0, width, height), f"--fov {fov:g}"
    return None, ""


def resolve_intrinsics(train: Camera | None, width: int, height: int, net_width: int, net_height: int,
                       fx=None, fy=None, cx=None, cy=None, fov=None) -> Intrinsics | None:
    """The intrinsics of an input image of ``width x height`` (see the module docstring); None when
    neither the user nor the checkpoint gives any (the depth is then the network's, unscaled)."""
    user, source = _given(fx, fy, cx, cy, fov, width, height)
    if user is None:
        if train is None:
            return None
        return Intrinsics(train.scaled(width, height), "checkpoint", 1.0,
                          "intrinsics: the checkpoint's training camera, scaled to the image; depth as predicted")
    if train is None:
        return Intrinsics(user, source, 1.0, f"intrinsics: {source}; the checkpoint records no training camera, "
                                             "so the depth is not rescaled (metric only for the training camera)")
    at_net = user.scaled(net_width, net_height)
    s = math.sqrt((at_net.fx / train.fx) * (at_net.fy / train.fy))
    return Intrinsics(user, source, s, f"intrinsics: {source}; at the network size fx {at_net.fx:.1f} px against "
                                       f"the training camera's {train.fx:.1f} px: depth x {s:.4f}")
