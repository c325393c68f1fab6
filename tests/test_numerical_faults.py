"""Numerical faults: NaN/Inf losses and gradients are skipped and counted, persistent ones stop the run
naming the bad term and the last good checkpoint; zero inverse depth never gives Inf; DDP ranks agree.

Faults are injected by a dataset that returns NaN images for chosen items and by a feature plugin
registered in-process whose features turn NaN/Inf (forward) or whose gradient turns NaN (backward).
"""
import json
import os
import signal
import time
from pathlib import Path

import pytest
import torch

from featrecon import hookimpl
from featrecon.checkpoint import load_checkpoint
from featrecon.cli import main
from featrecon.config import load_config
from featrecon.data.synthetic import SynthConfig, build_sequence, render_frame
from featrecon.features import FeatureExtractor
from featrecon.plugins import load_plugins
from featrecon.training.trainer import NumericalFault, Trainer

W, H = 96, 32
# tiny runs on the default synthetic data (rendered once into the test run's FEATRECON_CACHE)
CLI_SET = ["data.width=96", "data.height=32", "model.encoder=resnet18", "train.batch_size=1", "data.num_workers=0",
           "train.log_every=1", "train.val_every=0", "train.panel_every=0", "data.synthetic.sequences=2",
           "data.synthetic.frames=4", "data.synthetic.test_sequences=1", "loss.temporal=false",
           "feature.detach=false"]  # the fault feature is trainable: its gradient must reach the step


def _sets(items):
    return [a for s in items for a in ("--set", s)]


def _error_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith("error:")]


def _all_finite(state: dict) -> bool:
    return all(torch.isfinite(v).all() for v in state.values() if torch.is_tensor(v) and v.is_floating_point())


def _n_lines(p: Path) -> int:
    try:
        return p.read_text().count("\n")
    except FileNotFoundError:
        return 0


class Pairs(torch.utils.data.Dataset):
    """A few clean synthetic stereo pairs; ``bad(call_index)`` decides which calls return NaN images."""

    def __init__(self, bad=lambda i: False, n=4):
        seq = build_sequence(0, 0, n + 1, W, H, SynthConfig(clean=True))
        chw = lambda a: torch.from_numpy(a.transpose(2, 0, 1).copy())  # noqa: E731
        self.samples = []
        for i in range(n):
            f, g = render_frame(seq, i + 1), render_frame(seq, i)
            K = torch.from_numpy(f["K"]).float()
            T = torch.from_numpy(f["T_left_to_right"]).float()
            self.samples.append({"ref": chw(f["left"]), "live_stereo": chw(f["right"]), "live_temporal": chw(g["left"]),
                                 "K": K, "K_stereo": K, "T_ref_to_stereo": T})
        self.bad, self.calls, self.nan_calls = bad, 0, 0

    def __len__(self):
        return len(self.samples)

    def __getitem__(self, i):
        s = dict(self.samples[i])
        if self.bad(self.calls):
            s["ref"] = torch.full_like(s["ref"], float("nan"))
            self.nan_calls += 1
        self.calls += 1
        return s


TRAIN = ["data.width=96", "data.height=32", "model.encoder=resnet18", "train.batch_size=1", "data.num_workers=0",
         "train.log_every=1", "train.val_every=0", "train.panel_every=0", "loss.temporal=false",
         "train.schedule=none", "train.max_bad_steps=3"]


@pytest.mark.slow
def test_transient_nan_batches_are_skipped_and_counted(tmp_path):
    ds = Pairs(bad=lambda i: i in (1, 3, 4))
    cfg = load_config(None, TRAIN + ["train.steps=6", "train.ckpt_every=1000"])
    summary = Trainer(cfg, tmp_path, datasets=(ds, None), quiet=True).run()
    assert summary["finished"] and summary["bad_steps"] == ds.nan_calls == 3
    log = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in log] == list(range(1, 7))
    assert [r["step"] for r in log if r["loss"] is None] == [2, 4, 5]  # logged as null: strict JSON
    assert [r["bad_steps"] for r in log] == [0, 1, 1, 2, 3, 3]
    ck = load_checkpoint(tmp_path / "latest.pt")
    assert ck["bad_steps"] == 3
    # parameters and BatchNorm statistics stay finite (a NaN batch must not reach running_mean)
    assert _all_finite(ck["models"]["depth_net"])
    assert all(_all_finite(st) for st in ck["optimizer"]["state"].values())
    # skipped steps leave Adam's step counters alone (fused Adam's found_inf): 6 steps, 3 applied
    assert {float(st["step"]) for st in ck["optimizer"]["state"].values()} == {3.0}


