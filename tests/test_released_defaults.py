"""Training details taken from the released Caffe code as defaults, each with the other reading as an
option: the feature term's per-view weight and out-of-view fill, the VO input scale, the step
schedule's period, and the learnable depth head that recovers from saturation."""
import numpy as np
import pytest
import torch

from featrecon.config import load_config
from featrecon.errors import ConfigError
from featrecon.geometry import inverse_warp
from featrecon.models.depth_net import LearnableDecoder
from featrecon.models.vo_net import VONet
from featrecon.objective import StepData, TermContext, View
from featrecon.plugins import load_plugins
from featrecon.training.schedule import lr_factor, lr_period
from featrecon_plugins.rgb.feature import RGBFeature

B, H, W = 2, 6, 8
K = torch.tensor([[8.0, 0, 3.5], [0, 8.0, 2.5], [0, 0, 1]])[None].repeat(B, 1, 1)


def _step(ref, lives, T):
    views = [View(f"v{i}", live, T, K, K, live, None, live, None) for i, live in enumerate(lives)]
    depth = torch.full((B, 1, H, W), 5.0)
    return StepData(batch={}, ref=ref, outputs={"depth": depth, "inv_depth": 1 / depth}, views=views,
                    warp=lambda src, d, T_, Kr, Ks, fill=None: inverse_warp(src, d, T_, Kr, Ks, fill=fill),
                    out_of_view="mean")


def _fr(options, step):
    term = load_plugins(warn=False).loss_terms.get("fr").factory(
        options, TermContext(config=load_config(), feature=RGBFeature()))
    return term(step)


