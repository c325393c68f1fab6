"""Reliability of training runs: SIGKILL at random moments, SIGINT/SIGTERM, disk full, run records, pipes.

Kill and signal tests drive real ``python -m featrecon train`` subprocesses on the built-in
synthetic data (rendered into the test run's temporary FEATRECON_CACHE). Numerical faults are
in test_numerical_faults.py, malformed inputs in test_bad_inputs.py.
"""
import errno
import json
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import featrecon
from featrecon.checkpoint import load_checkpoint, save_checkpoint
from featrecon.cli import main
from featrecon.config import load_config, to_dict
from featrecon.errors import FeatreconError
from featrecon.io import atomic_write_bytes, atomic_write_text

REPO = Path(__file__).resolve().parents[1]
# tiny default-synthetic runs (stereo only: the checkpoint is the depth net + Adam state, ~130 MB)
CLI_SET = ["data.width=96", "data.height=32", "model.encoder=resnet18", "train.batch_size=1", "data.num_workers=0",
           "train.log_every=1", "train.val_every=0", "train.panel_every=0", "data.synthetic.sequences=2",
           "data.synthetic.frames=4", "data.synthetic.test_sequences=1", "loss.temporal=false"]


def _sets(items):
    return [a for s in items for a in ("--set", s)]


def _steps(run: Path) -> list[int]:
    return [json.loads(x)["step"] for x in (run / "metrics.jsonl").read_text().splitlines()]


def _temps(run: Path) -> list[Path]:
    return sorted(run.glob(".*.tmp"))


def _error_lines(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith("error:")]


# ---------------------------------------------------------------------------- kill safety

PAUSE_IN_WRITE = Path(__file__).parent / "hooks" / "pause_in_checkpoint_write.py"


def _spawn(run: Path, steps: int, resume: bool, log: Path, extra=(), pause=None) -> subprocess.Popen:
    """``featrecon train`` in a subprocess; ``pause=(n, marker)`` stops it inside its n-th checkpoint
    write (tests/hooks/pause_in_checkpoint_write.py)."""
    launcher = ["-m", "featrecon"] if pause is None else [str(PAUSE_IN_WRITE), str(pause[0]), str(pause[1])]
    args = [sys.executable, *launcher, "train", "--out", str(run)] + (["--resume"] if resume else [])
    args += _sets(CLI_SET + [f"train.steps={steps}", *extra])
    f = open(log, "ab")
    p = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, cwd=REPO)
    f.close()
    return p


def _wait(cond, proc, poll=0.002) -> bool:
    """Poll ``cond()`` until it holds (-> True) or the process exits (-> ``cond()``). No clock: a hung
    process is pytest-timeout's to end (pyproject.toml)."""
    while not cond():
        if proc.poll() is not None:
            return cond()
        time.sleep(poll)
    return True


def _mtime(p: Path) -> int:
    try:
        return p.stat().st_mtime_ns
    except FileNotFoundError:
        return 0


def _n_lines(p: Path) -> int:
    try:
        return p.read_text().count("\n")
    except FileNotFoundError:
        return 0


