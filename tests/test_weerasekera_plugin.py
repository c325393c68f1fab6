"""The weerasekera plugin package: descriptor training (epipolar cost-volume loss, trainer, the
train-descriptor command registered by the plugin, its config section), the features, old
checkpoints, and the pseudo-ground-truth export it trains on."""
import json
import math

import numpy as np
import pytest
import torch

from featrecon.checkpoint import checkpoint_config, load_checkpoint, rng_state, save_checkpoint
from featrecon.cli import main
from featrecon.config import Config, from_dict, load_config, to_dict
from featrecon.data.image_io import read_depth_png
from featrecon.data.posed_rgbd import read_scene
from featrecon_plugins.weerasekera.pairs import PosedRGBDPairs
from featrecon.data.synthetic import SynthConfig, render_dataset
from featrecon.features import FeatureContext, build_feature
from featrecon.plugins import load_plugins
from featrecon_plugins.weerasekera.config import DescriptorConfig
from featrecon_plugins.weerasekera.network import WeerasekeraDescriptor
from featrecon_plugins.weerasekera.trainer import DescriptorTrainer, descriptor_loss, project_hypotheses

W, H = 96, 32
SMALL = ["descriptor.width=96", "descriptor.height=32", "descriptor.batch_size=2", "descriptor.pixels=256",
         "train.log_every=1", "data.num_workers=0"]

# rectified stereo pair looking at a fronto-parallel plane: disparity fx * b / Z = 15 px
FX, CX, CY, Z, B = 60.0, 47.5, 15.5, 2.0, 0.5


@pytest.fixture(scope="module")
def posed(tmp_path_factory):
    """Two synthetic scenes (4 stereo frames each, 96x32) in the posed RGB-D format."""
    return render_dataset(tmp_path_factory.mktemp("posed") / "d", sequences=2, frames=4, width=W, height=H,
                          format="posed_rgbd", workers=1)


@pytest.fixture(scope="module")
def trained(posed, tmp_path_factory):
    """A 30-step run on scene 00 (scene 01 held out), accuracy measured at steps 0 and 30."""
    out = tmp_path_factory.mktemp("run") / "desc"
    cfg = load_config(None, SMALL + ["descriptor.steps=30", "train.val_every=30", f"data.root={posed}"])
    summary = DescriptorTrainer(cfg, out, quiet=True).run()
    return out, summary


def test_descriptor_training_has_its_own_weight_decay(posed, tmp_path):
    """``descriptor.weight_decay`` (default 0) replaces ``train.weight_decay`` (the depth / VO nets'
    1e-4) in the descriptor's Adam, as its ``steps`` and ``lr`` do."""
    for extra, expect in (([], 0.0), (["descriptor.weight_decay=0.01"], 0.01)):
        cfg = load_config(None, SMALL + ["descriptor.steps=0", f"data.root={posed}", *extra])
        assert cfg.train.weight_decay == pytest.approx(1e-4)
        run = DescriptorTrainer(cfg, tmp_path / str(expect), quiet=True)
        assert {g["weight_decay"] for g in run.optimizer.param_groups} == {expect}


def _stereo_batch(depth: torch.Tensor) -> dict:
    K = torch.tensor([[FX, 0, CX], [0, FX, CY], [0, 0, 1.0]])
    T = torch.eye(4)
    T[0, 3] = -B  # left -> right camera
    return {"ref": torch.zeros(1, 3, H, W), "src": torch.zeros(1, 3, H, W), "depth_ref": depth[None, None],
            "K_ref": K[None], "K_src": K[None], "T_ref_to_src": T[None]}


def _plane_depth() -> torch.Tensor:
    """Depth Z where every sampled pixel sees every hypothesis inside the image at levels 0-2."""
    d = torch.zeros(H, W)
    d[:H - 4, 24:W - 8] = Z
    return d


def _level_sizes():
    return [(math.ceil(H / 2 ** lvl), math.ceil(W / 2 ** lvl)) for lvl in range(3)]


def test_hypotheses_project_to_the_stereo_disparity():
    uv = torch.tensor([[[40.0, 10.0], [70.5, 3.0]]])
    rho = torch.tensor([[[0.5, 0.0, 0.1], [0.25, 1.0, 0.0]]])
    b = _stereo_batch(_plane_depth())
    pix, front = project_hypotheses(uv, rho, b["K_ref"], b["K_src"], b["T_ref_to_src"])
    want_u = uv[..., :1] - FX * B * rho  # u' = u - fx b / Z, same row; rho = 0: the point at infinity
    assert torch.allclose(pix[..., 0], want_u, atol=1e-4)
    assert torch.allclose(pix[..., 1], uv[..., 1:].expand_as(rho), atol=1e-4)
    assert front.all()


