"""Ablation suite files (``configs/ablation/*.yaml``): parsing and validation.

A suite lists the paper rows to train, the seeds, the settings shared by every run
(``set``: ``--set`` style overrides on top of each row's config, "deltas only"), the
dependency artefacts (built once, shared by every row/seed that names them) and the
evaluation settings. Schema (every key optional unless marked)::

    suite: NAME                      # report title (default: the file name)
    description: TEXT
    dataset: LABEL                   # report label, e.g. "synthetic" / "KITTI Eigen"
    device: cpu                      # train.device, eval and export device
    data_root: ""                    # sets data.root of every training run when non-empty
    seeds: [0, 1]                    # train.seed values; run dirs runs/<row>/seed<k>
    budget: 0                        # > 0: every compared row totals this many iterations from random
                                     # init, its starting models' included; a row without train.steps
                                     # in its set gets budget - total(init_from) (featrecon/ablation/budget.py)
    set: [KEY=VALUE, ...]            # every training run
    rows:                            # (required) row name -> spec (insertion order = report order)
      temporal:
        config: ../rows/temporal.yaml   # default ../rows/<row>.yaml, relative to the suite file
        label: Temporal                 # default: the paper's row name
        set: [train.steps=100]          # this row only (after the suite's `set`)
        init_from: baseline             # fine-tune from that row's run of the same seed
        weights: gt_features            # feature.weights = that artefact's output
        reference: baseline             # paired differences against this row (default: eval.reference,
                                        # else init_from, else the first row)
        start: false                    # a starting model for other rows (its own train.steps in set,
                                        # fewer than the budget): trained and shown, never compared
    artifacts:                       # name -> spec; `kind` selects the builder
      imagenet: {kind: file, path: "", missing: "needs ImageNet weights (feature.weights)"}
      gt_data: {kind: render_posed_rgbd, sequences: 2, frames: 20, width: 256, height: 80, seed: 1}
      gt_features: {kind: command, command: NAME, data: gt_data, config: ../x/y.yaml,
                    args: [--flag, value], set: [SECTION.steps=200], output: latest.pt}
      pseudo_gt: {kind: pseudo_gt, row: temporal, seed: 0, max_frames: 0, batch_size: 8}
    eval:
      depth: true
      caps: [cap50, cap80]
      set: []                        # data.* / eval.* overrides of eval-depth and eval-vo
      split_file: ""                 # KITTI raw Eigen test split
      batch_size: 4
      vo: auto                       # auto (run has a VO net and data has poses) | true | false
      vo_lengths: []                 # segment lengths in metres (empty: KITTI 100..800)
      vo_step: 10
      vo_sequences: []
      collapse_abs_rel: 1.0          # a finished run at or above this abs rel (first cap) counts as
                                     # collapsed: kept out of the means and listed (0 = off)
      reference: ""                  # the row every other row is compared with, seed by seed
                                     # (paired differences; empty: the row each fine-tunes from
                                     # (init_from), else the first row)

Artefact kind ``command`` runs a registered ``featrecon`` command (built-in or a plugin's,
:func:`featrecon.commands.run_command`) in ``OUT/deps/<name>``: ``featrecon NAME --out OUT/deps/<name>
[--config CONFIG] [--data-root <output of artefact DATA>] ARGS... --set train.device=<device>
[--set S ...] [--resume]``; ``--resume`` when ``resume`` (default true) and the folder already
holds ``output`` (an interrupted run continues), else the folder is rebuilt. Its users get
``OUT/deps/<name>/<output>`` (default ``latest.pt``). The old kind ``descriptor`` is refused
with the replacement spelled out.

Paths inside ``artifacts.*.path`` / ``data_root`` / ``eval.split_file`` are relative to
the current directory; ``config:`` paths are relative to the suite file. ``--set KEY=VALUE``
on ``featrecon ablate`` changes a dotted suite key (e.g. ``artifacts.imagenet.path=W.pt``).
Errors are one line naming the suite file and the key.
"""
from __future__ import annotations

