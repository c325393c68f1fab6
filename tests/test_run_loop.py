"""The one run loop (featrecon.training.run.Run) with a task that is not depth-VO: one non-finite
policy for every task -- a skipped step changes neither the parameters, nor Adam's state, nor the
BatchNorm statistics, on the sync-free (fused Adam) and the checked path alike -- the schedule
of ``train:`` for free, and the same seeding of torch, numpy and random."""
import json
import random

import numpy as np
import pytest
import torch
from torch import nn

from featrecon.checkpoint import load_checkpoint, seed_all
from featrecon.config import load_config
from featrecon.training.run import NumericalFault, Run
from toy_task import build_task

BASE = ["data.num_workers=0", "train.log_every=1", "train.val_every=0", "train.panel_every=0",
        "train.ckpt_every=1000", "train.batch_size=2", "train.lr=0.01", "train.schedule=none"]


def _task(cfg, nan_at=(), n=6, held_out=0):
    """The toy task on ``n`` training images (``nan_at``: NaN ones) and ``held_out`` validation images."""
    task = build_task(cfg, own_section=False)
    images = type(task).Images(n, 8, nan_at)
    val = type(task).Images(held_out, 8) if held_out else None
    task.datasets = lambda: (images, val)
    return task


@pytest.mark.parametrize("fused", [True, False], ids=["sync-free", "checked"])
def test_a_skipped_step_keeps_parameters_adam_state_and_batchnorm_statistics(tmp_path, fused):
    cfg = load_config(None, BASE + ["train.steps=3", f"train.fused_adam={str(fused).lower()}", "train.seed=1"])
    run = Run(_task(cfg, nan_at=range(6)), tmp_path / "run", quiet=True)
    assert run.sync_free == fused
    seen = []  # the state each step starts from
    step = run._train_step

    def recording_step(batch, buffers):
        seen.append({"params": [p.detach().clone() for p in run.system.parameters()],
                     "buffers": [b.detach().clone() for b in run.system.buffers()],
                     "adam": [int(s["step"]) for s in run.optimizer.state.values()]})
        if len(seen) == 2:  # the second batch is the bad one
            batch = {**batch, "image": batch["image"] * float("nan")}
        else:
            batch = {**batch, "image": torch.nan_to_num(batch["image"])}
        return step(batch, buffers)

    run._train_step = recording_step
    summary = run.run()
    assert summary["finished"] and summary["bad_steps"] == 1
    after_good, after_bad = seen[1], seen[2]
    assert all(torch.equal(a, b) for a, b in zip(after_good["params"], after_bad["params"]))
    assert all(torch.equal(a, b) and torch.isfinite(b.float()).all()
               for a, b in zip(after_good["buffers"], after_bad["buffers"]))  # the bad batch left no trace
    n = len(after_good["adam"])
    assert after_good["adam"] == after_bad["adam"] == [1] * n
    ck = load_checkpoint(tmp_path / "run" / "latest.pt", kind="toy")
    assert {float(s["step"]) for s in ck["optimizer"]["state"].values()} == {2.0}  # steps 1 and 3 applied
    log = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["loss"] is None for r in log] == [False, True, False] and [r["bad_steps"] for r in log] == [0, 1, 1]


def test_persistent_non_finite_steps_stop_the_task_naming_the_last_checkpoint(tmp_path):
    cfg = load_config(None, BASE + ["train.steps=20", "train.max_bad_steps=3", "train.ckpt_every=2"])
    run = Run(_task(cfg), tmp_path / "run", quiet=True)
    step = run._train_step

    def from_step_3_nan(batch, buffers):
        if run.step >= 2:
            batch = {**batch, "image": batch["image"] * float("nan")}
        return step(batch, buffers)

    run._train_step = from_step_3_nan
    with pytest.raises(NumericalFault, match=r"3 consecutive steps with non-finite l1 \(step 5, last finite step 2\); "
                                             r"last good checkpoint: .*latest.pt \(step 4\)"):
        run.run()
    assert load_checkpoint(tmp_path / "run" / "latest.pt")["step"] == 4


def test_a_run_whose_every_step_was_non_finite_does_not_end_finished(tmp_path):
    cfg = load_config(None, BASE + ["train.steps=3", "train.max_bad_steps=10"])
    with pytest.raises(NumericalFault, match="all 3 steps had a non-finite loss or gradient, so nothing was trained"):
        Run(_task(cfg, nan_at=range(6)), tmp_path / "run", quiet=True).run()
    assert not (tmp_path / "run" / "summary.json").exists() and not (tmp_path / "run" / "latest.pt").exists()


