"""Config: defaults, YAML deltas with bases, --set overrides, strict keys and types."""
import pytest

from featrecon.cli import main
from featrecon.config import Config, from_dict, load_config, to_dict
from featrecon.errors import ConfigError


def test_defaults_follow_the_paper():
    cfg = load_config()
    assert cfg.loss.terms == {"ir": 1.0, "fr": 0.1, "ds": 10.0}
    assert (cfg.data.width, cfg.data.height) == (608, 160)
    assert cfg.train.lr == 1e-3 and cfg.train.betas == [0.9, 0.999] and cfg.train.eps == 1e-8
    assert cfg.loss.out_of_view == "mean"  # no mask; taps outside sample the mean colour (released code)


def test_yaml_delta_base_and_overrides(tmp_path):
    (tmp_path / "base.yaml").write_text("train:\n  steps: 100\n  batch_size: 2\n")
    (tmp_path / "row.yaml").write_text("base: base.yaml\ntrain:\n  steps: 50\nloss:\n  temporal: false\n")
    cfg = load_config(tmp_path / "row.yaml", ["train.lr=1e-4", "loss.weights=[1, 0.2, 5]", "feature.foo=3"])
    assert cfg.train.steps == 50 and cfg.train.batch_size == 2
    assert cfg.loss.temporal is False
    assert cfg.train.lr == pytest.approx(1e-4) and isinstance(cfg.train.lr, float)
    assert cfg.loss.terms == {"ir": 1.0, "fr": 0.2, "ds": 5.0}  # the shorthand for the paper's three
    assert cfg.feature.options == {"foo": 3}
    assert {"train.steps", "train.lr", "loss.temporal"} <= cfg.explicit_keys
    assert "model.decoder" not in cfg.explicit_keys


@pytest.mark.parametrize("text, message", [
    ("train:\n  stepz: 3\n", "unknown config key 'train.stepz' (did you mean 'train.steps'?)"),
    ("trian:\n  steps: 3\n", "unknown config key 'trian' (did you mean 'train'?)"),
    ("train:\n  steps: many\n", "train.steps: expected int"),
    ("data:\n  width: -5\n", "data.width: must be > 0"),
    ("model:\n  decoder: fancy\n", "model.decoder: must be one of bilinear, learnable"),
    ("loss:\n  weights: [1, 2]\n", "loss.weights: expected 3"),
    ("loss:\n  terms: {ir: -1}\n", "loss.terms.ir: must be a non-negative weight"),
    ("loss:\n  terms: {ir: lots}\n", "loss.terms.ir: expected float"),
    ("loss:\n  options: {ir: 3}\n", "loss.options.ir: expected a mapping"),
    ("train: [1, 2]\n", "train: expected a mapping"),
    ("train:\n  steps: [\n", "invalid YAML"),
])
def test_bad_configs_name_the_key(tmp_path, text, message):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(f)
    assert message in str(exc.value)
    assert str(f) in str(exc.value) or "must be" in str(exc.value) or "expected 3" in str(exc.value)


def test_dict_roundtrip_is_strict():
    cfg = load_config(None, ["train.steps=7"])
    assert from_dict(to_dict(cfg)) == cfg
    d = to_dict(Config())
    d["model"]["extra"] = 1
    with pytest.raises(ConfigError, match="model.extra"):
        from_dict(d)


def test_cli_config_show(tmp_path, capsys):
    assert main(["config", "show", "--set", "train.steps=42"]) == 0
    out = capsys.readouterr().out
    assert "steps: 42" in out
    assert main(["config", "show", "--set", "train.stepz=42"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["error: unknown config key 'train.stepz' (did you mean 'train.steps'?)"]


def test_string_overrides_keep_their_text():
    cfg = load_config(None, ["data.test_sequences=[09, 10]", "data.train_sequences=00,01", "data.root=007"])
    assert cfg.data.test_sequences == ["09", "10"] and cfg.data.train_sequences == ["00", "01"]
    assert cfg.data.root == "007"


def test_stored_configs_of_earlier_versions_still_load():
    """Checkpoints written before ``loss.mask`` became ``loss.out_of_view`` keep loading."""
    from featrecon.checkpoint import checkpoint_config

    for mask, mode in [(True, "ignore"), (False, "zeros")]:
        stored = to_dict(Config())
        del stored["loss"]["out_of_view"]
        stored["loss"]["mask"] = mask
        assert checkpoint_config({"config": stored}).loss.out_of_view == mode
    stored = to_dict(Config())
    stored["loss"]["masks"] = True  # anything else unknown is still an error
    with pytest.raises(Exception, match="masks"):
        checkpoint_config({"config": stored})


def test_allocator_tuning_applies_once_and_can_be_switched_off():
    """glibc's mallopt accepts the settings (Linux CI); FEATRECON_MALLOC=system leaves them."""
    import os
    import subprocess
    import sys

    code = "from featrecon.runtime import keep_freed_memory as k; a = k(); print(a, k() == a)"
    on = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    env = {**os.environ, "FEATRECON_MALLOC": "system"}
    off = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, env=env).stdout.split()
    assert off == ["False", "True"]
    if sys.platform.startswith("linux"):
        assert on == ["True", "True"]


@pytest.mark.slow
def test_flush_denormal_turns_subnormal_floats_into_zero():
    """x86: with train.flush_denormal (default) a subnormal float reads as 0, without it stays."""
    import platform
    import subprocess
    import sys

    code = ("import torch; from featrecon.config import load_config; from featrecon.runtime import flush_denormals; "
            "x = torch.tensor([1e-39]); on = flush_denormals(load_config().train.flush_denormal); a = float(x * 1.0); "
            "flush_denormals(False); print(on, a, float(x * 1.0))")
    on, flushed, kept = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                                       check=True).stdout.split()
    assert float(kept) == 1e-39 or abs(float(kept) - 1e-39) < 1e-44
    if platform.machine() in ("x86_64", "AMD64"):
        assert on == "True" and float(flushed) == 0.0


def test_loss_terms_merge_entry_by_entry(tmp_path):
    """A file or --set adds or re-weights terms; the defaults' other terms stay."""
    (tmp_path / "row.yaml").write_text("loss:\n  terms: {extra: 2}\n  options: {extra: {k: 1}}\n")
    cfg = load_config(tmp_path / "row.yaml", ["loss.terms.ds=5", "loss.options.extra.j=2"])
    assert cfg.loss.terms == {"ir": 1.0, "fr": 0.1, "ds": 5.0, "extra": 2.0}
    assert cfg.loss.options == {"extra": {"k": 1, "j": 2}}
    assert {"loss.terms.ds", "loss.terms.extra"} <= cfg.explicit_keys
    again = from_dict(to_dict(cfg))
    assert again.loss.terms == cfg.loss.terms and again.loss.options == cfg.loss.options
    # a checkpoint's config written before loss.terms existed reads its weights as the paper's three
    old = to_dict(Config())
    old["loss"].pop("terms")
    old["loss"].pop("options")
    old["loss"]["weights"] = [1.0, 0.0, 3.0]
    assert from_dict(old).loss.terms == {"ir": 1.0, "fr": 0.0, "ds": 3.0}
