"""Budget accounting of ablation suites: a fine-tuned row's iterations and those of the models it
starts from add up to the suite's budget, and a suite that breaks the rule is refused in one line."""
from pathlib import Path

import pytest

from featrecon.ablation.budget import own_steps, total_steps
from featrecon.ablation.steps import run_overrides
from featrecon.ablation.suite import load_suite, parse_suite
from featrecon.errors import ConfigError

SUITES = Path(__file__).resolve().parents[1] / "configs" / "ablation"
WHERE = SUITES / "budget.yaml"


def _doc(**rows):
    base = {"baseline": {},
            "baseline_s1": {"config": "../rows/baseline.yaml", "start": True, "set": ["train.steps=10"]},
            "baseline_s2": {"config": "../rows/baseline.yaml", "start": True, "init_from": "baseline_s1",
                            "set": ["train.steps=5"]},
            "baseline_continued": {"config": "../rows/baseline.yaml", "init_from": "baseline_s2"},
            "temporal": {"init_from": "baseline_s2"}}
    base.update(rows)
    return {"suite": "b", "seeds": [0], "budget": 30, "set": ["data.width=64"], "rows": base}


def test_fine_tuned_rows_add_up_to_the_budget(tmp_path):
    s = parse_suite(_doc(), WHERE)
    own = {r: own_steps(s, r) for r in s.rows}
    assert own == {"baseline": 30, "baseline_s1": 10, "baseline_s2": 5, "baseline_continued": 15, "temporal": 15}
    total = {r: total_steps(s, r) for r in s.rows}
    assert total == {"baseline": 30, "baseline_s1": 10, "baseline_s2": 15, "baseline_continued": 30, "temporal": 30}
    assert s.compared_rows() == ["baseline", "baseline_continued", "temporal"]
    # what the trainer is told: the row's own share, after the suite's and the row's --set strings
    over = run_overrides(s, tmp_path, "temporal", 0)
    assert over.index("train.steps=15") > over.index("data.width=64")
    assert any(o.startswith("train.init_from=") and "baseline_s2" in o for o in over)
    assert "train.steps=10" in run_overrides(s, tmp_path, "baseline_s1", 0)


def test_an_explicit_total_that_matches_is_accepted():
    s = parse_suite(_doc(temporal={"init_from": "baseline_s2", "set": ["train.steps=15"]}), WHERE)
    assert total_steps(s, "temporal") == 30


@pytest.mark.parametrize("rows, key, text", [
    ({"temporal": {"init_from": "baseline_s2", "set": ["train.steps=20"]}}, "rows.temporal",
     "totals 35 iterations"),
    ({"baseline_s1": {"config": "../rows/baseline.yaml", "start": True}}, "rows.baseline_s1.set",
     "needs train.steps"),
    ({"baseline_s1": {"config": "../rows/baseline.yaml", "start": True, "set": ["train.steps=30"]}},
     "rows.baseline_s1", "not less than the budget"),
    ({"baseline_s2": {"config": "../rows/baseline.yaml", "start": True, "init_from": "baseline_s1",
                      "set": ["train.steps=x"]}}, "train.steps", "expected an integer"),
])
def test_budget_violations_name_the_row(rows, key, text):
    with pytest.raises(ConfigError) as exc:
        parse_suite(_doc(**rows), WHERE)
    msg = str(exc.value)
    assert "\n" not in msg and key in msg and text in msg


def test_a_budget_suite_refuses_a_global_step_count():
    doc = _doc()
    doc["set"].append("train.steps=3")
    with pytest.raises(ConfigError, match="set: train.steps"):
        parse_suite(doc, WHERE)


def test_the_budget_must_be_a_non_negative_integer():
    for bad in (-5, "many"):
        doc = _doc()
        doc["budget"] = bad
        with pytest.raises(ConfigError, match="budget"):
            parse_suite(doc, WHERE)


def test_suites_without_a_budget_are_unchanged():
    s = load_suite(SUITES / "synthetic_quick.yaml")
    assert s.budget == 0 and s.compared_rows() == list(s.rows)


def test_the_converged_suite_compares_every_row_at_one_budget():
    s = load_suite(SUITES / "synthetic_converged.yaml")
    assert s.budget > 0 and s.seeds == [0, 1, 2]
    assert {r: total_steps(s, r) for r in s.compared_rows()} == {r: s.budget for r in s.compared_rows()}
    assert all(total_steps(s, r) < s.budget for r in s.rows if s.rows[r].start)
    # as the released train.sh files: Temporal from the stereo model, Full from Temporal; each chained
    # row beside a control of the same stages
    assert s.rows["temporal"].init_from == "temporal_s2" and s.rows["temporal_s2"].init_from == "baseline_s1"
    assert s.rows["full_nyuv2"].init_from == "temporal_s2" and s.rows["full_depth"].init_from == "temporal2_s2"
    assert s.rows["baseline_continued"].init_from == s.rows["nyuv2_feat"].init_from == "baseline_s2"
    assert s.rows["temporal"].reference == "baseline_continued"
