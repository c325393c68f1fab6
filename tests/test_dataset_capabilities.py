"""Datasets described by registry capabilities, not by name: a third-party dataset through a real
entry point works with train / eval-depth / eval-vo; missing capabilities give one-line errors;
``--data-root`` picks the dataset from the layout on disk (or is refused), never ignored."""
import json
import os
import subprocess
import sys

import numpy as np
import pytest

from featrecon.checkpoint import load_checkpoint
from featrecon.cli import main
from featrecon.config import load_config
from featrecon.data.capabilities import DEFAULT, DatasetCapabilities, capabilities, require
from featrecon.data.detect import detect_layouts, resolve_dataset
from featrecon.data.kitti.files import read_poses
from featrecon.data.synthetic import SynthConfig, render_dataset
from featrecon.errors import ConfigError, DataError, PluginError
from featrecon.plugins import hookimpl, load_plugins

from fake_distribution import fake_distribution as _fake_distribution

FRAMES = 30  # ~5 m a frame: one 100 m KITTI segment fits, so eval-vo has something to evaluate
TINY = ["data.width=128", "data.height=40", "train.batch_size=2", "data.num_workers=0", "train.log_every=1",
        "train.val_every=0", "train.panel_every=0", "train.ckpt_every=1000", "model.encoder=resnet18"]

# A third-party dataset: the built-in KITTI-odometry loader under another name, with capabilities
# (fake_odo), and the same factory registered without any (fake_plain: the conservative default).
PLUGIN = """
    from pathlib import Path

    from featrecon import hookimpl
    from featrecon.data.capabilities import DatasetCapabilities


    def factory(cfg, split, **kwargs):
        from featrecon.data.kitti.odometry import KittiOdometry

        kwargs.setdefault("depth_gt", split != "train")
        return KittiOdometry(cfg.root, ["00"], cfg.width, cfg.height, name="fake_odo", **kwargs)


    def looks_like(root):
        return (Path(root) / "sequences" / "00" / "image_2").is_dir()


    @hookimpl
    def featrecon_register_datasets(registry):
        registry.add("fake_odo", factory, description="test plugin: odometry drives",
                     capabilities=DatasetCapabilities(poses=True, stereo=True, depth_gt=True, eval_crop="garg",
                                                      metric_scale=True, detect=looks_like,
                                                      layout="sequences/00/image_2"))
        registry.add("fake_plain", factory, description="test plugin: no capabilities declared")
"""


def _sets(items):
    return [a for s in items for a in ("--set", s)]


def _cli(args, env):
    return subprocess.run([sys.executable, "-m", "featrecon", *args], env=env, capture_output=True, text=True)


def _error_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith("error:")]
    assert len(errors) == 1 and "Traceback" not in err, err[-3000:]
    return errors[0]


