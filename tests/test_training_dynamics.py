"""The released code's optimiser and decoder details, absorbing states, and training health.

Hand-computed values come from the Caffe prototxt of the released code
(``experiments/depth_odometry/train.prototxt``): layer names are quoted in the asserts.
"""
from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from featrecon.config import load_config
from featrecon.errors import ConfigError
from featrecon.geometry import inverse_warp
from featrecon.models import DepthNet, VONet
from featrecon.models.depth_net import bilinear_kernel, caffe_upsample2x
from featrecon.models.loading import build_networks
from featrecon.models.lr_mult import param_groups
from featrecon.training.health import CollapseMonitor, rotation_angle_deg, training_health
from featrecon.training.system import DepthVOSystem
from featrecon.training.trainer import Trainer


def _group_of(groups, p):
    return next(g for g in groups if any(q is p for q in g["params"]))


# ------------------------------------------------------------------ parameter groups

def test_parameter_groups_carry_the_released_code_multipliers():
    cfg = load_config("configs/rows/temporal.yaml", ["train.weight_decay=1e-4"])
    depth_net, vo_net = build_networks(cfg)
    system = DepthVOSystem(cfg, depth_net, vo_net)
    groups = param_groups(system, 1e-3, 1e-4, bias_lr_mult=2.0)
    lr = lambda p: _group_of(groups, p)["lr"]  # noqa: E731
    wd = lambda p: _group_of(groups, p)["weight_decay"]  # noqa: E731
    fc3 = vo_net.fc3  # temporal_pose_0: lr_mult 0.1 / 0.2, decay_mult 1 / 0
    assert lr(fc3.weight) == pytest.approx(1e-4) and wd(fc3.weight) == pytest.approx(1e-4)
    assert lr(fc3.bias) == pytest.approx(2e-4) and wd(fc3.bias) == 0.0
    assert lr(vo_net.fc1.weight) == pytest.approx(1e-3) and lr(vo_net.fc1.bias) == pytest.approx(2e-3)
    assert wd(vo_net.fc1.bias) == 0.0 and wd(vo_net.convs[0].weight) == pytest.approx(1e-4)
    dec = depth_net.decoder  # score_fr (bias rule), scale_pool4..1 (lr_mult 0.01)
    assert lr(dec.top.bias) == pytest.approx(2e-3) and lr(dec.top.weight) == pytest.approx(1e-3)
    assert all(lr(s) == pytest.approx(1e-5) and wd(s) == pytest.approx(1e-4) for s in dec.skip_scales)
    assert lr(depth_net.encoder.conv1.bias) == pytest.approx(2e-3)  # conv_1 has a bias in the 1by2 net
    assert lr(depth_net.encoder.bn1.weight) == pytest.approx(1e-3)  # Caffe Scale layers: defaults 1 / 1
    n = sum(p.numel() for p in system.parameters() if p.requires_grad)
    assert sum(p.numel() for g in groups for p in g["params"]) == n  # every parameter exactly once
    plain = param_groups(system, 1e-3, 1e-4, use_multipliers=False)
    assert len(plain) == 1 and plain[0]["lr"] == 1e-3 and plain[0]["weight_decay"] == 1e-4


def test_vo_fc_lr_mult_scales_fc1_and_fc2_only():
    cfg = load_config("configs/rows/temporal.yaml", ["model.vo_fc_lr_mult=0.01", "model.encoder=resnet18"])
    _, vo_net = build_networks(cfg)
    groups = param_groups(vo_net, 1e-3, 1e-4, bias_lr_mult=2.0)
    lr = lambda p: _group_of(groups, p)["lr"]  # noqa: E731
    for fc in (vo_net.fc1, vo_net.fc2):
        assert lr(fc.weight) == pytest.approx(1e-5) and lr(fc.bias) == pytest.approx(2e-5)
        assert _group_of(groups, fc.weight)["weight_decay"] == pytest.approx(1e-4)
        assert _group_of(groups, fc.bias)["weight_decay"] == 0.0
    assert lr(vo_net.convs[0].weight) == pytest.approx(1e-3) and lr(vo_net.fc3.weight) == pytest.approx(1e-4)


