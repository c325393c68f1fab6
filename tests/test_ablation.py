"""Ablation suite: parsing and errors, planner order, run states, report statistics on hand-made
fixtures, and the quick synthetic suite end to end (killed midway, rerun, --report-only)."""
import csv
import io
import json
import os
import select
import signal
import statistics
import subprocess
import sys
import time
from pathlib import Path

import pytest

from featrecon.ablation.planner import plan, run_dir
from featrecon.ablation.report import mean_std, write_report
from featrecon.ablation.steps import run_state
from featrecon.ablation.suite import PAPER_ROWS, load_suite, parse_suite
from featrecon.cli import main
from featrecon.errors import ConfigError

REPO = Path(__file__).resolve().parents[1]
SUITES = REPO / "configs" / "ablation"
QUICK = SUITES / "synthetic_quick.yaml"


def _doc(**extra):
    doc = {"suite": "t", "seeds": [0, 1], "set": ["train.steps=1"],
           "rows": {"baseline": {}, "temporal": {"init_from": "baseline"}, "kitti_feat": {"weights": "kdesc"},
                    "nyuv2_feat": {"weights": "gdesc"}, "full_nyuv2": {"weights": "gdesc"},
                    "imagenet_feat": {"weights": "imagenet"}},
           "artifacts": {"imagenet": {"kind": "file", "path": "", "missing": "needs ImageNet weights (feature.weights)"},
                         "gdata": {"kind": "render_posed_rgbd"},
                         "gdesc": {"kind": "command", "command": "train-descriptor", "data": "gdata"},
                         "pgt": {"kind": "pseudo_gt", "row": "temporal"},
                         "kdesc": {"kind": "command", "command": "train-descriptor", "data": "pgt",
                                   "args": ["--format", "kitti_pseudo"]}}}
    doc.update(extra)
    return doc


# ------------------------------------------------------------------ parsing


def test_shipped_suites_parse_with_every_paper_row():
    for name in ("synthetic_quick", "synthetic_full", "kitti_eigen"):
        s = load_suite(SUITES / f"{name}.yaml")
        assert list(s.rows) == list(PAPER_ROWS)
        assert s.rows["temporal"].init_from == "baseline"
    # synthetic_full (an earlier suite whose reports are kept): every row from its suite's baseline
    starts = {r: v.init_from for r, v in load_suite(SUITES / "synthetic_full.yaml").rows.items()}
    assert starts == {
        "baseline": "", "temporal": "baseline", "imagenet_feat": "baseline", "kitti_feat": "baseline",
        "nyuv2_feat": "baseline", "full_nyuv2": "baseline", "baseline2": "", "temporal2": "baseline2",
        "depth_feat": "baseline2", "full_depth": "baseline2"}
    # kitti_eigen, as the released code's train.sh files: Temporal and the Feat. rows from the stereo
    # model (depth_odometry, depth_feature), the Full rows from Temporal (depth_odometry_feature)
    starts = {r: v.init_from for r, v in load_suite(SUITES / "kitti_eigen.yaml").rows.items()}
    assert starts == {
        "baseline": "", "temporal": "baseline", "imagenet_feat": "baseline", "kitti_feat": "baseline",
        "nyuv2_feat": "baseline", "full_nyuv2": "temporal", "baseline2": "", "temporal2": "baseline2",
        "depth_feat": "baseline2", "full_depth": "temporal2"}
    assert load_suite(SUITES / "synthetic_full.yaml").seeds == [0, 1, 2]
    k = load_suite(SUITES / "kitti_eigen.yaml")
    from featrecon.ablation.steps import run_config
    cfgs = {r: run_config(k, "/tmp/unused", r, 0) for r in k.rows}
    assert (cfgs["baseline"].data.width, cfgs["baseline"].data.height) == (608, 160)
    assert {r: c.train.batch_size for r, c in cfgs.items()} == {
        "baseline": 15, "temporal": 10, "imagenet_feat": 8, "kitti_feat": 8, "nyuv2_feat": 8, "full_nyuv2": 8,
        "baseline2": 15, "temporal2": 10, "depth_feat": 8, "full_depth": 8}
    # every row at the released solver (experiments/*/solver.prototxt), Temporal included
    assert {(c.train.lr, c.train.weight_decay, c.train.schedule, c.train.lr_step, c.train.lr_gamma, c.train.steps)
            for c in cfgs.values()} == {(1e-3, 1e-4, "step", 80000, 0.1, 200000)}
    assert cfgs["temporal"].train.init_from.endswith("runs/baseline/seed0/latest.pt")
    assert cfgs["full_nyuv2"].train.init_from.endswith("runs/temporal/seed0/latest.pt")
    assert cfgs["full_depth"].train.init_from.endswith("runs/temporal2/seed0/latest.pt")


