"""Adoption metrics of an added skill (share, adoption lag, dip) and retiring unused skills."""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
from pathlib import Path

import numpy as np
import pytest
from test_hierarchical_vec_env import Duration, Move
from test_options_adapter import candidate_for, make_adapter

from asa_plugin.contracts.protocols import TrainedSkill
from asa_plugin.contracts.records import Batch, Trajectory
from asa_plugin.experiment.aggregate import adoption_by_condition
from asa_plugin.integration.integrators import RandomIntegrator, SubpathAvgIntegrator
from asa_plugin.run.adoption import adoption, decision_shares, skills_adoption
from asa_plugin.run.logs import METRIC_FIELDS, metric_fields

ROOT = Path(__file__).resolve().parents[1]


def trajectory(skills):
    return Trajectory.from_arrays(skills, np.zeros((len(skills) + 1, 2)))


# ---- the numbers ------------------------------------------------------------------------------


def test_decision_shares_count_every_decision_of_the_batch():
    batch = Batch([trajectory([0, 3, 3]), trajectory([]), trajectory([1, 3, 0, 2])], n_skills=4)
    shares = decision_shares(batch, [3, 2])
    assert shares == {3: pytest.approx(3 / 7), 2: pytest.approx(1 / 7)}
    assert decision_shares(Batch([trajectory([])], n_skills=4), [3]) == {3: 0.0}
    assert decision_shares(Batch([trajectory([0, 1])], n_skills=6), [5]) == {5: 0.0}


def test_adoption_lag_dip_and_final_share():
    iterations = list(range(10, 41))
    # decided after iteration 10; the share grows 0.02 per iteration up to 0.4, then stays
    shares = [min(0.02 * (t - 10), 0.4) for t in iterations]
    returns = [5.0] + [5.0 - (1.5 if t == 14 else 0.5) for t in iterations[1:]]
    got = adoption(10, iterations, shares, returns, window=10, horizon=20)
    assert got["final_share"] == pytest.approx(0.4)
    assert got["adoption_lag"] == 10  # 0.02 * 10 = 0.2 = half of 0.4
    assert got["dip"] == pytest.approx(1.5)
    # a dip after the horizon does not count; a rise is no dip
    late = [5.0] + [5.0 - (3.0 if t == 35 else 0.0) for t in iterations[1:]]
    assert adoption(10, iterations, shares, late, horizon=20)["dip"] == 0.0


def test_adoption_of_a_skill_never_used_or_decided_at_the_end():
    never = adoption(0, [0, 1, 2], [0.0, 0.0, 0.0], [1.0, 1.0, 1.0])
    assert never["final_share"] == 0.0 and never["adoption_lag"] is None
    assert adoption(5, [4, 5], [0.0, 0.0], [1.0, 1.0]) == {
        "final_share": None, "adoption_lag": None, "dip": None}
    unknown = adoption(0, [0, 1], [0.0, 0.5], [math.nan, 1.0])
    assert unknown["dip"] is None and unknown["adoption_lag"] == 1


def test_skills_adoption_reads_a_runs_events_and_rows():
    events = [
        {"event": "candidates", "iteration": 0, "top": []},
        {"event": "skill_added", "iteration": 1, "name": "asa_1", "skill_index": 4},
        {"event": "skill_usage", "iteration": 2, "shares": {"asa_1": 0.1}},
        {"event": "skill_usage", "iteration": 3, "shares": {"asa_1": 0.3}},
        {"event": "skill_added", "iteration": 3, "name": "asa_2", "skill_index": 5},
        {"event": "skill_usage", "iteration": 4, "shares": {"asa_1": 0.3, "asa_2": 0.0}},
        {"event": "skill_retired", "iteration": 4, "name": "asa_2", "skill_index": 5},
    ]
    rows = [{"iteration": float(t), "avg_discounted_return": r}
            for t, r in enumerate([1.0, 2.0, 1.5, 2.5, 3.0])]
    got = skills_adoption(events, rows)
    assert got["asa_1"]["iteration"] == 1 and got["asa_1"]["retired_at"] is None
    assert got["asa_1"]["final_share"] == pytest.approx(0.7 / 3)
    assert got["asa_1"]["adoption_lag"] == 2  # 0.3 >= 0.117 first at iteration 3
    assert got["asa_1"]["dip"] == pytest.approx(0.5)
    assert got["asa_2"]["final_share"] == 0.0 and got["asa_2"]["adoption_lag"] is None
    assert got["asa_2"]["retired_at"] == 4
    # a run written before skill_usage was logged has no shares to report
    old = skills_adoption([e for e in events if e["event"] != "skill_usage"], rows)
    assert old["asa_1"]["final_share"] is None and old["asa_1"]["dip"] == pytest.approx(0.5)