@pytest.mark.slow
def test_kills_and_signals_never_lose_the_run(tmp_path):
    """One run, stopped five times: SIGKILL inside a checkpoint write (stopped there by a hook, so the
    kill lands in the write by construction), SIGKILL at a random moment after a checkpoint replace,
    SIGKILL mid-run, then SIGINT and SIGTERM (which save a final checkpoint and exit 128+signum). After
    every stop the latest checkpoint loads; ``--resume`` finishes with steps 1..N logged exactly once
    and the checkpoint at step N."""
    seed = random.randrange(1 << 30)
    rnd = random.Random(seed)
    n, run, log = 30, tmp_path / "run", tmp_path / "log.txt"
    ckpt, metrics, paused = run / "latest.pt", run / "metrics.jsonl", tmp_path / "paused"
    writing = lambda: any(run.glob(".latest.pt.*.tmp"))  # noqa: E731 - a checkpoint write in progress
    state = {}
    phases = [  # (what, signal, trigger, random delay after it, train.ckpt_every, pause in write n)
        ("SIGKILL inside the third checkpoint write", signal.SIGKILL, lambda p: _wait(paused.exists, p), 0.0, 1,
         3),
        ("SIGKILL after a replace", signal.SIGKILL, lambda p: _wait(lambda: _mtime(ckpt) != state["t0"], p), 1.5, 1,
         None),
        ("SIGKILL mid-run", signal.SIGKILL, lambda p: _wait(lambda: _n_lines(metrics) > state["base"], p), 1.0, 1,
         None),
        ("SIGINT", signal.SIGINT, lambda p: _wait(lambda: _n_lines(metrics) >= state["base"] + 2, p), 0.0, 1000,
         None),
        ("SIGTERM", signal.SIGTERM, lambda p: _wait(lambda: _n_lines(metrics) >= state["base"] + 2, p), 0.0, 1000,
         None),
    ]
    last_ckpt_step = 0
    for i, (what, sig, trigger, jitter, every, pause_at) in enumerate(phases):
        state.update(t0=_mtime(ckpt), base=_n_lines(metrics))
        p = _spawn(run, n, resume=i > 0, log=log, extra=[f"train.ckpt_every={every}"],
                   pause=None if pause_at is None else (pause_at, paused))
        fired = trigger(p)
        time.sleep(rnd.uniform(0, jitter))
        p.send_signal(sig)
        rc = p.wait()
        tail = f"seed {seed}, {what}: exit {rc}\n{log.read_text()[-3000:]}"
        assert fired, tail
        if sig == signal.SIGKILL:
            assert rc == -signal.SIGKILL, tail
        else:  # a final checkpoint at the last logged step, and the exit code says which signal
            assert rc == 128 + sig, tail
            assert load_checkpoint(ckpt)["step"] == _steps(run)[-1] < n, tail
            assert _steps(run) == list(range(1, _steps(run)[-1] + 1)), tail
        if pause_at is not None:  # killed with half a checkpoint in its temp file: the previous one stands
            assert writing(), tail
            assert load_checkpoint(ckpt, kind="depth_vo")["step"] == pause_at - 1, tail
        if ckpt.exists():  # the latest checkpoint is always complete and loadable
            c = load_checkpoint(ckpt, kind="depth_vo")
            assert last_ckpt_step <= c["step"] <= max(_steps(run), default=0), tail
            assert c["sampler"]["samples"] == c["step"], tail
            last_ckpt_step = c["step"]
    p = _spawn(run, n, resume=True, log=log, extra=["train.ckpt_every=1000"])
    assert p.wait() == 0, f"seed {seed}\n{log.read_text()[-3000:]}"
    assert _steps(run) == list(range(1, n + 1)), seed  # each step logged exactly once across the resumes
    c = load_checkpoint(ckpt, kind="depth_vo")
    assert c["step"] == n and c["sampler"]["samples"] == n
    assert json.loads((run / "summary.json").read_text())["finished"] is True
    assert _temps(run) == []  # temp files of the killed writes were cleaned up on resume
    assert "Traceback" not in log.read_text()
    invocations = json.loads((run / "run.json").read_text())["invocations"]
    assert invocations[-1]["command"][:2] == ["featrecon", "train"] and "--resume" in invocations[-1]["command"]


def test_resume_truncation_drops_later_and_cut_log_lines(tmp_path):
    """A log written by a killed process: records after the checkpoint step and a half-written line go."""
    from featrecon.training.run_dir import truncate_jsonl
    log = tmp_path / "metrics.jsonl"
    log.write_text("".join(json.dumps({"step": i, "loss": 1.0 / i}) + "\n" for i in range(1, 6)) + '{"step": 6, "lo')
    truncate_jsonl(log, 3)
    assert [json.loads(x)["step"] for x in log.read_text().splitlines()] == [1, 2, 3]
    truncate_jsonl(log, 0)  # a fresh start (no checkpoint yet) keeps nothing
    assert log.read_text() == ""