@pytest.mark.parametrize("change, key", [
    (lambda d: d.update(rowz={}), "rowz"),
    (lambda d: d["rows"].update(baseline3={}), "rows.baseline3"),
    (lambda d: d["rows"]["baseline"].update(step=3), "rows.baseline.step"),
    (lambda d: d["rows"]["temporal"].update(init_from="nope"), "rows.temporal.init_from"),
    (lambda d: d["rows"]["baseline"].update(weights="nope"), "rows.baseline.weights"),
    (lambda d: d["artifacts"]["gdata"].update(kind="magic"), "artifacts.gdata.kind"),
    (lambda d: d["artifacts"]["gdesc"].pop("command"), "artifacts.gdesc.command"),
    (lambda d: d["artifacts"]["gdesc"].update(command="train-descripter"), "artifacts.gdesc.command"),
    (lambda d: d["artifacts"]["gdesc"].update(data="nope"), "artifacts.gdesc.data"),
    (lambda d: d["artifacts"]["gdesc"].update(output="../x.pt"), "artifacts.gdesc.output"),
    (lambda d: d["artifacts"]["gdesc"].update(format="tum"), "artifacts.gdesc.format"),
    (lambda d: d["artifacts"].update(old={"kind": "descriptor", "data": "gdata"}), "artifacts.old.kind"),
    (lambda d: d.update(seeds=[0, 0]), "seeds"),
    (lambda d: d.update(eval={"cap": ["cap50"]}), "eval.cap"),
    (lambda d: d.update(set=["train.steps"]), "set"),
])
def test_suite_errors_name_file_and_key(change, key):
    doc = _doc()
    change(doc)
    with pytest.raises(ConfigError) as exc:
        parse_suite(doc, SUITES / "bad.yaml")
    msg = str(exc.value)
    assert "\n" not in msg and str(SUITES / "bad.yaml") in msg and key in msg


def test_suite_set_overrides_and_cli_error(tmp_path, capsys):
    s = parse_suite(_doc(), SUITES / "x.yaml", ["artifacts.imagenet.path=/w.pt", "seeds=[3]"])
    assert s.artifacts["imagenet"].options["path"] == "/w.pt" and s.seeds == [3]
    base = parse_suite(_doc(), SUITES / "x.yaml").set
    s = parse_suite(_doc(), SUITES / "x.yaml", ["set+=loss.out_of_view=live", "set+=train.steps=7"])
    assert s.set == [*base, "loss.out_of_view=live", "train.steps=7"]  # += appends run overrides, as text
    with pytest.raises(ConfigError, match=r"\+= needs a list"):
        parse_suite(_doc(), SUITES / "x.yaml", ["seeds=3", "seeds+=4"])
    rc = main(["ablate", "--suite", str(QUICK), "--out", str(tmp_path), "--set", "rowz.a=1", "--report-only"])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and str(QUICK) in err and "rowz" in err
    rc = main(["ablate", "--suite", str(QUICK), "--out", str(tmp_path), "--rows", "temporal,nope", "--report-only"])
    assert rc == 2 and "nope" in capsys.readouterr().err


# ------------------------------------------------------------------ planner


