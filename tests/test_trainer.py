"""Trainer end to end on synthetic data: learning, exact resume, DDP, run directory contents."""
import json
import os
import socket
import subprocess
import sys

import pytest
import torch
import torch.multiprocessing as mp

from featrecon.checkpoint import load_checkpoint, save_checkpoint
from featrecon.config import load_config
from featrecon.data.kitti.odometry import KittiOdometry
from featrecon.data.synthetic import SynthConfig, build_sequence, render_frame
from featrecon.errors import CheckpointError
from featrecon.geometry import inverse_warp
from featrecon.losses import reconstruction_l1
from featrecon.training.trainer import Trainer

TINY = ["data.width=128", "data.height=40", "train.batch_size=2", "data.num_workers=0", "train.log_every=1",
        "train.val_every=0", "train.panel_every=0", "train.ckpt_every=1000", "model.encoder=resnet18"]


def _datasets(root):
    return KittiOdometry(root, ["00"], 128, 40, depth_gt=False), KittiOdometry(root, ["01"], 128, 40)


def _params(path):
    return load_checkpoint(path, kind="depth_vo")["models"]


class OnePair(torch.utils.data.Dataset):
    """One clean synthetic stereo pair, as a training sample (stereo only), with its true depth."""

    def __init__(self, w=128, h=40):
        seq = build_sequence(0, 0, 2, w, h, SynthConfig(clean=True))
        f = render_frame(seq, 1)
        chw = lambda a: torch.from_numpy(a.transpose(2, 0, 1).copy())  # noqa: E731
        self.sample = {"ref": chw(f["left"]), "live_stereo": chw(f["right"]), "live_temporal": chw(f["left"]),
                       "K": torch.from_numpy(f["K"]).float(), "K_stereo": torch.from_numpy(f["K"]).float(),
                       "T_ref_to_stereo": torch.from_numpy(f["T_left_to_right"]).float()}
        self.depth = torch.from_numpy(f["depth_left"]).float()[None, None]

    def __len__(self):
        return 1

    def __getitem__(self, i):
        return self.sample

    def true_depth_loss(self) -> float:
        """L_ir of the stereo view synthesised with the rendered depth: what a perfect net reaches."""
        s = self.sample
        warped, _ = inverse_warp(s["live_stereo"][None], self.depth, s["T_ref_to_stereo"][None], s["K"][None])
        return float(reconstruction_l1(s["ref"][None], warped))


@pytest.mark.slow
def test_baseline_overfits_one_stereo_pair(tmp_path):
    """Gradient-flow check: in 200 steps on one pair the photometric loss closes at least half of the
    gap between the untrained net's and the rendered depth's (every pixel counts: the left margin
    that sees outside the right view stays in both), and the depth output never dies. The released
    decoder's x2 gains make Adam's steps move inverse depth by ~0.16 with a random-init encoder
    (featrecon/models/depth_net.py), so on this 128x40 pair it settles noisily (about 55 % of the
    gap at 200 steps; the earlier gain-free decoder closed over 80 %)."""
    cfg = load_config(None, TINY + ["train.steps=200", "train.batch_size=1", "loss.temporal=false",
                                    "model.encoder=resnet50_1by2", "train.schedule=none"])
    pair = OnePair()
    summary = Trainer(cfg, tmp_path, datasets=(pair, None), quiet=True).run()
    log = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    first, last, floor = log[0]["ir"], min(r["ir"] for r in log[-20:]), pair.true_depth_loss()
    assert len(log) == 200 and log[-1]["step"] == 200
    assert floor < 0.6 * first, (first, floor)
    assert first - last > 0.5 * (first - floor), (first, last, floor)
    # the output may swing to 0 everywhere for a few steps; its gradient brings it back
    assert all(r["health/live_grad_frac"] == 1.0 for r in log)
    assert summary["collapsed"] is None and log[-1]["health/inv_depth_spread"] > 0.01


