"""The demo driver (featrecon/demo.py): which config it runs, what it inherits, its errors."""
import pytest

from featrecon import demo
from featrecon.config import load_config
from featrecon.errors import ConfigError


def test_demo_quick_inherits_the_demos_prerequisites_and_trains_a_third_as_long():
    assert demo.prerequisites(demo.ROOT / "configs" / "demo_quick.yaml") == demo.prerequisites(demo.CONFIG)
    long, short = load_config(demo.CONFIG), load_config(demo.ROOT / "configs" / "demo_quick.yaml")
    assert long.train.steps == 3 * short.train.steps
    assert long.descriptor == short.descriptor and long.data == short.data and long.model == short.model


def test_prerequisites_follow_the_base_chain_and_a_files_own_list_wins(tmp_path):
    (tmp_path / "a.yaml").write_text("prerequisites:\n  - command: train-descriptor\n    out: d\n")
    (tmp_path / "b.yaml").write_text("base: a.yaml\ntrain:\n  steps: 3\n")
    (tmp_path / "c.yaml").write_text("base: b.yaml\nprerequisites: []\n")
    assert [p["out"] for p in demo.prerequisites(tmp_path / "b.yaml")] == ["d"]
    assert demo.prerequisites(tmp_path / "c.yaml") == []
    (tmp_path / "x.yaml").write_text("base: y.yaml\n")
    (tmp_path / "y.yaml").write_text("base: x.yaml\n")
    with pytest.raises(ConfigError, match="circular 'base:' reference"):
        demo.prerequisites(tmp_path / "x.yaml")
    (tmp_path / "z.yaml").write_text("base: missing.yaml\n")
    with pytest.raises(ConfigError, match=r"missing\.yaml: config file not found"):
        demo.prerequisites(tmp_path / "z.yaml")


@pytest.mark.parametrize("env, args, message", [
    ({}, ["--config", "no_such_demo.yaml"], "no_such_demo.yaml: config file not found"),
    ({"FEATRECON_DEMO_STEPS": "ten"}, [], "FEATRECON_DEMO_STEPS: expected a positive whole number of steps, got 'ten'"),
    ({"FEATRECON_DEMO_STEPS": "0"}, [], "FEATRECON_DEMO_STEPS: expected a positive whole number of steps, got '0'"),
])
def test_bad_demo_input_is_one_line_and_writes_nothing(tmp_path, monkeypatch, capsys, env, args, message):
    monkeypatch.chdir(tmp_path)
    for k, v in env.items():
        monkeypatch.setenv(k, v)
    assert demo.main(args) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {message}") and err.count("\n") == 1
    assert list(tmp_path.iterdir()) == []


@pytest.mark.slow
def test_a_demo_config_runs_end_to_end_into_runs_of_its_name_and_resumes(tmp_path, monkeypatch, capsys):
    """A tiny config on top of configs/demo_quick.yaml: its prerequisite (the descriptor) comes from
    the base chain, every stage runs with the file's own values, and a second run redoes nothing."""
    monkeypatch.chdir(tmp_path)
    monkeypatch.delenv("FEATRECON_DEMO_OUT", raising=False)
    monkeypatch.delenv("FEATRECON_DEMO_STEPS", raising=False)
    (tmp_path / "tiny.yaml").write_text(f"""base: {demo.ROOT / 'configs' / 'demo_quick.yaml'}
data: {{width: 64, height: 32, num_workers: 0, cache_dir: {tmp_path / 'cache'},
        synthetic: {{sequences: 3, test_sequences: 1, frames: 6}}}}
loss: {{options: {{fr: {{cache_mb: 16}}}}}}
train: {{steps: 2, val_every: 0, panel_every: 2, ckpt_every: 2}}
descriptor: {{steps: 3, width: 64, height: 32}}
""")
    assert demo.main(["--config", "tiny.yaml"]) == 0
    out = capsys.readouterr().out
    run = tmp_path / "runs" / "tiny"
    main_cfg = load_config(run / "temporal_feat" / "config.yaml")
    assert main_cfg.train.steps == 2 and main_cfg.feature.weights == "runs/tiny/descriptor/latest.pt"
    assert load_config(run / "descriptor" / "config.yaml").descriptor.steps == 3
    assert (run / "descriptor" / "latest.pt").is_file() and (run / "eval_depth" / "depth_grid.png").is_file()
    assert (run / "eval_vo" / "02_trajectory.png").is_file()
    assert "| cap50 |" in out and "| 02 |" in out
    assert demo.main(["--config", "tiny.yaml"]) == 0
    again = capsys.readouterr().out
    assert "done already: runs/tiny/descriptor" in again and "done already: runs/tiny/temporal_feat" in again