def test_planner_topological_order_and_shared_dependencies(tmp_path):
    weights = tmp_path / "w.pt"
    s = parse_suite(_doc(), SUITES / "x.yaml", [f"artifacts.imagenet.path={weights}"])
    p = plan(s)
    ids = [st.id for st in p.steps]
    assert len(ids) == len(set(ids))
    pos = {sid: i for i, sid in enumerate(ids)}
    for st in p.steps:
        assert all(pos[d] < pos[st.id] for d in st.deps), st.id
    assert set(ids) == {f"run/{r}/seed{k}" for r in s.rows for k in (0, 1)} | {
        "dep/gdata", "dep/gdesc", "dep/pgt", "dep/kdesc"}
    by = p.by_id()
    assert by["run/temporal/seed1"].deps == ["run/baseline/seed1"]
    assert by["dep/pgt"].deps == ["run/temporal/seed0"]  # the suite's first seed by default
    assert by["dep/kdesc"].deps == ["dep/pgt"] and by["dep/gdesc"].deps == ["dep/gdata"]
    assert all(by[f"run/{r}/seed{k}"].deps == ["dep/gdesc"] for r in ("nyuv2_feat", "full_nyuv2") for k in (0, 1))
    # the weights file does not exist: the imagenet row is blocked with the suite's reason, nothing else
    assert p.not_run == {"imagenet_feat": "needs ImageNet weights (feature.weights): " + str(weights) + " not found"}
    assert {st.id for st in p.steps if st.blocked} == {"run/imagenet_feat/seed0", "run/imagenet_feat/seed1"}
    weights.write_bytes(b"x")
    assert plan(s).not_run == {}
    # one (row, seed) on its own pulls in its chain, marked as dependencies
    one = plan(s, ["kitti_feat"], [1])
    assert [st.id for st in one.steps] == ["run/baseline/seed0", "run/temporal/seed0", "dep/pgt", "dep/kdesc",
                                           "run/kitti_feat/seed1"]
    assert [st.selected for st in one.steps] == [False] * 4 + [True]
    no = parse_suite(_doc(), SUITES / "x.yaml")
    assert plan(no).not_run["imagenet_feat"] == "needs ImageNet weights (feature.weights)"
    with pytest.raises(ConfigError, match="--seeds 7"):
        plan(s, None, [7])


def test_planner_cycle_is_an_error():
    doc = _doc()
    doc["rows"]["baseline"]["init_from"] = "temporal"
    with pytest.raises(ConfigError, match="cycle"):
        plan(parse_suite(doc, SUITES / "x.yaml"))


class _BuildCommand:
    """A plugin command that writes OUT/latest.pt and records its arguments (the artefact builder's contract)."""

    HELP = "test: build an artefact"
    calls: list = []

    def add_arguments(self, p):
        p.add_argument("--out", required=True)
        p.add_argument("--config")
        p.add_argument("--data-root")
        p.add_argument("--flavour")
        p.add_argument("--resume", action="store_true")

    def run(self, args):
        self.calls.append(args)
        Path(args.out).mkdir(parents=True, exist_ok=True)
        (Path(args.out) / "latest.pt").write_text("x")
        return 0


class _BuildPlugin:
    from featrecon import hookimpl

    @hookimpl
    def featrecon_register_commands(self, registry):
        registry.add("build-thing", _BuildCommand, help=_BuildCommand.HELP)


