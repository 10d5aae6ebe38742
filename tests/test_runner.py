"""End-to-end tests of the ASA loop (`asa run`) with tiny budgets on Coin-gatherer."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from asa_plugin.run.failures import RunError
from asa_plugin.run.prepare import parse_budget_overrides, prepare_run
from asa_plugin.spec.models import SpecError

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

TINY = [
    "iterations=3",
    "steps_per_iteration=400",
    "adapter.num_envs=8",
    "adapter.horizon=25",
    "detector.min_count=3",
    "decision_rule.kind=manual",
    "decision_rule.iterations=[1]",
    "skill_training.iterations=2",
    "skill_training.steps_per_iteration=512",
    "skill_training.num_envs=8",
    "skill_training.horizon=60",
    "checkpoint_every=1",
]


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _events(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def test_budget_overrides_address_budget_and_dotted_fields():
    assert parse_budget_overrides(["iterations=5", "skill_training.horizon=40"]) == {
        "budget": {"iterations": 5},
        "skill_training": {"horizon": 40},
    }
    with pytest.raises(RunError, match="expected KEY=VALUE"):
        parse_budget_overrides(["iterations"])


def test_full_pipeline_detect_train_integrate_continue(tmp_path):
    out = tmp_path / "run"
    run = prepare_run(EXAMPLES / "coin_gatherer.yaml", out=str(out), budget=TINY, show_progress=False)
    run.run()

    rows = _rows(out / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    assert [int(r["n_skills"]) for r in rows] == [17, 18, 18]
    assert all(np.isfinite(float(r["avg_discounted_return"])) for r in rows)
    events = _events(out / "events.jsonl")
    added = [e for e in events if e["event"] == "skill_added"]
    assert len(added) == 1 and added[0]["iteration"] == 1 and added[0]["source"] == "asa"
    assert len(added[0]["skills"]) >= 2 and added[0]["f_score"] > 0
    assert len(added[0]["curve"]) == 2  # one entry per skill-training iteration
    assert run.adapter.n_skills == 18
    assert (out / "spec.yaml").exists() and (out / "curve.png").stat().st_size > 1000
    assert (out / "visitation.png").stat().st_size > 1000
    assert (out / "checkpoint" / "runner_state.json").exists()
    assert any((out / "tensorboard").iterdir())


@pytest.mark.slow  # trains end to end, several seconds
def test_policy_entropy_is_logged_and_the_guard_holds_an_undecided_policy_back(tmp_path):
    """policy_entropy (1 = the near-uniform initial policy) is a metrics.csv column; with
    max_policy_entropy below it the deadline adds nothing, with 1.0 it adds at the deadline."""
    budget = [b for b in TINY if not b.startswith("decision_rule")] + [
        "decision_rule.kind=f_score_jump", "decision_rule.deadline=1"]
    added = {}
    for guard in (0.5, 1.0):
        out = tmp_path / f"guard{guard}"
        prepare_run(EXAMPLES / "coin_gatherer.yaml", out=str(out), show_progress=False,
                    budget=[*budget, f"decision_rule.max_policy_entropy={guard}"]).run()
        rows = _rows(out / "metrics.csv")
        entropies = [float(r["policy_entropy"]) for r in rows]
        assert all(0.9 < e <= 1.0 for e in entropies), entropies  # SB3's small initial head
        added[guard] = [int(r["n_skills"]) for r in rows]
    assert added == {0.5: [17, 17, 17], 1.0: [17, 18, 18]}


@pytest.mark.slow  # trains end to end, several seconds
def test_resume_continues_where_the_checkpoint_left_off(tmp_path):
    out = tmp_path / "run"
    short = [b for b in TINY if not b.startswith("iterations=")] + ["iterations=2"]
    prepare_run(EXAMPLES / "coin_gatherer.yaml", out=str(out), budget=short, show_progress=False).run()
    assert len(_rows(out / "metrics.csv")) == 2

    resumed = prepare_run(None, resume=str(out), budget=["iterations=3"], show_progress=False)
    assert resumed.adapter.n_skills == 17  # before loading: a fresh agent
    resumed.run(resume=True)
    rows = _rows(out / "metrics.csv")
    assert [int(r["iteration"]) for r in rows] == [0, 1, 2]
    assert int(rows[-1]["n_skills"]) == 18  # the skill added at iteration 1 survived the resume


@pytest.mark.slow  # trains end to end, several seconds
def test_same_seed_same_metrics(tmp_path):
    budget = [b for b in TINY if not b.startswith("iterations=")] + ["iterations=2"]
    results = []
    for name in ("a", "b"):
        torch.manual_seed(123)  # the run must reseed everything itself
        prepare_run(EXAMPLES / "coin_gatherer.yaml", out=str(tmp_path / name), budget=budget,
                    show_progress=False).run()
        results.append([(r["avg_discounted_return"], r["low_level_steps"], r["n_skills"])
                        for r in _rows(tmp_path / name / "metrics.csv")])
    assert results[0] == results[1]


def test_refuses_to_overwrite_an_existing_run(tmp_path):
    """A folder with a checkpoint holds a run to resume (one without is started over:
    tests/test_reliability_crashes.py)."""
    out = tmp_path / "run"
    (out / "checkpoint").mkdir(parents=True)
    (out / "metrics.csv").write_text("iteration\n0\n")
    with pytest.raises(RunError, match="already holds a run; continue it with `asa run --resume"):
        prepare_run(EXAMPLES / "coin_gatherer.yaml", out=str(out), budget=TINY, show_progress=False)
    assert (out / "metrics.csv").read_text() == "iteration\n0\n"


def test_bad_spec_writes_nothing(tmp_path):
    from asa_plugin.spec.models import SpecError

    spec = tmp_path / "bad.yaml"
    spec.write_text((EXAMPLES / "coin_gatherer.yaml").read_text().replace("kind: hypercube", "kind: hypercub"))
    out = tmp_path / "run"
    with pytest.raises(SpecError) as err:
        prepare_run(spec, out=str(out), budget=TINY, show_progress=False)
    assert "did you mean" in str(err.value) and "hypercube" in str(err.value)
    assert not out.exists()


def test_reference_skill_is_added_at_the_given_iteration(tmp_path):
    out = tmp_path / "ideal"
    budget = [b for b in TINY if not b.startswith("decision_rule")] + [
        "decision_rule.kind=never",
        "reference_skill.name=ideal",
        "reference_skill.at_iteration=1",
    ]
    prepare_run(EXAMPLES / "coin_gatherer_base.yaml", out=str(out), budget=budget, show_progress=False).run()
    added = [e for e in _events(out / "events.jsonl") if e["event"] == "skill_added"]
    assert [(e["iteration"], e["name"], e["source"]) for e in added] == [(1, "ideal", "reference")]
    assert [int(r["n_skills"]) for r in _rows(out / "metrics.csv")] == [17, 18, 18]


@pytest.mark.slow  # trains end to end, several seconds
def test_skill_goal_changed_leaves_unchanged_dimensions_out_of_the_new_skill(tmp_path):
    out = tmp_path / "run"
    run = prepare_run(
        EXAMPLES / "coin_gatherer.yaml", out=str(out),
        budget=[*TINY, "iterations=2", "skill_goal.dims=changed"], show_progress=False,
    )
    run.run()
    (added,) = [e for e in _events(out / "events.jsonl") if e["event"] == "skill_added"]
    ignored = added["ignored_dims"]
    # picked-coin flags (dims 3..8) that no occurrence changed are context; positions (dims 0,
    # 1) move in most high-level steps of the batch, so they are never left out
    assert ignored and set(ignored) <= set(range(2, 9))
    skill = run.adapter.added_skills[-1]
    assert np.flatnonzero(skill.normalizer.ignored).tolist() == ignored
    assert np.flatnonzero(skill.stop_function.normalizer.ignored).tolist() == ignored


def test_tensorboard_gets_the_adapters_diagnostics_too(tmp_path):
    event_accumulator = pytest.importorskip("tensorboard.backend.event_processing.event_accumulator")
    out = tmp_path / "run"
    budget = ["iterations=2", "steps_per_iteration=50"]
    prepare_run(EXAMPLES / "coin_gatherer_hippo.yaml", out=str(out), budget=budget,
                show_progress=False).run()
    acc = event_accumulator.EventAccumulator(str(out / "tensorboard"))
    acc.Reload()
    tags = set(acc.Tags()["scalars"])
    assert {"asa/avg_return", "asa/low_level_steps"} <= tags
    # HiPPO's PPO diagnostics are not metrics.csv columns but are logged, one value per iteration
    assert {"adapter/manager_entropy", "adapter/clip_fraction", "adapter/value_loss"} <= tags
    assert [e.step for e in acc.Scalars("adapter/manager_entropy")] == [0, 1]
    assert "manager_entropy" not in _rows(out / "metrics.csv")[0]
    # the host's policy_entropy column, from HiPPO's action_probabilities
    assert all(0.0 <= float(r["policy_entropy"]) <= 1.0 for r in _rows(out / "metrics.csv"))


@pytest.mark.slow  # trains end to end, several seconds
def test_maze_bot_example_replays_its_candidate_to_warm_start_the_new_skill(tmp_path):
    """examples/maze_bot.yaml as committed (discrete commands, max_duration, replay warm start,
    time feature, keep_best), tiny budget: detect -> replay + fit -> train -> integrate."""
    out = tmp_path / "maze"
    budget = ["iterations=3", "steps_per_iteration=300", "adapter.num_envs=10",
              "adapter.horizon=25", "detector.min_count=3", "decision_rule.kind=manual",
              "decision_rule.iterations=[1]", "skill_training.iterations=2",
              "skill_training.steps_per_iteration=256", "skill_training.num_envs=4",
              "skill_training.horizon=30", "skill_training.warm_start_epochs=20",
              "env.skills=[forward,backward,turn_left]"]
    run = prepare_run(EXAMPLES / "maze_bot.yaml", out=str(out), budget=budget, show_progress=False)
    run.run()
    added = [e for e in _events(out / "events.jsonl") if e["event"] == "skill_added"]
    assert len(added) == 1 and added[0]["iteration"] == 1
    info = added[0]["training_info"]
    # the replayed sequence lands in its own end region (the env is deterministic given a state)
    assert info["replay_success_rate"] == 1.0
    assert 1 <= info["replay_median_steps"] <= 20  # max_duration = t_max = 20
    skill = run.adapter.skills[-1]
    assert skill.time_horizon == 30 and run.adapter.n_skills == 4
    rows = _rows(out / "metrics.csv")
    assert [int(r["n_skills"]) for r in rows] == [3, 4, 4]


def test_symbolic_t_max_and_max_duration_resolve_from_the_skill_cap(tmp_path):
    """One ASA block for envs with different caps: t_max: skill_cap, max_duration: t_max."""
    budget = ["iterations=1", "steps_per_iteration=40", "adapter.num_envs=4",
              "stop_function.t_max=skill_cap", "detector.max_duration=t_max",
              "env.skill_cap=12"]
    run = prepare_run(EXAMPLES / "coin_gatherer.yaml", out=str(tmp_path / "r"), budget=budget,
                      show_progress=False)
    assert run.skill_cap == 12 and run.detector.params.max_duration == 12
    budget[-1] = "stop_function.kind=fixed_duration"
    budget[3] = "stop_function.n=5"
    with pytest.raises(SpecError, match="has no t_max"):  # found when the spec validates
        prepare_run(EXAMPLES / "coin_gatherer.yaml", out=str(tmp_path / "s"), budget=budget,
                    show_progress=False)
