"""Visual odometry network: two RGB frames -> relative pose T_ref_to_live.

``VONet(live, ref)`` with ``live`` = I_t and ``ref`` = I_t+1, each ``(B, 3, H, W)`` RGB in
[0, 1], normalised inside as ``input_norm`` says (:class:`CaffeInput`: the released code's
mean-subtracted BGR in 0..255; ``"imagenet"``: the ImageNet mean/std, as :class:`DepthNet`), returns

* ``"pose_vec"``: ``(B, 6)`` ``[u, v]``, axis-angle ``u`` (rad) then translation part ``v``;
* ``"T"``: ``(B, 4, 4)`` = ``pose_vec_to_mat(pose_vec, pose_convention)``, the transform
  T_ref_to_live = T_{t+1 -> t}: it maps points of the reference camera (t+1) into the
  live camera (t).
* ``"fc1_alive"`` (training mode only): scalar, the share of the first FC layer's 512 units
  active (> 0) on at least one pair of the batch. Every input of fc1 is a ReLU output, so all
  weights of a unit get a gradient of one sign and Adam moves them together: units die early
  in training (docs/results.md, "What the VO learns").

Architecture (paper / released Caffe): input ``concat([live, ref])`` (6 ch); convs 16 k7,
32 k5, 64 k3, 128 k3, 256 k3, 256 k3, all stride 2 with padding k//2, each + ReLU, no BN;
FC 512 -> ReLU -> FC 512 -> ReLU -> FC 6. To accept any resolution the last conv map
is adaptive-average-pooled to ``pool_size`` before the FCs. The default ``(3, 10)`` is
exactly the conv map size at 160x608, where the pooling is the identity and the net is
the Caffe one (flatten + FC); at other sizes the map is resampled onto that grid.
The last FC (``temporal_pose_0``) is zero-initialised (weights and bias): the initial pose is
exactly identity. As in the released code it trains at ``lr_mult`` 0.1 (weights) / 0.2 (bias,
no weight decay), declared with :func:`~featrecon.models.lr_mult.declare_lr_mult`: at the full
rate Adam's first step moves every pose component by about ``lr`` x (sum of 512 ReLU
activations), 0.1-0.2 rad where the true inter-frame rotation is below 0.02 rad.
The other layers start as ``init`` says: ``"caffe"`` (default, the released code's ``xavier``
filler: uniform in +-sqrt(3 / fan_in), biases 0) or ``"kaiming"`` (uniform in +-sqrt(6 / fan_in)).

``output_scale`` multiplies the raw FC output: a float, a pair ``(rot, trans)`` or 6
numbers. ``1.0`` (default) is the paper/Caffe model (no scaling); e.g. ``(0.01, 0.1)``
damps early updates when training from scratch with a large learning rate.
"""
from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from featrecon.geometry import pose_vec_to_mat
from featrecon.models.depth_net import ImageNormalizer
from featrecon.models.lr_mult import declare_lr_mult

__all__ = ["VONet", "CaffeInput"]

#: the released code's image mean, BGR in 0..255 (its data layers subtract it)
CAFFE_MEAN_BGR = (104.0, 117.0, 123.0)


class CaffeInput(nn.Module):
    """(B, 3k, H, W) RGB in [0, 1] -> BGR in 0..255 minus :data:`CAFFE_MEAN_BGR` (k images stacked)."""

    def __init__(self) -> None:
        super().__init__()
        self.register_buffer("mean", torch.tensor(CAFFE_MEAN_BGR).view(1, 3, 1, 1), persistent=False)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        parts = [img.flip(1) * 255.0 - self.mean for img in x.split(3, 1)]
        return torch.cat(parts, 1)

_CONVS = ((16, 7), (32, 5), (64, 3), (128, 3), (256, 3), (256, 3))


def _scale_vector(output_scale) -> torch.Tensor:
    """float | (rot, trans) | 6 numbers -> (6,) tensor."""
    if isinstance(output_scale, (int, float)):
        return torch.full((6,), float(output_scale))
    vals = [float(v) for v in output_scale]
    if len(vals) == 2:
        return torch.tensor([vals[0]] * 3 + [vals[1]] * 3)
    if len(vals) == 6:
        return torch.tensor(vals)
    raise ValueError(f"output_scale must be a number, (rot, trans) or 6 numbers, got {output_scale!r}")


