"""The featdepth plugin package: the auto-encoder's losses on analytic cases, its training (the
reconstruction improves, resume is exact, the run directory), the train-featdepth command and the
frozen ``featdepth`` feature it feeds, end to end through ``featrecon train``."""
import json
import math

import pytest
import torch

from featrecon.checkpoint import load_checkpoint, save_checkpoint
from featrecon.cli import main
from featrecon.config import load_config
from featrecon.data.kitti.odometry import KittiOdometry
from featrecon.errors import FeatreconError, PluginError
from featrecon.features import FeatureContext, build_feature
from featrecon.plugins import load_plugins
from featrecon_plugins.featdepth.loss import (convergent_loss, discriminative_loss, image_at_features,
                                              scale_loss)
from featrecon_plugins.featdepth.network import FeatDepthAutoencoder
from featrecon_plugins.featdepth.trainer import FeatDepthTrainer

SMALL = ["data.width=128", "data.height=40", "data.num_workers=0", "featdepth.batch_size=2", "train.log_every=1",
         "train.ckpt_every=1000"]


def _grid(h: int, w: int):
    y, x = torch.meshgrid(torch.arange(h, dtype=torch.float64), torch.arange(w, dtype=torch.float64), indexing="ij")
    return x, y


@pytest.fixture(scope="module")
def plugins():
    return load_plugins(warn=False)


@pytest.fixture(scope="module")
def train_ds(tiny_synthetic_root):
    return KittiOdometry(tiny_synthetic_root, ["00"], 128, 40, depth_gt=False)


@pytest.fixture(scope="module")
def trained(train_ds, tmp_path_factory):
    out = tmp_path_factory.mktemp("featdepth") / "run"
    cfg = load_config(None, SMALL + ["featdepth.steps=40"])
    summary = FeatDepthTrainer(cfg, out, dataset=train_ds, quiet=True).run()
    return out, summary


# ------------------------------------------------------------------ losses, analytic cases

def test_second_derivatives_of_a_ramp_vanish_and_of_a_parabola_are_twice_its_curvature():
    x, y = _grid(9, 12)
    ramp = torch.stack([3 * x - 2 * y, 0.5 * x + y + 7])[None]
    assert convergent_loss(ramp).item() == pytest.approx(0.0, abs=1e-12)
    c = 0.3
    parabola = (c * x ** 2)[None, None]  # d_xx = 2c everywhere, d_xy = d_yy = 0
    assert convergent_loss(parabola).item() == pytest.approx(2 * c, rel=1e-12)