@pytest.mark.slow
def test_persistent_nan_stops_naming_the_term_and_the_last_checkpoint(tmp_path):
    ds = Pairs(bad=lambda i: i >= 2)
    cfg = load_config(None, TRAIN + ["train.steps=20", "train.ckpt_every=2"])
    with pytest.raises(NumericalFault) as info:
        Trainer(cfg, tmp_path, datasets=(ds, None), quiet=True).run()
    msg = str(info.value)
    assert "3 consecutive steps with non-finite ir_stereo" in msg and "last finite step 2" in msg
    assert f"last good checkpoint: {tmp_path / 'latest.pt'} (step 4)" in msg
    ck = load_checkpoint(tmp_path / "latest.pt")
    assert ck["step"] == 4 and ck["bad_steps"] == 2 and _all_finite(ck["models"]["depth_net"])


def _ddp_worker(rank, world, port, out):
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    cfg = load_config(None, TRAIN + ["train.steps=40", "train.ckpt_every=1000"])
    ds = Pairs(bad=lambda i: rank == 0 and i == 1, n=2)  # only rank 0's second batch is NaN
    trainer = Trainer(cfg, out, datasets=(ds, None), quiet=True)
    summary = trainer.run()
    torch.save({"summary": {k: summary[k] for k in ("step", "finished", "bad_steps", "interrupted_by")},
                "params": {k: v.detach().clone() for k, v in trainer.system.named_parameters()}},
               os.path.join(out, f"rank{rank}.pt"))


@pytest.mark.slow
def test_ddp_nan_and_sigterm_on_one_rank_are_handled_by_all_ranks(tmp_path):
    """Rank 0 alone sees a NaN loss, later rank 0 alone gets SIGTERM: every rank skips the same step and
    stops after the same step (no all-reduce hang); parameters stay equal; the checkpoint is the last step."""
    import socket

    import torch.multiprocessing as mp
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        port = sock.getsockname()[1]
    ctx = mp.start_processes(_ddp_worker, args=(2, port, str(tmp_path)), nprocs=2, join=False, start_method="spawn")
    signalled = False
    try:  # a hang is pytest-timeout's to end (pyproject.toml); the ranks go with it
        while not ctx.join(timeout=0.2):
            if not signalled and _n_lines(tmp_path / "metrics.jsonl") >= 3:
                os.kill(ctx.processes[0].pid, signal.SIGTERM)
                signalled = True
    finally:
        for proc in ctx.processes:
            if proc.is_alive():
                proc.kill()
    a, b = torch.load(tmp_path / "rank0.pt", weights_only=True), torch.load(tmp_path / "rank1.pt", weights_only=True)
    assert a["summary"] == b["summary"], (a["summary"], b["summary"])
    assert a["summary"]["interrupted_by"] == signal.SIGTERM and a["summary"]["bad_steps"] == 1
    assert a["params"].keys() == b["params"].keys()
    for k in a["params"]:
        assert torch.equal(a["params"][k], b["params"][k]) and torch.isfinite(a["params"][k]).all(), k
    log = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [r["bad_steps"] for r in log[:3]] == [0, 1, 1]
    assert load_checkpoint(tmp_path / "latest.pt")["step"] == log[-1]["step"] == a["summary"]["step"] < 40


class _Fault(FeatureExtractor):
    """RGB features that turn NaN / Inf (forward) or give a NaN gradient (backward) on chosen calls."""

    channels, stride = 3, 1

    def __init__(self, mode: str, calls: set | None, after: int | None):
        super().__init__()
        self.mode, self.calls, self.after, self.n = mode, calls, after, 0
        self.trainable = mode == "nan_grad"
        self.w = torch.nn.Parameter(torch.ones(1)) if self.trainable else None

    def _hit(self) -> bool:
        i, self.n = self.n, self.n + 1
        return (self.calls is not None and i in self.calls) or (self.after is not None and i >= self.after)

    def forward(self, images):
        hit = self._hit()
        if self.mode == "nan_grad":
            return _NanGrad.apply(images * self.w, hit)
        return images + (float(self.mode) if hit else 0.0)


class _NanGrad(torch.autograd.Function):
    @staticmethod
    def forward(ctx, x, hit):
        ctx.hit = hit
        return x.clone()

    @staticmethod
    def backward(ctx, g):
        return (torch.full_like(g, float("nan")) if ctx.hit else g), None


class FaultPlugin:
    @hookimpl
    def featrecon_register_features(self, registry):
        def factory(options, context):
            calls = options.get("calls")
            return _Fault(str(options.get("mode", "nan")), set(calls) if calls is not None else None,
                          options.get("after"))
        registry.add("fault", factory, channels=3, stride=1, description="test: injected numerical faults")


@pytest.fixture
def fault_plugin(monkeypatch):
    """The CLI in this process (its config, its trainer) sees the 'fault' feature: the process's plugin context
    has the plugin too."""
    from featrecon.plugins import manager
    monkeypatch.setattr(manager, "_context", load_plugins(extra=[("fault", FaultPlugin())]))


