"""Every run folder records the code it ran on; the aggregate names each condition's commits and
marks a comparison whose sides ran on different code."""

from __future__ import annotations

import json
import subprocess
from pathlib import Path

import yaml

from asa_plugin.experiment.aggregate import aggregate
from asa_plugin.experiment.grid import load_experiment
from asa_plugin.run import provenance
from asa_plugin.run.prepare import prepare_run
from asa_plugin.run.provenance import (
    code_provenance,
    read_provenance,
    record_provenance,
    run_commits,
)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
ROOT = Path(__file__).resolve().parents[1]


def test_code_provenance_names_the_commit_the_package_was_imported_from():
    record = code_provenance()
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "HEAD"], capture_output=True,
                          text=True, check=False).stdout.strip()
    if (ROOT / ".git").exists() and head:
        assert record["commit"] == head and isinstance(record["dirty"], bool)
    assert record["libraries"]["numpy"] and record["libraries"]["torch"]
    assert record["package_version"] and record["python"]


def test_a_tree_without_git_has_no_commit_unless_the_environment_names_it(tmp_path, monkeypatch):
    monkeypatch.setattr(provenance, "source_root", lambda: tmp_path)
    assert code_provenance()["commit"] is None
    monkeypatch.setenv("ASA_SOURCE_COMMIT", "abc1234def")
    assert code_provenance()["commit"] == "abc1234def"


def test_segments_of_rerun_iterations_are_replaced(tmp_path, monkeypatch):
    commits = iter(["a" * 40, "b" * 40, "c" * 40])
    monkeypatch.setattr(provenance, "code_provenance",
                        lambda: {"commit": next(commits), "dirty": False})
    record_provenance(tmp_path, 0)
    record_provenance(tmp_path, 5)
    assert run_commits(tmp_path) == ["aaaaaaa", "bbbbbbb"]
    record_provenance(tmp_path, 5)  # iterations 5.. run again on other code
    assert [s["from_iteration"] for s in read_provenance(tmp_path)] == [0, 5]
    assert run_commits(tmp_path) == ["aaaaaaa", "ccccccc"]
    (tmp_path / "provenance.json").write_bytes(b"\xff\x00 not json")
    assert read_provenance(tmp_path) == [] and run_commits(tmp_path) == []


def test_a_run_writes_its_provenance(tmp_path):
    out = tmp_path / "run"
    tiny = ["iterations=1", "steps_per_iteration=200", "adapter.num_envs=4", "adapter.horizon=10"]
    prepare_run(EXAMPLES / "coin_gatherer_base.yaml", out=str(out), budget=tiny,
                show_progress=False).run()
    (segment,) = json.loads((out / "provenance.json").read_text())["segments"]
    assert segment["from_iteration"] == 0
    assert segment["libraries"]["stable-baselines3"] and "commit" in segment


def test_the_aggregate_names_commits_and_marks_comparisons_across_code(tmp_path, monkeypatch):
    out = tmp_path / "out"
    commit_of = {"base": "1" * 40, "asa": "1" * 40, "other": "2" * 40}
    for condition, commit in commit_of.items():
        for seed in (0, 1):
            run = out / "runs" / condition / f"seed{seed}"
            run.mkdir(parents=True)
            (run / "metrics.csv").write_text(f"iteration,avg_return,wall_time\n0,{seed + 1},1\n")
            (run / "DONE").write_text("finished\n")
            monkeypatch.setattr(provenance, "code_provenance",
                                lambda commit=commit: {"commit": commit, "dirty": False})
            record_provenance(run, 0)
    spec = {"name": "t", "output_dir": str(out), "seeds": [0, 1], "final_window": 1,
            "metrics": ["avg_return"],
            "conditions": [{"name": c, "spec": "x.yaml"} for c in commit_of],
            "gains": [{"condition": "asa", "over": "base"}, {"condition": "other", "over": "base"}]}
    (tmp_path / "x.yaml").write_text("name: x\n")
    path = tmp_path / "e.yaml"
    path.write_text(yaml.safe_dump(spec))
    summary = aggregate(load_experiment(path))
    assert summary["conditions"]["asa"]["commits"] == ["1111111"]
    same, across = summary["gains"]
    assert same["same_code"] is True and across["same_code"] is False
    text = (out / "summary.md").read_text()
    assert "asa: 1111111" in text and "other: 2222222" in text
    line = next(x for x in text.splitlines() if x.startswith("Gain of other over base"))
    assert "did not all run on one clean commit" in line and "other: 2222222" in line
    assert "nan" not in text.lower()  # no NaN, and no word that holds one
    line = next(x for x in text.splitlines() if x.startswith("Gain of asa over base"))
    assert "did not all run on one clean commit" not in line
