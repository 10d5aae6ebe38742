"""`asa compare DIR CONDITION OVER`: a paired gain read from an aggregated experiment's
summary.json, for a comparison its experiment file does not declare."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from asa_plugin import cli
from asa_plugin.experiment.compare import CompareError, compare


def _summary(tmp_path: Path, commits_b: list[str] | None = None) -> Path:
    """Conditions a (seeds 0-3) and b (seeds 2, 0, 1: another order, seed 3 missing)."""
    conditions = {
        "a": {"avg_return": {"mean": 4.5, "per_seed": [3.0, 5.0, 4.0, 6.0], "seeds": [0, 1, 2, 3]},
              "wall_time_s_median": 1.0, "commits": ["abc123"]},
        "b": {"avg_return": {"mean": 2.0, "per_seed": [1.0, 2.0, 3.0], "seeds": [2, 0, 1]},
              "wall_time_s_median": 1.0, "commits": commits_b or ["abc123"]},
    }
    (tmp_path / "summary.json").write_text(json.dumps({"conditions": conditions}, indent=2))
    return tmp_path


def test_the_gain_is_paired_by_seed_on_the_seeds_both_finished(tmp_path):
    gain = compare(_summary(tmp_path), "a", "b")
    g = gain["avg_return"]
    # seeds 0, 1, 2: a 3, 5, 4 against b 2, 3, 1 -> differences 1, 2, 3
    assert gain["seeds"] == [0, 1, 2] and g["per_seed"] == [1.0, 2.0, 3.0]
    assert (g["gain"], g["higher"], g["lower"]) == (2.0, 3, 0)
    assert (g["condition_mean"], g["over_mean"]) == (4.0, 2.0)
    assert g["sign_flip_p"] == 0.25  # 2 of the 8 sign patterns reach |6|
    assert gain["same_code"] and gain["exploratory"]


def test_seeds_restrict_the_comparison_and_must_be_finished_by_both(tmp_path):
    gain = compare(_summary(tmp_path), "a", "b", seeds=[1, 0])
    assert gain["seeds"] == [1, 0] and gain["avg_return"]["per_seed"] == [2.0, 1.0]
    assert gain["avg_return"]["sign_flip_p"] == 0.5
    with pytest.raises(CompareError, match=r"condition 'b' has no finished run of seed\(s\) \[3\]"):
        compare(tmp_path, "a", "b", seeds=[0, 3])


def test_unknown_names_and_missing_or_broken_summaries_are_clear_errors(tmp_path):
    _summary(tmp_path)
    with pytest.raises(CompareError, match=r"no condition 'bb'; did you mean 'b'\?"):
        compare(tmp_path, "a", "bb")
    with pytest.raises(CompareError, match=r"no metric 'avg_retrun'; did you mean 'avg_return'"):
        compare(tmp_path, "a", "b", metrics=["avg_retrun"])
    with pytest.raises(CompareError, match=r"summary.json does not exist.*--aggregate-only"):
        compare(tmp_path / "elsewhere", "a", "b")
    (tmp_path / "summary.json").write_text('{"conditions":\n  {"a": ,}}')
    with pytest.raises(CompareError, match=r"summary.json:2: not valid JSON"):
        compare(tmp_path, "a", "b")


def test_the_command_prints_a_table_marks_other_code_and_writes_nothing(tmp_path, capsys):
    _summary(tmp_path, commits_b=["def456"])
    before = sorted(p.name for p in tmp_path.iterdir())
    assert cli.main(["compare", str(tmp_path), "a", "b"]) == 0
    out = capsys.readouterr().out
    assert "a over b, seeds 0, 1, 2 (exploratory" in out
    assert "| avg_return | 4.000 | 2.000 | +2.000 | 3 / 0 | 0.250 |" in out
    assert "did not all run on one recorded commit (a: abc123; b: def456)" in out
    assert cli.main(["compare", str(tmp_path), "a", "b", "--seeds", "0-1", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["seeds"] == [0, 1]
    assert cli.main(["compare", str(tmp_path), "a", "c"]) == 2
    assert "no condition 'c'" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        cli.main(["compare", str(tmp_path), "a", "b", "--seeds", "0-x"])
    assert sorted(p.name for p in tmp_path.iterdir()) == before