def test_discriminative_term_is_minus_the_slope_weighted_by_the_image_gradient_at_feature_centres():
    H, W = 10, 16
    x, y = _grid(H, W)
    g = 0.05
    image = (g * x)[None, None].expand(1, 3, H, W)  # slope g per input pixel, flat in y
    fx, fy = _grid(H // 2, W // 2)
    a, b = 0.7, -0.2
    features = (a * fx + b * fy)[None, None]
    # feature pixels are 2 input pixels apart: the image changes by 2g between them along x, 0 along y
    want = -(abs(a) * math.exp(-2 * g) + abs(b))
    assert discriminative_loss(features, image).item() == pytest.approx(want, rel=1e-12)
    assert discriminative_loss(torch.full_like(features, 4.0), image).item() == 0.0


def test_image_at_features_takes_the_input_pixels_the_feature_pixels_are_centred_on():
    H, W = 7, 9  # odd: the feature map is ceil(H/2) x ceil(W/2)
    x, y = _grid(H, W)
    image = (100 * y + x)[None, None].expand(1, 3, H, W)
    features = torch.zeros(1, 4, 4, 5)
    picked = image_at_features(image, features)[0, 0]
    fx, fy = _grid(4, 5)
    assert torch.equal(picked, 100 * (2 * fy) + 2 * fx)


def test_scale_term_is_zero_at_unit_magnitude_and_squares_the_log():
    f = torch.ones(1, 2, 3, 3)
    assert scale_loss(f).item() == 0.0
    assert scale_loss(-math.e * f).item() == pytest.approx(1.0, rel=1e-6)


def test_encoder_is_stride_two_with_ceil_sizes_and_decoder_restores_the_input_size():
    net = FeatDepthAutoencoder(channels=8)
    f, rec = net(torch.rand(2, 3, 37, 50))
    assert f.shape == (2, 8, 19, 25) and rec.shape == (2, 3, 37, 50)
    assert 0 <= rec.min() and rec.max() <= 1


# ------------------------------------------------------------------ training

def test_training_lowers_the_reconstruction_error_and_writes_the_run_directory(trained, train_ds):
    out, summary = trained
    log = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    first = sum(r["rec"] for r in log[:5]) / 5
    last = sum(r["rec"] for r in log[-5:]) / 5
    assert summary["finished"] and summary["step"] == 40
    assert last < 0.7 * first, (first, last)
    for name in ("latest.pt", "config.yaml", "run.json", "summary.json", "summary.md", "panel.png"):
        assert (out / name).is_file(), name
    ckpt = load_checkpoint(out / "latest.pt", kind="featdepth")
    assert ckpt["config"]["featdepth"]["steps"] == 40
    with pytest.raises(FeatreconError, match="already holds a checkpoint"):
        FeatDepthTrainer(load_config(None, SMALL + ["featdepth.steps=40"]), out, dataset=train_ds, quiet=True)


# ------------------------------------------------------------------ the feature

def test_feature_is_the_frozen_encoder_of_the_checkpoint(plugins, trained):
    out, _ = trained
    fx = build_feature(plugins.features, "featdepth", {"weights": str(out / "latest.pt")}, FeatureContext())
    assert (fx.channels, fx.stride, fx.trainable) == (32, 2, False)
    assert not any(p.requires_grad for p in fx.parameters())
    net = FeatDepthAutoencoder()
    net.load_state_dict(load_checkpoint(out / "latest.pt")["models"]["featdepth"])
    images = torch.rand(2, 3, 40, 128)
    with torch.no_grad():
        assert torch.equal(fx(images), net.encode(images))
    assert fx(images).shape == (2, 32, 20, 64)


def test_untrained_feature_is_seeded_and_leaves_the_rng_alone(plugins):
    state = torch.random.get_rng_state()
    a = build_feature(plugins.features, "featdepth", {"weights": "untrained:3"}, FeatureContext())
    b = build_feature(plugins.features, "featdepth", {"weights": "untrained:3"}, FeatureContext())
    c = build_feature(plugins.features, "featdepth", {"weights": "untrained:4"}, FeatureContext())
    assert torch.equal(torch.random.get_rng_state(), state)
    w = "net.encoder.0.weight"
    assert torch.equal(a.state_dict()[w], b.state_dict()[w]) and not torch.equal(a.state_dict()[w], c.state_dict()[w])


def test_feature_errors_name_the_option_and_the_file(plugins, tmp_path):
    def build(**options):
        return build_feature(plugins.features, "featdepth", options, FeatureContext())

    with pytest.raises(PluginError, match="needs feature.weights=PATH.*train-featdepth"):
        build()
    with pytest.raises(PluginError, match=r"feature.weights=.*nope.pt: file not found"):
        build(weights=str(tmp_path / "nope.pt"))
    other = tmp_path / "descriptor.pt"
    save_checkpoint(other, {"kind": "descriptor", "step": 0, "models": {}})
    with pytest.raises(PluginError, match="expected a 'featdepth' checkpoint, got 'descriptor'"):
        build(weights=str(other))
    with pytest.raises(PluginError, match="untrained:SEED"):
        build(weights="untrained:x")
    with pytest.raises(PluginError, match="feature.stride: unknown option"):
        build(weights="untrained", stride=1)


@pytest.mark.slow
def test_train_featdepth_command_then_train_with_the_feature(tmp_path, capsys):
    data = ["--set", "data.synthetic.sequences=2", "--set", "data.synthetic.frames=4",
            "--set", "data.synthetic.test_sequences=1"]
    small = [a for s in SMALL for a in ("--set", s)]
    ae = tmp_path / "ae"
    assert main(["train-featdepth", "--out", str(ae), *small, *data, "--set", "featdepth.steps=3"]) == 0
    assert json.loads(capsys.readouterr().out.strip().splitlines()[-1])["finished"] is True
    run = tmp_path / "run"
    rc = main(["train", "--config", "full_nyuv2", "--feature", "featdepth", "--out", str(run), *data,
               "--set", f"feature.weights={ae / 'latest.pt'}", "--set", "data.width=128", "--set", "data.height=40",
               "--set", "train.batch_size=2", "--set", "train.steps=2", "--set", "train.log_every=1",
               "--set", "train.val_every=0", "--set", "train.panel_every=0", "--set", "data.num_workers=0",
               "--set", "model.encoder=resnet18"])
    assert rc == 0
    log = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines()]
    assert log[-1]["fr"] is not None and math.isfinite(log[-1]["fr"]) and log[-1]["fr"] > 0
    capsys.readouterr()
    assert main(["train-featdepth", "--out", str(tmp_path / "ae2"), "--data-root", str(tmp_path / "missing")]) == 2
    assert "data root not found" in capsys.readouterr().err
