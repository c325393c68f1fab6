"""Plugin discovery through real entry points (test-local distribution metadata)."""
import os
import subprocess
import sys

import pytest
import torch

from featrecon import hookimpl
from featrecon.errors import PluginError
from featrecon.features import FeatureContext, FeatureExtractor, build_feature
from featrecon.plugins import load_plugins

from fake_distribution import fake_distribution as _fake_distribution


GOOD = """
    import torch
    from featrecon import hookimpl
    from featrecon.features import FeatureExtractor

    class Grad(FeatureExtractor):
        channels, stride, trainable = 2, 1, False
        def forward(self, x):
            g = x.mean(1, keepdim=True)
            return torch.cat([g.diff(dim=-1, prepend=g[..., :1]), g.diff(dim=-2, prepend=g[..., :1, :])], 1)

    @hookimpl
    def featrecon_register_features(registry):
        registry.add("fake_grad", lambda options, context: Grad())
"""


@pytest.fixture
def plugin_env(tmp_path):
    _fake_distribution(tmp_path, "featrecon_fake", "0.3", {"fake": "fake_plugin", "broken": "broken_plugin"},
                       {"fake_plugin": GOOD, "broken_plugin": "raise ImportError('deliberately broken')\n"})
    env = dict(os.environ, PYTHONPATH=str(tmp_path) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("FEATRECON_DISABLE_PLUGIN_AUTOLOAD", None)
    return env


def _run(args, env):
    return subprocess.run([sys.executable, "-m", "featrecon", *args], env=env, capture_output=True, text=True)


@pytest.mark.slow
def test_third_party_plugin_discovered_and_broken_one_reported(plugin_env):
    r = _run(["plugins"], plugin_env)
    lines = r.stdout.splitlines()
    fake = [ln for ln in lines if ln.startswith("fake_grad")]
    assert fake and fake[0].split()[1:5] == ["2", "1", "no", "featrecon_fake"]
    rgb = [ln for ln in lines if ln.startswith("rgb ")]
    assert rgb and rgb[0].split()[1:5] == ["3", "1", "no", "featrecon"]
    assert any("broken" in ln and "deliberately broken" in ln for ln in lines)
    assert r.returncode == 1  # a failed plugin is an error worth a non-zero status


@pytest.mark.slow
def test_disabling_autoload_drops_only_third_parties(plugin_env):
    """Built-ins come through the same entry-point door, but the switch skips only other distributions."""
    r = _run(["plugins"], dict(plugin_env, FEATRECON_DISABLE_PLUGIN_AUTOLOAD="1"))
    assert r.returncode == 0, r.stdout + r.stderr  # the broken third party is not loaded either
    names = {ln.split()[0] for ln in r.stdout.splitlines() if ln.strip()}
    assert "fake_grad" not in names and "broken" not in r.stdout
    assert {"rgb", "weerasekera", "depth_decoder", "ir", "fr", "ds", "train-descriptor"} <= names, r.stdout
    assert "synthetic (featrecon)" in r.stdout and "kitti_odometry (featrecon)" in r.stdout


class _Direct:
    @hookimpl
    def featrecon_register_features(self, registry):
        registry.add("direct", lambda options, context: torch.nn.Identity())

    @hookimpl
    def featrecon_register_datasets(self, registry):
        raise RuntimeError("dataset hook exploded")


def test_registry_contract_checks():
    plugins = load_plugins(extra=[("direct", _Direct())], autoload=True, warn=False)
    assert "rgb" in plugins.features and "direct" in plugins.features
    assert any("dataset hook exploded" in f.error for f in plugins.failures)
    fx = build_feature(plugins.features, "rgb", {}, FeatureContext())
    x = torch.rand(1, 3, 4, 4)
    assert isinstance(fx, FeatureExtractor) and torch.equal(fx(x), x)
    with pytest.raises(PluginError, match="expected a featrecon.features.FeatureExtractor"):
        build_feature(plugins.features, "direct", {}, FeatureContext())
    with pytest.raises(PluginError, match=r"unknown feature 'rbg' \(did you mean 'rgb'\?\); known: "):
        plugins.features.get("rbg")
    with pytest.raises(PluginError, match="registered twice"):
        plugins.features.add("rgb", lambda o, c: None)


def test_one_train_command_builds_one_plugin_manager(tmp_path, monkeypatch):
    """The command line, the config, the trainer, the datasets and the objective share the process's
    plugin context instead of each building a plugin manager of its own."""
    from featrecon.cli import main
    from featrecon.plugins import manager

    monkeypatch.setattr(manager, "_context", None)
    before = manager._builds
    sets = ["data.width=64", "data.height=32", "model.encoder=resnet18", "train.batch_size=1", "data.num_workers=0",
            "train.val_every=0", "train.panel_every=0", "train.steps=1", "loss.temporal=false",
            "data.synthetic.sequences=2", "data.synthetic.frames=3", "data.synthetic.test_sequences=1"]
    assert main(["train", "--out", str(tmp_path / "run"), *[a for s in sets for a in ("--set", s)]]) == 0
    assert manager._builds - before == 1
