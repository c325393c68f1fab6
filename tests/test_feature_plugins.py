"""Built-in feature plugins (rgb, imagenet_conv1, weerasekera*, depth_decoder) and the
third-party example featrecon-census, from the extractor contract to short training runs."""
import importlib.util
import json
import math
import os
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
import torch
import torchvision

from featrecon.checkpoint import load_checkpoint, save_checkpoint
from featrecon.config import Config, load_config, to_dict
from featrecon.data.kitti.odometry import KittiOdometry
from featrecon.errors import ConfigError, PluginError
from featrecon.features import FeatureContext, FeatureExtractor, build_feature
from featrecon.models import DepthNet, ResNet50Half, VONet
from featrecon.plugins import load_plugins
from featrecon.training.system import DepthVOSystem
from featrecon.training.trainer import Trainer, resolve_feature_requirements
from featrecon_plugins.weerasekera.network import WeerasekeraDescriptor

ROOT = Path(__file__).resolve().parents[1]
CENSUS_DIR = ROOT / "examples" / "featrecon-census"
W, H = 128, 40
MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
TINY = ["data.width=128", "data.height=40", "model.encoder=resnet18", "train.batch_size=1", "data.num_workers=0",
        "train.steps=2", "train.log_every=1", "train.val_every=0", "train.panel_every=0", "train.schedule=none"]


@pytest.fixture(scope="module")
def plugins():
    return load_plugins(autoload=True, warn=False)


def _build(plugins, name, depth_net=None, **options):
    opts = {"weights": "", **options}
    return build_feature(plugins.features, name, opts, FeatureContext(depth_net=depth_net))


def _random_bn(bn: torch.nn.BatchNorm2d, g: torch.Generator) -> None:
    with torch.no_grad():
        bn.weight.copy_(torch.rand(bn.num_features, generator=g) + 0.5)
        bn.bias.copy_(torch.randn(bn.num_features, generator=g) * 0.1)
        bn.running_mean.copy_(torch.randn(bn.num_features, generator=g) * 0.1)
        bn.running_var.copy_(torch.rand(bn.num_features, generator=g) + 0.5)


@pytest.fixture(scope="module")
def weights(tmp_path_factory):
    """Weight files: ResNet50-1by2 encoder, torchvision conv1/bn1 subset, descriptor state dict."""
    d = tmp_path_factory.mktemp("weights")
    g = torch.Generator().manual_seed(1)
    enc = ResNet50Half()
    _random_bn(enc.bn1, g)
    torch.nn.init.normal_(enc.conv1.bias, std=0.1, generator=g)
    torch.save(enc.state_dict(), d / "r50half.pt")
    tv = torchvision.models.resnet50(weights=None)
    _random_bn(tv.bn1, g)
    torch.save({k: v for k, v in tv.state_dict().items() if k.startswith(("conv1.", "bn1.", "fc."))}, d / "tv.pt")
    torch.manual_seed(2)
    desc = WeerasekeraDescriptor()
    torch.save(desc.state_dict(), d / "desc.pt")
    (d / "garbage.pt").write_bytes(b"not a torch file")
    return {"dir": d, "enc": enc.eval(), "tv": tv.eval(), "desc": desc.eval()}


@pytest.fixture(scope="module")
def synth_kitti(tmp_path_factory):
    """One rendered synthetic sequence '00' (4 frames at 128x40), KITTI odometry layout."""
    from featrecon.data.synthetic import render_dataset

    return render_dataset(tmp_path_factory.mktemp("synth") / "kitti", sequences=1, frames=4, width=W, height=H)


def _train(cfg, out, plugins, ds):
    trainer = Trainer(cfg, out, plugins=plugins, quiet=True, datasets=(ds, None))
    summary = trainer.run()
    recs = [json.loads(ln) for ln in (Path(out) / "metrics.jsonl").read_text().splitlines()]
    assert summary["finished"] and summary["step"] == 2
    assert [r["step"] for r in recs] == [1, 2]
    assert all(math.isfinite(r["loss"]) and math.isfinite(r["fr"]) and r["fr"] > 0 for r in recs)
    return trainer, load_checkpoint(Path(out) / "latest.pt", kind="depth_vo")


