"""Tests for featrecon.models: encoders, depth net decoders, VO net, descriptor net."""
from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
import torch
import torchvision

from featrecon.checkpoint import save_checkpoint
from featrecon.config import Config, to_dict
from featrecon.errors import CheckpointError
from featrecon.models import DepthNet, ResNet50Half, VONet, build_encoder
from featrecon.models.loading import build_networks, load_trained
from featrecon.models.encoders import convert_torchvision_resnet50
from featrecon_plugins.weerasekera.network import WeerasekeraDescriptor


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def _randomise_bn(model: torch.nn.Module) -> None:
    """Give every BatchNorm non-trivial affine params and running stats."""
    g = torch.Generator().manual_seed(1)
    for m in model.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            n = m.num_features
            m.weight.data = 0.5 + torch.rand(n, generator=g)
            m.bias.data = 0.1 * torch.randn(n, generator=g)
            m.running_mean = 0.1 * torch.randn(n, generator=g)
            m.running_var = 0.5 + torch.rand(n, generator=g)


def _expected_half_params() -> int:
    """ResNet50-1by2 parameter count from the architecture, computed by hand."""
    total = 64 * 3 * 49 + 64 + 2 * 64  # conv1 (with bias) + bn1
    inplanes = 64
    for w, blocks in ((32, 3), (64, 4), (128, 6), (256, 3)):
        for b in range(blocks):
            total += inplanes * w + 2 * w + 9 * w * w + 2 * w + w * 4 * w + 2 * 4 * w
            if b == 0:
                total += inplanes * 4 * w + 2 * 4 * w  # projection shortcut + its BN
            inplanes = 4 * w
    return total


def test_resnet50_half_parameter_count():
    enc = ResNet50Half()
    n = sum(p.numel() for p in enc.parameters())
    print(f"ResNet50Half parameters: {n}")
    assert n == _expected_half_params()
    assert n < 7_000_000
    assert enc.conv1.bias is not None and enc.conv1.kernel_size == (7, 7) and enc.conv1.stride == (2, 2)


def test_resnet50_half_output_stride_at_kitti_size():
    enc = ResNet50Half().eval()
    with torch.no_grad():
        blobs = enc(torch.rand(1, 3, 160, 608))
    assert [b.shape[1] for b in blobs] == enc.channels == [64, 128, 256, 512, 1024]
    assert [tuple(b.shape[-2:]) for b in blobs] == [(80, 304), (40, 152), (20, 76), (10, 38), (5, 19)]


