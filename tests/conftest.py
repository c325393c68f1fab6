import os

import pytest
import torch

# Tests run on 2 cores; keep torch from oversubscribing when pytest runs workers.
torch.set_num_threads(min(2, os.cpu_count() or 1))


@pytest.fixture
def rng():
    return torch.Generator().manual_seed(0)