@pytest.mark.slow
@pytest.mark.parametrize("mode", ["inf", "nan_grad"])
def test_cli_transient_feature_fault_is_skipped(tmp_path, fault_plugin, capfd, mode):
    run = tmp_path / "run"
    rc = main(["train", "--out", str(run), "--feature", "fault",
               *_sets(CLI_SET + ["train.steps=3", "train.ckpt_every=1000", f"feature.mode={mode}",
                                 "feature.calls=[1]"])])
    out = capfd.readouterr().out
    assert rc == 0 and json.loads(out.strip().splitlines()[-1])["bad_steps"] == 1
    ck = load_checkpoint(run / "latest.pt")
    assert ck["bad_steps"] == 1 and ck["step"] == 3
    assert _all_finite(ck["models"]["depth_net"])
    if mode == "nan_grad":  # the trainable feature's own parameter is untouched by the bad step
        assert torch.isfinite(ck["models"]["feature"]["w"]).all()
    log = [json.loads(x) for x in (run / "metrics.jsonl").read_text().splitlines()]
    assert log[1]["bad_steps"] == 1 and (log[1]["fr_stereo"] is None) == (mode == "inf")


@pytest.mark.slow
def test_cli_persistent_feature_fault_exits_2_naming_the_term(tmp_path, fault_plugin, capfd):
    run = tmp_path / "run"
    rc = main(["train", "--out", str(run), "--feature", "fault",
               *_sets(CLI_SET + ["train.steps=10", "train.ckpt_every=1", "train.max_bad_steps=2", "feature.mode=nan",
                                 "feature.after=2"])])
    err = capfd.readouterr().err
    (line,) = _error_lines(err)
    assert rc == 2 and "Traceback" not in err
    assert "non-finite fr_stereo" in line and f"last good checkpoint: {run / 'latest.pt'}" in line
    assert _all_finite(load_checkpoint(run / "latest.pt")["models"]["depth_net"])


def _dead_depth_net(cfg):
    """The real depth net with its output ReLU dead: inverse depth exactly 0 everywhere."""
    from featrecon.models.loading import build_networks
    depth_net, vo_net = build_networks(cfg)
    with torch.no_grad():
        depth_net.decoder.top.bias.fill_(-5.0)
    return depth_net, vo_net


class _Pool2(FeatureExtractor):
    channels, stride = 3, 2

    def forward(self, images):
        return torch.nn.functional.avg_pool2d(images, 2)


def test_zero_inverse_depth_gives_finite_losses_and_gradients():
    """A dead output ReLU (inverse depth exactly 0): depth 1e4 m, finite losses and gradients, with and
    without a feature loss, at the image resolution and at a feature stride of 2."""
    from featrecon_plugins.rgb.feature import RGBFeature

    from featrecon.training.system import DepthVOSystem
    cfg = load_config(None, TRAIN + ["loss.temporal=true"])
    depth_net, vo_net = _dead_depth_net(cfg)
    batch = {k: v[None] for k, v in Pairs(n=1).samples[0].items()}
    for fx in (None, RGBFeature(), _Pool2()):
        system = DepthVOSystem(cfg, depth_net, vo_net, fx).train()
        system.zero_grad()
        total, terms, out = system(batch)
        assert torch.equal(out["inv_depth"], torch.zeros_like(out["inv_depth"]))
        assert torch.isfinite(out["depth"]).all() and out["depth"].max() <= 1.0001e4
        assert terms["ds"] == 0  # a constant inverse depth is perfectly smooth
        assert torch.isfinite(total) and all(torch.isfinite(v) for v in terms.values()), (fx, terms)
        total.backward()
        assert all(torch.isfinite(p.grad).all() for p in system.parameters() if p.grad is not None), fx


def test_warp_of_a_dead_depth_through_the_camera_plane_is_finite():
    """Depth 1e4 m (inverse depth 0) moved exactly onto / behind the source camera plane: finite warp and
    gradients (projection clamps z, samples outside the image are masked)."""
    from featrecon.geometry import inverse_warp
    from featrecon.losses import reconstruction_l1
    K = torch.tensor([[[50.0, 0, 47.5], [0, 50.0, 15.5], [0, 0, 1]]])
    src = torch.rand(1, 3, H, W)
    for tz in (-1e4, -2e4):
        depth = torch.full((1, 1, H, W), 1.0 / 1e-4, requires_grad=True)
        T = torch.eye(4)[None].clone()
        T[0, 2, 3] = tz
        warped, valid = inverse_warp(src, depth, T, K)
        loss = reconstruction_l1(src, warped, valid)
        loss.backward()
        assert torch.isfinite(warped).all() and not valid.any() and torch.isfinite(loss)
        assert torch.isfinite(depth.grad).all()
