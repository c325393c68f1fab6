import os
import shutil
import tempfile
from pathlib import Path

import pytest
import torch

# Tests run on 2 cores; keep torch from oversubscribing.
torch.set_num_threads(min(2, os.cpu_count() or 1))

# A full run's temporary files peak at about 2 GB (checkpoints of ~100 MB, rendered frames);
# FEATRECON_TEST_MIN_FREE_GB overrides the margin asked for.
MIN_FREE_GB = 3.0


def pytest_configure(config):
    """Stop at once, with one line, when the temporary directory's disk cannot hold a run.

    Without this a full disk shows up as hundreds of ENOSPC errors in fixture set-up.
    """
    raw = os.environ.get("FEATRECON_TEST_MIN_FREE_GB", str(MIN_FREE_GB))
    try:
        need = float(raw)
    except ValueError:
        pytest.exit(f"FEATRECON_TEST_MIN_FREE_GB: expected a number of GB, got {raw!r}", returncode=4)
    where = Path(config.option.basetemp or tempfile.gettempdir())
    while not where.exists():
        where = where.parent
    free = shutil.disk_usage(where).free / 1e9
    if free < need:
        pytest.exit(f"{where}: {free:.1f} GB free, the tests need {need:.1f} GB for their temporary "
                    "files (FEATRECON_TEST_MIN_FREE_GB)", returncode=1)


@pytest.fixture(scope="session", autouse=True)
def _isolated_cache(tmp_path_factory):
    """Synthetic renders of the tests go to a temporary cache, never to ~/.cache."""
    old = os.environ.get("FEATRECON_CACHE")
    os.environ["FEATRECON_CACHE"] = str(tmp_path_factory.mktemp("featrecon_cache"))
    yield
    if old is None:
        os.environ.pop("FEATRECON_CACHE", None)
    else:
        os.environ["FEATRECON_CACHE"] = old


@pytest.fixture
def rng():
    return torch.Generator().manual_seed(0)


@pytest.fixture(scope="session")
def tiny_synthetic_root(tmp_path_factory):
    """2 sequences x 8 frames at 128x40, KITTI odometry layout (with depth_2/depth_3)."""
    from featrecon.data.synthetic import render_dataset

    root = tmp_path_factory.mktemp("tiny_synth")
    return render_dataset(root, sequences=2, frames=8, width=128, height=40, seed=0, workers=1)
