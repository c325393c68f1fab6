"""Dataset registry, build_dataset, the seeded DataLoader and `featrecon prepare`."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from torch.utils.data import Dataset

from featrecon.cli import main as cli_main
from featrecon.config import Config, DataConfig
from featrecon.data.kitti.odometry import KittiOdometry
from featrecon.data.kitti.raw import KittiRaw
from featrecon.data.loader import build_dataset, make_dataloader
from featrecon.data.schema import PREPARED_MANIFEST, validate_sample
from featrecon.errors import ConfigError, DataError, PluginError
from featrecon.plugins import load_plugins
from test_kitti_odometry import H0 as OH0, W0 as OW0, make_odometry
from test_kitti_raw import TEST_DRIVE, make_raw


@pytest.fixture(scope="module")
def plugins():
    return load_plugins(autoload=False)


@pytest.fixture
def odo(tmp_path):
    return make_odometry(tmp_path / "odo", seqs=(("00", 5), ("01", 3)))


def test_core_datasets_registered(plugins):
    assert {"synthetic", "kitti_raw", "kitti_odometry", "posed_rgbd", "tum"} <= set(plugins.datasets.names())
    assert plugins.datasets.get("kitti_raw").source == "featrecon"


def test_build_dataset_splits(odo, plugins):
    cfg = DataConfig(dataset="kitti_odometry", root=str(odo), width=64, height=32,
                     train_sequences=["00"], test_sequences=["01"])
    train = build_dataset(cfg, "train", plugins=plugins)
    assert isinstance(train, KittiOdometry) and train.sequences == ["00"] and len(train) == 4
    assert "depth_gt" not in train[0]
    for split in ("val", "test"):
        ds = build_dataset(Config(data=cfg), split, plugins=plugins)
        assert ds.sequences == ["01"] and "depth_gt" in ds[0]
    assert build_dataset(cfg, "train", plugins=plugins, depth_gt=True)[0]["depth_gt"].shape == (1, OH0, OW0)
    with pytest.raises(ConfigError, match="split"):
        build_dataset(cfg, "training", plugins=plugins)
    with pytest.raises(ConfigError, match="data.root"):
        build_dataset(DataConfig(dataset="kitti_odometry"), "train", plugins=plugins)
    with pytest.raises(PluginError, match="kitti_odometri"):
        build_dataset(DataConfig(dataset="kitti_odometri"), "train", plugins=plugins)
    with pytest.raises(DataError, match=r"sequence\(s\) 02, 03, 04, 05, 06, 07, 08 not found"):  # default 00-08
        build_dataset(DataConfig(dataset="kitti_odometry", root=str(odo)), "train", plugins=plugins)


@pytest.mark.slow
def test_build_synthetic_renders_once_and_splits(tmp_path, plugins, monkeypatch):
    from featrecon.config import SyntheticConfig

    cfg = DataConfig(dataset="synthetic", cache_dir=str(tmp_path / "cache"), width=64, height=32,
                     synthetic=SyntheticConfig(sequences=3, frames=3, test_sequences=1))
    train = build_dataset(cfg, "train", plugins=plugins)
    assert train.sequences == ["00", "01"] and len(train) == 4 and "depth_gt" not in train[0]
    val = build_dataset(cfg, "val", plugins=plugins)
    assert val.sequences == ["02"] and val.root == train.root
    s = val[0]
    validate_sample(s, "synthetic val")
    assert s["meta"]["dataset"] == "synthetic" and s["ref"].shape == (3, 32, 64) and "depth_gt" in s
    assert len(list((tmp_path / "cache").glob("synth_*"))) == 1  # rendered once, reused
    monkeypatch.setenv("FEATRECON_CACHE", str(tmp_path / "env"))
    cfg.cache_dir = ""
    assert build_dataset(cfg, "test", plugins=plugins).root.parent == tmp_path / "env" / "synthetic"


def test_build_kitti_raw_test_split(tmp_path, plugins):
    raw = make_raw(tmp_path / "raw")
    split = tmp_path / "split.txt"
    split.write_text("2011_09_26/2011_09_26_drive_0002_sync 0000000070 l\n")
    ds = build_dataset(DataConfig(dataset="kitti_raw", root=str(raw), split=str(split)), "test", plugins=plugins)
    assert isinstance(ds, KittiRaw) and len(ds) == 1 and ds[0]["meta"]["sequence"] == TEST_DRIVE


class _Index(Dataset):
    def __init__(self, n):
        self.n = n

    def __len__(self):
        return self.n

    def __getitem__(self, i):
        return {"i": i, "r": float(np.random.random()), "worker": torch.utils.data.get_worker_info().id
                if torch.utils.data.get_worker_info() else -1}


def _order(loader):
    return [int(v) for b in loader for v in b["i"]]


def test_dataloader_seeded_order():
    a = _order(make_dataloader(_Index(40), 4, shuffle=True, seed=3))
    b = _order(make_dataloader(_Index(40), 4, shuffle=True, seed=3))
    c = _order(make_dataloader(_Index(40), 4, shuffle=True, seed=4))
    assert a == b and a != c and sorted(a) == list(range(40))
    assert _order(make_dataloader(_Index(10), 4, shuffle=False, seed=0)) == list(range(8))  # drop_last
    with pytest.raises(ConfigError, match="fewer than the batch size"):
        make_dataloader(_Index(3), 4)


def test_dataloader_workers_seed_numpy_per_worker():
    def run(seed):
        dl = make_dataloader(_Index(16), 2, shuffle=True, seed=seed, num_workers=2)
        assert dl.persistent_workers and dl.prefetch_factor == 2
        return [(int(i), float(r), int(w)) for b in dl for i, r, w in zip(b["i"], b["r"], b["worker"])]

    x, y = run(7), run(7)
    assert x == y  # order and per-worker numpy draws reproducible
    by_worker = {w: [r for _, r, ww in x if ww == w] for w in (0, 1)}
    assert by_worker[0] and by_worker[1] and by_worker[0][0] != by_worker[1][0]
    assert [i for i, _, _ in x] == _order(make_dataloader(_Index(16), 2, shuffle=True, seed=7))


def test_dataloader_with_workers_on_real_layout(odo):
    ds = KittiOdometry(odo, ["00", "01"], width=64, height=32)
    batches = list(make_dataloader(ds, 2, shuffle=True, seed=0, num_workers=2))
    assert len(batches) == 3
    b = batches[0]
    assert b["ref"].shape == (2, 3, 32, 64) and b["K"].shape == (2, 3, 3) and b["pose_gt"].shape == (2, 4, 4)
    assert len(b["meta"]["sequence"]) == 2 and b["meta"]["frame"].shape == (2,)


# ------------------------------------------------------------------ prepare

def _compare(a, b):
    for key in ("ref", "live_stereo", "live_temporal"):
        assert a[key].shape == b[key].shape
        assert (a[key] - b[key]).abs().max() <= 1 / 255 + 1e-6, key
    for key in ("K", "K_stereo", "T_ref_to_stereo", "pose_gt"):
        if key in a:
            assert torch.allclose(a[key], b[key], rtol=1e-5, atol=1e-5), key
    if "depth_gt" in a:
        assert torch.equal(a["depth_gt"], b["depth_gt"])
    assert a["meta"] == b["meta"]


def test_prepare_odometry_cache_matches_resizing(odo, tmp_path, capsys):
    cache = tmp_path / "cache"
    args = ["prepare", "--data-root", str(odo), "--dataset", "kitti_odometry", "--width", "96", "--height", "32",
            "--out", str(cache), "--no-progress"]
    assert cli_main(args) == 0
    assert "16 written" in capsys.readouterr().out
    m = json.loads((cache / PREPARED_MANIFEST).read_text())
    assert m["complete"] and m["sizes"]["00"] == [OH0, OW0] and m["source"] == str(odo.resolve())
    direct = KittiOdometry(odo, ["00", "01"], width=96, height=32)
    cached = KittiOdometry(cache, ["00", "01"], width=96, height=32)
    assert len(direct) == len(cached)
    assert not (cache / "sequences" / "00" / "depth_2").exists()
    for i in range(len(direct)):
        _compare(direct[i], cached[i])
        validate_sample(cached[i], "cached")
    assert np.array_equal(direct.poses("00"), cached.poses("00"))
    # resumable: a second run writes nothing new
    assert cli_main(args) == 0
    assert "0 written, 16 already there" in capsys.readouterr().out
    # another size into the same cache is refused
    assert cli_main([a if a != "96" else "64" for a in args]) == 2
    assert "choose another --out" in capsys.readouterr().err


def test_prepare_raw_cache_matches_resizing(tmp_path, capsys):
    raw = make_raw(tmp_path / "raw")
    cache = tmp_path / "cache"
    assert cli_main(["prepare", "--data-root", str(raw), "--dataset", "kitti_raw", "--width", "608",
                     "--height", "160", "--out", str(cache), "--no-progress"]) == 0
    capsys.readouterr()
    for split in ("train", "val"):
        d, c = KittiRaw(raw, split, depth_gt=True), KittiRaw(cache, split, depth_gt=True)
        _compare(d[0], c[0])
    split = tmp_path / "split.txt"
    split.write_text("2011_09_26/2011_09_26_drive_0002_sync 0000000069 l\n")
    d, c = KittiRaw(raw, "test", split_file=str(split)), KittiRaw(cache, "test", split_file=str(split))
    assert (d[0]["ref"] - c[0]["ref"]).abs().max() <= 1 / 255 + 1e-6
    assert torch.allclose(d[0]["K"], c[0]["K"]) and torch.equal(d[0]["depth_gt"], c[0]["depth_gt"])
    assert c[0]["depth_gt"].shape == (1, 375, 1242)


def test_prepare_bad_input_and_incomplete_cache(tmp_path, capsys):
    odo = make_odometry(tmp_path / "odo", seqs=(("00", 3),))
    bad = odo / "sequences" / "00" / "image_3" / "000001.png"
    bad.write_bytes(bad.read_bytes()[:50])
    cache = tmp_path / "cache"
    rc = cli_main(["prepare", "--data-root", str(odo), "--dataset", "kitti_odometry", "--out", str(cache),
                   "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 2 and str(bad) in err and "truncated" in err
    with pytest.raises(DataError, match="incomplete"):
        KittiOdometry(cache, ["00"])
