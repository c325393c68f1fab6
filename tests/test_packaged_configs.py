"""The paper's rows and suites ship inside the package and are found by name."""
import subprocess
import sys
from pathlib import Path

import pytest

from featrecon.ablation.suite import load_suite
from featrecon.config import PACKAGED_CONFIGS, load_config, packaged_configs, resolve_config_path
from featrecon.errors import ConfigError


def test_rows_and_suites_are_inside_the_package():
    import featrecon_configs

    assert PACKAGED_CONFIGS == Path(featrecon_configs.__file__).resolve().parent
    rows = packaged_configs("config")
    for name in ("baseline", "temporal", "full_nyuv2", "baseline2", "depth_feat", "full_depth", "demo"):
        assert rows[name].is_file() and PACKAGED_CONFIGS in rows[name].parents
    assert set(packaged_configs("suite")) == {"synthetic_quick", "synthetic_full", "synthetic_beyond",
                                              "synthetic_converged", "kitti_eigen"}


def test_a_name_loads_like_the_file(tmp_path, monkeypatch):
    by_file = load_config(PACKAGED_CONFIGS / "rows" / "full_nyuv2.yaml")
    monkeypatch.chdir(tmp_path)  # as a pip user: no configs/ folder here
    assert load_config("full_nyuv2") == by_file
    assert load_config("configs/rows/full_nyuv2.yaml") == by_file  # the repository's paths still work
    assert load_suite("synthetic_quick").name == load_suite(PACKAGED_CONFIGS / "ablation" / "synthetic_quick.yaml").name
    with pytest.raises(ConfigError, match=r"basline: config file not found \(packaged names: baseline"):
        resolve_config_path("basline")


@pytest.mark.slow
def test_config_list_command():
    r = subprocess.run([sys.executable, "-m", "featrecon", "config", "list"], capture_output=True, text=True)
    assert r.returncode == 0
    lines = r.stdout.splitlines()
    assert any(ln.split()[:2] == ["baseline", "configs/rows/baseline.yaml"] for ln in lines)
    assert any(ln.split()[:2] == ["synthetic_quick", "configs/ablation/synthetic_quick.yaml"] for ln in lines)
