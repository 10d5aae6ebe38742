"""The example adapter package: installed into a temporary target, found via its entry point,
driven by the ``asa run`` loop (detect -> train a skill -> integrate -> checkpoint -> resume)."""

from __future__ import annotations

import csv
import json
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import torch
from example_packages import installed_example

from asa_plugin.contracts.protocols import TrainedSkill
from asa_plugin.contracts.records import Candidate
from asa_plugin.integration.integrators import SubpathAvgIntegrator
from asa_plugin.plugins.registry import get_registry
from asa_plugin.run.prepare import prepare_run

pytestmark = pytest.mark.slow  # installs the example package with pip


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # tiny networks: one thread is fastest on a busy machine
    yield from installed_example(tmp_path_factory, "minimal_adapter", "asa_linear_softmax")
    torch.set_num_threads(threads)


def build(seed=0, **params):
    from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite

    spec = {"kind": "linear_softmax", "num_envs": 4, "horizon": 5, **params}
    return get_registry().build("adapter", spec, suite=CoinGathererSuite(skill_cap=10),
                                seed=seed, steps_per_iteration=20)


def test_the_entry_point_registers_the_adapter_with_its_distribution(installed):
    reg = get_registry().get("adapter", "linear_softmax")
    assert (reg.distribution, reg.version) == ("asa-linear-softmax", "0.1.0")
    assert reg.plugin == "linear_softmax"
    assert str(installed) in sys.modules[reg.factory.__module__].__file__
    assert {"options", "option_critic"} <= set(get_registry().names("adapter"))


def test_train_iteration_batch_and_head_growth(installed):
    adapter = build()
    metrics = adapter.train_iteration()
    assert metrics["n_skills"] == 17 and metrics["n_episodes"] == 4
    batch = adapter.collect_batch()
    assert batch.n_steps == 20 and batch.n_skills == 17
    assert all(s.start_state is not None for t in batch.trajectories for s in t.steps)
    obs = batch.all_observations()
    with torch.no_grad():
        before = torch.softmax(adapter.head(adapter.features(obs)), 1).numpy()
    candidate = Candidate(skills=(0, 3), count=2, null_count=0.5, f_score=4.0,
                          start_observations=obs[:2], end_observations=obs[2:4])
    ideal = adapter.suite.reference_skills()["ideal"]
    adapter.add_skill(TrainedSkill(skill=ideal), SubpathAvgIntegrator(), candidate)
    with torch.no_grad():
        after = torch.softmax(adapter.head(adapter.features(obs)), 1).numpy()
    np.testing.assert_allclose(after[:, :17] / after[:, :17].sum(1, keepdims=True), before,
                               rtol=1e-5, atol=1e-7)
    assert adapter.optimizer.param_groups[0]["params"][0] is adapter.head.weight
    assert adapter.train_iteration()["n_skills"] == 18


def write_spec(path: Path) -> Path:
    path.write_text(textwrap.dedent("""\
        name: minimal_adapter
        seed: 1
        env: {kind: asa/CoinGatherer-v0, skill_cap: 10}
        adapter: {kind: linear_softmax, num_envs: 4, horizon: 5, lr: 0.05}
        budget: {iterations: 3, steps_per_iteration: 20}
        detector: {kind: trie, min_count: 1, min_f_score: 0.0}
        decision_rule: {kind: manual, iterations: [0]}
        skill_training: {kind: sb3, algorithm: ppo, net_arch: [8], iterations: 1,
                         steps_per_iteration: 32, horizon: 8, num_envs: 2}
        stop_function: {kind: end_region, eps: 0.5, t_max: 10}
        integrator: {kind: start_obs_avg}
        """))
    return path


def test_asa_run_loop_adds_a_skill_checkpoints_and_resumes(installed, tmp_path):
    spec = write_spec(tmp_path / "spec.yaml")
    run = prepare_run(spec, out=str(tmp_path / "run"), budget=["iterations=2"],
                      show_progress=False)
    out = run.run()
    with open(out / "metrics.csv") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [0, 1]
    assert [int(float(r["n_skills"])) for r in rows] == [18, 18]  # added after iteration 0
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    [added] = [e for e in events if e["event"] == "skill_added"]
    assert added["iteration"] == 0 and added["skill_index"] == 17 and added["source"] == "asa"
    assert (out / "checkpoint" / "adapter" / "weights.pt").exists()

    resumed = prepare_run(None, resume=str(out), budget=["iterations=3"], show_progress=False)
    resumed.run(resume=True)
    assert resumed.adapter.n_skills == 18 and resumed.adapter.iteration == 3
    with open(out / "metrics.csv") as f:
        assert [int(r["iteration"]) for r in csv.DictReader(f)] == [0, 1, 2]


def test_an_entropy_guard_on_an_adapter_without_probabilities_is_refused_before_any_work(
        installed, tmp_path):
    from asa_plugin.spec.models import SpecError

    spec = write_spec(tmp_path / "spec.yaml")
    text = spec.read_text().replace("decision_rule: {kind: manual, iterations: [0]}",
                                    "decision_rule: {kind: f_score_jump, max_policy_entropy: 0.5}")
    spec.write_text(text)
    out = tmp_path / "run"
    with pytest.raises(SpecError) as err:
        prepare_run(spec, out=str(out), show_progress=False)
    message = str(err.value)
    assert f"{spec}:7 decision_rule:" in message and "policy_entropy" in message
    assert "action_probabilities" in message and "linear_softmax" in message
    assert not out.exists()


def test_the_model_adapter_stays_short_enough_to_read():
    adapter = Path(__file__).resolve().parents[1] / "examples/minimal_adapter/asa_linear_softmax/adapter.py"
    assert len(adapter.read_text().splitlines()) < 150  # the guide promises "under 150 lines"
