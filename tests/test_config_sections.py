"""Config sections registered by plugins (``featrecon_register_config_sections``): as strict as the
core's, round trip, --set, the error for a section no plugin registers, and stored configs that
name one (checkpoints) still loading."""
from dataclasses import dataclass, field

import pytest

from featrecon import hookimpl
from featrecon.checkpoint import checkpoint_config
from featrecon.cli import main
from featrecon.config import Config, dump_yaml, from_dict, load_config, to_dict
from featrecon.errors import ConfigError, PluginError
from featrecon.plugins import ConfigSectionRegistry, load_plugins


@dataclass
class Inner:
    depth: int = 2


@dataclass
class ProbeConfig:
    mode: str = "a"  # a | b
    steps: int = 10
    rate: float = 0.5
    names: list[str] = field(default_factory=list)
    flag: bool = False
    inner: Inner = field(default_factory=Inner)


def _even(section):
    if section.steps % 2:
        raise ConfigError(f"probe.steps: must be even, got {section.steps}")


class ProbePlugin:
    @hookimpl
    def featrecon_register_config_sections(self, registry):
        registry.add("probe", ProbeConfig, choices={"mode": ("a", "b")}, positive=("rate",),
                     non_negative=("steps",), validate=_even)


@pytest.fixture(scope="module")
def sections():
    plugins = load_plugins(extra=[("probe", ProbePlugin())], autoload=False)  # featrecon's own load too
    assert not plugins.failures and plugins.config_sections.names()[-1] == "probe"
    return plugins.config_sections


def test_registered_section_reads_files_and_set_like_a_core_one(tmp_path, sections):
    (tmp_path / "c.yaml").write_text("probe:\n  mode: b\n  rate: 1e-3\n  inner: {depth: 4}\n")
    cfg = load_config(tmp_path / "c.yaml", ["probe.steps=4", "probe.names=[09, 10]", "probe.flag=yes"],
                      sections=sections)
    p = cfg.probe
    assert (p.mode, p.steps, p.rate, p.names, p.flag, p.inner.depth) == ("b", 4, 1e-3, ["09", "10"], True, 4)
    assert isinstance(p.rate, float) and {"probe.mode", "probe.steps", "probe.inner.depth"} <= cfg.explicit_keys
    assert load_config(sections=sections).probe == ProbeConfig()
    # round trip: to_dict / from_dict and the YAML dump
    d = to_dict(cfg)
    assert list(d)[-1] == "probe" and d["probe"]["inner"] == {"depth": 4}
    assert from_dict(d, sections=sections) == cfg
    (tmp_path / "dump.yaml").write_text(dump_yaml(cfg))
    again = load_config(tmp_path / "dump.yaml", sections=sections)
    assert again == cfg and again.probe.names == ["09", "10"]
    assert from_dict(d, sections=sections) != Config(sections=sections)


@pytest.mark.parametrize("text, message", [
    ("probe:\n  stepz: 3\n", "unknown config key 'probe.stepz' (did you mean 'probe.steps'?)"),
    ("probe:\n  inner: {dept: 3}\n", "unknown config key 'probe.inner.dept' (did you mean 'probe.inner.depth'?)"),
    ("probe:\n  steps: many\n", "probe.steps: expected int"),
    ("probe:\n  mode: c\n", "probe.mode: must be one of a, b, got 'c'"),
    ("probe:\n  rate: 0\n", "probe.rate: must be > 0"),
    ("probe:\n  steps: -2\n", "probe.steps: must be >= 0"),
    ("probe:\n  steps: 3\n", "probe.steps: must be even"),
    ("probe: 3\n", "probe: expected a mapping"),
    ("prob:\n  steps: 2\n", "unknown config key 'prob' (did you mean 'probe'?)"),
])
def test_registered_section_is_strict(tmp_path, sections, text, message):
    f = tmp_path / "bad.yaml"
    f.write_text(text)
    with pytest.raises(ConfigError) as exc:
        load_config(f, sections=sections)
    assert message in str(exc.value) and "\n" not in str(exc.value)
    with pytest.raises(ConfigError, match="probe.rate: must be > 0"):
        load_config(None, ["probe.rate=-1"], sections=sections)
    with pytest.raises(ConfigError, match="did you mean 'probe.rate'"):
        load_config(None, ["probe.rat=1"], sections=sections)


def test_section_no_plugin_registers_is_one_line_error(tmp_path):
    empty = ConfigSectionRegistry()
    want = "unknown config key 'descriptor' (no installed plugin registers this section)"
    (tmp_path / "c.yaml").write_text("descriptor:\n  steps: 5\n")
    with pytest.raises(ConfigError) as exc:
        load_config(tmp_path / "c.yaml", sections=empty)
    assert str(exc.value) == f"{tmp_path / 'c.yaml'}: {want}"
    with pytest.raises(ConfigError) as exc:
        load_config(None, ["descriptor.steps=5"], sections=empty)
    assert str(exc.value) == want
    assert not hasattr(Config(sections=empty), "descriptor")