import difflib
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from featrecon.ablation.budget import check_budget
from featrecon.config import resolve_config_path
from featrecon.commands import find_command
from featrecon.errors import ConfigError, PluginError

__all__ = ["PAPER_ROWS", "ARTIFACT_KINDS", "RowSpec", "ArtifactSpec", "EvalSpec", "Suite", "load_suite",
           "parse_suite"]

#: the paper's ablation rows (Zhan et al. 2018, Section 4) -> display label
PAPER_ROWS = {
    "baseline": "Baseline", "temporal": "Temporal", "imagenet_feat": "ImageNet Feat.",
    "kitti_feat": "KITTI Feat.", "nyuv2_feat": "NYUv2 Feat.", "full_nyuv2": "Full-NYUv2",
    "baseline2": "Baseline2", "temporal2": "Temporal2", "depth_feat": "Depth Feat.", "full_depth": "Full-Depth",
}

#: artefact kind -> (required keys, optional keys with defaults)
ARTIFACT_KINDS = {
    "file": ((), {"path": "", "missing": ""}),
    "render_posed_rgbd": ((), {"sequences": 2, "frames": 20, "width": 256, "height": 80, "seed": 1,
                               "clean": False}),
    "command": (("command",), {"data": "", "config": "", "args": [], "set": [], "output": "latest.pt",
                               "resume": True}),
    "pseudo_gt": (("row",), {"seed": None, "max_frames": 0, "batch_size": 8, "max_depth": 80.0}),
}

_TOP = ("suite", "description", "dataset", "device", "data_root", "seeds", "budget", "set", "rows", "artifacts",
        "eval")
_ROW = ("config", "label", "set", "init_from", "weights", "reference", "start")


@dataclass
class RowSpec:
    name: str
    config: Path
    label: str
    set: list[str] = field(default_factory=list)
    init_from: str = ""
    weights: str = ""
    reference: str = ""  # the row the report's paired differences compare it with
    start: bool = False  # a starting model of other rows: not held to the budget, never compared


@dataclass
class ArtifactSpec:
    name: str
    kind: str
    options: dict


@dataclass
class EvalSpec:
    depth: bool = True
    caps: list[str] = field(default_factory=lambda: ["cap50", "cap80"])
    set: list[str] = field(default_factory=list)
    split_file: str = ""
    batch_size: int = 4
    vo: str = "auto"
    vo_lengths: list[float] = field(default_factory=list)
    vo_step: int = 10
    vo_sequences: list[str] = field(default_factory=list)
    collapse_abs_rel: float = 1.0
    reference: str = ""  # row of the paired comparison ("": each row's init_from, else the first row)


def _eval_defaults() -> dict:
    """``eval:`` keys of a suite file and their defaults: the fields of :class:`EvalSpec` (written once)."""
    return dataclasses.asdict(EvalSpec())


@dataclass
class Suite:
    path: Path
    name: str
    description: str
    dataset: str
    device: str
    data_root: str
    seeds: list[int]
    set: list[str]
    rows: dict[str, RowSpec]
    artifacts: dict[str, ArtifactSpec]
    eval: EvalSpec
    overrides: list[str] = field(default_factory=list)  # the --set strings applied to the file
    budget: int = 0  # every compared row's total iterations from random init (0 = not checked)

    def compared_rows(self) -> list[str]:
        """The rows the report compares (every row but the starting models)."""
        return [r for r, spec in self.rows.items() if not spec.start]


def _err(path, key: str, msg: str) -> ConfigError:
    return ConfigError(f"{path}: {key}: {msg}")


def _unknown(path, where: str, key, valid) -> ConfigError:
    close = difflib.get_close_matches(str(key), list(valid), n=1, cutoff=0.5)
    hint = f" (did you mean {close[0]!r}?)" if close else f" (valid: {', '.join(valid)})"
    return _err(path, f"{where}{key}", f"unknown key{hint}")