def test_adoption_by_condition_takes_each_runs_first_skill():
    def row(condition, seed, share, lag, dip, retired=None):
        return {"condition": condition, "seed": seed, "final_share": share,
                "adoption_lag": lag, "dip": dip, "retired_at": retired}

    added = [row("asa", 0, 0.2, 4, 0.5), row("asa", 0, 0.0, None, 0.0, retired=50),
             row("asa", 1, 0.1, 8, 0.1), row("asa", 2, 0.0, None, 0.3),
             row("old", 0, None, None, 0.2)]
    got = adoption_by_condition(added)
    assert set(got) == {"asa"}  # "old" logged no shares
    assert got["asa"] == {"n_runs": 3, "final_share_mean": pytest.approx(0.1),
                          "adoption_lag_median": 6.0, "never_adopted": 1,
                          "dip_mean": pytest.approx(0.3), "retired": 1}


# ---- retiring in the options adapter -------------------------------------------------------


def test_retire_skill_masks_the_unit_through_growth_and_checkpoints(tmp_path):
    adapter = make_adapter(seed=3)
    adapter.train_iteration()
    obs = np.random.default_rng(0).uniform(0, 5, size=(16, 2)).astype(np.float32)
    before = adapter.action_probabilities(obs)
    adapter.retire_skill(2)
    masked = adapter.action_probabilities(obs)
    assert (masked[:, 2] == 0).all()
    others = [0, 1, 3, 4, 5]
    np.testing.assert_allclose(masked[:, others],
                               before[:, others] / before[:, others].sum(1, keepdims=True),
                               rtol=1e-5)
    weights = adapter.policy.action_net.weight.detach().clone()
    for _ in range(2):  # sampling (numpy copy of the policy) never chooses it; no gradient
        adapter.train_iteration()
        used = np.concatenate([t.skills for t in adapter.collect_batch().trajectories])
        assert used.size and 2 not in used
    # no gradient reaches the masked row: the TRPO line search moves it by float rounding only
    np.testing.assert_allclose(adapter.policy.action_net.weight.detach()[2], weights[2],
                               rtol=0, atol=1e-6)
    assert (adapter.policy.action_net.weight.detach()[0] - weights[0]).abs().max() > 1e-4
    # a skill added later: a new head, still masked at 2; the random integrator sees real rows
    adapter.add_skill(TrainedSkill(skill=Move(1, Duration(1), "east1")), RandomIntegrator(),
                      candidate_for(adapter))
    assert adapter.n_skills == 7 and (adapter.action_probabilities(obs)[:, 2] == 0).all()
    assert np.isfinite(adapter.policy.action_net.bias.detach().numpy()).all()
    assert abs(float(adapter.policy.action_net.bias.detach()[-1])) < 10
    adapter.save(tmp_path / "ckpt")
    restored = make_adapter(seed=3)
    restored.load(tmp_path / "ckpt")
    assert restored.retired == [2]
    assert (restored.action_probabilities(obs)[:, 2] == 0).all()
    with pytest.raises(ValueError, match="not a skill of this adapter"):
        adapter.retire_skill(7)


def test_a_checkpoint_without_retired_units_loads_unmasked(tmp_path):
    adapter = make_adapter(seed=4)
    adapter.train_iteration()
    adapter.add_skill(TrainedSkill(skill=Move(1, Duration(1), "east1")), SubpathAvgIntegrator(),
                      candidate_for(adapter))
    adapter.save(tmp_path / "ckpt")
    restored = make_adapter(seed=4)
    restored.load(tmp_path / "ckpt")
    assert restored.retired == [] and restored._mask_handle is None
    obs = np.ones((3, 2), dtype=np.float32)
    np.testing.assert_allclose(restored.action_probabilities(obs),
                               adapter.action_probabilities(obs), rtol=1e-6)


# ---- in a run ---------------------------------------------------------------------------------