def test_vo_pose_lr_mult_scales_the_pose_layer_only():
    cfg = load_config("configs/rows/temporal.yaml", ["model.vo_pose_lr_mult=1", "model.encoder=resnet18"])
    _, vo_net = build_networks(cfg)
    groups = param_groups(vo_net, 1e-3, 1e-4, bias_lr_mult=2.0)
    lr = lambda p: _group_of(groups, p)["lr"]  # noqa: E731
    assert lr(vo_net.fc3.weight) == pytest.approx(1e-3) and lr(vo_net.fc3.bias) == pytest.approx(2e-3)
    assert _group_of(groups, vo_net.fc3.bias)["weight_decay"] == 0.0
    assert lr(vo_net.fc1.weight) == pytest.approx(1e-3) and lr(vo_net.convs[0].weight) == pytest.approx(1e-3)


def test_trainer_adam_uses_the_groups(tmp_path):
    cfg = load_config("configs/rows/temporal.yaml", ["train.lr=1e-3", "model.encoder=resnet18"])
    tr = Trainer(cfg, tmp_path, quiet=True)
    rates = {round(g["lr"], 9) for g in tr.optimizer.param_groups}
    assert {1e-3, 2e-3, 1e-4, 2e-4, 1e-5} <= rates
    assert tr._base_lr() == pytest.approx(1e-3)
    cfg = load_config("configs/rows/temporal.yaml", ["train.lr_mult=false", "model.encoder=resnet18"])
    assert [g["lr"] for g in Trainer(cfg, tmp_path / "b", quiet=True).optimizer.param_groups] == [1e-3]


def test_weight_decay_is_the_released_solvers_by_default(tmp_path):
    """experiments/*/solver.prototxt: ``weight_decay: 0.0001``, times each blob's decay_mult (conv /
    FC biases 0); ``train.weight_decay=0`` is the other reading (the paper names none)."""
    cfg = load_config("configs/rows/temporal.yaml", ["model.encoder=resnet18"])
    assert cfg.train.weight_decay == pytest.approx(1e-4)
    tr = Trainer(cfg, tmp_path, quiet=True)
    decay = {id(p): g["weight_decay"] for g in tr.optimizer.param_groups for p in g["params"]}
    vo = tr.system.vo_net
    assert decay[id(vo.fc1.weight)] == pytest.approx(1e-4) and decay[id(vo.fc3.weight)] == pytest.approx(1e-4)
    assert decay[id(vo.fc1.bias)] == 0.0 and decay[id(vo.fc3.bias)] == 0.0
    cfg = load_config("configs/rows/temporal.yaml", ["model.encoder=resnet18", "train.weight_decay=0"])
    assert {g["weight_decay"] for g in Trainer(cfg, tmp_path / "b", quiet=True).optimizer.param_groups} == {0.0}


def test_first_adam_step_of_the_pose_layer_is_a_tenth():
    """Zero-initialised pose layer fed by ReLU activations a: Adam's first step moves every pose
    component by lr_w * sum(a) + lr_b (the sign of each gradient is shared by all its weights)."""
    torch.manual_seed(0)
    net = VONet()
    live, ref = torch.rand(2, 3, 64, 192), torch.rand(2, 3, 64, 192)
    steps = []
    for use, expect_w, expect_b in ((True, 1e-4, 2e-4), (False, 1e-3, 1e-3)):
        vo = VONet()
        vo.load_state_dict(net.state_dict())
        opt = torch.optim.Adam(param_groups(vo, 1e-3, 0.0, 2.0, use_multipliers=use))
        with torch.no_grad():
            x = F.adaptive_avg_pool2d(vo.convs(vo.normalize(torch.cat([live[:1], ref[:1]], 1))), vo.pool_size)
            act = F.relu(vo.fc2(F.relu(vo.fc1(x.flatten(1)))))  # the pose layer's input, sample 0
        vo(live[:1], ref[:1])["pose_vec"].sum().backward()  # dL/dpose = +1 for every component
        opt.step()
        with torch.no_grad():
            moved = vo.fc3(act)[0]
        expected = -(expect_w * act.sum() + expect_b)
        assert torch.allclose(moved, expected.expand(6), rtol=1e-3), (use, moved, expected)
        steps.append(abs(float(expected)))
    assert steps[0] < 0.11 * steps[1]  # a tenth of the plain-Adam jump (plus the bias's 0.2)