def _strlist(path, key: str, v) -> list[str]:
    if v is None:
        return []
    if not isinstance(v, list) or not all(isinstance(x, (str, int, float)) for x in v):
        raise _err(path, key, f"expected a list of strings, got {v!r}")
    out = [str(x) for x in v]
    if key.endswith("set"):
        for s in out:
            if "=" not in s:
                raise _err(path, key, f"expected KEY=VALUE entries, got {s!r}")
    return out


def _typed(path, key: str, v, typ):
    ok = isinstance(v, typ) and not (typ in (int, float) and isinstance(v, bool))
    if typ is float and isinstance(v, int) and not isinstance(v, bool):
        return float(v)
    if not ok:
        raise _err(path, key, f"expected {typ.__name__}, got {v!r}")
    return v


def _set_dotted(doc: dict, text: str, path) -> None:
    if "=" not in text:
        raise _err(path, f"--set {text}", "expected KEY=VALUE")
    key, raw = text.split("=", 1)
    append = key.endswith("+")  # KEY+=VALUE appends VALUE (as text) to the list at KEY
    if append:
        key, value = key[:-1], raw
    else:
        try:
            value = yaml.safe_load(raw) if raw.strip() else ""
        except yaml.YAMLError:
            value = raw
    parts = key.strip().split(".")
    node = doc
    for i, p in enumerate(parts[:-1]):
        nxt = node.get(p)
        if nxt is None:
            nxt = node[p] = {}
        if not isinstance(nxt, dict):
            raise _err(path, ".".join(parts[:i + 1]), f"--set {text}: not a mapping")
        node = nxt
    if append:
        current = node.get(parts[-1]) or []
        if not isinstance(current, list):
            raise _err(path, key.strip(), f"--set {text}: += needs a list, got {current!r}")
        node[parts[-1]] = [*current, value]
        return
    node[parts[-1]] = value


def _row(path: Path, name: str, spec) -> RowSpec:
    where = f"rows.{name}"
    if spec is None:
        spec = {}
    if not isinstance(spec, dict):
        raise _err(path, where, f"expected a mapping (or {{}}), got {spec!r}")
    for k in spec:
        if k not in _ROW:
            raise _unknown(path, where + ".", k, _ROW)
    if "config" in spec:
        config = (path.parent / str(spec["config"])).resolve()
    elif name in PAPER_ROWS:
        config = (path.parent / ".." / "rows" / f"{name}.yaml").resolve()
    else:
        raise _err(path, where, f"unknown row (paper rows: {', '.join(PAPER_ROWS)}); give config: for a custom row")
    if not config.is_file():
        raise _err(path, f"{where}.config", f"config file not found: {config}")
    return RowSpec(name=name, config=config, label=str(spec.get("label") or PAPER_ROWS.get(name, name)),
                   set=_strlist(path, f"{where}.set", spec.get("set")),
                   init_from=str(spec.get("init_from") or ""), weights=str(spec.get("weights") or ""),
                   reference=str(spec.get("reference") or ""),
                   start=_typed(path, f"{where}.start", spec.get("start", False), bool))


#: artefact kinds that no longer exist -> what to write instead (one line)
_REPLACED_KINDS = {
    "descriptor": "kind 'descriptor' was replaced by the generic kind 'command': write {kind: command, "
                  "command: COMMAND, data: DATA, config: CONFIG, args: [--format, FORMAT], set: [...]} with "
                  "COMMAND the command that trains the descriptor (featrecon --help lists them); its output "
                  "latest.pt is what the rows' weights get",
}


def _check_command(path, key: str, name: str) -> None:
    """The command must be a built-in or registered one (PluginErrors of a broken plugin surface when run)."""
    try:
        find_command(name)
    except PluginError:
        pass
    except ConfigError as exc:
        raise _err(path, key, str(exc)) from None