def test_command_artifact_runs_a_registered_command(tmp_path, monkeypatch, capsys):
    from featrecon.ablation.planner import artifact_output
    from featrecon.ablation.steps import execute_step
    from featrecon.plugins import load_plugins, manager

    # this process's plugin context, with one more plugin that registers a command
    monkeypatch.setattr(manager, "_context", load_plugins(extra=[("build", _BuildPlugin())], warn=False))
    (tmp_path / "c.yaml").write_text("{}\n")
    doc = {"rows": {"nyuv2_feat": {"weights": "thing", "config": "c.yaml"}},
           "artifacts": {"gdata": {"kind": "render_posed_rgbd", "sequences": 1, "frames": 2, "width": 32,
                                   "height": 16},
                         "thing": {"kind": "command", "command": "build-thing", "data": "gdata", "config": "c.yaml",
                                   "args": ["--flavour", "mild"], "set": ["train.steps=3"]}}}
    s = parse_suite(doc, tmp_path / "s.yaml")
    out = tmp_path / "out"
    p = plan(s)
    by = p.by_id()
    assert by["dep/thing"].deps == ["dep/gdata"] and by["run/nyuv2_feat/seed0"].deps == ["dep/thing"]
    assert artifact_output(s, out, "thing") == out / "deps" / "thing" / "latest.pt"
    assert execute_step(s, out, by["dep/gdata"]) == 0
    _BuildCommand.calls.clear()
    assert execute_step(s, out, by["dep/thing"]) == 0
    (args,) = _BuildCommand.calls
    assert (args.out, args.config, args.flavour, args.resume) == (str(out / "deps" / "thing"), str(tmp_path / "c.yaml"),
                                                                  "mild", False)
    assert args.data_root == str((out / "deps" / "gdata" / "data").resolve())
    assert args.overrides == ["train.device=cpu", "train.steps=3"]
    info = json.loads((out / "deps" / "thing" / "artifact.json").read_text())
    assert info["kind"] == "command" and info["command"] == "build-thing" and info["output"].endswith("latest.pt")
    assert execute_step(s, out, by["dep/thing"]) == 0 and len(_BuildCommand.calls) == 1  # complete: skipped
    (out / "deps" / "thing" / "artifact.json").unlink()  # an interrupted build: its output is there, resumed
    assert execute_step(s, out, by["dep/thing"]) == 0 and _BuildCommand.calls[-1].resume is True
    with pytest.raises(ConfigError, match="artifacts.thing.command: unknown command 'build-thin'"):
        parse_suite({**doc, "artifacts": {**doc["artifacts"], "thing": {**doc["artifacts"]["thing"],
                                                                        "command": "build-thin"}}},
                    tmp_path / "s.yaml")


def test_old_descriptor_kind_names_the_replacement():
    doc = _doc()
    doc["artifacts"]["gdesc"] = {"kind": "descriptor", "data": "gdata", "format": "posed_rgbd"}
    with pytest.raises(ConfigError) as exc:
        parse_suite(doc, SUITES / "old.yaml")
    msg = str(exc.value)
    assert "\n" not in msg and msg.startswith(f"{SUITES / 'old.yaml'}: artifacts.gdesc.kind: ")
    assert "kind: command" in msg and "command: COMMAND" in msg


def test_run_state(tmp_path):
    d = tmp_path / "r"
    d.mkdir()
    assert run_state(d, vo=True) == "new"
    (d / "latest.pt").write_bytes(b"x")
    (d / "metrics.jsonl").write_text("{}\n")
    assert run_state(d, vo=True) == "resume"
    (d / "summary.json").write_text(json.dumps({"finished": False}))
    assert run_state(d, vo=True) == "resume"
    (d / "summary.json").write_text(json.dumps({"finished": True}))
    assert run_state(d, vo=True) == "evaluate"
    (d / "eval_depth").mkdir()
    (d / "eval_depth" / "metrics.json").write_text("{}")
    assert run_state(d, vo=False) == "complete" and run_state(d, vo=True) == "evaluate"
    (d / "eval_vo").mkdir()
    (d / "eval_vo" / "result.json").write_text("{}")
    assert run_state(d, vo=True) == "complete"


# ------------------------------------------------------------------ report on fixtures

METRICS = ("abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3")