def test_bilinear_score_lr_mult_scales_score_fr_only():
    """model.bilinear_score_lr_mult scales score_fr's rate (the weight's lr_mult 1 and the bias rule) and
    nothing else; Adam's first step then moves the score at every coarse pixel by lr_w * sum(a) + lr_b, a being
    score_fr's non-negative input (the sign of each gradient is shared by all its weights)."""
    torch.manual_seed(0)
    base = DepthNet(encoder="resnet18")
    img = torch.rand(1, 3, 64, 96)
    moved = {}
    for mult in (1.0, 0.01):
        cfg = load_config("configs/rows/baseline.yaml", ["model.encoder=resnet18",
                                                         f"model.bilinear_score_lr_mult={mult}"])
        net, _ = build_networks(cfg)
        net.load_state_dict(base.state_dict())
        groups = param_groups(net, 1e-3, 1e-4, bias_lr_mult=2.0)
        lr = lambda p: _group_of(groups, p)["lr"]  # noqa: E731
        dec = net.decoder
        assert lr(dec.top.weight) == pytest.approx(1e-3 * mult) and lr(dec.top.bias) == pytest.approx(2e-3 * mult)
        assert _group_of(groups, dec.top.bias)["weight_decay"] == 0.0
        assert _group_of(groups, dec.top.weight)["weight_decay"] == pytest.approx(1e-4)
        assert all(lr(s) == pytest.approx(1e-5) for s in dec.skip_scales)  # scale_pool4..1 as before
        assert lr(dec.skip_convs[0].weight) == pytest.approx(1e-3)
        assert lr(net.encoder.conv1.weight) == pytest.approx(1e-3)
        net.eval()  # fixed BatchNorm statistics: the top conv's input is the same before and after the step
        opt = torch.optim.Adam(param_groups(net, 1e-3, 0.0, 2.0))
        with torch.no_grad():
            a = net.encoder(net.normalize(img))[4]
            before = dec.top(a)
        net(img)["inv_depth"].sum().backward()  # dL/d(inv depth) = +1 everywhere, > 0 at every coarse pixel
        opt.step()
        with torch.no_grad():
            after = dec.top(a)
        expected = -(1e-3 * mult * a.sum(1, keepdim=True) + 2e-3 * mult)
        assert torch.allclose(after - before, expected, rtol=1e-3), (mult, (after - before).flatten()[:3])
        moved[mult] = float((after - before).abs().mean())
    assert moved[0.01] == pytest.approx(0.01 * moved[1.0], rel=1e-3)
    groups = param_groups(net, 1e-3, 1e-4, bias_lr_mult=1.0)  # at 0.01 the bias follows the bias rule, here 1
    assert _group_of(groups, net.decoder.top.bias)["lr"] == pytest.approx(1e-5)
    assert _group_of(groups, net.decoder.top.weight)["lr"] == pytest.approx(1e-5)
    with pytest.raises(ValueError, match="bilinear"):
        DepthNet(encoder="resnet18", decoder="learnable", bilinear_score_lr_mult=0.01)
    with pytest.raises(ConfigError, match="model.bilinear_score_lr_mult=0.01: needs model.decoder=bilinear"):
        load_config("configs/rows/baseline2.yaml", ["model.bilinear_score_lr_mult=0.01"])