def test_non_finite_parameters_are_never_saved(tmp_path):
    cfg = load_config(None, BASE + ["train.steps=2"])
    run = Run(_task(cfg), tmp_path / "run", quiet=True)
    run.save()
    good = (tmp_path / "run" / "latest.pt").read_bytes()
    with torch.no_grad():
        next(run.system.parameters())[0].fill_(float("nan"))
    with pytest.raises(NumericalFault, match="non-finite parameters after step 0 .*not saved"):
        run.save()
    assert (tmp_path / "run" / "latest.pt").read_bytes() == good


def test_a_task_gets_the_schedule_of_train(tmp_path):
    cfg = load_config(None, BASE + ["train.steps=6", "train.schedule=step", "train.lr_step=2", "train.lr_gamma=0.5"])
    Run(_task(cfg), tmp_path / "run", quiet=True).run()
    log = [json.loads(x) for x in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    # the record of step s is written after the schedule's step s: the rate step s + 1 will use
    assert [r["lr"] for r in log] == pytest.approx([0.01, 0.005, 0.005, 0.0025, 0.0025, 0.00125])


def test_without_a_snapshot_a_nan_batch_would_poison_the_statistics():
    """What the snapshot prevents: BatchNorm takes the batch's statistics in the forward pass, before
    the step is known to be bad."""
    torch.manual_seed(0)
    net = nn.Sequential(nn.Conv2d(3, 4, 3, padding=1), nn.BatchNorm2d(4))
    x = torch.rand(2, 3, 8, 8)
    x[0, 0, 0, 0] = float("nan")
    net(x)
    assert not torch.isfinite(net[1].running_mean).all()


def test_every_task_is_seeded_in_torch_numpy_and_random():
    seed_all(7)
    a = (torch.rand(1).item(), float(np.random.rand()), random.random())
    seed_all(7)
    b = (torch.rand(1).item(), float(np.random.rand()), random.random())
    seed_all(8)
    c = (torch.rand(1).item(), float(np.random.rand()), random.random())
    assert a == b and all(x != y for x, y in zip(a, c))


def test_validation_runs_every_val_every_steps_and_densely_over_the_tail(tmp_path):
    # 20 steps, every 10, and every 2 from step 0.75 x 20 = 15 on: 10, 16, 18, 20 (20 is a multiple of both)
    cfg = load_config(None, BASE + ["train.steps=20", "train.val_every=10", "train.val_tail_every=2",
                                    "train.val_tail=0.75"])
    Run(_task(cfg, held_out=2), tmp_path / "run", quiet=True).run()
    steps = [json.loads(x)["step"] for x in (tmp_path / "run" / "val.jsonl").read_text().splitlines()]
    assert steps == [10, 16, 18, 20]
    # without a tail: every val_every steps only, and once at the end when the end is not one of them
    cfg = load_config(None, BASE + ["train.steps=15", "train.val_every=10"])
    Run(_task(cfg, held_out=2), tmp_path / "run2", quiet=True).run()
    steps = [json.loads(x)["step"] for x in (tmp_path / "run2" / "val.jsonl").read_text().splitlines()]
    assert steps == [10, 15]


def test_tail_validation_is_measurement_only_under_the_plateau_schedule(tmp_path):
    # patience 0: every round without improvement decays the rate, so rounds that counted would show
    def train(name, extra):
        cfg = load_config(None, [b for b in BASE if not b.startswith("train.schedule")] + [
            "train.steps=20", "train.val_every=10", "train.schedule=plateau", "train.plateau_patience=0",
            "train.seed=3"] + extra)
        run = Run(_task(cfg, held_out=2), tmp_path / name, quiet=True)
        run.run()
        return [p.detach().clone() for p in run.system.parameters()], run.optimizer.param_groups[0]["lr"]

    plain, lr_plain = train("plain", [])
    tail, lr_tail = train("tail", ["train.val_tail_every=1", "train.val_tail=0.5"])
    assert len((tmp_path / "tail" / "val.jsonl").read_text().splitlines()) == 11  # steps 10..20
    assert lr_tail == lr_plain and all(torch.equal(a, b) for a, b in zip(plain, tail))