# ---------------------------------------------------------------------------- disk full

def _enospc(*args, **kwargs):
    raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


class _HalfWriter:
    """A file object that writes half of what it is given, then fails like a full disk."""

    def __init__(self, f):
        self._f = f

    def write(self, data):
        self._f.write(data[: len(data) // 2])
        self._f.flush()
        _enospc()

    def __getattr__(self, name):
        return getattr(self._f, name)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return self._f.__exit__(*exc)


@pytest.mark.parametrize("where", ["write", "fsync", "replace"])
def test_failed_write_keeps_the_previous_file(tmp_path, monkeypatch, where):
    target = tmp_path / "report.json"
    target.write_bytes(b'{"old": 1}\n')
    if where == "write":
        real = os.fdopen
        monkeypatch.setattr(os, "fdopen", lambda *a, **k: _HalfWriter(real(*a, **k)))
    else:
        monkeypatch.setattr(os, where, _enospc)
    with pytest.raises(FeatreconError) as info:
        atomic_write_text(target, '{"new": 2}\n' * 1000)
    msg = str(info.value)
    assert str(target) in msg and "No space left on device" in msg and "previous file kept" in msg
    assert "\n" not in msg
    assert target.read_bytes() == b'{"old": 1}\n'
    assert list(tmp_path.iterdir()) == [target]  # no temp file left behind


def test_atomic_write_gives_normal_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        atomic_write_bytes(tmp_path / "a.bin", b"x")
    finally:
        os.umask(old)
    assert (tmp_path / "a.bin").stat().st_mode & 0o777 == 0o644


def test_failed_checkpoint_write_keeps_the_previous_checkpoint(tmp_path, monkeypatch):
    path = tmp_path / "latest.pt"
    save_checkpoint(path, {"kind": "depth_vo", "step": 1, "models": {"m": {"w": torch.ones(3)}}})
    before = path.read_bytes()
    monkeypatch.setattr(os, "replace", _enospc)
    with pytest.raises(FeatreconError, match="latest.pt: write failed, previous file kept"):
        save_checkpoint(path, {"kind": "depth_vo", "step": 2, "models": {"m": {"w": torch.zeros(3)}}})
    assert path.read_bytes() == before and load_checkpoint(path)["step"] == 1
    assert _temps(tmp_path) == []


def _replace_failing_on(name: str, after: int):
    """An os.replace that raises ENOSPC for destination ``name`` from its ``after``-th call on."""
    real, calls = os.replace, []

    def replace(src, dst, *a, **k):
        if Path(dst).name == name:
            calls.append(dst)
            if len(calls) >= after:
                _enospc()
        return real(src, dst, *a, **k)
    return replace


@pytest.mark.slow
def test_cli_train_stops_with_one_line_when_the_disk_fills(tmp_path, monkeypatch, capfd):
    run = tmp_path / "run"
    monkeypatch.setattr(os, "replace", _replace_failing_on("latest.pt", after=2))
    rc = main(["train", "--out", str(run), *_sets(CLI_SET + ["train.steps=4", "train.ckpt_every=1"])])
    err = capfd.readouterr().err
    assert rc == 2 and "Traceback" not in err
    (line,) = _error_lines(err)
    assert str(run / "latest.pt") in line and "No space left on device" in line
    assert load_checkpoint(run / "latest.pt")["step"] == 1  # the previous good checkpoint
    assert _temps(run) == []


def test_cli_report_write_failure_keeps_the_old_report(tmp_path, monkeypatch, capfd):
    from featrecon.data.kitti.files import write_poses
    t = np.linspace(0, 20, 30)
    poses = np.tile(np.eye(4), (30, 1, 1))
    poses[:, 2, 3] = t
    write_poses(tmp_path / "gt.txt", poses)
    report = tmp_path / "res.json"
    report.write_text("old report\n")
    monkeypatch.setattr(os, "replace", _replace_failing_on("res.json", after=1))
    rc = main(["eval-vo", "--pred", str(tmp_path / "gt.txt"), "--gt", str(tmp_path / "gt.txt"), "--json", str(report)])
    err = capfd.readouterr().err
    (line,) = _error_lines(err)
    assert rc == 2 and str(report) in line and "No space left" in line and "Traceback" not in err
    assert report.read_text() == "old report\n" and _temps(tmp_path) == []


def test_cli_unwritable_log_is_one_line(tmp_path, capfd):
    run = tmp_path / "run"
    (run / "metrics.jsonl").mkdir(parents=True)  # cannot be opened as a file
    rc = main(["train", "--out", str(run), *_sets(CLI_SET + ["train.steps=1"])])
    err = capfd.readouterr().err
    (line,) = _error_lines(err)
    assert rc == 2 and "metrics.jsonl" in line and "Traceback" not in err


# ---------------------------------------------------------------------------- reproducibility

@pytest.fixture
def restore_determinism():
    yield
    torch.use_deterministic_algorithms(False)


@pytest.mark.slow
def test_deterministic_runs_are_bit_identical_and_recorded(tmp_path, capfd, restore_determinism):
    over = CLI_SET + ["train.steps=2", "loss.temporal=true", "train.seed=7"]
    argv = {}
    for name, (np_seed, torch_seed) in {"a": (1, 2), "b": (3, 4)}.items():
        np.random.seed(np_seed)  # leftover global RNG states must not matter
        torch.manual_seed(torch_seed)
        random.seed(np_seed)
        argv[name] = ["train", "--deterministic", "--out", str(tmp_path / name), *_sets(over)]
        assert main(argv[name]) == 0
    capfd.readouterr()
    a, b = load_checkpoint(tmp_path / "a" / "latest.pt"), load_checkpoint(tmp_path / "b" / "latest.pt")
    for net in ("depth_net", "vo_net"):
        assert a["models"][net].keys() == b["models"][net].keys()
        for k in a["models"][net]:
            assert torch.equal(a["models"][net][k], b["models"][net][k]), (net, k)
    assert float(a["models"]["depth_net"]["decoder.top.bias"]) != 0.01  # trained away from its constant init
    losses = lambda r: [{k: v for k, v in json.loads(x).items() if k != "samples_per_s"}  # noqa: E731
                        for x in (tmp_path / r / "metrics.jsonl").read_text().splitlines()]
    assert losses("a") == losses("b") and len(losses("a")) == 2
    # the run directory records version, commit, command line and the resolved config
    info = json.loads((tmp_path / "a" / "run.json").read_text())
    assert info["featrecon_version"] == featrecon.__version__ and info["torch_version"] == torch.__version__
    assert info["invocations"][0]["command"] == ["featrecon", *argv["a"]]
    assert info["invocations"][0]["torch_threads"] == torch.get_num_threads()
    head = subprocess.run(["git", "-C", str(REPO), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode == 0:
        assert info["git_commit"].split("-")[0] == head.stdout.strip()
    stored = load_config(tmp_path / "a" / "config.yaml")
    assert to_dict(stored) == a["config"] == to_dict(load_config(None, over + ["train.deterministic=true"]))


# ---------------------------------------------------------------------------- broken pipe

@pytest.mark.slow
def test_closed_stdout_pipe_is_quiet():
    """`featrecon plugins | head`: the reader leaves early; no BrokenPipeError traceback."""
    p = subprocess.Popen([sys.executable, "-m", "featrecon", "plugins"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                         cwd=REPO)
    p.stdout.close()  # the reader is gone before the command prints (like `| head` after its lines)
    err = p.stderr.read().decode()
    rc = p.wait()
    assert "Traceback" not in err and "BrokenPipe" not in err and "Exception ignored" not in err, err
    assert rc == 1


# every training command: (command, --set items of a tiny run with 2 loader workers, synth args of its data)
_GROUP_RUNS = {
    "train": (["model.encoder=resnet18", "train.batch_size=1", "data.width=96", "data.height=32",
               "loss.temporal=false", "data.synthetic.sequences=2", "data.synthetic.frames=4",
               "data.synthetic.test_sequences=1", "train.val_every=0", "train.panel_every=0", "train.steps=200"],
              None),
    "train-descriptor": (["descriptor.width=96", "descriptor.height=32", "descriptor.batch_size=2",
                          "descriptor.pixels=256", "descriptor.steps=400", "train.val_every=0"],
                         ["--format", "posed_rgbd", "--sequences", "1", "--frames", "6", "--width", "96",
                          "--height", "32"]),
    "train-featdepth": (["data.width=128", "data.height=40", "featdepth.batch_size=2", "featdepth.steps=400",
                         "data.synthetic.sequences=2", "data.synthetic.frames=4", "data.synthetic.test_sequences=1"],
                        None),
}


@pytest.mark.slow
@pytest.mark.parametrize("command", list(_GROUP_RUNS))
@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_process_group_signal_with_loader_workers_checkpoints_and_exits(tmp_path, command, sig):
    """What ``timeout``, Slurm, a container stop and Ctrl-C do: the signal goes to the whole process
    group, DataLoader workers included. Every training command still saves a final checkpoint at its
    last logged step and exits 128 + signum; no worker error, no traceback."""
    sets, synth = _GROUP_RUNS[command]
    run, log = tmp_path / "run", tmp_path / "log.txt"
    args = [sys.executable, "-m", "featrecon", command, "--out", str(run)]
    if synth is not None:
        data = tmp_path / "data"
        subprocess.run([sys.executable, "-m", "featrecon", "synth", "--out", str(data), *synth], cwd=REPO,
                       check=True, capture_output=True)
        args += ["--data-root", str(data)]
    args += _sets(sets + ["data.num_workers=2", "train.log_every=1", "train.ckpt_every=1000"])
    with open(log, "wb") as f:
        p = subprocess.Popen(args, stdout=f, stderr=subprocess.STDOUT, cwd=REPO, start_new_session=True)
    metrics = run / "metrics.jsonl"
    assert _wait(lambda: _n_lines(metrics) >= 3, p), log.read_text()[-3000:]
    os.killpg(p.pid, sig)  # its own process group (start_new_session): the trainer and its loader workers
    rc = p.wait()
    text = log.read_text()
    assert rc == 128 + sig, text[-3000:]
    assert "Traceback" not in text and "DataLoader worker" not in text, text[-3000:]
    c = load_checkpoint(run / "latest.pt")
    assert c["step"] == _steps(run)[-1] < 200, text[-3000:]
    assert not (run / "summary.json").exists()  # written only when a run finishes
    summary = json.loads([ln for ln in text.splitlines() if ln.startswith("{")][-1])  # the command's last stdout line
    assert summary["finished"] is False and summary["step"] == c["step"]


@pytest.mark.slow
def test_test_run_stops_with_one_line_when_the_temp_disk_is_too_small(tmp_path):
    """conftest's start check: a disk with less room than asked for ends the run before collection."""
    def collect(min_free_gb, basetemp):
        env = {**os.environ, "FEATRECON_TEST_MIN_FREE_GB": str(min_free_gb)}
        return subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:cacheprovider",
                               "--basetemp", str(basetemp), str(REPO / "tests" / "test_convergence.py")],
                              cwd=REPO, env=env, capture_output=True, text=True, timeout=120)

    free_gb = shutil.disk_usage(tmp_path).free / 1e9
    r = collect(free_gb * 10 + 1, tmp_path / "bt")
    out = r.stdout + r.stderr
    assert r.returncode == 1, out
    (line,) = [ln for ln in out.splitlines() if "GB free, the tests need" in ln]
    assert f"{tmp_path}: " in line
    assert "collected" not in out
    ok = collect(0, tmp_path / "bt2")
    assert ok.returncode == 0 and "tests collected" in ok.stdout, ok.stdout + ok.stderr