# -------------------------------------------------------------------- out-of-view fill

def test_out_of_view_taps_sample_the_fill():
    B, H, W = 1, 6, 10
    src = torch.rand(B, 3, H, W)
    depth = torch.full((B, 1, H, W), 2.0)
    K = torch.tensor([[[10.0, 0, (W - 1) / 2], [0, 10.0, (H - 1) / 2], [0, 0, 1]]])
    fill = torch.tensor([0.25, 0.5, 0.75]).view(1, 3, 1, 1)
    T = torch.eye(4)[None].clone()
    T[0, 0, 3] = -2.0 * 4 / 10.0  # the source camera 0.8 m to the right: x_src = x_ref - 4 px at 2 m
    warped, valid = inverse_warp(src, depth, T, K, fill=fill)
    black, _ = inverse_warp(src, depth, T, K)
    assert valid[0, 0, :, 4:].all() and not valid[0, 0, :, :4].any()
    assert torch.allclose(warped[..., 4:], src[..., :W - 4], atol=1e-5)  # inside: the image itself
    assert torch.allclose(warped[..., :4], fill.expand(B, 3, H, 4), atol=1e-6)  # outside: the fill
    assert torch.allclose(black[..., :4], torch.zeros(B, 3, H, 4), atol=1e-6)  # zeros: black
    # a tap half outside: the bilinear blend of the first column and the fill (Caffe: mean-subtracted zeros)
    T[0, 0, 3] = -2.0 * 4.5 / 10.0
    half, _ = inverse_warp(src, depth, T, K, fill=fill)
    assert torch.allclose(half[..., 4], 0.5 * src[..., 0] + 0.5 * fill[..., 0], atol=1e-5)


def test_system_fills_with_the_mean_colour_by_default():
    cfg = load_config("configs/rows/baseline.yaml", ["model.encoder=resnet18"])
    assert cfg.loss.out_of_view == "mean"
    assert cfg.loss.fill_rgb == pytest.approx([123 / 255, 117 / 255, 104 / 255])  # Caffe BGR mean 104, 117, 123
    system = DepthVOSystem(cfg, *build_networks(cfg)).eval()
    H, W = 32, 64
    K = torch.tensor([[[40.0, 0, 31.5], [0, 40.0, 15.5], [0, 0, 1]]])
    far = torch.eye(4)[None].clone()
    far[0, 0, 3] = -1e4  # every tap leaves the right view
    batch = {"ref": torch.rand(1, 3, H, W), "live_stereo": torch.rand(1, 3, H, W), "K": K, "K_stereo": K,
             "T_ref_to_stereo": far, "live_temporal": torch.rand(1, 3, H, W)}
    with torch.no_grad():
        _, _, out = system(batch)
    assert not out["valid_stereo"].any()
    assert torch.allclose(out["warped_stereo"], torch.tensor(cfg.loss.fill_rgb).view(1, 3, 1, 1).expand(1, 3, H, W))
    from featrecon.losses import FeatureReconstruction

    feats = torch.rand(2, 4, 5, 7)  # features fill with 0 (the code), or their per-image, per-channel mean
    code, mean = FeatureReconstruction(None, True), FeatureReconstruction(None, True, fill="mean")
    assert torch.equal(code._fill(feats, "mean"), torch.zeros(2, 4, 1, 1))
    assert torch.allclose(mean._fill(feats, "mean"), feats.mean((2, 3), keepdim=True))
    assert code._fill(feats, "zeros") is None and mean._fill(feats, "live") is None


# ------------------------------------------------------------------- bilinear decoder