def _fake_run(out, row, seed, base, vo=None):
    d = run_dir(out, row, seed)
    (d / "eval_depth").mkdir(parents=True)
    (d / "summary.json").write_text(json.dumps({"finished": True}))
    (d / "metrics.jsonl").write_text('{"step": 1}\n')
    n = 200000  # train.steps of configs/rows/*.yaml: a flat curve to the run's end, 4 points in its last quarter
    (d / "val.jsonl").write_text("".join(json.dumps({"step": k, "depth": {"cap50": {"abs_rel": base}}}) + "\n"
                                         for k in (n // 2, 3 * n // 4, 7 * n // 8, 15 * n // 16, n)))
    (d / "eval_depth" / "metrics.json").write_text(json.dumps(
        {cap: {m: base + i * 0.01 + (0.5 if cap == "cap80" else 0.0) for i, m in enumerate(METRICS)}
         for cap in ("cap50", "cap80")}))
    if vo is not None:
        (d / "eval_vo").mkdir()
        (d / "eval_vo" / "result.json").write_text(json.dumps({"sequences": {
            "04": {"has_gt": True, "t_err": vo[0], "r_err": vo[1], "ate": {"rmse": 1.0}},
            "05": {"has_gt": True, "t_err": vo[0] + 2.0, "r_err": vo[1] + 1.0, "ate": {"rmse": 3.0}}},
            "lengths": [10.0]}))


def test_mean_std_and_report_from_hand_made_runs(tmp_path):
    m, sd, n = mean_std([1.0, 2.0, 4.0])
    assert (m, sd, n) == (pytest.approx(statistics.mean([1, 2, 4])), pytest.approx(statistics.stdev([1, 2, 4])), 3)
    assert mean_std([2.5]) == (2.5, None, 1) and mean_std([]) == (None, None, 0)
    doc = {"suite": "fx", "dataset": "fixture", "seeds": [0, 1, 2],
           "rows": {"baseline": {}, "temporal": {"init_from": "baseline"}, "imagenet_feat": {"weights": "imagenet"}},
           "artifacts": {"imagenet": {"kind": "file", "path": "",
                                      "missing": "needs ImageNet weights (feature.weights)"}}}
    s = parse_suite(doc, SUITES / "fx.yaml")
    out = tmp_path / "out"
    base = {"baseline": [0.30, 0.34, 0.26], "temporal": [0.20, 0.23]}  # temporal: seed 2 not finished
    t_err = [5.0, 7.0]
    for k, b in enumerate(base["baseline"]):
        _fake_run(out, "baseline", k, b)
    for k, b in enumerate(base["temporal"]):
        _fake_run(out, "temporal", k, b, vo=(t_err[k], 1.0 + k))
    (run_dir(out, "temporal", 2)).mkdir(parents=True)
    (run_dir(out, "temporal", 2) / "latest.pt").write_bytes(b"x")
    files = write_report(s, out)
    assert {Path(f).name for f in files} == {"report.md", "report.csv", "report.json", "abs_rel.png",
                                             "learning_curves.png"}
    assert (out / "abs_rel.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = list(csv.DictReader(io.StringIO((out / "report.csv").read_text())))
    ours = {(r["table"], r["row"]): r for r in rows if r["source"] == "ours"}
    for row, vals in base.items():
        for cap, off in (("cap50", 0.0), ("cap80", 0.5)):
            for i, m in enumerate(METRICS):
                per = [v + i * 0.01 + off for v in vals]
                got = ours[(cap, row)]
                assert float(got[m]) == pytest.approx(statistics.mean(per), abs=1e-12)
                assert float(got[m + "_std"]) == pytest.approx(statistics.stdev(per), abs=1e-12)
            assert int(got["n"]) == len(vals)
    assert ours[("cap50", "imagenet_feat")]["status"] == "not run: needs ImageNet weights (feature.weights)"
    vo = ours[("vo", "temporal")]
    per_seed = [(t_err[k] + t_err[k] + 2.0) / 2 for k in range(2)]  # mean over the two sequences, per seed
    assert float(vo["t_err"]) == pytest.approx(statistics.mean(per_seed))
    assert float(vo["t_err_std"]) == pytest.approx(statistics.stdev(per_seed))
    paper = [r for r in rows if r["source"] == "paper (KITTI, Eigen, 50 m)" and r["row"] == "baseline"]
    assert len(paper) == 1 and float(paper[0]["abs_rel"]) == 0.143  # the paper's Baseline, Eigen split, 50 m (Section 4)
    md = (out / "report.md").read_text()
    t = statistics.mean(base["temporal"])
    # temporal has the lower abs rel (bold), baseline the higher a1 (bold: higher is better)
    assert f"**{t:.3f} ± {statistics.stdev(base['temporal']):.3f}**" in md
    a1 = [v + 0.04 for v in base["baseline"]]
    assert f"**{statistics.mean(a1):.3f} ± {statistics.stdev(a1):.3f}**" in md
    assert "*paper (KITTI, Eigen, 50 m)*" in md and "*paper (KITTI, Eigen, 80 m)*" in md
    assert "ImageNet Feat. (`imagenet_feat`): not run: needs ImageNet weights (feature.weights)" in md
    assert "## Visual odometry" in md and "Suite overrides" not in md
    s2 = parse_suite(doc, SUITES / "fx.yaml", ["set+=loss.out_of_view=live"])
    write_report(s2, out)
    assert "Suite overrides of this report: `--set set+=loss.out_of_view=live`." in (out / "report.md").read_text()


def test_report_keeps_collapsed_runs_out_of_the_means(tmp_path):
    doc = {"suite": "fx", "dataset": "fixture", "seeds": [0, 1, 2], "rows": {"baseline": {}}}
    s = parse_suite(doc, SUITES / "fx.yaml")
    out = tmp_path / "out"
    for k, b in enumerate([0.30, 1.50, 0.20]):  # seed 1: abs rel >= 1
        _fake_run(out, "baseline", k, b)
    verdict = {"finished": True, "collapsed": {"step": 40, "reason": "depth output dead (inverse depth 0)"}}
    (run_dir(out, "baseline", 2) / "summary.json").write_text(json.dumps(verdict))  # seed 2: the trainer said so
    write_report(s, out)
    rows = list(csv.DictReader(io.StringIO((out / "report.csv").read_text())))
    got = next(r for r in rows if r["table"] == "cap50" and r["row"] == "baseline" and r["source"] == "ours")
    assert got["n"] == "1" and float(got["abs_rel"]) == pytest.approx(0.30)
    md = (out / "report.md").read_text()
    assert "- Baseline (`baseline`), seed 1: abs rel 1.500 >= 1 (cap50)" in md
    assert "- Baseline (`baseline`), seed 2: training health: depth output dead (inverse depth 0) (since step 40)" in md
    assert "| Baseline | 0.300 | *1.500 collapsed* | *0.200 collapsed* |" in md
    s_off = parse_suite({**doc, "eval": {"collapse_abs_rel": 0}}, SUITES / "fx.yaml")
    write_report(s_off, out)
    assert "seed 1: abs rel" not in (out / "report.md").read_text()


# ------------------------------------------------------------------ quick suite end to end


def _events(out):
    path = out / "ablation_log.jsonl"
    return [json.loads(x) for x in path.read_text().splitlines() if x.strip()] if path.exists() else []


def _wait_for_exit(pids):
    """Block until every process in ``pids`` has exited: an event (its pidfd turns readable), no clock."""
    for pid in pids:
        try:
            fd = os.pidfd_open(pid)
        except ProcessLookupError:
            continue  # gone already
        try:
            select.select([fd], [], [])
        finally:
            os.close(fd)


@pytest.mark.slow
def test_quick_suite_end_to_end_killed_and_resumed(tmp_path, capsys):
    import torch
    from featrecon.models.encoders import ResNet50Half

    weights = tmp_path / "imagenet_r50half.pt"
    torch.save(ResNet50Half().state_dict(), weights)  # a stand-in ImageNet encoder (fresh init)
    out = tmp_path / "abl"
    args = ["ablate", "--suite", str(QUICK), "--out", str(out), "--jobs", "1", "--progress-every", "30",
            "--set", f"artifacts.imagenet.path={weights}"]
    proc = subprocess.Popen([sys.executable, "-m", "featrecon", *args], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, cwd=REPO)
    while not list((out / "runs").glob("*/seed0/summary.json")):  # no clock: a hang is pytest-timeout's
        assert proc.poll() is None, "the suite exited before its first run finished"
        time.sleep(0.2)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    children = [e["child"] for e in _events(out) if e["event"] == "start"]
    _wait_for_exit(children)  # the orphaned step process stops on its parent's death
    before = {p.parent.parent.name: p.stat().st_mtime_ns for p in (out / "runs").glob("*/seed0/summary.json")}
    assert before and not (out / "report.md").exists()
    n_before = len(_events(out))
    assert main(args) == 0
    after_events = _events(out)[n_before:]
    trained = {e["step"] for e in after_events if e["event"] in ("train_new", "train_resume")}
    for row, mtime in before.items():
        assert (out / "runs" / row / "seed0" / "summary.json").stat().st_mtime_ns == mtime
        assert f"run/{row}/seed0" not in trained
    assert trained | {f"run/{r}/seed0" for r in before} >= {f"run/{r}/seed0" for r in PAPER_ROWS}
    for row in PAPER_ROWS:
        d = out / "runs" / row / "seed0"
        assert (d / "eval_depth" / "metrics.json").exists()
        assert (d / "eval_vo" / "result.json").exists() == (row in ("temporal", "full_nyuv2", "temporal2",
                                                                    "full_depth"))
    rows = list(csv.DictReader(io.StringIO((out / "report.csv").read_text())))
    ours50 = [r for r in rows if r["table"] == "cap50" and r["source"] == "ours"]
    # train.val_every=0: no validation curve, so no run counts as converged; each is still shown per seed
    assert [r["row"] for r in ours50] == list(PAPER_ROWS) and all(r["n"] == "0" and r["not_converged"] == "1"
                                                                  for r in ours50)
    per_seed = json.loads((out / "report.json").read_text())["per_seed"]
    assert all(per_seed[r]["0"]["depth"]["cap50"]["abs_rel"] is not None for r in PAPER_ROWS)
    md = (out / "report.md").read_text()
    assert "| ImageNet Feat. | ours" in md and "not run: " not in md
    assert (out / "abs_rel.png").stat().st_size > 1000
    assert (out / "commands.txt").read_text().count("featrecon ablate") == len(PAPER_ROWS)
    report = {n: (out / n).read_text() for n in ("report.md", "report.csv")}
    for n in report:
        (out / n).unlink()
    assert main(args + ["--report-only"]) == 0
    assert {n: (out / n).read_text() for n in report} == report
    # the suite edited since: its runs are not taken for the new config's, by the run or the report
    capsys.readouterr()
    for extra in ([], ["--report-only"]):
        assert main(args + ["--set", "set+=train.lr=0.002", *extra]) == 2
        err = capsys.readouterr().err
        assert "train.lr: 0.001 in the run, 0.002 now" in err and "delete the folder" in err
        assert {n: (out / n).read_text() for n in report} == report


def test_stale_comparison_counts_a_missing_key_as_its_default():
    """The config comparison shared by resume and the stale-run check (featrecon.config.first_difference)."""
    from featrecon.config import ABSENT, difference_text, first_difference

    def _first_difference(stored, planned, defaults):
        diff = first_difference(stored, planned, defaults)
        return None if diff is None else difference_text(diff, "in the run")

    defaults = {"loss": {"terms": {"ir": 1}, "options": {}}, "featdepth": {"steps": 1000}}
    stored = {"loss": {"terms": {"ir": 1}, "options": {}}}  # written before the featdepth section existed
    assert _first_difference(stored, {**defaults}, defaults) is None
    planned = {"loss": {"terms": {"ir": 0, "automask": 1}, "options": {}}, "featdepth": {"steps": 1000}}
    assert first_difference(stored, planned, defaults) == ("loss.terms.ir", 1, 0)
    assert _first_difference(stored, planned, defaults) == "loss.terms.ir: 1 in the run, 0 now"
    planned = {"loss": {"terms": {"ir": 1, "automask": 1}, "options": {}}}
    assert first_difference(stored, planned, defaults) == ("loss.terms.automask", ABSENT, 1)
    assert _first_difference(stored, planned, defaults) == "loss.terms.automask: absent in the run, 1 now"
    assert first_difference({"steps": 1, "lr": 2}, {"steps": 5, "lr": 2}, ignore=("steps",)) is None
    assert _first_difference({**stored, "gone": 3}, stored, defaults) is None  # a field removed since


def test_a_failed_step_shows_its_own_error_line_on_the_console(tmp_path):
    """The console line of a failed step ends with the one-line reason its log holds, not only the exit code."""
    from types import SimpleNamespace

    from featrecon.ablation import runner

    log = tmp_path / "run_baseline_seed0.log"
    log.write_text("train:  10%|#         | 2/20\nerror: /data/x/calib.txt: key 'P3' must have 12 numbers, got 11 numbers\n")
    seen = []
    proc = SimpleNamespace(poll=lambda: 2)
    state = SimpleNamespace(running={"run/baseline/seed0": (proc, 0.0, open(log))}, done_count=0, elapsed={},
                            n_todo=1, status={}, reason={}, out=tmp_path, by_id={}, echo=seen.append)
    runner._Steps.reap(state)
    assert seen == [f"[1/1] FAILED run/baseline/seed0 (exit 2): /data/x/calib.txt: key 'P3' must have 12 numbers, "
                    f"got 11 numbers; see {log}"]
    assert state.status["run/baseline/seed0"] == "failed"
