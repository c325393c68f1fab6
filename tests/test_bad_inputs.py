"""Bad inputs across the CLI: one ``error:`` line naming the file or key, exit 2, no traceback unless --debug.

A table of malformed configs, data and checkpoints for train, eval-depth, eval-vo, synth,
config show, train-descriptor and match; checkpoints that would execute code on load are
refused without running it; the sources load checkpoints and YAML only in their safe modes.
"""
import ast
import os
import pickle
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import pytest
import torch

from featrecon.checkpoint import save_checkpoint
from featrecon.cli import main
from featrecon.config import load_config, to_dict
from featrecon.data.synthetic import render_dataset
from featrecon.errors import FeatreconError
from featrecon.models.loading import build_networks
from featrecon_plugins.weerasekera.network import WeerasekeraDescriptor

REPO = Path(__file__).resolve().parents[1]
W, H = 96, 32


class Evil:
    """Unpickling this calls ``open(marker, 'w')``: a checkpoint that runs code when loaded."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _truncate(p: Path, keep: float = 0.4) -> None:
    b = p.read_bytes()
    p.write_bytes(b[: int(len(b) * keep)])


@pytest.fixture(scope="module")
def fx(tmp_path_factory):
    """Paths of good and broken data / checkpoints / configs (module scope: built once)."""
    t = tmp_path_factory.mktemp("bad_inputs")
    kitti = render_dataset(t / "kitti", sequences=2, frames=4, width=W, height=H, seed=0, workers=1)
    posed = render_dataset(t / "posed", sequences=2, frames=4, width=W, height=H, seed=0, workers=1,
                           format="posed_rgbd")
    f = {"t": t, "kitti": kitti, "posed": posed, "marker": t / "PWNED"}
    data = ["data.dataset=kitti_odometry", f"data.root={kitti}", "data.train_sequences=['00']",
            "data.test_sequences=['01']", f"data.width={W}", f"data.height={H}"]
    cfg = load_config(None, data + ["model.encoder=resnet18"])
    depth_net, vo_net = build_networks(cfg)
    models = {"depth_net": depth_net.state_dict(), "vo_net": vo_net.state_dict()}
    save_checkpoint(t / "depth.pt", {"kind": "depth_vo", "step": 0, "config": to_dict(cfg), "models": models})
    wrong = load_config(None, data + ["model.encoder=resnet50"])  # stored config disagrees with the weights
    save_checkpoint(t / "mismatch.pt", {"kind": "depth_vo", "step": 0, "config": to_dict(wrong), "models": models})
    save_checkpoint(t / "desc.pt", {"kind": "descriptor", "step": 0, "config": to_dict(cfg),
                                    "models": {"descriptor": WeerasekeraDescriptor().state_dict()}})
    shutil.copy(t / "depth.pt", t / "trunc.pt")
    _truncate(t / "trunc.pt")
    (t / "garbage.pt").write_bytes(os.urandom(4096))
    torch.save([1, 2, 3], t / "list.pt")
    torch.save({"format": "featrecon-checkpoint", "kind": "depth_vo", "x": Evil(f["marker"])}, t / "evil.pt")
    (t / "evil.pkl").write_bytes(pickle.dumps({"format": "featrecon-checkpoint", "x": Evil(f["marker"])}))
    # broken copies of the KITTI-layout data
    for name in ("bad_png", "bad_calib", "bad_poses", "bad_gt"):
        shutil.copytree(kitti, t / name)
    for p in (t / "bad_png" / "sequences" / "00" / "image_2").glob("*.png"):
        _truncate(p)
    calib = t / "bad_calib" / "sequences" / "00" / "calib.txt"
    calib.write_text("".join(ln + "\n" for ln in calib.read_text().splitlines() if not ln.startswith("P3")))
    poses = t / "bad_poses" / "poses" / "00.txt"
    lines = poses.read_text().splitlines()
    poses.write_text("\n".join(lines[:2] + ["1 0 0 0 0 1 0"] + lines[3:]) + "\n")
    for p in (t / "bad_gt" / "sequences" / "01" / "depth_2").glob("*.png"):
        _truncate(p)
    shutil.copytree(posed, t / "bad_posed")
    for p in (t / "bad_posed").rglob("rgb/*.png"):
        _truncate(p)
    gt = kitti / "poses" / "00.txt"
    rows = gt.read_text().splitlines()
    for name, bad in (("short", "1 2 3"), ("word", rows[2].replace(rows[2].split()[3], "x", 1)),
                      ("nan", " ".join(["nan"] * 12))):
        (t / f"pose_{name}.txt").write_text("\n".join(rows[:2] + [bad] + rows[3:]) + "\n")
    (t / "syntax.yaml").write_text("train:\n  steps: [1, 2\n")
    (t / "unknown.yaml").write_text("train:\n  stpes: 10\n")
    (t / "wrongtype.yaml").write_text("train:\n  lr: fast\n")
    (t / "bad.pfm").write_bytes(b"PF\n96 32\n-1.0\n" + bytes(100))
    for name in ("resume_trunc", "resume_evil"):
        (t / name).mkdir()
    shutil.copy(t / "trunc.pt", t / "resume_trunc" / "latest.pt")
    shutil.copy(t / "evil.pt", t / "resume_evil" / "latest.pt")
    (t / "desc_resume").mkdir()
    shutil.copy(t / "depth.pt", t / "desc_resume" / "latest.pt")
    # calibrations that parse but describe no camera / no stereo pair
    for name in ("zero_focal", "no_baseline"):
        shutil.copytree(kitti, t / name)
        path = t / name / "sequences" / "00" / "calib.txt"
        rows = {ln.split(":")[0]: ln for ln in path.read_text().splitlines()}
        if name == "zero_focal":
            vals = rows["P2"].split()
            rows["P2"] = " ".join([vals[0], "0"] + vals[2:])
        else:
            rows["P3"] = rows["P2"].replace("P2:", "P3:")
        path.write_text("\n".join(rows.values()) + "\n")
    (t / "a_file").write_text("not a folder\n")
    (t / "a_dir").mkdir()
    f["data"] = [a for s in data if not s.startswith("data.root=") for a in ("--set", s)]
    f["data"] += ["--data-root", str(kitti)]
    return f


TINY = ["--set", f"data.width={W}", "--set", f"data.height={H}", "--set", "model.encoder=resnet18",
        "--set", "train.steps=2", "--set", "train.batch_size=1", "--set", "data.num_workers=0",
        "--set", "train.val_every=0", "--set", "train.panel_every=0"]


def _train(f, *extra, root=None, out=None):
    """A tiny train invocation on the fixture data (or on the broken copy ``root``), in a fresh run folder."""
    data = f["data"][:-1] + [str(f["t"] / root)] if root else f["data"]
    run = f["t"] / out if out else Path(tempfile.mkdtemp(dir=f["t"])) / "run"
    return ["train", "--out", str(run), *TINY, *data, *extra]


def _pair(f, root="kitti", frame=1):
    seq = f["t"] / root / "sequences" / "00"
    return ["--left", str(seq / "image_2" / f"{frame:06d}.png"), "--right", str(seq / "image_3" / f"{frame:06d}.png")]


def _p(f, name):
    return str(f["t"] / name)


def _desc(f, *extra):
    return ["train-descriptor", "--data-root", str(f["posed"]), "--out", str(Path(tempfile.mkdtemp(dir=f["t"])) / "d"),
            "--set", "descriptor.steps=1", "--set", "descriptor.width=96", "--set", "descriptor.height=32", *extra]


def _featdepth(f, *extra):
    return ["train-featdepth", "--out", str(Path(tempfile.mkdtemp(dir=f["t"])) / "fd"), *f["data"], "--set",
            "featdepth.steps=1", *extra]


def _ck(f, command, *extra):
    return [command, "--checkpoint", _p(f, "depth.pt"), *extra]


def _pose_mode(f, *extra):
    return ["eval-vo", "--pred", str(f["kitti"] / "poses" / "00.txt"), "--gt", str(f["kitti"] / "poses" / "00.txt"),
            *extra]


def _images(f):
    return str(f["kitti"] / "sequences" / "01" / "image_2")


# (id, argv(f), needles(f): strings the error line must contain)
CASES = [
    # ------------------------------------------------------------ config show
    ("config-unknown-key", lambda f: ["config", "show", "--set", "train.nope=1"], lambda f: ["train.nope"]),
    ("config-wrong-type", lambda f: ["config", "show", "--set", "train.steps=abc"], lambda f: ["train.steps"]),
    ("config-negative-size", lambda f: ["config", "show", "--set", "data.width=-3"], lambda f: ["data.width"]),
    ("config-zero-batch", lambda f: ["config", "show", "--set", "train.batch_size=0"], lambda f: ["train.batch_size"]),
    ("config-val-tail-above-1", lambda f: ["config", "show", "--set", "train.val_tail=1.5"],
     lambda f: ["train.val_tail", "[0, 1]"]),
    ("config-bad-choice", lambda f: ["config", "show", "--set", "model.encoder=resnet7"],
     lambda f: ["model.encoder", "resnet18"]),
    ("config-not-key-value", lambda f: ["config", "show", "--set", "train.steps"], lambda f: ["train.steps"]),
    ("config-yaml-syntax", lambda f: ["config", "show", _p(f, "syntax.yaml")], lambda f: [_p(f, "syntax.yaml") + ":"]),
    ("config-yaml-unknown-key", lambda f: ["config", "show", _p(f, "unknown.yaml")],
     lambda f: [_p(f, "unknown.yaml"), "train.stpes", "train.steps"]),
    ("config-yaml-wrong-type", lambda f: ["config", "show", _p(f, "wrongtype.yaml")],
     lambda f: [_p(f, "wrongtype.yaml"), "train.lr"]),
    ("config-missing-file", lambda f: ["config", "show", _p(f, "nope.yaml")], lambda f: [_p(f, "nope.yaml")]),
    # ------------------------------------------------------------ train: config and plugins
    ("train-unknown-feature", lambda f: _train(f, "--feature", "nope"), lambda f: ["'nope'", "known:", "rgb"]),
    ("train-unknown-dataset", lambda f: _train(f, "--set", "data.dataset=nope"),
     lambda f: ["'nope'", "known:", "kitti_odometry"]),
    ("train-feature-needs-weights", lambda f: _train(f, "--feature", "weerasekera"), lambda f: ["feature.weights"]),
    ("train-unknown-key", lambda f: _train(f, "--set", "train.nope=1"), lambda f: ["train.nope"]),
    ("train-negative-steps", lambda f: _train(f, "--set", "train.steps=-1"), lambda f: ["train.steps"]),
    ("train-missing-config", lambda f: _train(f, "--config", _p(f, "nope.yaml")), lambda f: [_p(f, "nope.yaml")]),
    # ------------------------------------------------------------ train: data
    ("train-truncated-png", lambda f: _train(f, root="bad_png"), lambda f: [_p(f, "bad_png/sequences/00/image_2/")]),
    ("train-calib-missing-key", lambda f: _train(f, root="bad_calib"),
     lambda f: [_p(f, "bad_calib/sequences/00/calib.txt"), "P3"]),
    ("train-pose-bad-line", lambda f: _train(f, root="bad_poses"), lambda f: [_p(f, "bad_poses/poses/00.txt") + ":3"]),
    ("train-missing-root", lambda f: _train(f, root="nope"), lambda f: [_p(f, "nope")]),
    # ------------------------------------------------------------ train: checkpoints
    ("train-init-from-descriptor", lambda f: _train(f, "--set", f"train.init_from={_p(f, 'desc.pt')}"),
     lambda f: [_p(f, "desc.pt"), "descriptor"]),
    ("train-init-from-truncated", lambda f: _train(f, "--set", f"train.init_from={_p(f, 'trunc.pt')}"),
     lambda f: [_p(f, "trunc.pt")]),
    ("train-init-from-garbage", lambda f: _train(f, "--set", f"train.init_from={_p(f, 'garbage.pt')}"),
     lambda f: [_p(f, "garbage.pt")]),
    ("train-init-from-missing", lambda f: _train(f, "--set", f"train.init_from={_p(f, 'nope.pt')}"),
     lambda f: [_p(f, "nope.pt"), "not found"]),
    ("train-init-from-other-encoder",
     lambda f: _train(f, "--set", f"train.init_from={_p(f, 'depth.pt')}", "--set", "model.encoder=resnet50"),
     lambda f: [_p(f, "depth.pt"), "do not fit"]),
    ("train-resume-truncated", lambda f: _train(f, "--resume", out="resume_trunc"),
     lambda f: [_p(f, "resume_trunc/latest.pt")]),
    ("train-feature-weights-depth-ckpt",
     lambda f: _train(f, "--feature", "weerasekera", "--set", f"feature.weights={_p(f, 'depth.pt')}"),
     lambda f: [_p(f, "depth.pt"), "descriptor"]),
    ("train-feature-weights-truncated",
     lambda f: _train(f, "--feature", "weerasekera", "--set", f"feature.weights={_p(f, 'trunc.pt')}"),
     lambda f: [_p(f, "trunc.pt")]),
    # ------------------------------------------------------------ eval-depth
    ("eval-depth-descriptor", lambda f: ["eval-depth", "--checkpoint", _p(f, "desc.pt")],
     lambda f: [_p(f, "desc.pt"), "depth_vo"]),
    ("eval-depth-truncated", lambda f: ["eval-depth", "--checkpoint", _p(f, "trunc.pt")],
     lambda f: [_p(f, "trunc.pt")]),
    ("eval-depth-garbage", lambda f: ["eval-depth", "--checkpoint", _p(f, "garbage.pt")],
     lambda f: [_p(f, "garbage.pt")]),
    ("eval-depth-not-a-checkpoint", lambda f: ["eval-depth", "--checkpoint", _p(f, "list.pt")],
     lambda f: [_p(f, "list.pt"), "not a featrecon checkpoint"]),
    ("eval-depth-missing", lambda f: ["eval-depth", "--checkpoint", _p(f, "nope.pt")], lambda f: [_p(f, "nope.pt")]),
    ("eval-depth-weights-mismatch", lambda f: ["eval-depth", "--checkpoint", _p(f, "mismatch.pt")],
     lambda f: [_p(f, "mismatch.pt"), "do not fit"]),
    ("eval-depth-truncated-gt", lambda f: ["eval-depth", "--checkpoint", _p(f, "depth.pt"), "--data-root",
                                           _p(f, "bad_gt"), "--out", _p(f, "ed")],
     lambda f: [_p(f, "bad_gt/sequences/01/depth_2/")]),
    ("eval-depth-unknown-key", lambda f: ["eval-depth", "--checkpoint", _p(f, "depth.pt"), "--set", "eval.nope=1"],
     lambda f: ["eval.nope"]),
    # ------------------------------------------------------------ eval-vo
    ("eval-vo-pose-short-line", lambda f: ["eval-vo", "--pred", _p(f, "pose_short.txt"), "--gt",
                                           str(f["kitti"] / "poses" / "00.txt")],
     lambda f: [_p(f, "pose_short.txt") + ":3"]),
    ("eval-vo-pose-non-numeric", lambda f: ["eval-vo", "--gt", _p(f, "pose_word.txt"), "--pred",
                                            str(f["kitti"] / "poses" / "00.txt")],
     lambda f: [_p(f, "pose_word.txt") + ":3"]),
    ("eval-vo-pose-nan", lambda f: ["eval-vo", "--pred", _p(f, "pose_nan.txt"), "--gt",
                                    str(f["kitti"] / "poses" / "00.txt")],
     lambda f: [_p(f, "pose_nan.txt") + ":3"]),
    ("eval-vo-missing-gt", lambda f: ["eval-vo", "--pred", str(f["kitti"] / "poses" / "00.txt"), "--gt",
                                      _p(f, "nope.txt")], lambda f: [_p(f, "nope.txt")]),
    ("eval-vo-descriptor-ckpt", lambda f: ["eval-vo", "--checkpoint", _p(f, "desc.pt")], lambda f: [_p(f, "desc.pt")]),
    ("eval-vo-truncated-ckpt", lambda f: ["eval-vo", "--checkpoint", _p(f, "trunc.pt")], lambda f: [_p(f, "trunc.pt")]),
    # ------------------------------------------------------------ synth
    ("synth-zero-sequences", lambda f: ["synth", "--out", _p(f, "s"), "--sequences", "0"], lambda f: ["sequences"]),
    ("synth-negative-frames", lambda f: ["synth", "--out", _p(f, "s"), "--frames", "-2"], lambda f: ["frames"]),
    ("synth-set-unused", lambda f: ["synth", "--out", _p(f, "s"), "--set", "train.steps=1"], lambda f: ["--set"]),
    # ------------------------------------------------------------ train-descriptor
    ("train-descriptor-missing-root", lambda f: ["train-descriptor", "--data-root", _p(f, "nope"), "--out",
                                                 _p(f, "d1")], lambda f: [_p(f, "nope")]),
    ("train-descriptor-unknown-key", lambda f: ["train-descriptor", "--data-root", str(f["posed"]), "--out",
                                                _p(f, "d2"), "--set", "descriptor.nope=1"],
     lambda f: ["descriptor.nope"]),
    ("train-descriptor-zero-batch", lambda f: ["train-descriptor", "--data-root", str(f["posed"]), "--out",
                                               _p(f, "d3"), "--set", "descriptor.batch_size=0"],
     lambda f: ["descriptor.batch_size"]),
    ("train-descriptor-truncated-png", lambda f: ["train-descriptor", "--data-root", _p(f, "bad_posed"), "--out",
                                                  _p(f, "d4"), "--set", "descriptor.steps=2", "--set",
                                                  "data.num_workers=0", "--set", "descriptor.width=96", "--set",
                                                  "descriptor.height=32"],
     lambda f: [_p(f, "bad_posed/")]),
    ("train-descriptor-resume-depth-ckpt", lambda f: ["train-descriptor", "--data-root", str(f["posed"]), "--out",
                                                      _p(f, "desc_resume"), "--resume"],
     lambda f: [_p(f, "desc_resume/latest.pt"), "descriptor"]),
    # ------------------------------------------------------------ match
    ("match-missing-image", lambda f: ["match", "--left", _p(f, "nope.png"), "--right", _p(f, "nope.png"),
                                       "--features", "rgb", "--out", _p(f, "m")], lambda f: [_p(f, "nope.png")]),
    ("match-truncated-png", lambda f: ["match", *_pair(f, "bad_png"), "--features", "rgb", "--out", _p(f, "m")],
     lambda f: [_p(f, "bad_png/sequences/00/image_2/000001.png")]),
    ("match-calib-missing-key", lambda f: ["match", *_pair(f), "--depth",
                                           str(f["kitti"] / "sequences/00/depth_2/000001.png"), "--calib",
                                           _p(f, "bad_calib/sequences/00/calib.txt"), "--features", "rgb",
                                           "--out", _p(f, "m")],
     lambda f: [_p(f, "bad_calib/sequences/00/calib.txt"), "P3"]),
    ("match-unknown-feature", lambda f: ["match", *_pair(f), "--features", "nope", "--out", _p(f, "m")],
     lambda f: ["'nope'", "known:", "rgb"]),
    ("match-bad-disparity", lambda f: ["match", *_pair(f), "--disparity", _p(f, "bad.pfm"), "--features", "rgb",
                                       "--out", _p(f, "m")], lambda f: [_p(f, "bad.pfm")]),
    # ------------------------------------------------------------ class 1: devices, one check for every command
    ("device-train-gpu", lambda f: _train(f, "--device", "gpu"), lambda f: ["--device=gpu", "cpu, cuda or cuda:N"]),
    ("device-train-set-gpu", lambda f: _train(f, "--set", "train.device=gpu"), lambda f: ["train.device", "'gpu'"]),
    ("device-train-cuda", lambda f: _train(f, "--device", "cuda"), lambda f: ["--device=cuda", "not available"]),
    ("device-eval-depth-cuda", lambda f: _ck(f, "eval-depth", "--device", "cuda"), lambda f: ["--device=cuda"]),
    ("device-eval-depth-gpu", lambda f: _ck(f, "eval-depth", "--device", "gpu"), lambda f: ["--device=gpu"]),
    ("device-eval-vo-cuda", lambda f: _ck(f, "eval-vo", "--device", "cuda:1"), lambda f: ["--device=cuda:1"]),
    ("device-match-cuda", lambda f: ["match", *_pair(f), "--features", "rgb", "--out", _p(f, "m"), "--device",
                                     "cuda"], lambda f: ["--device=cuda"]),
    ("device-export-pseudo-gt", lambda f: _ck(f, "export-pseudo-gt", "--out", _p(f, "pg"), "--device", "cuda"),
     lambda f: ["--device=cuda"]),
    ("device-train-descriptor", lambda f: _desc(f, "--device", "cuda"), lambda f: ["--device=cuda"]),
    ("device-train-featdepth", lambda f: _featdepth(f, "--device", "gpu"), lambda f: ["--device=gpu"]),
    ("device-train-task", lambda f: ["train-task", "featdepth", "--out", _p(f, "tt"), "--device", "gpu"],
     lambda f: ["--device=gpu"]),
    ("device-predict", lambda f: _ck(f, "predict", _images(f), "--out", _p(f, "pr"), "--device", "cuda"),
     lambda f: ["--device=cuda"]),
    ("device-odometry", lambda f: _ck(f, "odometry", _images(f), "--out", _p(f, "od"), "--device", "mps"),
     lambda f: ["--device=mps"]),
    ("device-export", lambda f: _ck(f, "export", "--format", "torchscript", "--out", _p(f, "e.pt"), "--device",
                                    "cuda"), lambda f: ["--device=cuda"]),
    # ------------------------------------------------------------ class 2: numeric options, as config keys are
    ("number-eval-depth-batch", lambda f: _ck(f, "eval-depth", "--batch-size", "0"), lambda f: ["--batch-size", ">= 1"]),
    ("number-eval-vo-batch", lambda f: _ck(f, "eval-vo", "--batch-size", "-1"), lambda f: ["--batch-size", ">= 1"]),
    ("number-export-pseudo-gt-batch", lambda f: _ck(f, "export-pseudo-gt", "--out", _p(f, "pg"), "--batch-size", "0"),
     lambda f: ["--batch-size"]),
    ("number-export-pseudo-gt-depth", lambda f: _ck(f, "export-pseudo-gt", "--out", _p(f, "pg"), "--max-depth",
                                                    "-3"), lambda f: ["--max-depth", "> 0"]),
    ("number-train-vo-lengths", lambda f: _train(f, "--set", "eval.vo_lengths=[-5]"),
     lambda f: ["eval.vo_lengths", "> 0"]),
    ("number-eval-vo-lengths", lambda f: _ck(f, "eval-vo", "--set", "eval.vo_lengths=[-5]"),
     lambda f: ["eval.vo_lengths"]),
    ("number-train-seed", lambda f: _train(f, "--set", "train.seed=-1"), lambda f: ["train.seed", ">= 0"]),
    ("number-descriptor-seed", lambda f: _desc(f, "--set", "descriptor.seed=-2"), lambda f: ["descriptor.seed"]),
    ("number-synth-seed", lambda f: ["synth", "--out", _p(f, "s"), "--seed", "-1"], lambda f: ["--seed", ">= 0"]),
    ("number-match-disp", lambda f: ["match", *_pair(f), "--features", "rgb", "--out", _p(f, "m"), "--max-disp",
                                     "0"], lambda f: ["--max-disp"]),
    ("number-ablate-jobs", lambda f: ["ablate", "--suite", "synthetic_quick", "--out", _p(f, "ab"), "--jobs", "0"],
     lambda f: ["--jobs", ">= 1"]),
    ("number-prepare-width", lambda f: ["prepare", "--data-root", str(f["kitti"]), "--dataset", "kitti_odometry",
                                        "--out", _p(f, "pp"), "--width", "0"], lambda f: ["--width"]),
    ("number-predict-batch", lambda f: _ck(f, "predict", _images(f), "--out", _p(f, "pr"), "--batch-size", "0"),
     lambda f: ["--batch-size"]),
    ("number-odometry-every", lambda f: _ck(f, "odometry", _images(f), "--out", _p(f, "od"), "--every", "0"),
     lambda f: ["--every"]),
    ("number-not-a-number", lambda f: _ck(f, "eval-depth", "--batch-size", "four"), lambda f: ["--batch-size", "four"]),
    # ------------------------------------------------------------ class 3: non-finite numbers
    ("finite-train-lr", lambda f: _train(f, "--set", "train.lr=inf"), lambda f: ["train.lr", "finite"]),
    ("finite-train-weight-decay", lambda f: _train(f, "--set", "train.weight_decay=nan"),
     lambda f: ["train.weight_decay", "finite"]),
    ("finite-descriptor-lr", lambda f: _desc(f, "--set", "descriptor.lr=inf"), lambda f: ["descriptor.lr", "finite"]),
    ("finite-featdepth-lr", lambda f: _featdepth(f, "--set", "featdepth.lr=-inf"), lambda f: ["featdepth.lr"]),
    ("finite-yaml", lambda f: ["config", "show", "--set", "loss.terms.ir=.inf"], lambda f: ["loss.terms.ir"]),
    ("finite-predict-fov", lambda f: _ck(f, "predict", _images(f), "--out", _p(f, "pr"), "--fov", "nan"),
     lambda f: ["--fov"]),
    # ------------------------------------------------------------ class 4: calibration that describes no camera
    ("calib-zero-focal-train", lambda f: _train(f, root="zero_focal"),
     lambda f: [_p(f, "zero_focal/sequences/00/calib.txt"), "'P2'", "describes no camera"]),
    ("calib-zero-focal-eval", lambda f: _ck(f, "eval-vo", "--data-root", _p(f, "zero_focal"), "--sequences", "00"),
     lambda f: [_p(f, "zero_focal/sequences/00/calib.txt"), "'P2'"]),
    ("calib-no-baseline-train", lambda f: _train(f, root="no_baseline"),
     lambda f: [_p(f, "no_baseline/sequences/00/calib.txt"), "'P3'", "no stereo baseline"]),
    # ------------------------------------------------------------ class 5: options a mode would ignore
    ("ignored-eval-vo-pose-set", lambda f: _pose_mode(f, "--set", "eval.vo_lengths=[10,20]"),
     lambda f: ["--set eval.vo_lengths=[10,20]", "pose-file mode"]),
    ("ignored-eval-vo-pose-device", lambda f: _pose_mode(f, "--device", "cpu"), lambda f: ["--device", "checkpoint mode"]),
    ("ignored-eval-vo-pose-batch", lambda f: _pose_mode(f, "--batch-size", "4"), lambda f: ["--batch-size"]),
    ("ignored-plugins-set", lambda f: ["plugins", "--set", "anything=1"], lambda f: ["--set anything=1", "plugins"]),
    ("ignored-prepare-set", lambda f: ["prepare", "--data-root", str(f["kitti"]), "--dataset", "kitti_odometry",
                                       "--out", _p(f, "pp"), "--set", "data.width=3"], lambda f: ["--set data.width=3"]),
    ("ignored-predict-set", lambda f: _ck(f, "predict", _images(f), "--out", _p(f, "pr"), "--set", "data.width=64"),
     lambda f: ["--set data.width=64"]),
    ("ignored-odometry-align", lambda f: _ck(f, "odometry", _images(f), "--out", _p(f, "od"), "--align", "se3"),
     lambda f: ["--align", "--gt"]),
    ("ignored-unknown-flag", lambda f: _ck(f, "eval-depth", "--nope"), lambda f: ["unrecognized arguments: --nope"]),
    ("unknown-task", lambda f: ["train-task", "nope", "--out", _p(f, "tt")], lambda f: ["'nope'", "known:", "depth_vo"]),
    # ------------------------------------------------------------ class 7: messages that say what is wrong
    ("message-out-is-a-file", lambda f: _ck(f, "eval-depth", "--out", _p(f, "a_file")),
     lambda f: [_p(f, "a_file"), "not a folder"]),
    ("message-json-is-a-folder", lambda f: _pose_mode(f, "--json", _p(f, "a_dir")),
     lambda f: [_p(f, "a_dir"), "is a folder"]),
    ("message-synth-out-is-a-file", lambda f: ["synth", "--out", _p(f, "a_file")],
     lambda f: [_p(f, "a_file"), "not a folder"]),
    ("match-truncated-weights", lambda f: ["match", *_pair(f), "--features", "w=weerasekera", "--weights",
                                           f"w={_p(f, 'trunc.pt')}", "--out", _p(f, "m")],
     lambda f: [_p(f, "trunc.pt")]),
]


def _error_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith("error:")]


@pytest.mark.parametrize("argv,needles", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_bad_input_gives_one_error_line(fx, capfd, argv, needles):
    rc = main(argv(fx))
    err = capfd.readouterr().err
    lines = _error_lines(err)
    assert rc == 2, err[-2000:]
    assert len(lines) == 1 and "Traceback" not in err, err[-2000:]
    for needle in needles(fx):
        assert needle in lines[0], (needle, lines[0])


DEBUG = [c for c in CASES if c[0] in ("config-unknown-key", "train-calib-missing-key", "eval-depth-truncated",
                                      "eval-vo-pose-short-line", "synth-zero-sequences",
                                      "train-descriptor-missing-root", "match-missing-image")]


@pytest.mark.parametrize("argv", [c[1] for c in DEBUG], ids=[c[0] for c in DEBUG])
def test_debug_raises_the_error_in_process(fx, argv):
    with pytest.raises(FeatreconError):
        main(argv(fx) + ["--debug"])


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "featrecon", *args], capture_output=True, text=True, cwd=REPO)


@pytest.mark.slow
def test_traceback_only_with_debug_in_a_real_process(fx):
    """`--debug` before or after the command shows the traceback; without it, one line."""
    bad = ["eval-depth", "--checkpoint", _p(fx, "trunc.pt")]
    plain, debug = _cli(*bad), _cli(*bad, "--debug")
    assert plain.returncode == 2 and "Traceback" not in plain.stderr
    assert [ln for ln in plain.stderr.splitlines() if ln.strip()] == _error_lines(plain.stderr)
    line = _error_lines(plain.stderr)[0]
    assert line.startswith(f"error: {_p(fx, 'trunc.pt')}: not a readable checkpoint")
    # the whole message (torch's reason uncut) and what was expected instead
    assert line.endswith("expected a 'depth_vo' checkpoint written by featrecon (torch.save of a dict with "
                         "'format: featrecon-checkpoint', e.g. latest.pt)"), line
    assert debug.returncode != 0 and "Traceback" in debug.stderr and "CheckpointError" in debug.stderr
    with pytest.raises(FeatreconError):  # the global flag, before the command name
        main(["--debug", *bad])


def test_data_error_in_a_loader_worker_is_one_line(fx, capfd):
    """A DataError raised in a DataLoader worker process reaches the user as its own one-line message."""
    rc = main(_train(fx, "--set", "data.num_workers=1", root="bad_png", out="workers"))
    err = capfd.readouterr().err
    lines = _error_lines(err)
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err[-2000:]
    assert lines[0].startswith(f"error: {_p(fx, 'bad_png/sequences/00/image_2/')}")
    assert lines[0].endswith("truncated or corrupt PNG (no IEND chunk)")


# ---------------------------------------------------------------------------- safe loading

EVIL = [
    ("eval-depth-zip", lambda f: ["eval-depth", "--checkpoint", _p(f, "evil.pt")], "evil.pt"),
    ("eval-depth-pickle", lambda f: ["eval-depth", "--checkpoint", _p(f, "evil.pkl")], "evil.pkl"),
    ("train-init-from", lambda f: _train(f, "--set", f"train.init_from={_p(f, 'evil.pt')}"), "evil.pt"),
    ("train-resume", lambda f: _train(f, "--resume", out="resume_evil"), "resume_evil/latest.pt"),
    ("eval-vo", lambda f: ["eval-vo", "--checkpoint", _p(f, "evil.pkl")], "evil.pkl"),
    ("feature-weights", lambda f: _train(f, "--feature", "weerasekera", "--set", f"feature.weights={_p(f, 'evil.pt')}"),
     "evil.pt"),
]


@pytest.mark.slow
@pytest.mark.parametrize("argv,name", [c[1:] for c in EVIL], ids=[c[0] for c in EVIL])
def test_code_executing_checkpoint_is_refused(fx, capfd, argv, name):
    rc = main(argv(fx))
    err = capfd.readouterr().err
    lines = _error_lines(err)
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err[-2000:]
    assert _p(fx, name) in lines[0] and ("refused to load" in lines[0] or "not a readable" in lines[0])
    assert not fx["marker"].exists()  # the payload never ran


@pytest.mark.slow
def test_evil_checkpoint_refusal_names_the_payload(fx, capfd):
    assert main(["eval-depth", "--checkpoint", _p(fx, "evil.pt")]) == 2
    (line,) = _error_lines(capfd.readouterr().err)
    assert "refused to load: not a plain-data checkpoint" in line and re.search(r"GLOBAL \S*open\b", line), line
    assert not fx["marker"].exists()


def _unsafe_calls(source: str) -> list[str]:
    """Unsafe deserialisation calls in Python source: torch.load without weights_only=True, yaml.load & co."""
    found = []
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Attribute):
            base = node.value.id if isinstance(node.value, ast.Name) else None
            if base == "yaml" and node.attr in ("load", "load_all", "unsafe_load", "unsafe_load_all", "full_load",
                                                "full_load_all", "Loader", "UnsafeLoader", "FullLoader"):
                found.append(f"{node.lineno}: yaml.{node.attr}")
            if base in ("pickle", "cPickle", "dill", "marshal") and node.attr in ("load", "loads", "Unpickler"):
                found.append(f"{node.lineno}: {base}.{node.attr}")
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute):
            base = node.func.value.id if isinstance(node.func.value, ast.Name) else None
            kw = {k.arg: k.value for k in node.keywords}
            if base == "torch" and node.func.attr == "load":
                wo = kw.get("weights_only")
                if not (isinstance(wo, ast.Constant) and wo.value is True):
                    found.append(f"{node.lineno}: torch.load without weights_only=True")
            if base in ("np", "numpy") and node.func.attr == "load":
                ap = kw.get("allow_pickle")
                if ap is not None and not (isinstance(ap, ast.Constant) and ap.value is False):
                    found.append(f"{node.lineno}: np.load with allow_pickle")
        if isinstance(node, ast.ImportFrom) and node.module in ("torch", "yaml", "pickle"):
            if any(a.name in ("load", "unsafe_load", "full_load", "loads") for a in node.names):
                found.append(f"{node.lineno}: from {node.module} import load")
    return found


def test_scanner_flags_unsafe_loading():
    bad = ("import torch, yaml, pickle, numpy as np\n"
           "a = torch.load(p)\nb = torch.load(p, weights_only=False)\nc = yaml.load(s, Loader=yaml.Loader)\n"
           "d = pickle.loads(b)\ne = np.load(p, allow_pickle=True)\nfrom torch import load\n")
    assert len(_unsafe_calls(bad)) == 7
    good = "import torch, yaml\na = torch.load(p, map_location='cpu', weights_only=True)\nb = yaml.safe_load(s)\n"
    assert _unsafe_calls(good) == []


def test_sources_only_use_safe_loaders():
    files = sorted((REPO / "featrecon").rglob("*.py")) + sorted((REPO / "featrecon_plugins").rglob("*.py"))
    assert len(files) > 20
    bad = {str(p.relative_to(REPO)): hits for p in files if (hits := _unsafe_calls(p.read_text()))}
    assert bad == {}


# ---------------------------------------------------------------------------- class 6: nothing lost

def _snapshot(folder: Path) -> dict:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _copy(f, name: str) -> Path:
    dst = Path(tempfile.mkdtemp(dir=f["t"])) / name
    shutil.copytree(f["t"] / name if (f["t"] / name).exists() else f[name], dst)
    return dst


def _failing_eval_vo_after_a_good_one(f, out):
    assert main(_ck(f, "eval-vo", "--out", str(out), "--data-root", str(f["kitti"]), "--sequences", "00")) in (0, 1)
    return _ck(f, "eval-vo", "--out", str(out), "--data-root", _p(f, "bad_png"), "--sequences", "00")


def _synth_over_a_dataset(f, out):
    shutil.copytree(f["kitti"], out)
    return ["synth", "--out", str(out), "--sequences", "1", "--frames", "3", "--width", "64", "--height", "24"]


def _resume_on_bad_data(f, out):
    assert main(_train(f, out=str(out.relative_to(f["t"])))) == 0  # a finished 2-step run
    return _train(f, "--resume", "--set", "train.steps=4", root="bad_png", out=str(out.relative_to(f["t"])))


def _eval_depth_into_user_files(f, out):
    out.mkdir(parents=True)
    (out / "notes.txt").write_text("mine\n")
    return _ck(f, "eval-depth", "--out", str(out))


def _match_failing_half_way(f, out):
    assert main(["match", *_pair(f), "--features", "rgb", "--out", str(out)]) == 0
    return ["match", *_pair(f, "bad_png"), "--features", "rgb", "--out", str(out)]


# (id, setup(f, out) -> argv of the failing command, needle of its error line)
OUTPUT_CASES = [
    ("eval-vo-fails-half-way-after-a-good-run", _failing_eval_vo_after_a_good_one, "bad_png/sequences/00/image_2/"),
    ("synth-over-an-existing-dataset", _synth_over_a_dataset, "holds other files"),
    ("train-resume-on-bad-data", _resume_on_bad_data, "bad_png/sequences/00/image_2/"),
    ("eval-depth-into-a-folder-of-user-files", _eval_depth_into_user_files, "holds other files"),
    ("match-fails-after-a-good-run", _match_failing_half_way, "bad_png/sequences/00/image_2/"),
]


@pytest.mark.slow
@pytest.mark.parametrize("setup,needle", [c[1:] for c in OUTPUT_CASES], ids=[c[0] for c in OUTPUT_CASES])
def test_a_failed_command_leaves_every_earlier_file_byte_identical(fx, capfd, setup, needle):
    out = Path(tempfile.mkdtemp(dir=fx["t"])) / "out"
    argv = setup(fx, out)
    before = _snapshot(out)
    assert before  # there was something to lose
    capfd.readouterr()
    rc = main(argv)
    err = capfd.readouterr().err
    lines = _error_lines(err)
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err[-2000:]
    assert needle in lines[0], lines[0]
    assert _snapshot(out) == before
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]  # no temporary folder left behind


def test_a_command_replaces_its_own_earlier_outputs(fx, tmp_path):
    out = tmp_path / "ev"
    args = _pose_mode(fx, "--out", str(out))
    assert main(args) in (0, 1)
    (out / "vo_metrics.md").write_text("stale\n")
    assert main(args) in (0, 1)  # the folder holds eval-vo's outputs: replaced as a whole
    assert (out / "vo_metrics.md").read_text() != "stale\n"
    assert (out / ".featrecon-output").read_text().strip() == "eval-vo"


def test_the_table_has_a_row_per_class_and_command():
    """Count of the bad inputs this file holds (every one asserted clean above)."""
    ids = [c[0] for c in CASES] + [c[0] for c in OUTPUT_CASES] + [c[0] for c in EVIL]
    classes = ("device-", "number-", "finite-", "calib-", "ignored-", "message-")
    assert all(any(i.startswith(c) for i in ids) for c in classes)
    commands = {"train", "eval-depth", "eval-vo", "synth", "train-descriptor", "train-featdepth", "train-task",
                "match", "export-pseudo-gt", "predict", "odometry", "export", "ablate", "prepare", "plugins", "config"}
    argv_commands = set()
    for case in CASES:
        text = case[0]
        argv_commands |= {c for c in commands if f"-{c}" in f"-{text}" or text.startswith(c)}
    assert commands <= argv_commands | {"config"}, commands - argv_commands
    assert len(ids) >= 115, len(ids)