def test_bilinear_kernel_is_caffes_filler():
    taps = torch.tensor([0.25, 0.75, 0.75, 0.25])
    assert torch.allclose(bilinear_kernel(4), torch.outer(taps, taps))
    x = torch.tensor([[[[1.0, 3.0]]]])  # (1, 1, 1, 2): deconvolution by hand, zero-padded input
    y = caffe_upsample2x(x, (2, 4), bilinear_kernel(4))
    row = torch.tensor([0.75 * 1, 0.75 * 1 + 0.25 * 3, 0.25 * 1 + 0.75 * 3, 0.75 * 3])
    assert torch.allclose(y[0, 0], 0.75 * row.expand(2, 4))


def test_bilinear_decoder_initial_depth_matches_the_prototxt():
    """score_fr bias 0.01, x2 per scale2x_pool5..2, skips 0 (zero-initialised score_pool convs),
    x0.01 (inv_depth Scale): inverse depth 0.01 * 2^4 * 0.01 = 0.0016 (588 m). With the code's
    zero-padded deconvolutions (upsample=deconv) each level keeps 0.75 of an edge and 0.5625 of a
    corner; bilinear interpolation (the default) replicates the border: 0.0016 everywhere."""
    x = torch.rand(1, 3, 160, 608)
    centre = 0.01 * 2 ** 4 * 0.01
    net = DepthNet().eval()
    with torch.no_grad():
        out = net(x)
    assert out["inv_depth"].shape == (1, 1, 160, 608)
    assert out["inv_depth"].allclose(torch.tensor(centre))
    assert out["depth"].allclose(torch.tensor(1 / (centre + 1e-4)))  # 588.2 m
    code = DepthNet(bilinear_upsample="deconv").eval()
    code.load_state_dict(net.state_dict())
    with torch.no_grad():
        inv = code(x)["inv_depth"][0, 0]
    assert inv[31:129, 31:577].allclose(torch.tensor(centre))  # rows/cols reached by no border
    assert float(inv[0, 0]) == pytest.approx(0.01 * (2 * 0.5625) ** 4 * 0.5625 * 0.01, rel=1e-5)
    assert float(inv[0, 304]) == pytest.approx(0.01 * (2 * 0.75) ** 4 * 0.75 * 0.01, rel=1e-5)
    old = DepthNet(bilinear_gain=1.0).eval()  # featrecon's earlier decoder: 1e-4 everywhere
    old.load_state_dict(net.state_dict())
    with torch.no_grad():
        assert old(x)["inv_depth"].allclose(torch.tensor(1e-4))


def test_old_checkpoint_configs_keep_their_decoder():
    from featrecon.checkpoint import _migrate_config
    from featrecon.config import Config, to_dict

    stored = to_dict(Config())
    del stored["model"]["bilinear_upsample"], stored["model"]["depth_activation"]
    migrated = _migrate_config(stored, version=1)["model"]
    assert migrated["bilinear_upsample"] == "interpolate" and migrated["bilinear_gain"] == 1.0
    assert migrated["bilinear_activation"] == "relu" and migrated["depth_activation"] == "relu"
    # the migration is keyed on the checkpoint's format version: a version-2 config is taken as written
    assert _migrate_config(stored, version=2) == stored


def test_checkpoint_config_migrates_by_the_stored_format_version(tmp_path):
    from featrecon.checkpoint import VERSION, checkpoint_config, load_checkpoint, save_checkpoint
    from featrecon.config import Config, to_dict

    stored = to_dict(Config())
    del stored["model"]["bilinear_gain"], stored["model"]["bilinear_upsample"]
    save_checkpoint(tmp_path / "new.pt", {"kind": "depth_vo", "step": 0, "config": stored, "models": {}})
    new = load_checkpoint(tmp_path / "new.pt")
    assert new["version"] == VERSION == 2 and checkpoint_config(new).model.bilinear_gain == 2.0  # today's default
    old = {**new, "version": 1}
    assert checkpoint_config(old).model.bilinear_gain == 1.0  # the decoder of its time


# ------------------------------------------------------------------ absorbing states