def test_constant_features_give_log_of_the_hypothesis_count():
    """All costs equal: loss = log(1 + #negatives); negatives counted from the bin-centre formula."""
    cfg = DescriptorConfig(pixels=200, hypotheses=32, min_offset_px=3.0, temperature=0.1, levels=[0, 1, 2])
    feats = [torch.ones(1, 8, h, w) for h, w in _level_sizes()]  # mean |F| = 1: no scale penalty
    loss, st = descriptor_loss(feats, feats, _stereo_batch(_plane_depth()), cfg, None, "l1")
    disp = FX * B * (np.arange(31) + 0.5) / 31 * 1.25 / Z  # bins of [0, 1.25 / Z] in inverse depth
    expected = []
    for lvl, (h, w) in enumerate(_level_sizes()):
        n_neg = int((np.abs(disp - FX * B / Z) * (w / W) >= 3.0).sum())
        expected.append(math.log(1 + n_neg))
        assert st[f"loss_l{lvl}"] == pytest.approx(expected[-1], abs=1e-5)
        assert st[f"n_l{lvl}"] == 200 and st[f"acc_l{lvl}"] == 0.0  # ties are not matches
    assert float(loss) == pytest.approx(np.mean(expected), abs=1e-5)


def _scene_features(shift: float, C: int = 32):
    """A perfect descriptor: multi-frequency encoding of the world x of the plane point seen at each pixel."""
    out = []
    freqs = 2.0 ** torch.linspace(-2, 3, C // 2)
    for h, w in _level_sizes():
        u = torch.arange(w, dtype=torch.float32) / (w / W)  # full-resolution column of each level column
        X = ((u - CX) * Z / FX + shift).expand(h, w)  # x of the plane point in the LEFT camera frame
        out.append(torch.cat([torch.sin(X * freqs[:, None, None]), torch.cos(X * freqs[:, None, None])])[None])
    return out


@pytest.mark.parametrize("cost", ["l1", "cosine"])
def test_perfect_descriptor_beats_random_features(cost):
    cfg = DescriptorConfig(pixels=256, hypotheses=32, temperature=0.02, levels=[0, 1, 2])
    batch = _stereo_batch(_plane_depth())
    # right-camera point x_R corresponds to left x_R + b
    _, st = descriptor_loss(_scene_features(0.0), _scene_features(B), batch, cfg, torch.Generator().manual_seed(0),
                            cost)
    assert st["match"] < 0.05
    assert all(st[f"acc_l{k}"] == 1.0 and st[f"n_l{k}"] > 0 for k in range(3))
    g = torch.Generator().manual_seed(1)
    rnd = [[torch.randn(f.shape, generator=g) for f in _scene_features(0.0)] for _ in range(2)]
    _, st_r = descriptor_loss(rnd[0], rnd[1], batch, cfg, torch.Generator().manual_seed(0), cost)
    assert st_r["match"] > 1.0 and st_r["acc_l0"] < 0.8


@pytest.mark.slow
def test_short_run_improves_held_out_matching(trained):
    out, summary = trained
    assert summary["finished"] and summary["step"] == 30
    val = [json.loads(line) for line in (out / "val.jsonl").read_text().splitlines()]
    assert [v["step"] for v in val] == [0, 30]
    assert val[1]["loss"] < val[0]["loss"]
    assert val[1]["acc"] > val[0]["acc"] + 0.01, (val[0]["acc"], val[1]["acc"])
    logs = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in logs] == list(range(1, 31))
    assert np.mean([r["loss"] for r in logs[-5:]]) < np.mean([r["loss"] for r in logs[:5]])
    for name in ("config.yaml", "run.json", "summary.json", "summary.md", "latest.pt"):
        assert (out / name).is_file()
    ck = load_checkpoint(out / "latest.pt", kind="descriptor")
    assert ck["step"] == 30 and ck["config"]["descriptor"]["steps"] == 30 and set(ck["models"]) == {"descriptor"}


def test_checkpoint_loads_in_the_weerasekera_plugin(trained):
    path = trained[0] / "latest.pt"
    net = WeerasekeraDescriptor()
    net.load_state_dict(load_checkpoint(path, kind="descriptor")["models"]["descriptor"])
    net.eval()
    plugins = load_plugins()
    x = torch.rand(2, 3, H, W, generator=torch.Generator().manual_seed(3))
    for name in ("weerasekera", "weerasekera_nyuv2", "weerasekera_kitti"):
        fx = build_feature(plugins.features, name, {"weights": str(path)}, FeatureContext())
        with torch.no_grad():
            assert torch.equal(fx(x), net(x))