@pytest.mark.parametrize("name", ["resnet18", "resnet50"])
def test_torchvision_encoders_interface(name):
    enc = build_encoder(name).eval()
    with torch.no_grad():
        blobs = enc(torch.rand(1, 3, 64, 96))
    assert [b.shape[1] for b in blobs] == enc.channels
    assert [tuple(b.shape[-2:]) for b in blobs] == [(64 // s, 96 // s) for s in (2, 4, 8, 16, 32)]


def test_stride_in_1x1_option_moves_the_stride():
    enc = ResNet50Half(stride_in_1x1=True)
    assert enc.layer2[0].conv1.stride == (2, 2) and enc.layer2[0].conv2.stride == (1, 1)
    with torch.no_grad():
        blobs = enc.eval()(torch.rand(1, 3, 64, 64))
    assert tuple(blobs[4].shape[-2:]) == (2, 2)


@pytest.mark.parametrize("decoder", ["bilinear", "learnable"])
@pytest.mark.parametrize("hw", [(80, 256), (75, 250)])
def test_depth_net_shapes(decoder, hw):
    net = DepthNet(decoder=decoder)
    out = net(torch.rand(1, 3, *hw))
    assert out["inv_depth"].shape == (1, 1, *hw) and out["depth"].shape == (1, 1, *hw)
    assert torch.allclose(out["depth"], 1.0 / (out["inv_depth"] + 1e-4))
    assert torch.isfinite(out["depth"]).all() and (out["inv_depth"] > 0).all()
    if decoder == "learnable":
        assert net.has_features and out["features"].shape == (1, 32, *hw)
    else:
        assert not net.has_features and "features" not in out


def test_gainless_bilinear_decoder_initial_output_is_analytic():
    # featrecon's earlier decoder: top score 0.01 (bias), zero skips, no x2 gains -> inv = relu(0.01 *
    # 0.01) = 1e-4, depth = 1/(2e-4). The released decoder's: tests/test_training_dynamics.py
    out = DepthNet(decoder="bilinear", bilinear_gain=1.0)(torch.rand(1, 3, 64, 96))
    assert torch.allclose(out["inv_depth"], torch.full_like(out["inv_depth"], 1e-4))
    assert torch.allclose(out["depth"], torch.full_like(out["depth"], 5000.0))


def _depth_loss(out):
    return (out["depth"].log() - math.log(10.0)).abs().mean()


def test_gradient_flow_learnable_decoder():
    net = DepthNet(decoder="learnable")
    _depth_loss(net(torch.rand(2, 3, 64, 96))).backward()
    g_enc = net.encoder.conv1.weight.grad
    assert g_enc is not None and torch.isfinite(g_enc).all() and g_enc.abs().sum() > 0
    for p in (net.decoder.head.weight, net.decoder.blocks[0].upconv.weight):
        assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0


def test_gradient_flow_bilinear_decoder():
    net = DepthNet(decoder="bilinear")
    x = torch.rand(2, 3, 64, 96)
    _depth_loss(net(x)).backward()
    # decoder learns from step 1 (ReLU is not dead at init)
    for p in [net.decoder.top.bias, net.decoder.top.weight] + [c.weight for c in net.decoder.skip_convs]:
        assert torch.isfinite(p.grad).all() and p.grad.abs().sum() > 0
    # zero-init 1x1 convs block the encoder gradient on the first step only
    opt = torch.optim.SGD(net.parameters(), lr=1e-3)
    opt.step()
    opt.zero_grad()
    _depth_loss(net(x)).backward()
    g = net.encoder.conv1.weight.grad
    assert torch.isfinite(g).all() and g.abs().sum() > 0


def test_checkpoint_encoder_gives_same_gradients():
    torch.manual_seed(3)
    a = DepthNet(decoder="learnable", encoder="resnet18")
    b = DepthNet(decoder="learnable", encoder="resnet18", checkpoint_encoder=True)
    b.load_state_dict(a.state_dict())
    x = torch.rand(2, 3, 64, 64)
    for net in (a, b):
        _depth_loss(net(x)).backward()
    assert torch.allclose(a.encoder.conv1.weight.grad, b.encoder.conv1.weight.grad, rtol=1e-4, atol=1e-7)


def test_vonet_initial_pose_is_identity():
    net = VONet()
    for hw in ((80, 256), (75, 250)):
        out = net(torch.rand(2, 3, *hw), torch.rand(2, 3, *hw))
        assert out["pose_vec"].shape == (2, 6) and torch.equal(out["pose_vec"], torch.zeros(2, 6))
        assert torch.equal(out["T"], torch.eye(4).expand(2, 4, 4))


def test_vonet_conv_map_matches_pool_grid_at_kitti_size():
    net = VONet()
    with torch.no_grad():
        fmap = net.convs(torch.rand(1, 6, 160, 608))
    assert tuple(fmap.shape[1:]) == (256, *net.pool_size) == (256, 3, 10)
    assert net.fc1.in_features == 256 * 3 * 10


def test_vonet_fc1_alive_counts_units_active_on_any_pair():
    """The training-mode share of live fc1 units against a hook on fc1's pre-activations."""
    net = VONet().train()
    pre = []
    net.fc1.register_forward_hook(lambda m, i, o: pre.append(o.detach()))
    live, ref = torch.rand(3, 3, 64, 128), torch.rand(3, 3, 64, 128)
    share = net(live, ref)["fc1_alive"]
    expected = (pre[-1] > 0).any(0).float().mean()
    assert 0.0 < float(expected) < 1.0 and torch.equal(share, expected)
    with torch.no_grad():
        net.fc1.bias[:256] = -1e6  # half the units below 0 on every input
        net.fc1.bias[256:] = 1e6  # the other half active on every input
    assert float(net(live, ref)["fc1_alive"]) == 0.5
    assert "fc1_alive" not in net.eval()(live, ref)  # inference outputs pose_vec and T only


def _perturbed_vonets(**kwargs):
    nets = {c: VONet(pose_convention=c, **kwargs) for c in ("se3", "caffe", "rt")}
    torch.nn.init.normal_(nets["se3"].fc3.weight, std=0.05)
    torch.nn.init.normal_(nets["se3"].fc3.bias, std=0.05)
    for c in ("caffe", "rt"):
        nets[c].load_state_dict(nets["se3"].state_dict())
    return nets


def test_pose_conventions_share_rotation():
    nets = _perturbed_vonets()
    live, ref = torch.rand(2, 3, 64, 128), torch.rand(2, 3, 64, 128)
    outs = {c: n(live, ref) for c, n in nets.items()}
    vec = outs["se3"]["pose_vec"].detach()
    assert vec.abs().sum() > 0
    for c in ("caffe", "rt"):
        assert torch.allclose(outs[c]["pose_vec"], vec)
        assert torch.allclose(outs[c]["T"][:, :3, :3], outs["se3"]["T"][:, :3, :3], atol=1e-6)
    for i in range(2):  # OpenCV's Rodrigues as an independent oracle
        R_cv, _ = cv2.Rodrigues(vec[i, :3].double().numpy())
        assert np.allclose(outs["se3"]["T"][i, :3, :3].detach().numpy(), R_cv, atol=1e-5)
    R = outs["rt"]["T"][:, :3, :3]
    assert torch.allclose(outs["rt"]["T"][:, :3, 3], vec[:, 3:], atol=1e-6)
    assert torch.allclose(outs["caffe"]["T"][:, :3, 3:], R @ vec[:, 3:, None], atol=1e-6)


def test_vonet_output_scale():
    a = _perturbed_vonets()["se3"]
    b = VONet(output_scale=(0.01, 0.1))
    b.load_state_dict(a.state_dict())
    live, ref = torch.rand(1, 3, 64, 128), torch.rand(1, 3, 64, 128)
    va, vb = a(live, ref)["pose_vec"], b(live, ref)["pose_vec"]
    assert torch.allclose(vb, va * torch.tensor([0.01] * 3 + [0.1] * 3))
    with pytest.raises(ValueError):
        VONet(output_scale=(1.0, 2.0, 3.0))


def test_vo_translation_scale_from_config_and_checkpoint(tmp_path):
    """model.vo_translation_scale multiplies v only, on top of vo_output_scale, and a checkpoint
    rebuilds the same scaling from its stored config."""
    plain = _perturbed_vonets()["se3"]
    cfg = Config()
    cfg.model.encoder = "resnet18"
    cfg.model.vo_output_scale, cfg.model.vo_translation_scale = 0.5, 10.0
    depth_net, scaled = build_networks(cfg)
    scaled.load_state_dict(plain.state_dict())
    live, ref = torch.rand(2, 3, 64, 128), torch.rand(2, 3, 64, 128)
    with torch.no_grad():
        raw, vec = plain(live, ref)["pose_vec"], scaled(live, ref)["pose_vec"]
    assert raw[:, 3:].abs().min() > 0  # the perturbed net gives a translation to scale
    assert torch.allclose(vec[:, :3], 0.5 * raw[:, :3], atol=1e-7)
    assert torch.allclose(vec[:, 3:], 5.0 * raw[:, 3:], atol=1e-6)
    path = tmp_path / "vo.pt"
    save_checkpoint(path, {"kind": "depth_vo", "step": 0, "config": to_dict(cfg),
                           "models": {"depth_net": depth_net.state_dict(), "vo_net": scaled.state_dict()}})
    with torch.no_grad():
        again = load_trained(path).vo_net(live, ref)["pose_vec"]
    assert torch.allclose(again, vec, atol=1e-6)


@pytest.mark.parametrize("name", ["resnet50_1by2", "resnet18"])
def test_encoder_weights_round_trip(tmp_path, name):
    src = build_encoder(name)
    _randomise_bn(src)
    path = tmp_path / f"{name}.pt"
    torch.save(src.state_dict(), path)
    loaded = build_encoder(name, weights_path=str(path)).eval()
    fresh = build_encoder(name).eval()
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        ya, yb, yc = src.eval()(x), loaded(x), fresh(x)
    assert all(torch.equal(a, b) for a, b in zip(ya, yb))
    assert not torch.allclose(ya[4], yc[4])


def test_depth_net_encoder_weights_option(tmp_path):
    src = build_encoder("resnet18")
    path = tmp_path / "enc.pt"
    torch.save({"state_dict": {"module." + k: v for k, v in src.state_dict().items()}}, path)
    net = DepthNet(encoder="resnet18", encoder_weights=str(path))
    for k, v in src.state_dict().items():
        assert torch.equal(net.encoder.state_dict()[k], v)


def test_mismatching_weights_raise_checkpoint_error(tmp_path):
    path = tmp_path / "r18.pt"
    torch.save(build_encoder("resnet18").state_dict(), path)
    with pytest.raises(CheckpointError) as e:
        build_encoder("resnet50_1by2", weights_path=str(path))
    msg = str(e.value)
    assert str(path) in msg and "\n" not in msg
    assert "shape mismatch" in msg or "missing keys" in msg
    assert "layer" in msg  # names concrete keys
    missing = tmp_path / "nope.pt"
    with pytest.raises(CheckpointError, match="nope.pt"):
        build_encoder("resnet50_1by2", weights_path=str(missing))
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="junk.pt"):
        build_encoder("resnet18", weights_path=str(junk))


@pytest.mark.slow
def test_convert_torchvision_resnet50_reproduces_features(tmp_path):
    tv = torchvision.models.resnet50(weights=None)
    _randomise_bn(tv)
    tv.eval()
    ours = build_encoder("resnet50")
    ours.load_state_dict(convert_torchvision_resnet50(tv.state_dict()), strict=True)
    ours.eval()
    x = torch.rand(1, 3, 64, 96)
    with torch.no_grad():
        blobs = ours(x)
        pooled_tv = torch.flatten(tv.avgpool(tv.layer4(tv.layer3(tv.layer2(tv.layer1(tv.maxpool(
            tv.relu(tv.bn1(tv.conv1(x))))))))), 1)
        stem_tv = tv.relu(tv.bn1(tv.conv1(x)))
        logits_tv = tv(x)
    assert torch.equal(blobs[0], stem_tv)
    assert torch.allclose(blobs[4].mean((2, 3)), pooled_tv, atol=1e-6)
    assert torch.allclose(tv.fc(blobs[4].mean((2, 3))), logits_tv, atol=1e-5)  # torchvision's own forward
    # a full torchvision checkpoint (fc and DDP prefix included) loads through build_encoder
    path = tmp_path / "tv_r50.pt"
    torch.save({"module." + k: v for k, v in tv.state_dict().items()}, path)
    via_file = build_encoder("resnet50", weights_path=str(path)).eval()
    with torch.no_grad():
        assert torch.equal(via_file(x)[4], blobs[4])


@pytest.mark.parametrize("hw", [(80, 256), (75, 250)])
def test_descriptor_shapes(hw):
    net = WeerasekeraDescriptor()
    levels = net.forward_levels(torch.rand(1, 3, *hw))
    assert len(levels) == 5
    for l, f in enumerate(levels):
        assert f.shape == (1, 32, math.ceil(hw[0] / 2**l), math.ceil(hw[1] / 2**l))
    out = net(torch.rand(2, 3, *hw))
    assert out.shape == (2, 32, *hw) and torch.isfinite(out).all()
    assert net.channels == 32 and net.stride == 1


def test_descriptor_structure_and_levels_option():
    net = WeerasekeraDescriptor(levels=3)
    assert len(net.blocks) == 3
    assert net.blocks[0][0].in_channels == 3
    for blk in net.blocks[1:]:
        assert blk[0].in_channels == 35 and blk[0].stride == (2, 2)
        assert sum(isinstance(m, torch.nn.Conv2d) for m in blk) == 3
        assert sum(isinstance(m, torch.nn.ReLU) for m in blk) == 2
    x = torch.rand(1, 3, 33, 47)
    levels = net.forward_levels(x)
    assert [tuple(f.shape[-2:]) for f in levels] == [(33, 47), (17, 24), (9, 12)]
    assert torch.equal(net(x), levels[0])
    # recompute the bottom-up levels by hand and check the top-down sums
    import torch.nn.functional as F
    img = net.normalize(x)
    raw0 = net.blocks[0](img)
    img1 = F.interpolate(img, size=(33, 47), mode="area")
    raw1 = net.blocks[1](torch.cat([img1, raw0], 1))
    img2 = F.interpolate(img, size=(17, 24), mode="area")
    raw2 = net.blocks[2](torch.cat([img2, raw1], 1))
    up = lambda t, ref: F.interpolate(t, size=ref.shape[-2:], mode="bilinear", align_corners=False)
    assert torch.allclose(levels[2], raw2)
    assert torch.allclose(levels[1], raw1 + up(raw2, raw1), atol=1e-6)
    assert torch.allclose(levels[0], raw0 + up(levels[1], raw0), atol=1e-6)