def test_stored_config_drops_sections_no_plugin_registers(sections):
    """Checkpoints store the whole config: one written with a plugin section loads without the plugin."""
    stored = to_dict(Config(sections=sections))
    stored["uninstalled"] = {"format": "posed_rgbd", "steps": 2000, "levels": [0, 1, 2]}  # a section of a plugin gone
    cfg = from_dict(stored, sections=sections)
    assert not hasattr(cfg, "uninstalled") and cfg.probe == ProbeConfig()
    plain = from_dict(stored, sections={})
    assert not hasattr(plain, "probe") and not hasattr(plain, "uninstalled")
    assert checkpoint_config({"config": stored}).train.steps == stored["train"]["steps"]
    bad = dict(stored, probe={**stored["probe"], "nope": 1})  # inside a known section: still strict
    with pytest.raises(ConfigError, match="probe.nope"):
        from_dict(bad, sections=sections)
    with pytest.raises(ConfigError, match="extra"):  # an unknown top-level value that is not a section
        from_dict(dict(stored, extra=3), sections=sections)


def test_registry_rejects_bad_sections_and_core_names_are_skipped(capsys):
    reg = ConfigSectionRegistry()
    with pytest.raises(PluginError, match="dataclass"):
        reg.add("x", dict)
    with pytest.raises(PluginError, match="identifier"):
        reg.add("a.b", ProbeConfig)

    @dataclass
    class NoDefault:
        n: int

    with pytest.raises(PluginError, match="needs a default"):
        reg.add("x", NoDefault)
    with pytest.raises(PluginError, match="unknown option 'check'"):
        reg.add("x", ProbeConfig, check=1)
    reg.add("train", ProbeConfig)
    cfg = Config(sections=reg)
    assert "config section 'train'" in capsys.readouterr().err and cfg.train.steps == 200000


def test_installed_plugin_section_descriptor(tmp_path, capsys):
    """The weerasekera plugin's section through the default (cached) lookup and the CLI."""
    cfg = load_config(None, ["descriptor.steps=5"])
    assert cfg.descriptor.steps == 5 and "descriptor.steps" in cfg.explicit_keys
    assert from_dict(to_dict(cfg)) == cfg
    assert main(["config", "show", "--set", "descriptor.steps=7"]) == 0
    assert "descriptor:\n  format: posed_rgbd\n  steps: 7" in capsys.readouterr().out
    assert main(["config", "show", "--set", "descriptor.stepz=7"]) == 2
    assert capsys.readouterr().err.strip() == \
        "error: unknown config key 'descriptor.stepz' (did you mean 'descriptor.steps'?)"
    with pytest.raises(ConfigError, match="descriptor.levels: levels must be in 0..4"):
        load_config(None, ["descriptor.levels=[0, 5]"])
    with pytest.raises(ConfigError, match="descriptor.format: must be one of posed_rgbd, tum, kitti_pseudo"):
        load_config(None, ["descriptor.format=nyu"])


def test_constraints_live_on_the_fields():
    """A field declared with one_of / positive / non_negative is checked like the core's, with no table."""
    from dataclasses import dataclass

    from featrecon.config import field_constraints
    from featrecon.defaults import ModelConfig, non_negative, one_of, positive

    @dataclass
    class Probe2Config:
        mode: str = one_of("a", ("a", "b"))
        rate: float = positive(0.5)
        steps: int = non_negative(0)
        free: int = -3  # no constraint

    assert field_constraints(Probe2Config) == ({"mode": ("a", "b")}, ("rate",), ("steps",))
    assert field_constraints(ModelConfig)[0]["encoder"] == ("resnet50_1by2", "resnet18", "resnet50")

    class Probe2Plugin:
        @hookimpl
        def featrecon_register_config_sections(self, registry):
            registry.add("probe2", Probe2Config)

    secs = load_plugins(extra=[("probe2", Probe2Plugin())], autoload=False, warn=False).config_sections
    for text, msg in (("probe2.mode=c", "probe2.mode: must be one of a, b"), ("probe2.rate=0", "probe2.rate: must be > 0"),
                      ("probe2.steps=-1", "probe2.steps: must be >= 0")):
        with pytest.raises(ConfigError, match=msg):
            load_config(None, [text], sections=secs)
    assert load_config(None, ["probe2.free=-9"], sections=secs).probe2.free == -9