def test_pose_chain_of_a_camera_driving_forward_and_turning():
    """Camera t+1 is 1 m ahead of camera t (its +z) and yawed by 90 degrees: a square of side 1 m."""
    from featrecon_plugins.weerasekera.pseudo_gt import chain_left_poses, right_pose

    R = np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]])  # camera t+1 axes expressed in camera t
    step = np.eye(4)
    step[:3, :3], step[:3, 3] = R, [0, 0, 1]  # T_{t+1 -> t}: maps points of camera t+1 into camera t
    T = chain_left_poses(np.stack([step] * 4))
    centres = T[:, :3, 3]
    assert np.allclose(centres, [[0, 0, 0], [0, 0, 1], [1, 0, 1], [1, 0, 0], [0, 0, 0]], atol=1e-9)
    assert np.allclose(T[4], np.eye(4), atol=1e-9)  # four quarter turns: back at the start
    T_l2r = np.eye(4)
    T_l2r[0, 3] = -0.5  # right camera 0.5 m along the left camera's x axis
    assert np.allclose(right_pose(T[1], T_l2r)[:3, 3], [0, 0, 0.5])  # x axis of camera 1 is world -z
    assert np.allclose(right_pose(T[2], T_l2r)[:3, 3], [0.5, 0, 1])  # x axis of camera 2 is world -x


