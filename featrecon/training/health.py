"""Training health: the numbers that tell a learning run from a collapsed one.

:func:`training_health` reads one training step's batch, outputs and gradients and returns
plain floats (logged at every log step into ``metrics.jsonl`` under ``health/...``):

==========================  ================================================================
key                         meaning
==========================  ================================================================
``health/live_grad_frac``   fraction of reference pixels whose inverse depth passes a gradient
                            (1 when ``depth_net.gradient_everywhere``, else inverse depth > 0:
                            a plain ReLU output at 0 passes none; 0 = the output is dead)
``health/inv_depth_spread`` std / mean of inverse depth per image, averaged (0 = constant)
``health/in_view_<view>``   fraction of reference pixels that project inside each live view
``health/vo_rot_deg``       mean rotation angle of the VO output T_ref_to_temporal (degrees)
``health/vo_trans_m``       mean translation norm of the VO output (metres)
``health/gt_rot_deg``,      the same for the ground-truth motion, when the batch has ``pose_gt``
``health/gt_trans_m``
``health/depth_grad_norm``  L2 norm of the depth net's gradient of this step
``health/vo_fc1_alive``     share of the VO net's fc1 units active on at least one pair of the
                            batch (a unit at 0 on every input is dead; about 0.8 at initialisation)
==========================  ================================================================

:class:`CollapseMonitor` turns these into one verdict: a run looks collapsed when, at
``streak`` log steps in a row, the depth output is dead, constant, or a live view is (almost)
entirely out of frame. Nothing here changes the training; it only reads.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

__all__ = ["training_health", "rotation_angle_deg", "CollapseMonitor"]

CONSTANT_SPREAD = 1e-3  # inverse-depth std / mean below this: constant depth
MIN_IN_VIEW = 0.05  # a live view with less of the reference in view: out of frame


def rotation_angle_deg(T: torch.Tensor) -> torch.Tensor:
    """(B, 4, 4) or (B, 3, 3) rigid transforms -> (B,) rotation angles in degrees."""
    R = T[..., :3, :3]
    cos = ((R.diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2).clamp(-1.0, 1.0)
    return torch.rad2deg(torch.acos(cos))


@torch.no_grad()
def training_health(batch: dict, out: dict, depth_net: torch.nn.Module | None = None) -> dict:
    """Health numbers of one step (see the module docstring) as ``{key: float}``.

    batch: the training batch (``pose_gt`` (B, 4, 4) optional); out: the system's outputs
    (``inv_depth`` (B, 1, H, W), ``valid_<view>`` (B, 1, H, W) bool, ``T_temporal`` (B, 4, 4)
    and ``vo_fc1_alive`` () optional); depth_net: read for ``gradient_everywhere`` and its
    parameters' ``.grad`` (skipped when None).
    One host read for all values.
    """
    inv = out["inv_depth"].detach().float()
    everywhere = bool(getattr(depth_net, "gradient_everywhere", False))
    vals: dict[str, torch.Tensor] = {
        "health/live_grad_frac": torch.ones((), device=inv.device) if everywhere else (inv > 0).float().mean(),
        "health/inv_depth_spread": (inv.flatten(1).std(1) / inv.flatten(1).mean(1).clamp_min(1e-12)).mean(),
    }
    for key in sorted(out):
        if key.startswith("valid_"):
            vals[f"health/in_view_{key[6:]}"] = out[key].float().mean()
    if "T_temporal" in out:
        T = out["T_temporal"].detach().float()
        vals["health/vo_rot_deg"] = rotation_angle_deg(T).mean()
        vals["health/vo_trans_m"] = T[:, :3, 3].norm(dim=1).mean()
        if "pose_gt" in batch:
            G = batch["pose_gt"].float()
            vals["health/gt_rot_deg"] = rotation_angle_deg(G).mean()
            vals["health/gt_trans_m"] = G[:, :3, 3].norm(dim=1).mean()
    if "vo_fc1_alive" in out:
        vals["health/vo_fc1_alive"] = out["vo_fc1_alive"].detach().float()
    if depth_net is not None:
        grads = [p.grad.detach().float().norm() for p in depth_net.parameters() if p.grad is not None]
        if grads:
            vals["health/depth_grad_norm"] = torch.stack(grads).norm()
    keys = list(vals)
    numbers = torch.stack([vals[k].to(inv.device) for k in keys]).tolist()
    return {k: float(v) for k, v in zip(keys, numbers)}


def _reasons(h: dict) -> list[str]:
    reasons = []
    if h.get("health/live_grad_frac", 1.0) == 0.0:
        reasons.append("depth output dead (inverse depth 0 at every pixel: no gradient reaches the depth net)")
    elif h.get("health/inv_depth_spread", 1.0) < CONSTANT_SPREAD:
        reasons.append(f"constant depth (inverse-depth std/mean {h['health/inv_depth_spread']:.1e})")
    for k, v in h.items():
        if k.startswith("health/in_view_") and v < MIN_IN_VIEW:
            reasons.append(f"{k[len('health/in_view_'):]} view out of frame ({100 * v:.1f} % of pixels in view)")
    return reasons


@dataclass
class CollapseMonitor:
    """Feed it :func:`training_health` dicts at log steps; ``update`` returns a one-line warning once.

    ``streak``: consecutive flagged log steps before a run counts as collapsed (a transient
    state at initialisation is not a collapse). ``verdict`` is the collapse still under way
    (``{"step", "reason"}``, the step where it began), None once ``streak`` healthy log steps
    follow it; ``episodes`` lists every collapse seen, recovered or not. The warning is printed
    for the first episode only.
    """

    streak: int = 3
    verdict: dict | None = None
    episodes: list = field(default_factory=list)
    _count: int = 0
    _healthy: int = 0
    _first: dict = field(default_factory=dict)

    def update(self, step: int, health: dict) -> str | None:
        reasons = _reasons(health)
        if not reasons:
            self._count = 0
            self._healthy += 1
            if self.verdict is not None and self._healthy >= self.streak:
                self.verdict = None  # recovered
            return None
        self._healthy = 0
        if self._count == 0:
            self._first = {"step": int(step), "reason": "; ".join(reasons)}
        self._count += 1
        if self._count < self.streak or self.verdict is not None:
            return None
        self.verdict = dict(self._first)
        self.episodes.append(dict(self._first))
        if len(self.episodes) > 1:
            return None
        return (f"warning: training looks collapsed since step {self._first['step']}: {self._first['reason']} "
                f"(featrecon/training/health.py; the run goes on)")
