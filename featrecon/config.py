"""Typed configuration: the core sections' defaults are declared once, with a comment each, in
:mod:`featrecon.defaults` (re-exported here); this module loads, merges, checks and stores them.

YAML files override only the values that differ (a file may name a ``base:`` YAML file
of its own, resolved relative to itself), then ``--set a.b=value`` overrides apply.
Unknown keys are rejected with their path and the nearest valid key; values are
type-checked against the field types of the dataclasses. The resolved config is stored in every
checkpoint as plain types (:func:`to_dict`) and rebuilt with :func:`from_dict`.

Plugins add top-level sections of their own through the ``featrecon_register_config_sections``
hook (:class:`featrecon.plugins.ConfigSectionRegistry`): a dataclass with typed defaults per
section, looked up lazily from the installed plugins (:func:`plugin_sections`, cached) or
given explicitly (``sections=`` of :class:`Config`, :func:`load_config`, :func:`from_dict`).
A registered section is as strict as the core's (unknown keys, types, ``--set NAME.KEY=V``,
round trip, ``cfg.NAME``); a section that no installed plugin registers is an error in a file
or ``--set``, and dropped from a stored config (:func:`from_dict`).

Besides ``base:``, a file may hold ``prerequisites:``, a list of commands that a driver runs
before the job the file configures, inherited through ``base:`` like any key (:func:`read_prerequisites`,
read by :mod:`featrecon.demo`); it is not part of the config.
"""
from __future__ import annotations

import dataclasses
import difflib
import importlib.util
import math
import os
import re
import sys
import typing
from dataclasses import InitVar, dataclass, field
from pathlib import Path
from typing import Any

import yaml

from featrecon.defaults import (DataConfig, EvalConfig, FeatureConfig, LossConfig, ModelConfig,  # noqa: F401
                                SyntheticConfig, TrainConfig)
from featrecon.errors import ConfigError
from featrecon.plugins import plugin_context