def test_the_codes_relu_is_absorbing_on_the_same_pair(tmp_path):
    """model.bilinear_activation=relu (the released code's gradient): the same pair kills the depth
    output within a few steps, for good, and the trainer says so in one line."""
    cfg = load_config(None, TINY + ["train.steps=20", "train.batch_size=1", "loss.temporal=false",
                                    "model.encoder=resnet50_1by2", "train.schedule=none",
                                    "model.bilinear_activation=relu"])
    summary = Trainer(cfg, tmp_path, datasets=(OnePair(), None), quiet=True).run()
    log = [json.loads(x) for x in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert log[-1]["health/live_grad_frac"] == 0.0 and log[-1]["ir"] == log[-5]["ir"]
    assert summary["collapsed"] is not None and "dead" in summary["collapsed"]["reason"]


def test_run_directory_and_validation(tmp_path, tiny_synthetic_root):
    cfg = load_config(None, TINY + ["train.steps=4", "train.val_every=2", "train.val_batches=1",
                                    "train.panel_every=2", "feature.name=rgb"])
    summary = Trainer(cfg, tmp_path, datasets=_datasets(tiny_synthetic_root), quiet=True).run()
    assert summary["finished"]
    for name in ("config.yaml", "run.json", "metrics.jsonl", "val.jsonl", "latest.pt", "summary.json",
                 "panels/step_0000002.png", "panels/step_0000004.png"):
        assert (tmp_path / name).exists(), name
    run = json.loads((tmp_path / "run.json").read_text())
    assert run["featrecon_version"] and "command" in run["invocations"][0]
    val = [json.loads(x) for x in (tmp_path / "val.jsonl").read_text().splitlines()]
    assert [v["step"] for v in val] == [2, 4]
    assert set(val[0]["depth"]) == {"cap50", "cap80"} and val[0]["depth"]["cap50"]["n_images"] == 2
    rec = json.loads((tmp_path / "metrics.jsonl").read_text().splitlines()[0])
    assert {"step", "loss", "ir", "fr", "ds", "ir_stereo", "ir_temporal", "lr"} <= set(rec)


@pytest.mark.slow
def test_cli_train_on_default_synthetic_dataset(tmp_path):
    """`featrecon train` with no data root renders the synthetic dataset once into the cache."""
    args = [sys.executable, "-m", "featrecon", "train", "--out", str(tmp_path / "run"), "--feature", "rgb"]
    for s in TINY + ["train.steps=2", "data.synthetic.sequences=2", "data.synthetic.frames=4",
                     "data.synthetic.test_sequences=1"]:
        args += ["--set", s]
    r = subprocess.run(args, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout.strip().splitlines()[-1])["finished"] is True
    cfg = load_checkpoint(tmp_path / "run" / "latest.pt")["config"]
    assert cfg["loss"]["temporal"] is True  # the Temporal row is the default config
    assert cfg["feature"]["name"] == "rgb"


def _free_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _ddp_worker(rank, world, port, root, out):
    os.environ.update(RANK=str(rank), WORLD_SIZE=str(world), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    torch.set_num_threads(1)
    cfg = load_config(None, TINY + ["train.steps=3", "train.batch_size=1"])
    trainer = Trainer(cfg, out, datasets=_datasets(root), quiet=True)
    trainer.run()
    torch.save({k: v.detach().clone() for k, v in trainer.system.named_parameters()},
               os.path.join(out, f"rank{rank}.pt"))


@pytest.mark.slow
def test_ddp_two_gloo_processes_end_identical(tmp_path, tiny_synthetic_root):
    mp.start_processes(_ddp_worker, args=(2, _free_port(), tiny_synthetic_root, str(tmp_path)), nprocs=2,
                       join=True, start_method="spawn")
    """Parameters (not BatchNorm running statistics, which are per rank) agree after training."""
    a, b = torch.load(tmp_path / "rank0.pt"), torch.load(tmp_path / "rank1.pt")
    assert a.keys() == b.keys() and len(a) > 50
    for k in a:
        assert torch.equal(a[k], b[k]), k
    ckpt = load_checkpoint(tmp_path / "latest.pt")
    assert ckpt["sampler"] == {"samples": 6, "world_size": 2}  # 3 steps x global batch 2
    saved = ckpt["models"]["vo_net"]
    assert all(torch.equal(saved[k], a["vo_net." + k]) for k in saved if "vo_net." + k in a)
    assert saved["fc3.weight"].abs().sum() > 0  # trained away from the zero (identity) init


@pytest.mark.slow
@pytest.mark.parametrize("fused", [True, False])
def test_steps_read_nothing_back_between_logging_steps(tmp_path, monkeypatch, tiny_synthetic_root, fused):
    """With fused Adam no host read (item/bool/float/int/tolist of a tensor) happens in the step
    (forward, backward, optimiser, step bookkeeping); the counters are read at logging steps
    only. The checked path (train.fused_adam=false) reads every step: the probe sees it."""
    from featrecon.training import nonfinite_counters
    from featrecon.training.system import DepthVOSystem

    reads, active = [], [False]
    for name in ("item", "__bool__", "__float__", "__int__", "tolist"):
        orig = getattr(torch.Tensor, name)

        def probe(self, *a, _orig=orig, _name=name, **k):
            if active[0]:
                reads.append(_name)
            return _orig(self, *a, **k)
        monkeypatch.setattr(torch.Tensor, name, probe)

    def counted(fn):
        def wrapper(*a, **k):
            outer, active[0] = active[0], True
            try:
                return fn(*a, **k)
            finally:
                active[0] = outer
        return wrapper
    monkeypatch.setattr(DepthVOSystem, "forward", counted(DepthVOSystem.forward))
    monkeypatch.setattr(Trainer, "_apply_step_sync_free", counted(Trainer._apply_step_sync_free))
    monkeypatch.setattr(Trainer, "_apply_step", counted(Trainer._apply_step))
    monkeypatch.setattr(nonfinite_counters.NonFiniteCounters, "update", counted(nonfinite_counters.NonFiniteCounters.update))
    checks = []
    read = nonfinite_counters.NonFiniteCounters.read
    monkeypatch.setattr(nonfinite_counters.NonFiniteCounters, "read", lambda self: checks.append(1) or read(self))

    cfg = load_config(None, TINY + ["train.steps=6", "train.log_every=3", f"train.fused_adam={str(fused).lower()}"])
    trainer = Trainer(cfg, tmp_path, datasets=_datasets(tiny_synthetic_root), quiet=True)
    assert trainer.sync_free == fused
    summary = trainer.run()
    assert summary["finished"] and summary["bad_steps"] == 0
    if fused:
        assert reads == [] and len(checks) == 3  # steps 3 and 6, and once after the loop
    else:
        assert len(reads) >= 6 and checks == []  # at least one read per step


def test_multi_scale_model_fine_tunes_from_a_single_scale_checkpoint(tmp_path, capsys):
    """The coarse heads a model.scales=1 checkpoint lacks keep their initialisation; every other
    tensor comes from the checkpoint; a tensor outside the new layers is still required."""
    base = TINY + ["model.decoder=learnable"]
    src = Trainer(load_config(None, base), tmp_path / "src", datasets=(None, None), quiet=True)
    src.save()
    ckpt = tmp_path / "src" / "latest.pt"
    torch.manual_seed(123)
    fresh = Trainer(load_config(None, base + ["model.scales=4"]), tmp_path / "fresh", datasets=(None, None),
                    quiet=True).system.depth_net.state_dict()
    torch.manual_seed(123)
    tr = Trainer(load_config(None, base + ["model.scales=4", f"train.init_from={ckpt}"]), tmp_path / "ft",
                 datasets=(None, None), quiet=True)
    assert "keep their initialisation (decoder.coarse_heads" in capsys.readouterr().err
    got, stored = tr.system.depth_net.state_dict(), load_checkpoint(ckpt)["models"]["depth_net"]
    heads = [k for k in got if k.startswith("decoder.coarse_heads.")]
    assert len(heads) == 6 and all(torch.equal(got[k], fresh[k]) for k in heads)
    assert all(torch.equal(got[k], stored[k]) for k in stored)
    state = load_checkpoint(ckpt)
    del state["models"]["depth_net"]["decoder.head.weight"]
    save_checkpoint(tmp_path / "broken.pt", state)
    with pytest.raises(CheckpointError, match="missing decoder.head.weight"):
        Trainer(load_config(None, base + ["model.scales=4", f"train.init_from={tmp_path / 'broken.pt'}"]),
                tmp_path / "ft2", datasets=(None, None), quiet=True)