@pytest.fixture(scope="module")
def world(tmp_path_factory):
    """The fake plugin installed on PYTHONPATH, a rendered odometry root and a checkpoint trained on it
    through ``featrecon train --set data.dataset=fake_odo --data-root ROOT``."""
    base = tmp_path_factory.mktemp("capabilities")
    site = base / "site"
    _fake_distribution(site, "featrecon_fake_datasets", "0.1", {"fake_datasets": "fake_datasets_plugin"},
                       {"fake_datasets_plugin": PLUGIN})
    env = dict(os.environ, PYTHONPATH=str(site) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OMP_NUM_THREADS="1")
    env.pop("FEATRECON_DISABLE_PLUGIN_AUTOLOAD", None)
    root = render_dataset(base / "data", sequences=1, frames=FRAMES, width=128, height=40, seed=3, workers=1,
                          config=SynthConfig(speed_min=4.5, speed_max=5.5))
    run = base / "run"
    r = _cli(["train", "--out", str(run), "--data-root", str(root),
              *_sets(TINY + ["data.dataset=fake_odo", "train.steps=2"])], env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads(r.stdout.strip().splitlines()[-1])["finished"] is True
    return {"base": base, "env": env, "root": root, "ckpt": run / "latest.pt"}


# ------------------------------------------------------------------------ (a) plugin end to end

@pytest.mark.slow
def test_plugin_dataset_trains_and_evaluates_end_to_end(world):
    from featrecon.evaluation.depth_eval import evaluate_depth_checkpoint
    from featrecon.evaluation.vo_eval import evaluate_vo_checkpoint

    base, env, root, ckpt = world["base"], world["env"], world["root"], str(world["ckpt"])
    cfg = load_checkpoint(world["ckpt"])["config"]
    assert cfg["data"]["dataset"] == "fake_odo" and cfg["data"]["root"] == str(root)  # the root was used

    out = base / "depth"
    r = _cli(["eval-depth", "--checkpoint", ckpt, "--dataset", "fake_odo", "--out", str(out)], env)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads((out / "metrics.json").read_text())
    # the crop comes from the plugin's eval_crop capability; every frame t+1 of the sequence is evaluated
    assert res["dataset"] == "fake_odo" and res["crop"] == "garg" and res["n_images"] == FRAMES - 1
    # the same frames read by the built-in loader give the same numbers: the plugin's data was evaluated
    ref = evaluate_depth_checkpoint(ckpt, dataset="kitti_odometry", overrides=["data.test_sequences=['00']"],
                                    out_dir=base / "depth_builtin", num_workers=0, progress=False)
    assert ref["crop"] == "garg"
    for cap in ("cap50", "cap80"):
        for m in ("abs_rel", "rmse", "a1"):
            assert res[cap][m] == pytest.approx(ref[cap][m], rel=1e-6), (cap, m)

    out = base / "vo"
    r = _cli(["eval-vo", "--checkpoint", ckpt, "--dataset", "fake_odo", "--data-root", str(root),
              "--out", str(out)], env)
    assert r.returncode == 0, r.stderr[-3000:]
    rep = json.loads((out / "vo_metrics.json").read_text())["00"]
    assert rep["n_frames"] == FRAMES and rep["n_segments"] >= 1 and np.isfinite(rep["t_err"])
    ref = evaluate_vo_checkpoint(ckpt, dataset="kitti_odometry", sequences=["00"], out_dir=base / "vo_builtin",
                                 num_workers=0, progress=False)
    np.testing.assert_allclose(read_poses(out / "00.txt"), read_poses(base / "vo_builtin" / "00.txt"), atol=1e-6)
    assert rep["t_err"] == pytest.approx(ref["sequences"]["00"]["t_err"], rel=1e-5)


@pytest.mark.slow
def test_plugin_layout_detection_needs_a_choice_and_keeps_the_checkpoints_dataset(world):
    base, env, root, ckpt = world["base"], world["env"], world["root"], str(world["ckpt"])
    # two registered layouts match the folder: the user must choose
    r = _cli(["train", "--out", str(base / "ambiguous"), "--data-root", str(root), *_sets(TINY)], env)
    line = _error_line(r.stderr)
    assert r.returncode == 2 and str(root) in line and "fake_odo, kitti_odometry" in line
    assert "--set data.dataset=" in line and not (base / "ambiguous").exists()
    # a root without --dataset is read as the checkpoint's dataset when the folder looks like it
    out = base / "depth_root_only"
    r = _cli(["eval-depth", "--checkpoint", ckpt, "--data-root", str(root), "--out", str(out)], env)
    assert r.returncode == 0, r.stderr[-3000:]
    assert json.loads((out / "metrics.json").read_text())["dataset"] == "fake_odo"


# ------------------------------------------------------------------------ (b) missing capabilities

@pytest.mark.slow
def test_plugin_dataset_without_poses_is_refused_by_eval_vo(world):
    base, env, ckpt = world["base"], world["env"], str(world["ckpt"])
    r = _cli(["eval-vo", "--checkpoint", ckpt, "--dataset", "fake_plain", "--out", str(base / "vo_plain")], env)
    assert r.returncode == 2
    assert _error_line(r.stderr) == ("error: data.dataset=fake_plain: command eval-vo needs ground-truth poses; "
                                     "this dataset has none (datasets with poses: fake_odo, kitti_odometry, "
                                     "synthetic)")
    assert not (base / "vo_plain").exists()


@pytest.mark.slow
def test_unknown_dataset_lists_the_registered_ones(world, capsys):
    # in this process the plugin is not installed: fake_odo is unknown, the message names what is registered
    for command in ("eval-depth", "eval-vo"):
        rc = main([command, "--checkpoint", str(world["ckpt"]), "--dataset", "kitt_raw"])
        line = _error_line(capsys.readouterr().err)
        assert rc == 2 and "unknown dataset 'kitt_raw'" in line and "did you mean 'kitti_raw'" in line
        assert "known: kitti_odometry, kitti_raw, posed_rgbd, synthetic, tum" in line


def test_capability_messages_and_defaults():
    ds = load_plugins(warn=False).datasets
    with pytest.raises(ConfigError) as e:
        require(ds, "tum", "poses", "eval-vo")
    assert str(e.value) == ("data.dataset=tum: command eval-vo needs ground-truth poses; this dataset has none "
                            "(datasets with poses: kitti_odometry, synthetic)")
    with pytest.raises(ConfigError, match=r"^data\.dataset=kitti_raw: command eval-vo needs ground-truth poses"):
        require(ds, "kitti_raw", "poses", "eval-vo")
    with pytest.raises(ConfigError, match=r"command train needs training samples .*serves the pair schema "
                                          r"\(datasets of the triplet schema: kitti_odometry, kitti_raw, synthetic\)"):
        require(ds, "posed_rgbd", "triplet", "train")
    assert require(ds, "kitti_raw", "depth_gt", "eval-depth").eval_crop == "garg"
    assert capabilities(ds, "synthetic").eval_crop == "none" and not capabilities(ds, "synthetic").reads_root

    class Plain:
        @hookimpl
        def featrecon_register_datasets(self, registry):
            registry.add("plain", lambda cfg, split: None)
            registry.add("as_dict", lambda cfg, split: None, capabilities={"poses": True, "stereo": True})

    class Bad:
        @hookimpl
        def featrecon_register_datasets(self, registry):
            registry.add("bad", lambda cfg, split: None, capabilities=DatasetCapabilities(schema="quad"))

    plugins = load_plugins(extra=[("plain", Plain()), ("bad", Bad())], autoload=False, warn=False)
    assert "bad" not in plugins.datasets
    assert capabilities(plugins, "plain") == DEFAULT
    assert DEFAULT.schema == "triplet" and DEFAULT.splits == ("train", "val", "test")
    assert not (DEFAULT.poses or DEFAULT.stereo or DEFAULT.depth_gt or DEFAULT.metric_scale)
    assert DEFAULT.eval_crop == "none" and DEFAULT.detect is None
    assert capabilities(plugins, "as_dict").poses is True
    assert any("schema must be one of triplet, pair" in f.error for f in plugins.failures)
    with pytest.raises(ConfigError, match="this dataset has none"):
        require(plugins, "plain", "depth_gt", "eval-depth")


def test_default_crop_follows_the_capability():
    from featrecon.config import Config
    from featrecon.evaluation.depth_eval import default_crop

    class Garg:
        @hookimpl
        def featrecon_register_datasets(self, registry):
            registry.add("lidar_drives", lambda cfg, split: None, capabilities=DatasetCapabilities(eval_crop="garg"))

    plugins = load_plugins(extra=[("garg", Garg())], autoload=False, warn=False)
    cfg = Config()
    cfg.data.dataset = "lidar_drives"
    assert default_crop(cfg, registry=plugins) == "garg"
    cfg.eval.crop = "none"  # a "garg" dataset uses the configured crop
    assert default_crop(cfg, registry=plugins) == "none"


# ------------------------------------------------------------------------ (c) --data-root detection

@pytest.fixture
def layouts(tmp_path):
    """Minimal folders of each built-in layout (what the loaders' docstrings describe)."""
    d = {}
    raw = tmp_path / "raw"
    (raw / "2011_09_26" / "2011_09_26_drive_0001_sync" / "image_02" / "data").mkdir(parents=True)
    (raw / "2011_09_26" / "calib_cam_to_cam.txt").write_text("")
    d["kitti_raw"] = raw
    odo = tmp_path / "odometry"
    (odo / "sequences" / "00" / "image_2").mkdir(parents=True)
    d["kitti_odometry"] = odo
    posed = tmp_path / "posed"  # a scene two folders down, no format.json
    (posed / "indoor" / "scene0").mkdir(parents=True)
    (posed / "indoor" / "scene0" / "views.txt").write_text("# name rgb depth fx fy cx cy T\n")
    d["posed_rgbd"] = posed
    marker = tmp_path / "pseudo"  # what export-pseudo-gt writes first-level: the format marker
    marker.mkdir()
    (marker / "format.json").write_text(json.dumps({"format": "featrecon-posed-rgbd", "version": 1}))
    d["posed_marker"] = marker
    tum = tmp_path / "tum"
    seq = tum / "rgbd_dataset_freiburg1_xyz"
    seq.mkdir(parents=True)
    for name in ("rgb.txt", "depth.txt", "groundtruth.txt"):
        (seq / name).write_text("# timestamp\n")
    d["tum"] = tum
    (tmp_path / "empty").mkdir()
    d["empty"] = tmp_path / "empty"
    return d


def test_each_layout_is_detected(layouts):
    ds = load_plugins(warn=False).datasets
    expect = {"kitti_raw": "kitti_raw", "kitti_odometry": "kitti_odometry", "posed_rgbd": "posed_rgbd",
              "posed_marker": "posed_rgbd", "tum": "tum"}
    for key, name in expect.items():
        assert detect_layouts(ds, layouts[key]) == [name], key
        cfg = load_config(None, [], updates={"data": {"root": str(layouts[key])}})
        assert cfg.data.dataset == "synthetic"  # the default, not a choice
        assert resolve_dataset(ds, cfg.data, dataset_explicit=False, root_explicit=True) == name
        assert cfg.data.dataset == name
    assert detect_layouts(ds, layouts["empty"]) == []


def _train_error(capsys, *args):
    rc = main(["train", *args, *_sets(TINY + ["train.steps=1"])])
    return rc, _error_line(capsys.readouterr().err)


def test_train_data_root_errors(layouts, tmp_path, capsys):
    out = tmp_path / "run"
    rc, line = _train_error(capsys, "--out", str(out), "--data-root", str(layouts["empty"]))
    assert rc == 2 and str(layouts["empty"]) in line and "no known dataset layout" in line
    for name in ("kitti_raw", "kitti_odometry", "posed_rgbd", "tum"):
        assert name in line  # the layouts looked for
    rc, line = _train_error(capsys, "--out", str(out), "--data-root", str(layouts["kitti_odometry"]),
                            "--set", "data.dataset=synthetic")
    assert rc == 2 and "data.dataset=synthetic" in line and "data.cache_dir" in line
    assert str(layouts["kitti_odometry"]) in line
    rc, line = _train_error(capsys, "--out", str(out), "--data-root", str(layouts["kitti_raw"]),
                            "--set", "data.dataset=kitti_odometry")
    assert rc == 2 and str(layouts["kitti_raw"]) in line and "data.dataset=kitti_odometry" in line
    assert "it looks like kitti_raw" in line
    rc, line = _train_error(capsys, "--out", str(out), "--data-root", str(layouts["tum"]))  # detected, not trainable
    assert rc == 2 and line.startswith("error: data.dataset=tum: command train needs training samples")
    assert not out.exists()


@pytest.mark.slow
def test_train_data_root_alone_trains_on_the_detected_layout(tiny_synthetic_root, tmp_path, capsys):
    """The bug this replaces: ``train --data-root DIR`` trained on rendered synthetic data and ignored DIR."""
    out, cache = tmp_path / "run", tmp_path / "synthetic_cache"
    rc = main(["train", "--out", str(out), "--data-root", str(tiny_synthetic_root),
               *_sets(TINY + ["train.steps=1", "data.train_sequences=[00]", f"data.cache_dir={cache}"])])
    err = capsys.readouterr().err
    assert rc == 0, err[-3000:]
    assert f"{tiny_synthetic_root} has the kitti_odometry layout" in err
    cfg = load_checkpoint(out / "latest.pt")["config"]
    assert cfg["data"]["dataset"] == "kitti_odometry" and cfg["data"]["root"] == str(tiny_synthetic_root)
    assert not cache.exists()  # nothing was rendered


def test_resolve_dataset_rules(layouts):
    ds = load_plugins(warn=False).datasets
    cfg = load_config(None, ["data.dataset=kitti_raw", f"data.root={layouts['kitti_raw']}"])
    assert resolve_dataset(ds, cfg.data, dataset_explicit=True, root_explicit=True) is None  # matches: kept
    # the current (e.g. a checkpoint's) dataset stays when the folder looks like it, else the folder decides
    assert resolve_dataset(ds, cfg.data, dataset_explicit=False, root_explicit=True) is None
    cfg.data.root = str(layouts["kitti_odometry"])
    assert resolve_dataset(ds, cfg.data, dataset_explicit=False, root_explicit=True) == "kitti_odometry"
    cfg.data.root = str(layouts["empty"] / "nope")
    with pytest.raises(DataError, match="data root not found"):
        resolve_dataset(ds, cfg.data, dataset_explicit=True, root_explicit=True)
    # no root given: nothing to check, but the name must be registered
    cfg = load_config(None, ["data.dataset=kitti_odometry"])
    assert resolve_dataset(ds, cfg.data, dataset_explicit=True, root_explicit=False) is None
    cfg.data.dataset = "nope"
    with pytest.raises(PluginError, match="known: kitti_odometry"):
        resolve_dataset(ds, cfg.data, dataset_explicit=True, root_explicit=False)