def test_feature_term_averages_its_views_as_the_code_and_sums_them_as_an_option():
    torch.manual_seed(0)
    ref, a, b = torch.rand(B, 3, H, W), torch.rand(B, 3, H, W), torch.rand(B, 3, H, W)
    step = _step(ref, [a, b], torch.eye(4)[None].repeat(B, 1, 1))  # identity: the warp is the live view
    mean, total = _fr({}, step), _fr({"views": "sum"}, step)
    per_view = [(ref - x).abs().sum() / B for x in (a, b)]  # the "sum" reduction: per image, batch mean
    for got in (mean, total):
        torch.testing.assert_close(got["fr_v0"], per_view[0], rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(got["fr_v1"], per_view[1], rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(mean["fr"], (per_view[0] + per_view[1]) / 2, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(total["fr"], per_view[0] + per_view[1], rtol=1e-5, atol=1e-5)
    with pytest.raises(ConfigError, match="loss.options.fr.views: must be one of mean, sum"):
        _fr({"views": "max"}, step)


def test_out_of_view_features_are_zero_as_the_code_and_the_live_mean_as_an_option():
    """A translation that takes every reference pixel out of the live view: under
    out_of_view=mean each feature tap is the fill."""
    torch.manual_seed(1)
    ref, live = torch.rand(B, 3, H, W), torch.rand(B, 3, H, W)
    T = torch.eye(4)[None].repeat(B, 1, 1)
    T[:, 0, 3] = 100.0  # 100 m sideways at 5 m depth: far outside the 8-pixel-wide view
    zeros, mean = _fr({}, _step(ref, [live], T)), _fr({"fill": "mean"}, _step(ref, [live], T))
    torch.testing.assert_close(zeros["fr"], ref.abs().sum() / B, rtol=1e-5, atol=1e-5)
    want = (ref - live.mean((2, 3), keepdim=True)).abs().sum() / B
    torch.testing.assert_close(mean["fr"], want, rtol=1e-5, atol=1e-5)


def test_vo_input_options():
    torch.manual_seed(2)
    x = torch.rand(1, 6, 4, 5)
    caffe = VONet(input_norm="caffe").normalize(x).numpy()
    rgb = x.numpy().reshape(2, 3, 4, 5)
    bgr = rgb[:, ::-1] * 255.0 - np.array([104.0, 117.0, 123.0]).reshape(1, 3, 1, 1)
    np.testing.assert_allclose(caffe.reshape(2, 3, 4, 5), bgr, rtol=1e-5, atol=1e-3)
    imagenet = VONet(input_norm="imagenet").normalize(x).numpy().reshape(2, 3, 4, 5)
    want = (rgb - np.array([0.485, 0.456, 0.406]).reshape(1, 3, 1, 1)) / np.array([0.229, 0.224, 0.225]).reshape(
        1, 3, 1, 1)
    np.testing.assert_allclose(imagenet, want, rtol=1e-5, atol=1e-5)
    assert load_config().model.vo_input == "imagenet"  # the measured choice (docs/training.md)
    with pytest.raises(ConfigError, match="model.vo_input"):
        load_config(overrides=["model.vo_input=bgr"])


def test_step_schedule_period_scales_with_the_run_and_warms_up():
    t = load_config(overrides=["train.schedule=step", "train.steps=600", "train.lr_step_fraction=0.4"]).train
    assert lr_period(t) == 240
    f = lr_factor(t)
    assert [f(s) for s in (0, 239, 240, 479, 480, 599)] == pytest.approx([1, 1, 0.1, 0.1, 0.01, 0.01])
    t = load_config(overrides=["train.schedule=step", "train.steps=600"]).train
    assert lr_period(t) == 80000  # the released solver's stepsize when no fraction is given
    w = lr_factor(load_config(overrides=["train.schedule=none", "train.warmup_steps=4"]).train)
    assert [w(s) for s in range(6)] == pytest.approx([0.25, 0.5, 0.75, 1, 1, 1])
    with pytest.raises(ConfigError, match="train.warmup_steps"):
        load_config(overrides=["train.schedule=plateau", "train.warmup_steps=5"])


def test_sigmoid_st_has_the_sigmoid_forward_and_an_inward_gradient_floor():
    dec = LearnableDecoder([8, 8, 8, 8, 8], feature_channels=4, widths=(8, 8, 8, 8))
    assert dec.activation == "sigmoid_st" and load_config().model.depth_activation == "sigmoid_st"
    plain = LearnableDecoder([8, 8, 8, 8, 8], feature_channels=4, widths=(8, 8, 8, 8), activation="sigmoid")
    x = torch.tensor([-50.0, -2.0, 0.0, 3.0, 50.0], requires_grad=True)
    y = dec.head_to_inv_depth(x)
    torch.testing.assert_close(y, plain.head_to_inv_depth(x.detach()))
    span = dec.max_inv - dec.min_inv
    (gx,) = torch.autograd.grad(y.sum(), x, retain_graph=True)  # d(sum)/dy = +1: descent lowers y, i.e. lowers x
    s = torch.sigmoid(x.detach())
    exact = span * s * (1 - s)
    # x = 50 is pushed inward (down): floored; x = -50 outward (further down): exact, ~0
    assert float(gx[4]) == pytest.approx(span * LearnableDecoder.SIGMOID_FLOOR)
    assert float(gx[0]) == pytest.approx(float(exact[0]), abs=1e-12) and float(gx[0]) < 1e-18
    torch.testing.assert_close(gx[1:4], exact[1:4])  # unsaturated: the exact gradient
    (gx,) = torch.autograd.grad((-y).sum(), x)
    assert float(gx[0]) == pytest.approx(-span * LearnableDecoder.SIGMOID_FLOOR)


def _decoder_recovery(activation: str, steps: int) -> float:
    """Depth (median, m) of a learnable decoder whose head bias starts at -50 (depth at the far
    bound, 100 m) after ``steps`` Adam steps (lr 1e-3) of L1 toward a 10 m target."""
    torch.manual_seed(0)
    channels = [16, 16, 32, 64, 128]
    dec = LearnableDecoder(channels, feature_channels=32, widths=(64, 32, 32, 32), activation=activation)
    torch.nn.init.constant_(dec.head.bias, -50.0)
    size = (32, 64)
    blobs = [torch.randn(2, c, size[0] // 2 ** (i + 1), size[1] // 2 ** (i + 1)) for i, c in enumerate(channels)]
    opt = torch.optim.Adam(dec.parameters(), lr=1e-3)
    for _ in range(steps):
        inv = dec(blobs, size)["inv_depth"]
        opt.zero_grad()
        (inv - 0.1).abs().mean().backward()
        opt.step()
    return float((1 / dec(blobs, size)["inv_depth"].detach()).median())


@pytest.mark.slow
def test_a_head_started_saturated_recovers_with_sigmoid_st_and_not_with_the_plain_sigmoid():
    assert _decoder_recovery("sigmoid", 150) == pytest.approx(100.0, rel=1e-4)  # 0 % of the way
    assert _decoder_recovery("sigmoid_st", 150) < 20.0  # most of the way from 100 m to 10 m


def _first_step_motion(input_norm: str) -> tuple[float, float]:
    """Rotation (degrees) and translation (m) of the VO output after one Adam step (lr 1e-3, the
    released code's multipliers) whose gradient pushes every pose component the same way (the
    largest first step there is), on a rendered-looking pair at 160x48."""
    from featrecon.geometry import pose_vec_to_mat
    from featrecon.models.lr_mult import param_groups
    from featrecon.training.health import rotation_angle_deg

    torch.manual_seed(3)
    vo = VONet(input_norm=input_norm)
    live = torch.rand(2, 3, 48, 160).clamp(0.05, 0.95)
    ref = (live + 0.05 * torch.randn_like(live)).clamp(0, 1)
    opt = torch.optim.Adam(param_groups(vo, 1e-3, 0.0), lr=1e-3)
    opt.zero_grad()
    (-vo(live, ref)["pose_vec"].sum()).backward()
    opt.step()
    with torch.no_grad():
        T = pose_vec_to_mat(vo(live, ref)["pose_vec"])
    return float(rotation_angle_deg(T).max()), float(T[:, :3, 3].norm(dim=1).max())


def test_the_vo_nets_first_step_cannot_leave_the_frame():
    """The default input keeps the first step far inside the frame (at f ~ 93 px a 1 degree turn
    moves the image by ~1.6 px); the code's 0..255 input moves the pose ~57x as far."""
    rot, trans = _first_step_motion("imagenet")
    assert rot < 1.0 and trans < 0.05
    rot_caffe, trans_caffe = _first_step_motion("caffe")
    assert rot_caffe > 10 * rot and trans_caffe > 10 * trans