# ------------------------------------------------------------------ contract


@pytest.mark.parametrize("name,options,channels,stride", [
    ("rgb", {}, 3, 1), ("imagenet_conv1", {"weights": "r50half.pt"}, 64, 2),
    ("imagenet_conv1", {"weights": "r50half.pt", "upsample": True}, 64, 1),
    ("weerasekera", {"weights": "desc.pt"}, 32, 1), ("weerasekera_nyuv2", {"weights": "desc.pt"}, 32, 1),
    ("weerasekera_kitti", {"weights": "desc.pt"}, 32, 1), ("depth_decoder", {}, 32, 1)])
def test_builtin_contract(plugins, weights, name, options, channels, stride):
    entry = plugins.features.get(name)
    assert entry.source == "featrecon"
    opts = {k: (str(weights["dir"] / v) if k == "weights" else v) for k, v in options.items()}
    net = DepthNet(encoder="resnet18", decoder="learnable") if name == "depth_decoder" else None
    fx = _build(plugins, name, depth_net=net, **opts)
    assert isinstance(fx, FeatureExtractor) and (fx.channels, fx.stride) == (channels, stride)
    if "upsample" not in options:  # registry metadata describes the default build
        assert (entry.metadata["channels"], entry.metadata["stride"], entry.metadata["trainable"]) == \
            (fx.channels, fx.stride, fx.trainable)
    x = torch.rand(2, 3, H, W)
    with torch.no_grad():
        assert fx(x).shape == (2, channels, H // stride, W // stride)
    if not fx.trainable:
        assert not any(p.requires_grad for p in fx.parameters())


# ------------------------------------------------------------ imagenet_conv1


def test_imagenet_conv1_matches_encoder_stem(plugins, weights):
    x = torch.rand(2, 3, H, W)
    enc, tv = weights["enc"], weights["tv"]
    fx = _build(plugins, "imagenet_conv1", weights=str(weights["dir"] / "r50half.pt"))
    with torch.no_grad():
        want = torch.relu(enc.bn1(enc.conv1((x - MEAN) / STD)))
        assert torch.allclose(fx(x), want, atol=1e-5)
        # torchvision key names, conv1 without bias, only conv1/bn1 (+ fc) in the file
        fx_tv = _build(plugins, "imagenet_conv1", weights=str(weights["dir"] / "tv.pt"), arch="resnet50")
        assert torch.allclose(fx_tv(x), torch.relu(tv.bn1(tv.conv1((x - MEAN) / STD))), atol=1e-5)
        # upsampled: input pixel x reads feature coordinate x/2 (conv1 output j is centred on 2j)
        f = fx(x)
        up = _build(plugins, "imagenet_conv1", weights=str(weights["dir"] / "r50half.pt"), upsample="true")(x)
    assert torch.allclose(up[..., ::2, ::2], f, atol=1e-6)
    assert torch.allclose(up[..., 0, 1], (f[..., 0, 0] + f[..., 0, 1]) / 2, atol=1e-6)
    assert torch.allclose(up[..., 1, 0], (f[..., 0, 0] + f[..., 1, 0]) / 2, atol=1e-6)
    assert torch.allclose(up[..., :, -1], up[..., :, -2]) and torch.allclose(up[..., -1, :], up[..., -2, :])


def test_imagenet_conv1_prefixed_network_state_dict(plugins, weights, tmp_path):
    net = DepthNet(encoder="resnet50_1by2")
    _random_bn(net.encoder.bn1, torch.Generator().manual_seed(3))
    torch.save({f"module.{k}": v for k, v in net.state_dict().items()}, tmp_path / "net.pt")
    fx = _build(plugins, "imagenet_conv1", weights=str(tmp_path / "net.pt"))
    for k in ("conv1.weight", "conv1.bias", "bn1.running_var"):
        assert torch.equal(fx.state_dict()[k], net.encoder.state_dict()[k])


def test_imagenet_conv1_errors(plugins, weights):
    d = weights["dir"]
    cases = [({}, r"needs feature\.weights=PATH"),
             ({"weights": str(d / "nope.pt")}, rf"feature\.weights={d / 'nope.pt'}: file not found"),
             ({"weights": str(d / "garbage.pt")}, rf"feature\.weights={d / 'garbage.pt'}: not a readable"),
             ({"weights": str(d / "desc.pt")}, rf"feature\.weights={d / 'desc.pt'}: .*missing keys conv1\.weight"),
             ({"weights": str(d / "tv.pt")}, r"missing keys conv1\.bias .*feature\.arch=resnet50"),
             ({"weights": str(d / "r50half.pt"), "arch": "resnet50"}, r"unexpected keys conv1\.bias"),
             ({"weights": str(d / "r50half.pt"), "arch": "vgg"}, r"feature\.arch: must be one of"),
             ({"weights": str(d / "r50half.pt"), "archh": 1}, r"feature\.archh: unknown option")]
    for opts, pattern in cases:
        with pytest.raises(PluginError, match=pattern) as info:
            _build(plugins, "imagenet_conv1", **opts)
        assert "\n" not in str(info.value)


# --------------------------------------------------------------- weerasekera


def test_weerasekera_loads_state_dict_and_checkpoint(plugins, weights, tmp_path):
    x = torch.rand(1, 3, H, W)
    with torch.no_grad():
        want = weights["desc"](x)
        for name in ("weerasekera", "weerasekera_nyuv2", "weerasekera_kitti"):
            assert torch.allclose(_build(plugins, name, weights=str(weights["dir"] / "desc.pt"))(x), want)
        # a featrecon descriptor checkpoint (format of featrecon.checkpoint), other size
        small = WeerasekeraDescriptor(channels=8, levels=3).eval()
        save_checkpoint(tmp_path / "d.pt", {"kind": "descriptor", "step": 5, "config": to_dict(Config()),
                                            "models": {"descriptor": small.state_dict()}})
        fx = _build(plugins, "weerasekera", weights=str(tmp_path / "d.pt"))
        assert (fx.channels, fx.levels) == (8, 3) and torch.allclose(fx(x), small(x))
    descriptions = {n: plugins.features.get(n).metadata["description"] for n in
                    ("weerasekera", "weerasekera_nyuv2", "weerasekera_kitti")}
    assert len(set(descriptions.values())) == 3 and "NYUv2" in descriptions["weerasekera_nyuv2"]


def test_weerasekera_errors(plugins, weights, tmp_path):
    save_checkpoint(tmp_path / "dv.pt", {"kind": "depth_vo", "step": 0, "config": to_dict(Config()), "models": {}})
    d = weights["dir"]
    cases = [({}, r"'weerasekera_kitti' needs feature\.weights=PATH"),
             ({"weights": str(d / "nope.pt")}, rf"feature\.weights={d / 'nope.pt'}: file not found"),
             ({"weights": str(d / "r50half.pt")}, r"missing key blocks\.0\.0\.weight"),
             ({"weights": str(tmp_path / "dv.pt")}, r"feature\.weights=.*dv\.pt: expected a 'descriptor' checkpoint")]
    for opts, pattern in cases:
        with pytest.raises(PluginError, match=pattern):
            _build(plugins, "weerasekera_kitti", **opts)


def test_cli_train_without_weights_names_the_option(tmp_path, capsys):
    from featrecon.cli import main

    rc = main(["train", "--feature", "weerasekera", "--out", str(tmp_path / "run"), "--set", "model.encoder=resnet18"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and "feature.weights" in err and "Traceback" not in err


# ------------------------------------------------------------- depth_decoder


def test_depth_decoder_requirements(plugins):
    cfg = resolve_feature_requirements(load_config(updates={"feature": {"name": "depth_decoder"}}), plugins)
    assert cfg.model.decoder == "learnable"
    explicit = load_config(overrides=["model.decoder=bilinear"], updates={"feature": {"name": "depth_decoder"}})
    with pytest.raises(ConfigError, match="model.decoder=learnable"):
        resolve_feature_requirements(explicit, plugins)
    with pytest.raises(PluginError, match="needs model.decoder=learnable"):
        _build(plugins, "depth_decoder", depth_net=DepthNet(encoder="resnet18", decoder="bilinear"))
    with pytest.raises(PluginError, match="context.depth_net is None"):
        _build(plugins, "depth_decoder")


@pytest.mark.slow
@pytest.mark.parametrize("detach", [False, True])
def test_depth_decoder_gradients(plugins, synth_kitti, detach):
    net = DepthNet(encoder="resnet18", decoder="learnable")
    fx = _build(plugins, "depth_decoder", depth_net=net)
    assert list(fx.parameters()) == [] and fx.state_dict() == {}
    fx(torch.rand(1, 3, H, W)).abs().mean().backward()  # the extractor itself is differentiable
    assert net.encoder.conv1.weight.grad.abs().sum() > 0
    net.zero_grad(set_to_none=True)

    cfg = load_config(overrides=[*TINY, "loss.weights=[0, 1, 0]", f"feature.detach={str(detach).lower()}"],
                      updates={"feature": {"name": "depth_decoder"}})
    system = DepthVOSystem(cfg, net, VONet(), fx)
    assert not any(k.startswith("feature.") for k in system.state_dict())
    captured = []
    fx.register_forward_hook(lambda m, i, o: captured.append(o))
    batch = torch.utils.data.default_collate([KittiOdometry(synth_kitti, ["00"], W, H)[0]])
    total, terms, _ = system(batch)
    if detach:  # computed without a graph: the feature loss reaches the depth through the warp only
        assert not captured[0].requires_grad
        head = next(p for n, p in net.named_parameters() if n.endswith("head.weight"))
        (g_depth,) = torch.autograd.grad(terms["fr"], head)
        assert g_depth.abs().sum() > 0
    else:
        (g,) = torch.autograd.grad(total, captured[0])
        assert g.abs().sum() > 0


def test_depth_decoder_features_are_unit_vectors_unless_asked(plugins):
    net = DepthNet(encoder="resnet18", decoder="learnable").eval()
    x = torch.rand(1, 3, H, W)
    raw = net(x)["features"]
    unit = _build(plugins, "depth_decoder", depth_net=net)(x)
    torch.testing.assert_close(unit.norm(dim=1), torch.ones_like(unit[:, 0]), rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(unit * raw.norm(dim=1, keepdim=True), raw, rtol=1e-4, atol=1e-6)
    off = _build(plugins, "depth_decoder", depth_net=net, normalize="false")(x)
    torch.testing.assert_close(off, raw)
    with pytest.raises(PluginError, match="feature.normalize"):
        _build(plugins, "depth_decoder", depth_net=net, normalize="maybe")


def test_depth_decoder_reuses_reference_features(plugins, synth_kitti):
    """The reference's features come from the depth forward: same loss as running the extractor
    on all three views (BatchNorm frozen), one depth-net pass fewer over the reference."""
    torch.manual_seed(0)
    net = DepthNet(encoder="resnet18", decoder="learnable")
    fx = _build(plugins, "depth_decoder", depth_net=net)
    cfg = load_config(overrides=[*TINY, "loss.weights=[0, 1, 0]"], updates={"feature": {"name": "depth_decoder"}})
    batch = torch.utils.data.default_collate([KittiOdometry(synth_kitti, ["00"], W, H)[0]])

    class Recompute(type(fx)):
        def from_depth_output(self, outputs):
            return None

    seen = []
    net.register_forward_hook(lambda m, i, o: seen.append(i[0].shape[0]))
    results = {}
    for name, extractor in [("reuse", fx), ("recompute", Recompute(net))]:
        system = DepthVOSystem(cfg, net, VONet(), extractor).eval()
        seen.clear()
        _, terms, _ = system(batch)
        results[name] = (terms["fr"], list(seen))
    assert results["reuse"][1] == [1, 2] and results["recompute"][1] == [1, 3]
    torch.testing.assert_close(results["reuse"][0], results["recompute"][0], rtol=1e-5, atol=1e-6)
    assert results["reuse"][0] > 0


def test_fr_cache_serves_a_frozen_feature_and_refuses_a_trainable_one(plugins, weights, synth_kitti):
    """loss.options.fr.cache_mb: the same feature term, the second step on the same frames
    without running the extractor; refused for the depth decoder's features, which train."""
    torch.manual_seed(0)
    fx = _build(plugins, "imagenet_conv1", weights=str(weights["dir"] / "r50half.pt"))
    batch = torch.utils.data.default_collate([KittiOdometry(synth_kitti, ["00"], W, H)[0]])
    seen = []
    fx.register_forward_hook(lambda m, i, o: seen.append(i[0].shape[0]))
    terms = {}
    for mb in (0, 16):
        cfg = load_config(overrides=[*TINY, "loss.weights=[0, 1, 0]", f"loss.options.fr.cache_mb={mb}"],
                          updates={"feature": {"name": "imagenet_conv1"}})
        torch.manual_seed(0)
        system = DepthVOSystem(cfg, DepthNet(encoder="resnet18"), VONet(), fx).eval()
        seen.clear()
        terms[mb] = [system(batch)[1]["fr"] for _ in range(2)]
        assert seen == ([3, 3] if mb == 0 else [3])
    torch.testing.assert_close(terms[16], terms[0])
    net = DepthNet(encoder="resnet18", decoder="learnable")
    cfg = load_config(overrides=[*TINY, "loss.options.fr.cache_mb=16"], updates={"feature": {"name": "depth_decoder"}})
    with pytest.raises(ConfigError, match="loss.options.fr.cache_mb: needs a frozen feature"):
        DepthVOSystem(cfg, net, VONet(), _build(plugins, "depth_decoder", depth_net=net))
    cfg = load_config(overrides=[*TINY, "loss.options.fr.cache_mb=-1"], updates={"feature": {"name": "imagenet_conv1"}})
    with pytest.raises(ConfigError, match="loss.options.fr.cache_mb"):
        DepthVOSystem(cfg, DepthNet(encoder="resnet18"), VONet(), fx)


# ---------------------------------------------------------------- end to end


@pytest.mark.slow
@pytest.mark.parametrize("name", ["rgb", "imagenet_conv1", "weerasekera", "depth_decoder"])
def test_builtin_feature_trains(plugins, weights, synth_kitti, tmp_path, name):
    files = {"imagenet_conv1": "r50half.pt", "weerasekera": "desc.pt"}
    wfile = str(weights["dir"] / files[name]) if name in files else ""
    cfg = load_config(overrides=TINY, updates={"feature": {"name": name, "weights": wfile}})
    ds = KittiOdometry(synth_kitti, ["00"], W, H, depth_gt=False)
    trainer, ckpt = _train(cfg, tmp_path / "run", plugins, ds)
    if name == "depth_decoder":
        assert ckpt["config"]["model"]["decoder"] == "learnable" and "feature" not in ckpt["models"]
    if name in files:  # frozen: weights and BN statistics untouched by training
        fx = trainer.system.feature
        ref = torch.load(wfile, weights_only=True)
        for k, v in fx.state_dict().items():
            if not k.endswith("num_batches_tracked"):
                assert torch.equal(v, ref[k]), k


@pytest.mark.slow
def test_weerasekera_from_train_descriptor_run(plugins, synth_kitti, tmp_path):
    """A checkpoint of a short ``featrecon train-descriptor`` run drives the feature loss."""
    from featrecon.cli import main
    from featrecon.data.synthetic import render_dataset

    pairs = render_dataset(tmp_path / "pairs", sequences=1, frames=3, width=64, height=32, format="posed_rgbd")
    tiny = ["descriptor.steps=2", "descriptor.width=64", "descriptor.height=32", "descriptor.batch_size=1",
            "descriptor.pixels=64", "descriptor.hypotheses=8", "train.val_every=0", "data.num_workers=0"]
    rc = main(["train-descriptor", "--data-root", str(pairs), "--out", str(tmp_path / "desc"),
               *[a for kv in tiny for a in ("--set", kv)]])
    assert rc == 0
    wfile = tmp_path / "desc" / "latest.pt"
    stored = load_checkpoint(wfile, kind="descriptor")["models"]["descriptor"]
    cfg = load_config(overrides=TINY, updates={"feature": {"name": "weerasekera_kitti", "weights": str(wfile)}})
    trainer, _ = _train(cfg, tmp_path / "run", plugins, KittiOdometry(synth_kitti, ["00"], W, H, depth_gt=False))
    assert all(torch.equal(v, stored[k]) for k, v in trainer.system.feature.state_dict().items())


# -------------------------------------------------------- third-party example


def _load_census_module():
    spec = importlib.util.spec_from_file_location("featrecon_census", CENSUS_DIR / "featrecon_census.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_census_values():
    plugins = load_plugins(extra=[("census", _load_census_module())], autoload=False, warn=False)
    img = torch.zeros(1, 3, 5, 5)
    img[..., :, 3:] = 0.1  # a vertical step edge
    fx = build_feature(plugins.features, "census", {"weights": ""}, FeatureContext())
    f = fx(img)
    assert f.shape == (1, 8, 5, 5)
    # pixel (2, 2), neighbour order row-major without the centre: (1,3) is index 2, (2,3) index 4
    assert torch.isclose(f[0, 4, 2, 2], torch.sigmoid(torch.tensor(2.0)))
    assert torch.isclose(f[0, 2, 2, 2], torch.sigmoid(torch.tensor(2.0)))
    assert torch.isclose(f[0, 3, 2, 2], torch.tensor(0.5))
    assert torch.allclose(fx(img + 0.3), f, atol=1e-6)  # invariant to brightness offsets
    f5 = build_feature(plugins.features, "census", {"weights": "", "window": 5},
                       FeatureContext())(img)
    assert f5.shape == (1, 24, 5, 5)


@pytest.mark.slow
def test_census_third_party_distribution(tmp_path):
    project = tomllib.loads((CENSUS_DIR / "pyproject.toml").read_text())["project"]
    site = tmp_path / "site"
    info = site / "featrecon_census-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(f"Metadata-Version: 2.1\nName: {project['name']}\nVersion: {project['version']}\n")
    eps = project["entry-points"]["featrecon"]
    (info / "entry_points.txt").write_text("[featrecon]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items()))
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(site), str(CENSUS_DIR), os.environ.get("PYTHONPATH", "")]))
    env.pop("FEATRECON_DISABLE_PLUGIN_AUTOLOAD", None)

    def run(*args):
        return subprocess.run([sys.executable, "-m", "featrecon", *args], env=env, capture_output=True, text=True,
                              cwd=tmp_path)

    r = run("plugins")
    assert r.returncode == 0, r.stdout + r.stderr
    rows = {ln.split()[0]: ln.split()[1:5] for ln in r.stdout.splitlines() if ln.strip() and "  " in ln}
    assert rows["census"] == ["8", "1", "no", "featrecon-census"]
    assert rows["imagenet_conv1"] == ["64", "2", "no", "featrecon"]
    assert rows["depth_decoder"] == ["32", "1", "yes", "featrecon"]

    out = tmp_path / "run"
    synth = ["data.dataset=synthetic", f"data.cache_dir={tmp_path / 'cache'}", "data.synthetic.sequences=2",
             "data.synthetic.frames=3", "data.synthetic.test_sequences=1"]  # the default dataset, rendered tiny
    r = run("train", "--feature", "census", "--out", str(out), "--set", "feature.window=5",
            *[a for kv in TINY + synth for a in ("--set", kv)])
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout.strip().splitlines()[-1])["finished"] is True
    recs = [json.loads(ln) for ln in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(recs) == 2 and all(math.isfinite(x["loss"]) and x["fr"] > 0 for x in recs)
    cfg = load_checkpoint(out / "latest.pt", kind="depth_vo")["config"]
    assert cfg["feature"]["name"] == "census" and cfg["feature"]["options"] == {"window": 5}
    assert cfg["data"]["dataset"] == "synthetic" and list((tmp_path / "cache").glob("synth_*/sequences/01"))


def test_depth_decoder_centring_removes_what_every_image_shares(plugins):
    """A feature map that is the same for every image (a function of pixel position only)
    centres to zero; what differs between images is kept, exactly. The mean is that of the
    batches before: the first batch is uncentred."""
    net = DepthNet(encoder="resnet18", decoder="learnable").train()
    fx = _build(plugins, "depth_decoder", depth_net=net, normalize="false", center_momentum="1.0")
    torch.manual_seed(0)
    position = torch.randn(1, 32, H, W)
    appearance = torch.randn(4, 32, H, W)
    appearance = appearance - appearance.mean(0, keepdim=True)
    first = position.expand(2, -1, -1, -1)
    torch.testing.assert_close(fx._descriptor(first), first)  # nothing learnt yet
    torch.testing.assert_close(fx._descriptor(position + appearance), appearance, rtol=1e-5, atol=1e-5)
    torch.testing.assert_close(fx._descriptor(position.expand(3, -1, -1, -1)), torch.zeros(3, 32, H, W))
    # the running mean moves by the momentum: a batch shifted by 2 moves it by 2 * m
    fx2 = _build(plugins, "depth_decoder", depth_net=net, normalize="false", center_momentum="0.25")
    fx2._descriptor(position.expand(2, -1, -1, -1))
    fx2._descriptor(position.expand(2, -1, -1, -1) + 2.0)
    torch.testing.assert_close(fx2.position_mean, position + 0.5)
    assert fx2.state_dict() == {}  # not saved with the run
    # in eval mode the mean is used, not updated
    net.eval()
    torch.testing.assert_close(fx2._descriptor(position + 1.0), torch.full_like(position, 0.5))
    torch.testing.assert_close(fx2.position_mean, position + 0.5)
    plain = _build(plugins, "depth_decoder", depth_net=net, normalize="false", center="none")
    torch.testing.assert_close(plain._descriptor(position), position)
    with pytest.raises(PluginError, match="feature.center: must be one of position, none"):
        _build(plugins, "depth_decoder", depth_net=net, center="middle")
    with pytest.raises(PluginError, match="feature.center_momentum"):
        _build(plugins, "depth_decoder", depth_net=net, center_momentum="0")


def test_feature_options_are_typed_and_an_unknown_one_is_refused(plugins):
    """A feature declares its options as a dataclass (``options=`` metadata): build_feature types the
    text a --set gave and refuses an option the feature does not have, naming it (rgb has none)."""
    from featrecon.features import build_feature

    with pytest.raises(PluginError, match=r"feature\.gamma: unknown option for feature 'rgb' \(options: none\)"):
        build_feature(plugins.features, "rgb", {"gamma": 2}, FeatureContext())
    seen = {}
    entry = plugins.features.get("imagenet_conv1")
    real = entry.factory
    try:
        entry.factory = lambda options, context: seen.update(options)  # a spy: what the factory receives
        with pytest.raises(PluginError):  # the spy returns no extractor; the options it saw are what matters
            build_feature(plugins.features, "imagenet_conv1", {"upsample": "yes", "weights": "w.pt"}, FeatureContext())
    finally:
        entry.factory = real
    assert seen == {"arch": "resnet50_1by2", "upsample": True, "weights": "w.pt"}
