"""Every training command resumes exactly: N steps in one go and N/2 + a resumed N/2 end with
bit-identical models, optimiser state and sampler position, and each step logged once. One test for
the depth-VO trainer, the descriptor and FeatDepth, through the command line a user runs."""
import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from featrecon.checkpoint import load_checkpoint
from featrecon.cli import main

REPO = Path(__file__).resolve().parents[1]

# command: (its steps key, --set items of a tiny deterministic run, synth args of its data or None,
#           a setting a resume must not change and the error that names it)
TASKS = {
    "train": ("train.steps", ["model.encoder=resnet18", "train.batch_size=2", "data.width=64", "data.height=32",
                              "data.synthetic.sequences=2", "data.synthetic.frames=4", "data.synthetic.test_sequences=1",
                              "train.val_every=0", "train.panel_every=0", "train.schedule=step", "train.lr_step=2",
                              "train.lr_gamma=0.5"], None, ("loss.temporal=false", "loss.temporal differs from the stored run")),
    "train-descriptor": ("descriptor.steps", ["descriptor.width=96", "descriptor.height=32", "descriptor.batch_size=2",
                                              "descriptor.pixels=64", "descriptor.hypotheses=16", "train.val_every=0"],
                         ["--format", "posed_rgbd", "--sequences", "1", "--frames", "6", "--width", "96",
                          "--height", "32"], ("descriptor.lr=0.5", "descriptor.lr differs")),
    "train-featdepth": ("featdepth.steps", ["data.width=64", "data.height=32", "featdepth.batch_size=2",
                                            "data.synthetic.sequences=2", "data.synthetic.frames=4",
                                            "data.synthetic.test_sequences=1"], None,
                        ("featdepth.lr=0.01", "featdepth.lr differs")),
}


def _tensors(tree, prefix=""):
    """Every tensor of a nested dict/list as {path: tensor}."""
    if torch.is_tensor(tree):
        return {prefix: tree}
    out = {}
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, (list, tuple)) else ()
    for k, v in items:
        out.update(_tensors(v, f"{prefix}/{k}"))
    return out


@pytest.mark.slow
@pytest.mark.parametrize("command", list(TASKS))
def test_resume_continues_exactly(tmp_path, command, capsys):
    steps_key, sets, synth, (changed, refusal) = TASKS[command]
    base = []
    if synth is not None:
        data = tmp_path / "data"
        subprocess.run([sys.executable, "-m", "featrecon", "synth", "--out", str(data), *synth], cwd=REPO, check=True,
                       capture_output=True)
        base += ["--data-root", str(data)]
    for s in sets + ["data.num_workers=0", "train.log_every=1", "train.ckpt_every=1000", "train.deterministic=true"]:
        base += ["--set", s]
    n = 4
    full, part = tmp_path / "full", tmp_path / "part"
    assert main([command, "--out", str(full), *base, "--set", f"{steps_key}={n}"]) == 0
    assert main([command, "--out", str(part), *base, "--set", f"{steps_key}={n // 2}"]) == 0
    assert main([command, "--out", str(part), *base, "--set", f"{steps_key}={n}"]) == 2  # needs --resume
    assert main([command, "--out", str(part), "--resume", *base, "--set", f"{steps_key}={n}"]) == 0
    capsys.readouterr()
    a, b = load_checkpoint(full / "latest.pt"), load_checkpoint(part / "latest.pt")
    assert a["step"] == b["step"] == n and a["sampler"] == b["sampler"]
    ta, tb = _tensors({"models": a["models"], "optimizer": a["optimizer"]}), \
        _tensors({"models": b["models"], "optimizer": b["optimizer"]})
    assert ta.keys() == tb.keys() and len(ta) > 10
    for k in ta:
        assert torch.equal(ta[k], tb[k]), k
    def records(run):  # every logged value but the throughput, which depends on the machine's load
        return [{k: v for k, v in json.loads(x).items() if not k.endswith("_per_s")}
                for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in records(part)] == list(range(1, n + 1))
    assert records(part) == records(full)
    # a resume must train what the run was: a changed setting is refused, naming it
    assert main([command, "--out", str(part), "--resume", *base, "--set", f"{steps_key}={n + 2}",
                 "--set", changed]) == 2
    assert refusal in capsys.readouterr().err