def _artifact(path: Path, name: str, spec) -> ArtifactSpec:
    where = f"artifacts.{name}"
    if not isinstance(spec, dict) or "kind" not in spec:
        raise _err(path, where, f"expected a mapping with kind: one of {', '.join(ARTIFACT_KINDS)}")
    kind = spec["kind"]
    if kind in _REPLACED_KINDS:
        raise _err(path, f"{where}.kind", _REPLACED_KINDS[kind])
    if kind not in ARTIFACT_KINDS:
        raise _err(path, f"{where}.kind", f"unknown kind {kind!r} (kinds: {', '.join(ARTIFACT_KINDS)})")
    required, optional = ARTIFACT_KINDS[kind]
    valid = ("kind",) + tuple(required) + tuple(optional)
    for k in spec:
        if k not in valid:
            raise _unknown(path, where + ".", k, valid)
    for k in required:
        if spec.get(k) in (None, ""):
            raise _err(path, f"{where}.{k}", f"required for kind {kind}")
    opts = {**optional, **{k: v for k, v in spec.items() if k != "kind"}}
    if kind == "command":
        opts["set"] = _strlist(path, f"{where}.set", opts["set"])
        opts["args"] = _strlist(path, f"{where}.args", opts["args"])
        opts["command"], opts["data"] = str(opts["command"]), str(opts["data"] or "")
        opts["resume"] = _typed(path, f"{where}.resume", opts["resume"], bool)
        output = str(opts["output"] or "")
        if not output or Path(output).is_absolute() or ".." in Path(output).parts:
            raise _err(path, f"{where}.output", f"expected a file name inside the artefact's folder, got {output!r}")
        opts["output"] = output
        _check_command(path, f"{where}.command", opts["command"])
        if opts["config"]:
            cfg = (path.parent / str(opts["config"])).resolve()
            if not cfg.is_file():
                raise _err(path, f"{where}.config", f"config file not found: {cfg}")
            opts["config"] = str(cfg)
    for k in ("sequences", "frames", "width", "height", "seed", "max_frames", "batch_size"):
        if k in opts and opts[k] is not None:
            opts[k] = _typed(path, f"{where}.{k}", opts[k], int)
    if kind == "file":
        opts["path"] = str(opts["path"] or "")
    return ArtifactSpec(name=name, kind=kind, options=opts)


def _eval(path: Path, spec) -> EvalSpec:
    if spec is None:
        spec = {}
    if not isinstance(spec, dict):
        raise _err(path, "eval", f"expected a mapping, got {spec!r}")
    defaults = _eval_defaults()
    for k in spec:
        if k not in defaults:
            raise _unknown(path, "eval.", k, defaults)
    d = {**defaults, **spec}
    if d["vo"] not in ("auto", True, False):
        raise _err(path, "eval.vo", f"expected auto, true or false, got {d['vo']!r}")
    lengths = d["vo_lengths"] or []
    if not isinstance(lengths, list) or not all(isinstance(x, (int, float)) and x > 0 for x in lengths):
        raise _err(path, "eval.vo_lengths", f"expected a list of positive numbers, got {lengths!r}")
    return EvalSpec(depth=bool(_typed(path, "eval.depth", d["depth"], bool)),
                    caps=_strlist(path, "eval.caps", d["caps"]), set=_strlist(path, "eval.set", d["set"]),
                    split_file=str(d["split_file"] or ""), batch_size=_typed(path, "eval.batch_size",
                                                                             d["batch_size"], int),
                    vo="auto" if d["vo"] == "auto" else bool(d["vo"]), vo_lengths=[float(x) for x in lengths],
                    vo_step=_typed(path, "eval.vo_step", d["vo_step"], int),
                    vo_sequences=_strlist(path, "eval.vo_sequences", d["vo_sequences"]),
                    collapse_abs_rel=_typed(path, "eval.collapse_abs_rel", d["collapse_abs_rel"], float),
                    reference=str(d["reference"] or ""))


