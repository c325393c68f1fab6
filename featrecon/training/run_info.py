"""What every run directory records: version, git commit, command line, resolved config."""
from __future__ import annotations

import json
import os
import platform
import subprocess
import sys
import time
from pathlib import Path

import torch

from featrecon import __version__
from featrecon.config import Config, dump_yaml
from featrecon.io import atomic_write_text


def git_commit() -> str | None:
    """The commit of the featrecon source tree, when it is a git checkout."""
    here = Path(__file__).resolve().parent
    try:
        r = subprocess.run(["git", "-C", str(here), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5)
        if r.returncode != 0:
            return None
        dirty = subprocess.run(["git", "-C", str(here), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=5).stdout.strip()
        return r.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return None


def write_run_info(run_dir: str | os.PathLike, cfg: Config, kind: str, extra: dict | None = None) -> None:
    """Write ``config.yaml`` and ``run.json`` (appending this invocation to its history)."""
    run_dir = Path(run_dir)
    atomic_write_text(run_dir / "config.yaml", dump_yaml(cfg))
    info_path = run_dir / "run.json"
    history = []
    if info_path.exists():
        try:
            history = json.loads(info_path.read_text()).get("invocations", [])
        except (OSError, ValueError):
            history = []
    history.append({
        "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        "command": [os.path.basename(sys.argv[0])] + sys.argv[1:],
        "cwd": os.getcwd(),
        # CPU results depend on it: another thread count sums in another order
        "torch_threads": torch.get_num_threads(),
        **(extra or {}),
    })
    info = {"kind": kind, "featrecon_version": __version__, "git_commit": git_commit(),
            "torch_version": torch.__version__, "python": platform.python_version(),
            "host": platform.node(), "invocations": history}
    atomic_write_text(info_path, json.dumps(info, indent=2) + "\n")