@pytest.mark.parametrize("kind", ["missing", "empty", "unset"])
def test_cli_data_errors(kind, tmp_path, capsys):
    root = {"missing": ["--data-root", str(tmp_path / "nope")], "empty": ["--data-root", str(tmp_path)],
            "unset": []}[kind]
    rc = main(["train-descriptor", *root, "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and err.startswith("error: ") and "\n" not in err
    assert not (tmp_path / "run").exists()


@pytest.mark.slow
def test_pseudo_gt_recipe_end_to_end(tmp_path, capsys):
    """Temporal model -> export-pseudo-gt -> posed RGB-D with chained VO poses -> train-descriptor."""
    from featrecon.data.loader import build_dataset
    from featrecon.models.loading import load_trained
    from featrecon.training.trainer import Trainer

    cfg = load_config(None, ["model.encoder=resnet18", "data.width=128", "data.height=40", "train.batch_size=1",
                             "data.num_workers=0", "train.steps=2", "train.val_every=0", "train.panel_every=0",
                             "train.schedule=none", "data.synthetic.sequences=2", "data.synthetic.frames=4",
                             "data.synthetic.test_sequences=1", f"data.cache_dir={tmp_path / 'cache'}"])
    Trainer(cfg, tmp_path / "temporal", quiet=True).run()
    ckpt = tmp_path / "temporal" / "latest.pt"
    pseudo = tmp_path / "pseudo"
    assert main(["export-pseudo-gt", "--checkpoint", str(ckpt), "--out", str(pseudo), "--batch-size", "2"]) == 0
    info = json.loads((pseudo / "export.json").read_text())
    assert info["frames"] == 3 and info["views"] == 4 + 3 and list(info["scenes"]) == ["00"]

    # independent truth: the VO net's relative poses chained by hand, T_w<-t+1 = T_w<-t @ T_{t+1->t}
    trained = load_trained(ckpt)
    depth_net, vo_net = trained.depth_net, trained.vo_net
    ds = build_dataset(cfg, "train")
    views = {r.name: r for r in read_scene(pseudo / "00")}
    T = np.eye(4)
    assert np.allclose(views["left_000000"].T_world_cam, T, atol=1e-6)
    for i in range(len(ds)):
        s = ds[i]
        f = s["meta"]["frame"]
        with torch.no_grad():
            T = T @ vo_net(s["live_temporal"][None], s["ref"][None])["T"][0].double().numpy()
            depth = depth_net(s["ref"][None])["depth"][0, 0].numpy()
        left, right = views[f"left_{f:06d}"], views[f"right_{f:06d}"]
        assert np.allclose(left.T_world_cam, T, atol=1e-5)
        right_in_left = np.eye(4)
        right_in_left[0, 3] = SynthConfig().baseline  # the rig: right camera at +b along the left x axis
        assert np.allclose(np.linalg.inv(left.T_world_cam) @ right.T_world_cam, right_in_left, atol=1e-6)
        assert np.allclose(left.K, s["K"].numpy(), atol=1e-5) and right.depth_path is None
        want = np.where(depth <= 80.0, depth, 0.0)  # predicted depth, capped at --max-depth
        # 16-bit PNG rounding (0.5 / 256 m) plus float32 differences between batched and single passes
        assert (np.abs(read_depth_png(left.depth_path) - want) <= 0.5 / 256 + 1e-5 + 1e-6 * want).all()
    names = {(a.name, b.name) for _, a, b in PosedRGBDPairs(pseudo).items}
    assert {("left_000001", "right_000001"), ("left_000001", "left_000000"), ("left_000000", "left_000001"),
            ("left_000003", "left_000002")} <= names and len(names) == 9
    capsys.readouterr()
    other = tmp_path / "other"
    other.mkdir()
    (other / "mine.txt").write_text("keep\n")
    assert main(["export-pseudo-gt", "--checkpoint", str(ckpt), "--out", str(other)]) == 2  # a folder of other files
    assert "holds other files" in capsys.readouterr().err and (other / "mine.txt").read_text() == "keep\n"

    baseline = load_checkpoint(ckpt)
    baseline["config"]["loss"]["temporal"] = False
    del baseline["models"]["vo_net"]
    save_checkpoint(tmp_path / "baseline.pt", {k: v for k, v in baseline.items() if k != "format"})
    assert main(["export-pseudo-gt", "--checkpoint", str(tmp_path / "baseline.pt"), "--out",
                 str(tmp_path / "p2")]) == 2
    assert "no VO network" in capsys.readouterr().err

    run = tmp_path / "desc_kitti"
    assert main(["train-descriptor", "--format", "kitti_pseudo", "--data-root", str(pseudo), "--out", str(run),
                 "--set", "descriptor.steps=3", "--set", "descriptor.width=128", "--set", "descriptor.height=40",
                 "--set", "descriptor.batch_size=2", "--set", "descriptor.pixels=64", "--set",
                 "data.num_workers=0"]) == 0
    ck = load_checkpoint(run / "latest.pt", kind="descriptor")
    assert ck["step"] == 3 and ck["config"]["descriptor"]["format"] == "kitti_pseudo"
    fx = build_feature(load_plugins().features, "weerasekera_kitti", {"weights": str(run / "latest.pt")},
                       FeatureContext())
    assert fx(torch.rand(1, 3, 40, 128)).shape == (1, 32, 40, 128)


# ------------------------------------------------------------------ the plugin package itself

# The descriptor section exactly as the core config wrote it into every checkpoint before the
# section moved into this plugin (DescriptorConfig defaults of featrecon 0.1.0).
OLD_DESCRIPTOR_SECTION = {"format": "posed_rgbd", "steps": 2000, "batch_size": 4, "lr": 1e-3, "width": 256,
                          "height": 80, "hypotheses": 32, "pixels": 512, "min_offset_px": 3.0, "temperature": 0.1,
                          "levels": [0, 1, 2], "seed": 0}


def _old_config(**descriptor) -> dict:
    """A stored config in the old layout: the core sections plus a descriptor section."""
    stored = to_dict(Config(sections={}))
    stored["descriptor"] = {**OLD_DESCRIPTOR_SECTION, **descriptor}
    return stored


def test_train_descriptor_is_a_plugin_command(capsys):
    entry = load_plugins().commands.get("train-descriptor")
    assert entry.plugin == "weerasekera" and entry.factory().NAME == "train-descriptor"
    with pytest.raises(SystemExit) as exc:
        main(["train-descriptor", "--help"])
    out = capsys.readouterr().out
    assert exc.value.code == 0 and out.startswith("usage: featrecon train-descriptor")
    for opt in ("--data-root", "--format", "--out", "--config", "--resume", "--val-root", "--cost", "--device",
                "--set", "--debug"):
        assert opt in out, opt
    with pytest.raises(SystemExit):
        main(["--help"])
    assert "train-descriptor" in capsys.readouterr().out
    sections = load_plugins().config_sections
    assert "descriptor" in sections.names() and sections.get("descriptor").factory is DescriptorConfig
    assert sections.get("descriptor").plugin == "weerasekera" and sections.get("featdepth").plugin == "featdepth"


def test_old_checkpoints_load_through_the_new_paths(posed, tmp_path):
    """Checkpoints written before the move: a descriptor run's and a depth-VO run's (whose stored
    config has the descriptor section), with and without the plugin's section installed."""
    from featrecon.models.loading import build_networks, load_trained

    torch.manual_seed(0)
    net = WeerasekeraDescriptor()
    old = _old_config(steps=2, width=W, height=H, batch_size=2, pixels=64, hypotheses=8)
    old["data"]["root"], old["data"]["num_workers"], old["train"]["log_every"] = str(posed), 0, 1
    opt = torch.optim.Adam(net.parameters(), lr=1e-3)
    save_checkpoint(tmp_path / "desc" / "latest.pt", {
        "kind": "descriptor", "step": 2, "config": old, "cost": "l1", "models": {"descriptor": net.state_dict()},
        "optimizer": opt.state_dict(), "rng": {**rng_state(), "sampling": torch.Generator().get_state()},
        "sampler": {"samples": 4, "world_size": 1}, "bad_steps": 0, "metrics": {}})
    ck = load_checkpoint(tmp_path / "desc" / "latest.pt", kind="descriptor")
    assert checkpoint_config(ck).descriptor.steps == 2
    fx = build_feature(load_plugins().features, "weerasekera", {"weights": str(tmp_path / "desc" / "latest.pt")},
                       FeatureContext())
    x = torch.rand(1, 3, H, W)
    with torch.no_grad():
        assert torch.equal(fx(x), net.eval()(x))
    # the old run resumes under the new trainer (same section, one more step)
    cfg = from_dict({**old, "descriptor": {**old["descriptor"], "steps": 3}})
    summary = DescriptorTrainer(cfg, tmp_path / "desc", resume=True, quiet=True).run()
    assert summary["finished"] and summary["step"] == 3

    dvo = load_config(None, ["model.encoder=resnet18", "loss.temporal=true"])
    depth_net, vo_net = build_networks(dvo)
    stored = {**_old_config(), "model": to_dict(dvo)["model"]}
    save_checkpoint(tmp_path / "dvo.pt", {"kind": "depth_vo", "step": 1, "config": stored,
                                          "models": {"depth_net": depth_net.state_dict(),
                                                     "vo_net": vo_net.state_dict()}})
    trained = load_trained(tmp_path / "dvo.pt")
    assert trained.cfg.model.encoder == "resnet18" and trained.vo_net is not None
    assert trained.cfg.descriptor.steps == 2000  # the plugin is installed: its section is kept
    assert not trained.depth_net.training
    without = from_dict(load_checkpoint(tmp_path / "dvo.pt")["config"], sections={})
    assert not hasattr(without, "descriptor") and without.model.encoder == "resnet18"


def test_untrained_weights_build_a_fresh_seeded_net():
    plugins = load_plugins()
    before = torch.get_rng_state()
    a = build_feature(plugins.features, "weerasekera", {"weights": "untrained:3"}, FeatureContext())
    assert torch.equal(torch.get_rng_state(), before)  # the global RNG is left as it was
    torch.manual_seed(3)
    want = WeerasekeraDescriptor()
    assert all(torch.equal(v, want.state_dict()[k]) for k, v in a.state_dict().items())
    assert not a.training and not any(p.requires_grad for p in a.parameters())
    b = build_feature(plugins.features, "weerasekera_kitti", {"weights": "untrained"}, FeatureContext())
    torch.manual_seed(0)
    assert torch.equal(b.state_dict()["blocks.0.0.weight"], WeerasekeraDescriptor().state_dict()["blocks.0.0.weight"])
    with pytest.raises(Exception, match=r"untrained:SEED \(an integer\)"):
        build_feature(plugins.features, "weerasekera", {"weights": "untrained:x"}, FeatureContext())


def test_match_untrained_goes_through_the_feature(tmp_path, capsys):
    from featrecon.data.image_io import write_rgb

    g = np.random.default_rng(0)
    left = g.random((32, 96, 3)).astype(np.float32)
    write_rgb(tmp_path / "L.png", left)
    write_rgb(tmp_path / "R.png", np.roll(left, -5, axis=1))
    base = ["match", "--left", str(tmp_path / "L.png"), "--right", str(tmp_path / "R.png"), "--max-disp", "8",
            "--pixels", "40,10"]
    assert main(base + ["--features", "a=weerasekera,b=weerasekera", "--weights", "a=untrained:1",
                        "--weights", "b=untrained:1", "--out", str(tmp_path / "o")]) == 0
    res = json.loads((tmp_path / "o" / "matching.json").read_text())
    assert res["curves"]["a"] == res["curves"]["b"]  # the same seed: the same net
    capsys.readouterr()
    assert main(base + ["--features", "a=weerasekera", "--weights", "a=untrained:x", "--out", str(tmp_path / "p")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: --features a: ") and "untrained:SEED" in err and "\n" not in err