def parse_suite(doc: Any, path: str | Path, overrides: list[str] | None = None) -> Suite:
    """A suite mapping (as read from YAML) + ``--set`` strings -> validated :class:`Suite`."""
    path = Path(path)
    if doc is None:
        doc = {}
    if not isinstance(doc, dict):
        raise ConfigError(f"{path}: expected a mapping of suite keys, got {type(doc).__name__}")
    for text in overrides or []:
        _set_dotted(doc, text, path)
    for k in doc:
        if k not in _TOP:
            raise _unknown(path, "", k, _TOP)
    rows_doc = doc.get("rows")
    if not isinstance(rows_doc, dict) or not rows_doc:
        raise _err(path, "rows", "required: a mapping of row name -> spec")
    arts = doc.get("artifacts") or {}
    if not isinstance(arts, dict):
        raise _err(path, "artifacts", "expected a mapping of artefact name -> spec")
    artifacts = {str(n): _artifact(path, str(n), s) for n, s in arts.items()}
    rows = {str(n): _row(path, str(n), s) for n, s in rows_doc.items()}
    for r in rows.values():
        if r.init_from and r.init_from not in rows:
            raise _err(path, f"rows.{r.name}.init_from", f"unknown row {r.init_from!r} (rows: {', '.join(rows)})")
        if r.reference and r.reference not in rows:
            raise _err(path, f"rows.{r.name}.reference", f"unknown row {r.reference!r} (rows: {', '.join(rows)})")
        if r.weights and r.weights not in artifacts:
            raise _err(path, f"rows.{r.name}.weights", f"unknown artefact {r.weights!r} "
                                                       f"(artifacts: {', '.join(artifacts) or 'none'})")
    for a in artifacts.values():
        if a.kind == "command" and a.options["data"] and a.options["data"] not in artifacts:
            raise _err(path, f"artifacts.{a.name}.data", f"unknown artefact {a.options['data']!r}")
        if a.kind == "pseudo_gt" and a.options["row"] not in rows:
            raise _err(path, f"artifacts.{a.name}.row", f"unknown row {a.options['row']!r}")
    ev = _eval(path, doc.get("eval"))
    if ev.reference and ev.reference not in rows:
        raise _err(path, "eval.reference", f"unknown row {ev.reference!r} (rows: {', '.join(rows)})")
    seeds = doc.get("seeds", [0, 1, 2])  # three seeds unless the suite says otherwise
    if isinstance(seeds, int) and not isinstance(seeds, bool):
        seeds = [seeds]
    if not isinstance(seeds, list) or not seeds or not all(isinstance(s, int) and not isinstance(s, bool)
                                                           and s >= 0 for s in seeds) or len(set(seeds)) != len(seeds):
        raise _err(path, "seeds", f"expected a list of distinct non-negative integers, got {seeds!r}")
    budget = _typed(path, "budget", doc.get("budget", 0) or 0, int)
    if budget < 0:
        raise _err(path, "budget", f"expected a non-negative number of iterations, got {budget}")
    suite = Suite(path=path, name=str(doc.get("suite") or path.stem), description=str(doc.get("description") or ""),
                  dataset=str(doc.get("dataset") or ""), device=str(doc.get("device") or "cpu"),
                  data_root=str(doc.get("data_root") or ""), seeds=list(seeds),
                  set=_strlist(path, "set", doc.get("set")), rows=rows, artifacts=artifacts,
                  eval=ev, overrides=list(overrides or []), budget=budget)
    check_budget(suite)
    return suite


def load_suite(path: str | Path, overrides: list[str] | None = None) -> Suite:
    """Read and validate a suite file; ``overrides``: ``--set`` strings on dotted suite keys."""
    p = resolve_config_path(path, "suite")  # a file, or a packaged suite's name (synthetic_quick)
    try:
        doc = yaml.safe_load(p.read_text())
    except FileNotFoundError:
        raise ConfigError(f"{p}: suite file not found") from None
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        raise ConfigError(f"{p}{f':{mark.line + 1}' if mark else ''}: invalid YAML "
                          f"({getattr(exc, 'problem', exc)})") from None
    return parse_suite(doc, p, overrides)
