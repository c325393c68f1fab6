"""Loss terms as plugins: a third-party term found through a real entry point, trained with."""
import json
import os
import subprocess
import sys

import pytest

from fake_distribution import fake_distribution

W, H = 128, 40

TERM = """
    import torch
    from featrecon import hookimpl
    from featrecon.objective import LossTerm

    class MeanInvDepth(LossTerm):
        def __init__(self, scale):
            super().__init__()
            self.scale = scale

        def forward(self, step):
            value = self.scale * step.outputs["inv_depth"].mean()
            return {"mean_inv": value, "mean_inv_views": torch.tensor(float(len(step.views)))}

    def build(options, context):
        unknown = set(options) - {"scale"}
        if unknown:
            raise ValueError(f"unknown option {sorted(unknown)[0]}")
        return MeanInvDepth(float(options.get("scale", 1.0)))

    @hookimpl
    def featrecon_register_loss_terms(registry):
        registry.add("mean_inv", build, description="mean inverse depth (a test term)")
"""


@pytest.fixture(scope="module")
def env_and_data(tmp_path_factory):
    from featrecon.data.synthetic import render_dataset

    root = tmp_path_factory.mktemp("termplugin")
    fake_distribution(root / "site", "featrecon_meaninv", "0.1", {"meaninv": "featrecon_meaninv"},
                      {"featrecon_meaninv": TERM})
    data = render_dataset(root / "kitti", sequences=1, frames=4, width=W, height=H)
    env = dict(os.environ, PYTHONPATH=str(root / "site") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("FEATRECON_DISABLE_PLUGIN_AUTOLOAD", None)
    return env, data, root


def _train(env, data, out, *sets):
    args = ["train", "--out", str(out), "--data-root", str(data), "--set", "data.dataset=kitti_odometry",
            "--set", "data.train_sequences=[00]"]
    for s in [f"data.width={W}", f"data.height={H}", "model.encoder=resnet18", "train.steps=2",
              "train.batch_size=1", "data.num_workers=0", "train.val_every=0", "train.panel_every=0",
              "train.log_every=1", "loss.temporal=false", *sets]:
        args += ["--set", s]
    return subprocess.run([sys.executable, "-m", "featrecon", *args], env=env, capture_output=True, text=True)


@pytest.mark.slow
def test_third_party_term_is_listed_and_weighted_into_the_objective(env_and_data):
    env, data, root = env_and_data
    r = subprocess.run([sys.executable, "-m", "featrecon", "plugins"], env=env, capture_output=True, text=True)
    row = [ln for ln in r.stdout.splitlines() if ln.startswith("mean_inv ")]
    assert row and "featrecon_meaninv" in row[0] and "a test term" in row[0], r.stdout

    r = _train(env, data, root / "run", "loss.terms.mean_inv=2", "loss.options.mean_inv.scale=3")
    assert r.returncode == 0, r.stderr
    recs = [json.loads(ln) for ln in (root / "run" / "metrics.jsonl").read_text().splitlines() if '"loss"' in ln]
    assert [x["step"] for x in recs] == [1, 2]
    for x in recs:
        assert x["mean_inv_views"] == 1.0  # stereo only: one synthesised view reached the term
        assert x["mean_inv"] > 0
        # L = 1 * L_ir + 10 * L_ds + 2 * (3 * mean inverse depth); no feature -> no L_fr
        assert "fr" not in x
        assert x["loss"] == pytest.approx(x["ir"] + 10 * x["ds"] + 2 * x["mean_inv"], rel=1e-5)
    cfg = (root / "run" / "config.yaml").read_text()
    assert "mean_inv: 2.0" in cfg and "scale: 3" in cfg


@pytest.mark.slow
def test_unknown_term_or_option_is_a_one_line_error(env_and_data):
    env, data, root = env_and_data
    r = _train(env, data, root / "bad1", "loss.terms.mean_inverse=1")
    assert r.returncode == 2
    assert r.stderr.strip().splitlines()[-1].startswith(
        "error: loss.terms.mean_inverse: unknown loss term 'mean_inverse' (did you mean 'mean_inv'?)")
    assert not (root / "bad1" / "latest.pt").exists()
    r = _train(env, data, root / "bad2", "loss.options.ds.power=2")
    assert r.returncode == 2
    assert "error: loss.options.ds.power: term 'ds' takes no options" in r.stderr
