"""The step loop every plugin trainer runs (featrecon.training.loop): one non-finite policy with the
depth-VO trainer's -- a skipped step changes neither the parameters, nor Adam's state, nor the
BatchNorm statistics -- and the same seeding of torch, numpy and random."""
import random
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from torch import nn

from featrecon.checkpoint import seed_all
from featrecon.training.loop import BadSteps, BufferSnapshot, StopSignals, optimizer_step, run_step_loop


def _net():
    torch.manual_seed(0)
    return nn.Sequential(nn.Conv2d(3, 4, 3, padding=1), nn.BatchNorm2d(4), nn.ReLU(), nn.Conv2d(4, 1, 1))


def _trainer(tmp_path):
    return SimpleNamespace(step=0, samples=0, skipped=BadSteps(limit=10), stop=StopSignals(), out=tmp_path, quiet=True,
                           save=lambda: None, events=None)


@pytest.mark.parametrize("fault", ["nan_input", "inf_loss"])
def test_a_skipped_step_keeps_parameters_adam_state_and_batchnorm_statistics(tmp_path, fault):
    net = _net()
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    good = torch.rand(2, 3, 8, 8)
    bad = good.clone()
    if fault == "nan_input":
        bad[0, 0, 0, 0] = float("nan")
    batches = [good, bad, good]
    seen = []  # the state each step starts from: after step 1 (good) and after step 2 (bad)

    def state():
        return {"params": [p.detach().clone() for p in net.parameters()],
                "buffers": [b.detach().clone() for b in net.buffers()],
                "adam_steps": [int(s["step"]) for s in opt.state.values()]}

    def step_fn(x):
        seen.append(state())
        loss = net(x).abs().mean()
        if fault == "inf_loss" and x is bad:
            loss = loss * float("inf")
        ok = optimizer_step(loss, opt, net.parameters())
        return ok, {"loss": float(loss.detach())}

    trainer = _trainer(tmp_path)
    stopped = run_step_loop(trainer, batches, total=3, command="test", samples_per_step=2, log_every=1,
                            ckpt_every=100, step_fn=step_fn, record_fn=lambda stats, rate: stats,
                            buffers=BufferSnapshot(net))
    assert not stopped and trainer.step == 3 and trainer.skipped.total == 1
    after_good, after_bad, end = seen[1], seen[2], state()
    for a, b in zip(after_good["params"], after_bad["params"]):
        assert torch.equal(a, b)
    for a, b in zip(after_good["buffers"], after_bad["buffers"]):
        assert torch.equal(a, b) and torch.isfinite(b.float()).all()  # the bad batch left no trace
    n = len(after_good["adam_steps"])
    assert after_good["adam_steps"] == after_bad["adam_steps"] == [1] * n and end["adam_steps"] == [2] * n
    assert not all(torch.equal(a, b) for a, b in zip(after_bad["params"], end["params"]))  # step 3 applied


def test_without_a_snapshot_a_nan_batch_would_poison_the_statistics():
    """What the snapshot prevents: BatchNorm takes the batch's statistics in the forward pass, before
    the step is known to be bad."""
    net = _net()
    x = torch.rand(2, 3, 8, 8)
    x[0, 0, 0, 0] = float("nan")
    net(x)
    assert not torch.isfinite(net[1].running_mean).all()


def test_every_trainer_seeds_torch_numpy_and_random():
    seed_all(7)
    a = (torch.rand(1).item(), float(np.random.rand()), random.random())
    seed_all(7)
    b = (torch.rand(1).item(), float(np.random.rand()), random.random())
    seed_all(8)
    c = (torch.rand(1).item(), float(np.random.rand()), random.random())
    assert a == b and all(x != y for x, y in zip(a, c))
