import os

import pytest
import torch

# Tests run on 2 cores; keep torch from oversubscribing.
torch.set_num_threads(min(2, os.cpu_count() or 1))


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