def _shifted_pair(H=48, W=96, disparity=4.0, seed=0):
    """A textured fronto-parallel plane seen by a rectified pair: disparity px at depth f b / d."""
    g = torch.Generator().manual_seed(seed)
    tex = F.avg_pool2d(torch.rand(1, 3, H, W + 16, generator=g), 5, 1, 2)
    tex = (tex - tex.mean()) * 3 + 0.5
    f, b = 50.0, 0.2
    ref = tex[..., 8:8 + W].clamp(0, 1)
    live = tex[..., 8 + int(disparity):8 + int(disparity) + W].clamp(0, 1)  # x_live = x_ref - d
    K = torch.tensor([[[f, 0, (W - 1) / 2], [0, f, (H - 1) / 2], [0, 0, 1]]])
    T = torch.eye(4)[None].clone()
    T[0, 0, 3] = -b
    return ref, live, K, T, f * b / disparity


@pytest.mark.slow
@pytest.mark.parametrize("activation", ["sigmoid", "relu"])
def test_a_dead_learnable_head_recovers_only_with_the_sigmoid(activation):
    """Every head pre-activation negative: the ReLU head passes no gradient, for good; the default
    sigmoid head still has one, and a few Adam steps move depth towards the truth."""
    torch.manual_seed(0)
    ref, live, K, T, z_true = _shifted_pair()
    net = DepthNet(encoder="resnet18", decoder="learnable", activation=activation)
    net.decoder.head.bias.data.fill_(-300.0 if activation == "relu" else -6.0)  # all pre-activations < 0
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    depths, losses = [], []
    for _ in range(8):
        out = net(ref)
        warped, _ = inverse_warp(live, out["depth"], T, K, fill=torch.full((1, 3, 1, 1), 0.5))
        loss = (warped - ref).abs()[..., 8:-8].mean()
        opt.zero_grad()
        loss.backward()
        grad = sum(float(p.grad.abs().sum()) for p in net.parameters() if p.grad is not None)
        opt.step()
        depths.append(float(out["depth"].detach().median()))
        losses.append(float(loss.detach()))
    if activation == "relu":
        assert grad == 0.0 and float(out["inv_depth"].detach().max()) == 0.0  # dead: nothing will ever change
        assert losses[-1] == losses[0]
    else:
        assert grad > 0
        assert depths[0] > 2 * z_true and abs(depths[-1] - z_true) < 0.7 * abs(depths[0] - z_true), (depths, z_true)


# ------------------------------------------------------------------------ health

class _ConstantDepth(torch.nn.Module):
    def __init__(self, z):
        super().__init__()
        self.z = z
        self.w = torch.nn.Parameter(torch.ones(()))

    def forward(self, x):
        inv = self.w * torch.full_like(x[:, :1], 1 / self.z)
        return {"inv_depth": inv, "depth": 1 / inv}