@dataclass(eq=False)
class Config:
    """The core sections as fields; each registered plugin section as an attribute of the same kind.

    ``Config(sections=REGISTRY)`` uses those plugin sections (a
    :class:`~featrecon.plugins.ConfigSectionRegistry` or ``{name: dataclass}``) instead of the
    installed plugins' (:func:`plugin_sections`). Equality compares :func:`to_dict`.
    """

    data: DataConfig = field(default_factory=DataConfig)
    model: ModelConfig = field(default_factory=ModelConfig)
    loss: LossConfig = field(default_factory=LossConfig)
    feature: FeatureConfig = field(default_factory=FeatureConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    sections: InitVar[Any] = None

    def __post_init__(self, sections) -> None:
        self._plugin_sections = plugin_sections(sections)
        for name, spec in self._plugin_sections.items():
            setattr(self, name, spec.cls())

    def __eq__(self, other) -> bool:
        return isinstance(other, Config) and to_dict(self) == to_dict(other)

    __hash__ = None  # mutable, like the dataclass it was


# ------------------------------------------------------------- plugin sections

@dataclass(frozen=True)
class SectionSpec:
    """A plugin's config section: its dataclass and the checks :func:`validate` runs on it."""

    name: str
    cls: type
    choices: dict = field(default_factory=dict)
    positive: tuple = ()
    non_negative: tuple = ()
    validate: Any = None
    source: str = ""


_CORE_SECTIONS = tuple(f.name for f in dataclasses.fields(Config))
_default_sections: dict | None = None
_loading = False


def _spec(name: str, value: Any, source: str = "") -> SectionSpec:
    if isinstance(value, SectionSpec):
        return value
    meta = {}
    if hasattr(value, "factory") and hasattr(value, "metadata"):  # a registry entry
        meta, source, value = dict(value.metadata), value.source, value.factory
    choices, positive, non_negative = field_constraints(value) if dataclasses.is_dataclass(value) else ({}, (), ())
    return SectionSpec(name, value, {**choices, **dict(meta.get("choices") or {})},
                       tuple(dict.fromkeys(positive + tuple(meta.get("positive") or ()))),
                       tuple(dict.fromkeys(non_negative + tuple(meta.get("non_negative") or ()))),
                       meta.get("validate"), source)


def plugin_sections(registry: Any = None) -> dict[str, SectionSpec]:
    """``{name: SectionSpec}`` of the plugin config sections.

    ``registry``: a :class:`~featrecon.plugins.ConfigSectionRegistry`, a ``{name: dataclass}``
    dict, or None for the installed plugins' (``plugin_context().config_sections``,
    looked up once and cached). A name that a core section has is skipped with a warning.
    """
    global _default_sections, _loading
    if registry is None:
        if _default_sections is not None:
            return _default_sections
        if _loading:  # a Config built while the plugins themselves load: no plugin sections yet
            return {}
        _loading = True
        try:
            registry = plugin_context().config_sections
        finally:
            _loading = False
        _default_sections = plugin_sections(registry)
        return _default_sections
    if hasattr(registry, "entries"):
        items = [(e.name, e) for e in registry.entries()]
    else:
        items = list(dict(registry).items())
    out = {}
    for name, value in items:
        spec = _spec(name, value)
        if name in _CORE_SECTIONS:
            print(f"warning: config section {name!r} ({spec.source or 'plugin'}) skipped: a core section has "
                  "this name", file=sys.stderr)
            continue
        out[name] = spec
    return out


def _top_fields(cfg: Config) -> dict[str, Any]:
    """Field name -> type of the top level: the core sections, then the plugin sections."""
    return {**_fields(Config), **{n: s.cls for n, s in cfg._plugin_sections.items()}}


# ---------------------------------------------------------------------------- checks

def field_constraints(cls: type, prefix: str = "") -> tuple[dict, tuple, tuple]:
    """``(choices, positive, non_negative)`` of a config dataclass, by dotted key, from its fields'
    metadata (:func:`~featrecon.defaults.one_of`, :func:`~featrecon.defaults.positive`,
    :func:`~featrecon.defaults.non_negative`), nested sections included: the constraints live with
    the fields they constrain."""
    choices: dict = {}
    positive: list = []
    non_negative: list = []
    instance = cls()
    for f in dataclasses.fields(cls):
        key = f"{prefix}{f.name}"
        if "choices" in f.metadata:
            choices[key] = f.metadata["choices"]
        check = f.metadata.get("check")
        (positive if check == "positive" else non_negative if check == "non_negative" else []).append(key)
        value = getattr(instance, f.name)
        if dataclasses.is_dataclass(value):
            c, pos, nn = field_constraints(type(value), f"{key}.")
            choices.update(c)
            positive += pos
            non_negative += nn
    return choices, tuple(positive), tuple(non_negative)


def _core_constraints() -> tuple[dict, tuple, tuple]:
    """:func:`field_constraints` of every core section of :class:`Config`, keys prefixed by the section."""
    choices, positive, non_negative = {}, (), ()
    for f in dataclasses.fields(Config):
        c, p, n = field_constraints(f.default_factory, f"{f.name}.")
        choices, positive, non_negative = {**choices, **c}, positive + p, non_negative + n
    return choices, positive, non_negative


#: the core sections' constraints, read once from their fields
_CHOICES, _POSITIVE, _NON_NEGATIVE = _core_constraints()


def _check_ranges(cfg: Any, choices: dict, positive, non_negative, prefix: str = "") -> None:
    for key, allowed in choices.items():
        if get(cfg, key) not in allowed:
            raise ConfigError(f"{prefix}{key}: must be one of {', '.join(allowed)}, got {get(cfg, key)!r}")
    for key in positive:
        if not get(cfg, key) > 0:
            raise ConfigError(f"{prefix}{key}: must be > 0, got {get(cfg, key)!r}")
    for key in non_negative:
        if get(cfg, key) < 0:
            raise ConfigError(f"{prefix}{key}: must be >= 0, got {get(cfg, key)!r}")


def validate(cfg: Config) -> Config:
    """Check value ranges and choices (the core's, then each plugin section's); raises ConfigError naming the key."""
    _check_ranges(cfg, _CHOICES, _POSITIVE, _NON_NEGATIVE)
    if not cfg.loss.terms:
        raise ConfigError("loss.terms: empty; expected a mapping of loss-term names to weights, e.g. "
                          "{ir: 1, fr: 0.1, ds: 10}")
    for name, w in cfg.loss.terms.items():
        if isinstance(w, bool) or not isinstance(w, (int, float)) or w < 0:
            raise ConfigError(f"loss.terms.{name}: must be a non-negative weight, got {w!r}")
    if len(cfg.train.betas) != 2 or not all(0 <= b < 1 for b in cfg.train.betas):
        raise ConfigError(f"train.betas: expected two numbers in [0, 1), got {cfg.train.betas}")
    if not 1 <= cfg.model.scales <= 4:
        raise ConfigError(f"model.scales: must be 1..4, got {cfg.model.scales}")
    if cfg.model.scales > 1 and cfg.model.decoder != "learnable":
        raise ConfigError(f"model.scales={cfg.model.scales}: needs model.decoder=learnable (got {cfg.model.decoder})")
    if cfg.model.bilinear_score_lr_mult != 1.0 and cfg.model.decoder != "bilinear":
        raise ConfigError(f"model.bilinear_score_lr_mult={cfg.model.bilinear_score_lr_mult}: needs "
                          f"model.decoder=bilinear (the rate of its score layer; got {cfg.model.decoder})")
    if not cfg.model.min_depth < cfg.model.max_depth:
        raise ConfigError(f"model.min_depth: must be below model.max_depth ({cfg.model.max_depth}), "
                          f"got {cfg.model.min_depth}")
    if len(cfg.loss.fill_rgb) != 3 or not all(0 <= c <= 1 for c in cfg.loss.fill_rgb):
        raise ConfigError(f"loss.fill_rgb: expected 3 numbers in [0, 1] (RGB), got {cfg.loss.fill_rgb}")
    if cfg.train.warmup_steps > 0 and cfg.train.schedule == "plateau":
        raise ConfigError("train.warmup_steps: needs train.schedule step or none (the plateau schedule "
                          "decides its rate from validation)")
    if not re.fullmatch(r"cpu|cuda(:\d+)?", cfg.train.device):
        raise ConfigError(f"train.device: expected cpu, cuda or cuda:N, got {cfg.train.device!r}")
    if not 0 <= cfg.train.val_tail <= 1:
        raise ConfigError(f"train.val_tail: expected a fraction of train.steps in [0, 1], got {cfg.train.val_tail}")
    if any(not L > 0 for L in cfg.eval.vo_lengths):
        raise ConfigError(f"eval.vo_lengths: segment lengths in metres must be > 0, got {cfg.eval.vo_lengths}")
    if not (cfg.loss.stereo or cfg.loss.temporal):
        raise ConfigError("loss.stereo and loss.temporal are both false: nothing to reconstruct")
    if cfg.data.synthetic.test_sequences >= cfg.data.synthetic.sequences:
        raise ConfigError("data.synthetic.test_sequences: must be smaller than data.synthetic.sequences")
    for name, spec in cfg._plugin_sections.items():
        section = getattr(cfg, name)
        _check_ranges(section, spec.choices, spec.positive, spec.non_negative, prefix=f"{name}.")
        if spec.validate is not None:
            spec.validate(section)
    return cfg


# ------------------------------------------------------------------- dict <-> config

def _fields(cls) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _nearest(key: str, options, prefix: str = "") -> str:
    close = difflib.get_close_matches(key, list(options), n=1, cutoff=0.5)
    if close:
        return f" (did you mean {prefix + close[0]!r}?)"
    return f" (valid keys under {prefix.rstrip('.') or 'the top level'}: {', '.join(options)})"


def _coerce(value: Any, typ: Any, key: str, where: str, from_text: bool = False) -> Any:
    """Check/convert ``value`` to ``typ``; ``from_text`` allows '1e-3' -> float etc."""
    origin = typing.get_origin(typ)
    if typ is bool:
        if isinstance(value, bool):
            return value
        if from_text and isinstance(value, str) and value.lower() in ("true", "false", "1", "0", "yes", "no"):
            return value.lower() in ("true", "1", "yes")
    elif typ is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        if isinstance(value, float) and value.is_integer():
            return int(value)
        if from_text and isinstance(value, str):
            try:
                return int(float(value)) if float(value).is_integer() else _bad(value, typ, key, where)
            except ValueError:
                pass
    elif typ is float:
        number = None
        if isinstance(value, (int, float)) and not isinstance(value, bool):
            number = float(value)
        elif isinstance(value, str):  # YAML 1.1 reads 1e-3 as a string
            try:
                number = float(value)
            except ValueError:
                pass
        if number is not None:
            if not math.isfinite(number):  # the one finite-number rule: no config value is meant to be inf / nan
                raise ConfigError(f"{where}{key}: expected a finite number, got {value!r}")
            return number
    elif typ is str:
        if isinstance(value, str):
            return value
        if from_text and isinstance(value, (int, float)) and not isinstance(value, bool):
            return str(value)
    elif origin is list:
        (item,) = typing.get_args(typ)
        if from_text and isinstance(value, str):
            value = [v for v in value.replace(",", " ").split()]
        if isinstance(value, (list, tuple)):
            return [_coerce(v, item, f"{key}[{i}]", where, from_text) for i, v in enumerate(value)]
    elif typ is dict or origin is dict:
        if isinstance(value, dict):
            return dict(value)
    return _bad(value, typ, key, where)


def _bad(value, typ, key, where):
    tname = getattr(typ, "__name__", str(typ).replace("typing.", ""))
    raise ConfigError(f"{where}{key}: expected {tname}, got {type(value).__name__} {value!r}")


def _merge(obj: Any, delta: dict, prefix: str, where: str, explicit: set, from_text: bool = False) -> None:
    if not isinstance(delta, dict):
        raise ConfigError(f"{where}{prefix.rstrip('.') or 'config'}: expected a mapping, got {type(delta).__name__}")
    fields = _top_fields(obj) if isinstance(obj, Config) else _fields(type(obj))
    for k, v in delta.items():
        key = f"{prefix}{k}"
        if prefix == "loss." and k == "weights":  # shorthand for the paper's three terms
            _merge(obj, {"terms": _paper_weights(v, where, from_text)}, prefix, where, explicit, from_text)
            continue
        if key in _MERGED_DICTS and isinstance(v, dict):  # add or re-weight entries, keep the others
            merged = dict(getattr(obj, k))
            for name, value in v.items():
                value = _coerce_entry(key, name, value, where, from_text)
                merged[name] = {**merged[name], **value} if isinstance(value, dict) and name in merged else value
                explicit.add(f"{key}.{name}")
            setattr(obj, k, merged)
            explicit.add(key)
            continue
        if k not in fields:
            if not prefix and isinstance(v, dict) and not difflib.get_close_matches(str(k), list(fields), n=1,
                                                                                    cutoff=0.5):
                raise ConfigError(f"{where}unknown config key {key!r} (no installed plugin registers this section)")
            raise ConfigError(f"{where}unknown config key {key!r}{_nearest(str(k), fields, prefix)}")
        typ = fields[k]
        if dataclasses.is_dataclass(typ):
            _merge(getattr(obj, k), v, key + ".", where, explicit, from_text)
        else:
            setattr(obj, k, _coerce(v, typ, key, where, from_text))
            explicit.add(key)


# dict fields whose entries merge (a file or --set adds/changes entries; the defaults' others stay)
_MERGED_DICTS = ("loss.terms", "loss.options")


def _coerce_entry(key: str, name: str, value: Any, where: str, from_text: bool) -> Any:
    if key == "loss.terms":
        return _coerce(value, float, f"{key}.{name}", where, True)
    if not isinstance(value, dict):
        raise ConfigError(f"{where}{key}.{name}: expected a mapping of the term's options, got {value!r}")
    return dict(value)


def _paper_weights(value: Any, where: str, from_text: bool) -> dict:
    """``loss.weights=[l_ir, l_fr, l_ds]`` -> ``{"ir": l_ir, "fr": l_fr, "ds": l_ds}``."""
    if from_text and isinstance(value, str):
        value = value.strip("[]").replace(",", " ").split()
    if not isinstance(value, (list, tuple)) or len(value) != 3:
        raise ConfigError(f"{where}loss.weights: expected 3 non-negative numbers [l_ir, l_fr, l_ds], got {value!r}")
    return {name: _coerce(v, float, f"loss.weights[{i}]", where, True) for i, (name, v) in
            enumerate(zip(("ir", "fr", "ds"), value))}


def from_dict(d: dict, where: str = "", sections: Any = None) -> Config:
    """Rebuild a Config from plain types, e.g. a checkpoint's stored config.

    Strict inside every known section: an unknown key or a bad type is an error. A top-level
    section that is a mapping but that no installed plugin registers (``sections``: as for
    :class:`Config`) is DROPPED, not an error, so that checkpoints written with a plugin (or
    before a section moved into one) still load without it; :func:`load_config` (user files,
    ``--set``) stays strict about them.
    """
    cfg = Config(sections=sections)
    if isinstance(d, dict):
        known = _top_fields(cfg)
        d = {k: v for k, v in d.items() if k in known or not isinstance(v, dict)}
    explicit: set = set()
    _merge(cfg, d, "", where, explicit)
    return validate(cfg)


def to_dict(cfg: Config) -> dict:
    """Plain-type (YAML/JSON/torch.load(weights_only=True)-safe) copy of the config, plugin sections last."""
    d = dataclasses.asdict(cfg)
    for name in cfg._plugin_sections:
        d[name] = dataclasses.asdict(getattr(cfg, name))
    return d


def get(cfg: Config, key: str) -> Any:
    obj = cfg
    for part in key.split("."):
        obj = getattr(obj, part)
    return obj


def set_value(cfg: Config, key: str, value: Any, explicit: set | None = None, from_text: bool = False) -> None:
    """Set dotted ``key`` (type-checked); ``from_text`` parses strings as from ``--set``."""
    parts = key.split(".")
    delta: Any = value
    for p in reversed(parts):
        delta = {p: delta}
    _merge(cfg, delta, "", "", explicit if explicit is not None else set(), from_text)


# ------------------------------------------------------------------------ loading

def _read_yaml(path: Path, chain: tuple = ()) -> dict:
    if path in chain:
        raise ConfigError(f"{path}: circular 'base:' reference")
    try:
        data = yaml.safe_load(path.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{path}: config file not found") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f":{mark.line + 1}" if mark else ""
        raise ConfigError(f"{path}{line}: invalid YAML ({getattr(exc, 'problem', exc)})") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: expected a mapping of config sections, got {type(data).__name__}")
    base = data.pop("base", None)
    if base:
        parent = _read_yaml((path.parent / str(base)).resolve(), chain + (path,))
        data = _deep_merge(parent, data)
    return data


def read_prerequisites(path: str | os.PathLike):
    """The ``prerequisites:`` value of a config file, inherited through its ``base:`` chain as any
    other key is (a file's own wins; None where no file of the chain has one). Read by drivers
    (:mod:`featrecon.demo`); not part of the config."""
    return _read_yaml(Path(path).resolve()).get("prerequisites")


def _deep_merge(a: dict, b: dict) -> dict:
    out = dict(a)
    for k, v in b.items():
        out[k] = _deep_merge(out[k], v) if isinstance(v, dict) and isinstance(out.get(k), dict) else v
    return out


def _field_type(key: str, cfg: Config | None = None):
    """The declared type of dotted ``key`` (plugin sections: those of ``cfg``), or None when it is not a config field."""
    typ = None
    for i, part in enumerate(key.split(".")):
        if i == 0:
            typ = (_top_fields(cfg) if cfg is not None else _fields(Config)).get(part)
        elif not dataclasses.is_dataclass(typ):
            return None
        else:
            typ = _fields(typ).get(part)
        if typ is None:
            return None
    return typ


def parse_override(text: str) -> tuple[str, Any]:
    """``'train.lr=1e-4'`` -> ``('train.lr', '1e-4' parsed as YAML)``."""
    if "=" not in text:
        raise ConfigError(f"--set {text!r}: expected KEY=VALUE")
    key, raw = text.split("=", 1)
    try:
        value = yaml.safe_load(raw) if raw.strip() else ""
    except yaml.YAMLError:
        value = raw
    return key.strip(), value


ABSENT = object()  # a key one side of a config comparison lacks


def first_difference(stored: Any, now: Any, defaults: Any = ABSENT, ignore: tuple = (),
                     prefix: str = "") -> tuple[str, Any, Any] | None:
    """The first dotted key whose value differs between two config trees (dicts as from :func:`to_dict`):
    ``(key, stored value or ABSENT, value now)``, or None when they agree.

    A key ``stored`` lacks counts as its value in ``defaults`` (the same tree for a fresh config, if
    given): a field added to featrecon since is no difference. A key only ``stored`` has (a field
    removed since) is ignored, and so are the top-level keys in ``ignore`` (e.g. ``steps``, which a
    resume may raise). The one comparison of a resumed run and of the ablation's stale-run check.
    """
    if isinstance(stored, dict) and isinstance(now, dict):
        defaults = defaults if isinstance(defaults, dict) else {}
        for key in now:
            if key in ignore:
                continue
            was = stored.get(key, defaults.get(key, ABSENT))
            diff = first_difference(was, now[key], defaults.get(key, ABSENT), (), f"{prefix}{key}.")
            if diff:
                return diff
        return None
    if stored is ABSENT or stored != now:
        return prefix[:-1], stored, now
    return None


def typed_options(cls: type, options: dict, prefix: str, owner: str = "") -> Any:
    """``options`` (a mapping, as from YAML or ``--set``) as an instance of the options dataclass
    ``cls``: unknown keys, types, choices and ranges checked as the config's own sections are, each
    error naming ``prefix.KEY`` (``owner``, e.g. `` for feature 'x'``, goes into the unknown-key
    message). Features and loss terms declare their options this way (``options=`` metadata)."""
    names = [f.name for f in dataclasses.fields(cls)]
    unknown = sorted(set(options) - set(names))
    if unknown:
        raise ConfigError(f"{prefix}.{unknown[0]}: unknown option{owner} (options: {', '.join(names) or 'none'})")
    hints = typing.get_type_hints(cls)
    instance = cls(**{k: _coerce(v, hints[k], f"{prefix}.{k}", "", from_text=True) for k, v in options.items()})
    _check_ranges(instance, *field_constraints(cls), prefix=f"{prefix}.")
    return instance


def difference_text(diff: tuple[str, Any, Any], there: str = "there") -> str:
    """``"key: X there, Y now"`` of a :func:`first_difference` result."""
    key, was, now = diff
    return f"{key}: {'absent' if was is ABSENT else repr(was)} {there}, {now!r} now"


def apply_override(cfg: Config, text: str, explicit: set | None = None) -> str:
    """Apply one ``--set KEY=VALUE`` to ``cfg``: the one grammar of every command. Returns the key.

    The value is YAML, except for a text field (kept as typed: sequence ``09`` stays ``"09"``, and
    ``[01]`` for a list of names is ``["01"]``, not ``[1]``); ``feature.NAME`` of a key the core
    feature section lacks goes to the feature's own options (``feature.options.NAME``).
    """
    key, value = parse_override(text)
    typ = _field_type(key, cfg)
    if typ in (str, list[str]):
        raw = text.split("=", 1)[1].strip()
        value = [v.strip().strip("'\"") for v in raw.strip("[]").replace(",", " ").split()] \
            if typ == list[str] else raw
    if key.startswith("feature.") and key.split(".")[1] not in _fields(FeatureConfig):
        cfg.feature.options[key.split(".", 1)[1]] = value
        if explicit is not None:
            explicit.add(key)
        return key
    set_value(cfg, key, value, explicit, from_text=True)
    return key


# ------------------------------------------------------------- packaged configs

#: The configs that ship with featrecon: the repository's configs/, installed as package featrecon_configs.
PACKAGED_CONFIGS = Path(importlib.util.find_spec("featrecon_configs").origin).resolve().parent
#: Where a bare name is looked up, per kind, in order.
_NAME_DIRS = {"config": ("rows", "rows/plus", "descriptor", "."), "suite": ("ablation",)}


def packaged_configs(kind: str = "config") -> dict[str, Path]:
    """``{name: path}`` of the packaged configs of ``kind`` (``config``: rows, their deltas, the
    descriptor's and the top-level files; ``suite``: the ablation suites); the first folder of
    :data:`_NAME_DIRS` wins a name."""
    out: dict[str, Path] = {}
    for sub in _NAME_DIRS[kind]:
        for f in sorted((PACKAGED_CONFIGS / sub).glob("*.yaml")):
            out.setdefault(f.stem, f)
    return out


def resolve_config_path(path: str | os.PathLike, kind: str = "config") -> Path:
    """A config (or suite) argument -> its file: an existing path; a packaged name (``baseline``,
    ``synthetic_quick``); or a path of the repository's layout (``configs/rows/baseline.yaml``)
    read from the package when it is not on disk (an installed wheel). ConfigError otherwise."""
    p = Path(path).expanduser()
    if p.exists():
        return p
    text = str(path)
    if p.suffix == "" and "/" not in text and os.sep not in text:
        found = packaged_configs(kind).get(text)
        if found is not None:
            return found
    parts = p.parts
    if len(parts) > 1 and parts[0] == "configs":
        inside = PACKAGED_CONFIGS.joinpath(*parts[1:])
        if inside.exists():
            return inside
    names = ", ".join(packaged_configs(kind))
    raise ConfigError(f"{path}: {'suite' if kind == 'suite' else 'config'} file not found "
                      f"(packaged names: {names}; featrecon config list)")


def flag_updates(values: dict) -> dict:
    """``{"data.root": DIR, "train.device": None, ...}`` (a command's flags as dotted keys) -> the nested
    ``updates`` of :func:`load_config`, with the flags not given (None, empty, False) left out."""
    updates: dict = {}
    for key, value in values.items():
        if value is None or value == "" or value is False:
            continue
        section, name = key.split(".", 1)
        updates.setdefault(section, {})[name] = value
    return updates


def load_config(path: str | os.PathLike | None = None, overrides: list[str] | None = None,
                updates: dict | None = None, sections: Any = None) -> Config:
    """Defaults <- YAML file (and its bases) <- ``updates`` dict <- ``--set`` overrides.

    The returned config carries ``explicit_keys``: the dotted keys a file or override
    set, so that automatic adjustments (e.g. a feature's required decoder) can tell
    a user's explicit choice from a default. ``sections``: the plugin config sections
    (as for :class:`Config`; default: the installed plugins').
    """
    cfg = Config(sections=sections)
    explicit: set = set()
    if path:
        p = resolve_config_path(path)
        doc = _read_yaml(p.resolve())
        doc.pop("prerequisites", None)  # read by drivers (read_prerequisites), not config
        _merge(cfg, doc, "", f"{p}: ", explicit)
    if updates:
        _merge(cfg, updates, "", "", explicit)
    for text in overrides or []:
        apply_override(cfg, text, explicit)
    validate(cfg)
    cfg.explicit_keys = explicit  # type: ignore[attr-defined]
    return cfg


def dump_yaml(cfg: Config) -> str:
    return yaml.safe_dump(to_dict(cfg), sort_keys=False, default_flow_style=False)
