"""Losses: analytic values and kornia's smoothness as an oracle."""
import torch
from kornia.losses import inverse_depth_smoothness_loss

import pytest

from featrecon.config import load_config
from featrecon.errors import ConfigError
from featrecon.losses import OUT_OF_VIEW, edge_aware_smoothness, fill_out_of_view, reconstruction_l1


def test_l1_sum_and_mean_reductions():
    t = torch.zeros(2, 3, 4, 5)
    s = torch.full((2, 3, 4, 5), 0.5)
    assert torch.isclose(reconstruction_l1(t, s, reduction="sum"), torch.tensor(0.5 * 3 * 4 * 5))
    assert torch.isclose(reconstruction_l1(t, s, reduction="mean"), torch.tensor(0.5))


def test_l1_mask_excludes_pixels_any_channel_count():
    t = torch.zeros(1, 32, 4, 4)
    s = torch.ones(1, 32, 4, 4)
    s[..., :2, :] = 100.0  # garbage in the masked-out half
    valid = torch.zeros(1, 1, 4, 4, dtype=torch.bool)
    valid[..., 2:, :] = True
    assert torch.isclose(reconstruction_l1(t, s, valid, "sum"), torch.tensor(32.0 * 8))
    assert torch.isclose(reconstruction_l1(t, s, valid, "mean"), torch.tensor(1.0))


def test_smoothness_paper_mean_equals_kornia():
    g = torch.Generator().manual_seed(0)
    inv = torch.rand(2, 1, 12, 17, generator=g)
    img = torch.rand(2, 3, 12, 17, generator=g)
    ours = edge_aware_smoothness(inv, img, "paper", "mean")
    assert torch.allclose(ours, inverse_depth_smoothness_loss(inv, img), atol=1e-6)


def test_smoothness_constant_depth_is_zero_and_ramp_is_analytic():
    img = torch.zeros(1, 3, 6, 8)  # flat image: weights exp(0) = 1
    assert edge_aware_smoothness(torch.ones(1, 1, 6, 8), img) == 0
    ramp = torch.arange(8.0).expand(1, 1, 6, 8) * 0.1  # |dx| = 0.1, dy = 0
    # sum: 0.1 per horizontal difference, 6 rows x 7 differences
    assert torch.isclose(edge_aware_smoothness(ramp, img, "paper", "sum"), torch.tensor(0.1 * 6 * 7))
    # caffe: central difference 0.5*(0.2) = 0.1 on the 6 x 6 interior columns
    assert torch.isclose(edge_aware_smoothness(ramp, img, "caffe", "sum"), torch.tensor(0.1 * 6 * 6))


def test_smoothness_edges_reduce_weight():
    inv = torch.zeros(1, 1, 4, 6)
    inv[..., 3:] = 1.0  # depth edge between columns 2 and 3
    img_flat = torch.zeros(1, 3, 4, 6)
    img_edge = img_flat.clone()
    img_edge[..., 3:] = 1.0  # image edge at the same place
    assert edge_aware_smoothness(inv, img_edge) < 0.5 * edge_aware_smoothness(inv, img_flat)


def test_objective_is_the_weighted_sum_of_the_configured_terms():
    """Terms from a registry, weights from loss.terms; a factory returning None drops its term;
    a term's parts are reported unweighted."""
    from featrecon.objective import LossTerm, Objective, StepData
    from featrecon.plugins import LossTermRegistry

    class Const(LossTerm):
        def __init__(self, name, value):
            super().__init__()
            self.name, self.value = name, value

        def forward(self, step):
            v = torch.tensor(self.value)
            return {self.name: v, f"{self.name}_half": v / 2} if self.name == "a" else v

    reg = LossTermRegistry()
    reg.add("a", lambda opts, ctx: Const("a", 2.0))
    reg.add("b", lambda opts, ctx: Const("b", float(opts.get("value", 3.0))))
    reg.add("never", lambda opts, ctx: None)
    cfg = load_config()
    cfg.loss.terms = {"a": 1.0, "b": 0.1, "never": 5.0}
    cfg.loss.options = {"b": {"value": 30.0}}
    obj = Objective(reg, cfg)
    step = StepData(batch={}, ref=torch.zeros(1, 3, 2, 2), outputs={}, views=[], warp=None, out_of_view="mean")
    total, parts = obj(step)
    assert torch.isclose(total, torch.tensor(2.0 + 3.0))
    assert set(parts) == {"a", "a_half", "b"} and float(parts["b"]) == 30.0 and float(parts["a_half"]) == 1.0
    cfg.loss.terms = {"a": 1.0, "missing": 1.0}
    cfg.loss.options = {}
    with pytest.raises(ConfigError, match="loss.terms.missing: unknown loss term 'missing'"):
        Objective(reg, cfg)
    cfg.loss.terms = {"a": 1.0}
    cfg.loss.options = {"b": {}}
    with pytest.raises(ConfigError, match="loss.options.b: options for a term"):
        Objective(reg, cfg)


def test_out_of_view_modes_on_a_pose_that_leaves_the_frame():
    """Rendered frames, true depth: the true pose vs one that translates 1 km sideways.

    ``ignore``: the out-of-view pose has no valid pixel and costs 0 (the degenerate optimum).
    ``zeros`` (default) and ``live``: the true pose wins clearly; ``live`` makes leaving the
    frame cost exactly the unwarped error, and out-of-view pixels give no gradient.
    """
    import numpy as np

    from featrecon.data.synthetic import SynthConfig, build_sequence, render_frame
    from featrecon.geometry import inverse_warp

    seq = build_sequence(0, 0, 6, 128, 40, SynthConfig(clean=True))
    a, b = render_frame(seq, 2), render_frame(seq, 3)
    chw = lambda x: torch.from_numpy(np.ascontiguousarray(x.transpose(2, 0, 1)))[None].float()  # noqa: E731
    ref, src = chw(b["left"]), chw(a["left"])
    depth = torch.from_numpy(np.asarray(b["depth_left"], np.float32))[None, None]
    K = torch.tensor(a["K"], dtype=torch.float32)[None]
    T_true = torch.tensor(np.linalg.inv(a["T_world_left"]) @ b["T_world_left"], dtype=torch.float32)[None]
    T_away = T_true.clone()
    T_away[0, 0, 3] += 1000.0
    cost = {}
    for name, T in [("true", T_true), ("away", T_away)]:
        warped, valid = inverse_warp(src, depth, T, K)
        assert (valid.float().mean() > 0.8) if name == "true" else not valid.any()
        cost[name] = {m: reconstruction_l1(ref, *fill_out_of_view(warped, valid, src, m)) for m in OUT_OF_VIEW}
    assert cost["away"]["ignore"] == 0 < cost["true"]["ignore"]  # masked: leaving the frame is the optimum
    assert cost["away"]["zeros"] > 3 * cost["true"]["zeros"]
    torch.testing.assert_close(cost["away"]["live"], reconstruction_l1(ref, src))  # = not warping at all
    assert cost["away"]["live"] > 1.5 * cost["true"]["live"]

    d = depth.clone().requires_grad_(True)
    warped, valid = inverse_warp(src, d, T_away, K)
    reconstruction_l1(ref, *fill_out_of_view(warped, valid, src, "live")).backward()
    assert d.grad.abs().max() == 0