def test_health_on_a_case_with_known_answers():
    """Identity VO output (zero-initialised pose layer), constant depth, stereo shift of 8 px."""
    cfg = load_config("configs/rows/temporal.yaml", ["model.encoder=resnet18"])
    _, vo = build_networks(cfg)
    H, W, f, b, z = 32, 64, 40.0, 0.5, 2.5  # disparity f b / z = 8 px
    system = DepthVOSystem(cfg, _ConstantDepth(z), vo)
    K = torch.tensor([[[f, 0, 31.5], [0, f, 15.5], [0, 0, 1]]]).repeat(2, 1, 1)
    T_s = torch.eye(4).repeat(2, 1, 1)
    T_s[:, 0, 3] = -b
    gt = torch.eye(4).repeat(2, 1, 1)
    angle = math.radians(5.0)
    gt[:, :3, :3] = torch.tensor([[math.cos(angle), 0, math.sin(angle)], [0, 1, 0],
                                  [-math.sin(angle), 0, math.cos(angle)]])
    gt[:, :3, 3] = torch.tensor([0.3, 0.0, 0.4])
    img = torch.rand(2, 3, H, W)
    batch = {"ref": img, "live_stereo": img, "live_temporal": img, "K": K, "K_stereo": K, "T_ref_to_stereo": T_s,
             "pose_gt": gt}
    total, _, out = system(batch)
    total.backward()
    h = training_health(batch, out, system.depth_net)
    assert h["health/live_grad_frac"] == 1.0 and h["health/inv_depth_spread"] == pytest.approx(0.0, abs=1e-6)
    assert h["health/in_view_temporal"] == 1.0  # identity pose: every pixel stays in view
    assert h["health/in_view_stereo"] == pytest.approx((W - 8) / W)  # the 8 leftmost columns leave
    assert h["health/vo_rot_deg"] == 0.0 and h["health/vo_trans_m"] == 0.0
    assert h["health/gt_rot_deg"] == pytest.approx(5.0, abs=1e-3) and h["health/gt_trans_m"] == pytest.approx(0.5)
    assert h["health/depth_grad_norm"] == pytest.approx(float(system.depth_net.w.grad.abs()))
    assert h["health/vo_fc1_alive"] == pytest.approx(float(out["vo_fc1_alive"]))
    assert 0.0 < h["health/vo_fc1_alive"] <= 1.0
    assert rotation_angle_deg(torch.eye(4)[None]).item() == 0.0


def test_collapse_monitor_warns_once_after_a_streak():
    mon = CollapseMonitor(streak=3)
    ok = {"health/live_grad_frac": 1.0, "health/inv_depth_spread": 0.2, "health/in_view_stereo": 0.9}
    dead = {**ok, "health/live_grad_frac": 0.0}
    gone = {**ok, "health/in_view_temporal": 0.01}
    assert mon.update(10, dead) is None and mon.update(20, ok) is None  # a transient is not a collapse
    assert [mon.update(s, dead) for s in (30, 40)] == [None, None]
    msg = mon.update(50, dead)
    assert msg is not None and "since step 30" in msg and "dead" in msg and "\n" not in msg
    assert mon.update(60, dead) is None  # once
    assert mon.verdict["step"] == 30 and mon.verdict["reason"] in msg and "dead" in mon.verdict["reason"]
    assert [mon.update(s, ok) for s in (70, 80, 90)] == [None, None, None]
    assert mon.verdict is None and len(mon.episodes) == 1  # recovered: no collapse at the end, one episode
    mon2 = CollapseMonitor(streak=1)
    assert "temporal view out of frame" in mon2.update(5, gone)
    const = {**ok, "health/inv_depth_spread": 1e-5}
    assert "constant depth" in CollapseMonitor(streak=1).update(5, const)


def test_training_logs_health_and_summary(tmp_path, tiny_synthetic_root):
    from featrecon.data.kitti.odometry import KittiOdometry

    cfg = load_config("configs/rows/temporal.yaml", [
        "data.width=128", "data.height=40", "train.batch_size=2", "data.num_workers=0", "train.log_every=2",
        "train.val_every=0", "train.panel_every=0", "train.steps=4", "model.encoder=resnet18"])
    ds = KittiOdometry(tiny_synthetic_root, ["00"], 128, 40)
    summary = Trainer(cfg, tmp_path, datasets=(ds, None), quiet=True).run()
    assert "collapsed" in summary and summary["collapsed"] is None
    recs = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    keys = {"health/live_grad_frac", "health/inv_depth_spread", "health/in_view_stereo", "health/in_view_temporal",
            "health/vo_rot_deg", "health/vo_trans_m", "health/gt_rot_deg", "health/gt_trans_m",
            "health/depth_grad_norm"}
    assert all(keys <= set(r) for r in recs), set(recs[0])
    assert all(np.isfinite(r[k]) for r in recs for k in keys)
    assert recs[0]["health/gt_trans_m"] > 0 and recs[0]["health/depth_grad_norm"] > 0