class VONet(nn.Module):
    """Pose network; see the module docstring.

    Args:
        pose_convention: ``"se3"`` (paper, group exponential), ``"caffe"`` ([R | R v]) or
            ``"rt"`` ([R | v]); see :func:`featrecon.geometry.pose_vec_to_mat`.
        output_scale: multiplier on the raw 6-vector (1.0 = paper).
        pool_size: (h, w) grid the last conv map is average-pooled to before the FCs.
        init: ``"caffe"`` (xavier, released code) or ``"kaiming"``.
        input_norm: ``"caffe"`` (BGR 0..255 minus the mean, released code) or ``"imagenet"``.
        fc_lr_mult: ``lr_mult`` of fc1 / fc2 weights (biases 2x this, no weight decay); 1 = the code.
        pose_lr_mult: ``lr_mult`` of the pose layer's weights (bias 2x, no weight decay); 0.1 = the code.
    """

    POSE_LR_MULT = 0.1  # temporal_pose_0's weights in the released code (bias: 0.2)

    def __init__(self, pose_convention: str = "se3", output_scale=1.0, pool_size=(3, 10),
                 init: str = "caffe", input_norm: str = "imagenet", fc_lr_mult: float = 1.0,
                 pose_lr_mult: float = POSE_LR_MULT) -> None:
        super().__init__()
        if pose_convention not in ("se3", "caffe", "rt"):
            raise ValueError(f"pose_convention must be 'se3', 'caffe' or 'rt', got {pose_convention!r}")
        if init not in ("caffe", "kaiming"):
            raise ValueError(f"init must be 'caffe' or 'kaiming', got {init!r}")
        self.pose_convention = pose_convention
        if input_norm not in ("caffe", "imagenet"):
            raise ValueError(f"input_norm must be 'caffe' or 'imagenet', got {input_norm!r}")
        self.input_norm = input_norm
        self.normalize = CaffeInput() if input_norm == "caffe" else ImageNormalizer()
        layers, c_in = [], 6
        for c_out, k in _CONVS:
            layers += [nn.Conv2d(c_in, c_out, k, stride=2, padding=k // 2), nn.ReLU(inplace=True)]
            c_in = c_out
        self.convs = nn.Sequential(*layers)
        self.pool_size = (int(pool_size[0]), int(pool_size[1]))
        self.fc1 = nn.Linear(c_in * self.pool_size[0] * self.pool_size[1], 512)
        self.fc2 = nn.Linear(512, 512)
        self.fc3 = nn.Linear(512, 6)
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.Linear)):
                if init == "caffe":  # Caffe's xavier filler: variance 1 / fan_in
                    fan_in = m.weight[0].numel()
                    nn.init.uniform_(m.weight, -math.sqrt(3.0 / fan_in), math.sqrt(3.0 / fan_in))
                else:
                    nn.init.kaiming_uniform_(m.weight, nonlinearity="relu")
                nn.init.zeros_(m.bias)
        nn.init.zeros_(self.fc3.weight)
        nn.init.zeros_(self.fc3.bias)
        declare_lr_mult(self.fc3, weight=float(pose_lr_mult), bias=(2.0 * float(pose_lr_mult), 0.0))
        if fc_lr_mult != 1.0:
            for fc in (self.fc1, self.fc2):
                declare_lr_mult(fc, weight=float(fc_lr_mult), bias=(2.0 * float(fc_lr_mult), 0.0))
        self.register_buffer("output_scale", _scale_vector(output_scale), persistent=False)

    def hidden(self, live: torch.Tensor, ref: torch.Tensor) -> dict:
        """The post-ReLU activations: ``"conv6"`` (B, 256, h, w), ``"fc1"`` and ``"fc2"`` (B, 512)."""
        conv6 = self.convs(self.normalize(torch.cat([live, ref], 1)))
        fc1 = F.relu(self.fc1(F.adaptive_avg_pool2d(conv6, self.pool_size).flatten(1)))
        return {"conv6": conv6, "fc1": fc1, "fc2": F.relu(self.fc2(fc1))}

    def forward(self, live: torch.Tensor, ref: torch.Tensor) -> dict:
        h = self.hidden(live, ref)
        vec = self.fc3(h["fc2"]) * self.output_scale.to(h["fc2"].dtype)
        out = {"pose_vec": vec, "T": pose_vec_to_mat(vec, self.pose_convention)}
        if self.training:  # read by the training health; a unit at 0 on every input passes no gradient
            out["fc1_alive"] = (h["fc1"].detach() > 0).any(0).float().mean()
        return out
