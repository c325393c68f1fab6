"""A third party's training task, installed through an entry point (tests/toy_task.py: a config
section and a task, no loop code), gets the run loop's resume, signals and logs: ``featrecon
train-task toy`` trains it, a process-group SIGTERM with two loader workers ends it with a
checkpoint and exit 143, and ``--resume`` continues it to the same parameters, optimiser state
and log as an uninterrupted run."""
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from fake_distribution import fake_distribution
from featrecon.checkpoint import load_checkpoint

REPO = Path(__file__).resolve().parents[1]
TOY = Path(__file__).with_name("toy_task.py").read_text()
SETS = ["data.num_workers=2", "train.log_every=1", "train.ckpt_every=100000", "train.deterministic=true",
        "train.val_every=50"]


@pytest.fixture()
def site(tmp_path):
    root = tmp_path / "site"
    fake_distribution(root, "featrecon_toy", "0.1", {"toy": "featrecon_toy"}, {"featrecon_toy": TOY})
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(root), str(REPO)])}
    env.pop("FEATRECON_DISABLE_PLUGIN_AUTOLOAD", None)
    return env


def _cmd(out: Path, steps: int, resume: bool = False) -> list[str]:
    args = [sys.executable, "-m", "featrecon", "train-task", "toy", "--out", str(out)] + (["--resume"] if resume else [])
    for s in SETS + [f"toy.steps={steps}"]:
        args += ["--set", s]
    return args


def _n_lines(p: Path) -> int:
    try:
        return p.read_text().count("\n")
    except FileNotFoundError:
        return 0


def _records(run: Path) -> list[dict]:
    return [{k: v for k, v in json.loads(x).items() if not k.endswith("_per_s")}
            for x in (run / "metrics.jsonl").read_text().splitlines()]


@pytest.mark.slow
def test_a_registered_task_is_listed(site):
    text = subprocess.run([sys.executable, "-m", "featrecon", "plugins"], env=site, cwd=REPO, capture_output=True,
                          text=True).stdout
    assert any(line.split()[:2] == ["toy", "featrecon_toy"] for line in text.splitlines()), text


@pytest.mark.slow
def test_a_third_party_task_is_trained_killed_by_its_process_group_and_resumed_exactly(tmp_path, site):
    killed, log = tmp_path / "killed", tmp_path / "log.txt"
    with open(log, "wb") as f:  # its own process group (start_new_session), as timeout / Slurm / docker stop see it
        p = subprocess.Popen(_cmd(killed, 10 ** 6), stdout=f, stderr=subprocess.STDOUT, cwd=REPO, env=site,
                             start_new_session=True)
    while _n_lines(killed / "metrics.jsonl") < 3 and p.poll() is None:
        time.sleep(0.002)
    os.killpg(p.pid, signal.SIGTERM)  # the trainer and its two loader workers
    rc = p.wait()
    text = log.read_text()
    assert rc == 128 + signal.SIGTERM, text[-3000:]
    assert "Traceback" not in text and "DataLoader worker" not in text, text[-3000:]
    k = load_checkpoint(killed / "latest.pt", kind="toy")["step"]
    assert k >= 3 and _records(killed)[-1]["step"] == k and not (killed / "summary.json").exists()

    n = k + 5
    resumed = subprocess.run(_cmd(killed, n, resume=True), cwd=REPO, env=site, capture_output=True, text=True)
    assert resumed.returncode == 0, resumed.stderr[-3000:]
    straight, fresh = tmp_path / "straight", subprocess.run(_cmd(tmp_path / "straight", n), cwd=REPO, env=site,
                                                            capture_output=True, text=True)
    assert fresh.returncode == 0, fresh.stderr[-3000:]
    assert json.loads(resumed.stdout.splitlines()[-1]) == {"task": "toy", "step": n, "finished": True,
                                                          "checkpoint": str(killed / "latest.pt")}
    a, b = load_checkpoint(straight / "latest.pt"), load_checkpoint(killed / "latest.pt")
    assert a["step"] == b["step"] == n and a["sampler"] == b["sampler"]
    for part in ("models", "optimizer"):
        ta, tb = _flat(a[part]), _flat(b[part])
        assert ta.keys() == tb.keys() and ta
        assert all(torch.equal(ta[key], tb[key]) for key in ta), part
    assert _records(killed) == _records(straight) and [r["step"] for r in _records(killed)] == list(range(1, n + 1))
    summary = json.loads((killed / "summary.json").read_text())
    assert summary["finished"] and summary["metrics"]["val"]["step"] == n  # the task's validation, logged by the loop
    assert [json.loads(x)["step"] for x in (killed / "val.jsonl").read_text().splitlines()][-1] == n
    # a resume must train what the run was: the task's own section may not change (but for its steps)
    changed = subprocess.run(_cmd(killed, n + 2, resume=True) + ["--set", "toy.lr=0.5"], cwd=REPO, env=site,
                             capture_output=True, text=True)
    assert changed.returncode == 2 and "toy.lr differs from the stored run" in changed.stderr


def _flat(tree, prefix=""):
    if torch.is_tensor(tree):
        return {prefix: tree}
    items = tree.items() if isinstance(tree, dict) else enumerate(tree) if isinstance(tree, (list, tuple)) else ()
    out = {}
    for key, value in items:
        out.update(_flat(value, f"{prefix}/{key}"))
    return out