TINY = ["iterations=7", "budget.steps_per_iteration=300", "adapter.num_envs=6",
        "adapter.horizon=25", "decision_rule.kind=manual", "decision_rule.iterations=[1]",
        "detector.min_count=3", "detector.min_f_score=1.0", "skill_training.iterations=1",
        "skill_training.steps_per_iteration=200", "skill_training.num_envs=4"]


def run_tiny(out, *sets, example="coin_gatherer"):
    from asa_plugin.cli import main

    with contextlib.redirect_stdout(io.StringIO()) as text, \
            contextlib.redirect_stderr(io.StringIO()) as err:
        status = main(["run", str(ROOT / "examples" / f"{example}.yaml"), "--out", str(out),
                       "--quiet", "--set", *TINY, *sets])
    return status, text.getvalue() + err.getvalue()


def events_of(out):
    return [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]


@pytest.mark.slow  # three tiny Coin-gatherer runs, ~15 s
def test_a_run_logs_shares_retires_an_unused_skill_and_resumes(tmp_path):
    status, _ = run_tiny(tmp_path / "keep")
    assert status == 0
    with open(tmp_path / "keep" / "metrics.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert list(rows[0]) == METRIC_FIELDS
    shares = [float(r["added_skill_share"]) for r in rows]
    assert shares[:2] == [0.0, 0.0] and all(0 <= s <= 1 for s in shares)
    usage = [e for e in events_of(tmp_path / "keep") if e["event"] == "skill_usage"]
    assert [e["iteration"] for e in usage] == list(range(2, 7))
    assert [e["shares"]["asa_1"] for e in usage] == pytest.approx(shares[2:], abs=1e-6)

    out = tmp_path / "retire"
    status, _ = run_tiny(out, "retire_unused={iterations: 2, below_share: 0.9}")
    assert status == 0
    events = events_of(out)
    retired = [e for e in events if e["event"] == "skill_retired"]
    assert len(retired) == 1 and retired[0]["iteration"] == 3
    assert retired[0]["name"] == "asa_1" and "below 0.9 for 2 iterations" in retired[0]["reason"]
    after = [e["shares"]["asa_1"] for e in events
             if e["event"] == "skill_usage" and e["iteration"] > 3]
    assert after == [0.0, 0.0, 0.0]
    from asa_plugin.cli import main

    with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(io.StringIO()):
        assert main(["run", "--resume", str(out), "--quiet", "--set",
                     "budget.iterations=9"]) == 0
    resumed = [e for e in events_of(out) if e["event"] == "skill_usage" and e["iteration"] > 6]
    assert [e["shares"]["asa_1"] for e in resumed] == [0.0, 0.0]
    from asa_plugin.run.summary import summarize_run

    text = summarize_run(out)
    assert "Adoption:" in text and "retired after iteration 3 (unused)" in text


def test_retire_unused_needs_an_adapter_that_retires(tmp_path):
    pytest.importorskip("mujoco")
    status, text = run_tiny(tmp_path / "oc", "retire_unused=5",
                            example="maze_bot_option_critic")
    assert status != 0
    assert "retire_unused" in text and "has no retire_skill" in text
    assert not (tmp_path / "oc" / "metrics.csv").exists()


def test_retire_unused_in_the_spec():
    from asa_plugin.spec.models import RetireUnused

    assert RetireUnused.model_validate(30).iterations == 30
    assert RetireUnused.model_validate(30).below_share == 0.01
    with pytest.raises(ValueError, match="below_share"):
        RetireUnused.model_validate({"iterations": 3, "below_share": 1.5})
    with pytest.raises(ValueError, match="iterations"):
        RetireUnused.model_validate({"iterations": 0})


def test_a_resumed_run_keeps_the_metrics_layout_it_was_started_with(tmp_path):
    old = [f for f in METRIC_FIELDS if f != "added_skill_share"]
    path = tmp_path / "metrics.csv"
    path.write_text(",".join(old) + "\n")
    assert metric_fields(path) == old
    path.write_text(",".join(METRIC_FIELDS) + "\n")
    assert metric_fields(path) == METRIC_FIELDS
    path.write_text("something,else\n")
    assert metric_fields(path) == METRIC_FIELDS
    assert metric_fields(tmp_path / "missing.csv") == METRIC_FIELDS
