"""Tests of the replay warm start (asa_plugin/training/demonstrations.py) and the time feature.

Task: the grid walker of tests/test_skill_env.py. The candidate is [right, left, left] from
(1, y): the walker visits (1, y) twice, first going right, then going left, so the action in
that cell depends on how long the skill has been running, which only the time feature tells.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from asa_plugin.contracts.protocols import SkillTrainingContext
from asa_plugin.contracts.records import Candidate
from asa_plugin.training.demonstrations import fit_policy, replay_candidate
from asa_plugin.training.rewards import HypercubeReward
from asa_plugin.training.sb3 import LearnedSkill, SB3SkillFactory
from asa_plugin.training.skill_env import (
    SkillLearningVecEnv,
    append_time_feature,
    normalize_observations,
)
from asa_plugin.training.stop_functions import FixedDuration

sys.path.insert(0, str(Path(__file__).parent))
from test_skill_env import LEFT, RIGHT, GridWalkerBatch, grid_normalizer

HORIZON = 10


class OneMove:
    """A scripted grid skill: one primitive move, then its fixed-duration stop fires."""

    def __init__(self, action: int):
        self.action = action
        self.stop_function = FixedDuration(1)
        self.resets = 0

    def reset(self, num_slots, rng):
        self.resets += 1
        self.stop_function.reset(num_slots, rng)

    def begin(self, slots, start_observations):
        self.stop_function.begin(slots, start_observations)

    def act(self, observations, steps, slots):
        return np.full(len(observations), self.action, dtype=np.int64)


def there_and_back() -> Candidate:
    """[right, left, left] from (1, y): ends in (0, y)."""
    starts = [np.array([1, y, 0, 500 + y], dtype=np.int64) for y in range(5)]
    start_obs = np.array([[1.0, y] for y in range(5)])
    ends = np.array([[0.0, y] for y in range(5)])
    return Candidate(skills=(0, 1, 1), count=5, null_count=1.0, f_score=5.0,
                     start_observations=start_obs, end_observations=ends, start_states=starts,
                     end_states=[None] * 5)


def policy_obs(time_feature: bool):
    def transform(raw, steps):
        out = normalize_observations(grid_normalizer(), raw)
        return append_time_feature(out, steps, HORIZON) if time_feature else out
    return transform


def replay(time_feature: bool = True, num_envs: int = 2, skills=None):
    skills = skills if skills is not None else [OneMove(RIGHT), OneMove(LEFT)]
    return replay_candidate(there_and_back(), skills, lambda n, s: GridWalkerBatch(n, seed=s),
                            policy_obs(time_feature), grid_normalizer(), eps=0.1, skill_cap=5,
                            horizon=HORIZON, num_envs=num_envs, seed=0)


def make_context(skills=None) -> SkillTrainingContext:
    return SkillTrainingContext(
        make_vector_env=lambda n, s: GridWalkerBatch(n, seed=s), reward=HypercubeReward(0.1),
        normalizer=grid_normalizer(), stop_function=FixedDuration(3), seed=0, name="asa_1",
        skills=skills, skill_cap=5,
    )


# -- replay ---------------------------------------------------------------------------------


def test_replay_reproduces_the_candidate_from_every_start_state_in_chunks():
    skills = [OneMove(RIGHT), OneMove(LEFT)]
    demos = replay(num_envs=2, skills=skills)  # 5 start states in chunks of 2, 2 and 1
    assert demos.reached.tolist() == [True] * 5
    assert demos.lengths.tolist() == [3] * 5
    assert demos.observations.shape == (15, 3)
    assert sorted(demos.actions.tolist()) == [RIGHT] * 5 + [LEFT] * 10
    # time feature: 0, 1/10, 2/10 for the three steps of every execution
    np.testing.assert_allclose(np.unique(demos.observations[:, -1]), [0.0, 0.1, 0.2], atol=1e-6)
    # the agent's own skills are untouched (copies were replayed)
    assert [s.resets for s in skills] == [0, 0]


def test_replay_stops_at_the_horizon_and_reports_missed_end_regions():
    demos = replay_candidate(there_and_back(), [OneMove(RIGHT), OneMove(LEFT)],
                             lambda n, s: GridWalkerBatch(n, seed=s), policy_obs(False),
                             grid_normalizer(), eps=0.1, skill_cap=5, horizon=2, seed=0)
    assert demos.lengths.tolist() == [2] * 5
    assert not demos.reached.any()


def test_replay_rejects_unknown_skill_indices_and_missing_states():
    with pytest.raises(ValueError, match="refers to skill 1, but the agent has 1 skills"):
        replay(skills=[OneMove(RIGHT)])
    cand = there_and_back()
    cand.start_states = [None] * 5
    with pytest.raises(ValueError, match="no restorable start states"):
        replay_candidate(cand, [OneMove(RIGHT), OneMove(LEFT)],
                         lambda n, s: GridWalkerBatch(n, seed=s), policy_obs(False),
                         grid_normalizer(), 0.1, 5, HORIZON)


# -- fit --------------------------------------------------------------------------------------


def fitted_accuracy(time_feature: bool) -> float:
    torch.manual_seed(0)
    factory = SB3SkillFactory(net_arch=[32, 32], steps_per_iteration=64, horizon=HORIZON,
                              num_envs=4, time_feature=time_feature)
    venv = factory.build_env(there_and_back(), make_context())
    model = factory.build_model(venv, seed=0)
    demos = replay(time_feature=time_feature)
    losses = fit_policy(model.policy, demos, epochs=300, learning_rate=3e-3, seed=0)
    assert losses[-1] < losses[0]
    predicted, _ = model.policy.predict(demos.observations, deterministic=True)
    return float(np.mean(predicted == demos.actions))


def test_fit_reproduces_a_time_dependent_sequence_only_with_the_time_feature():
    assert fitted_accuracy(time_feature=True) == 1.0
    # (1, y) is visited twice with different actions: without time at most 2 of 3 are right
    assert fitted_accuracy(time_feature=False) <= 2 / 3 + 1e-9


# -- the factory and the trained skill --------------------------------------------------------


def test_factory_warm_start_gives_a_skill_that_runs_the_sequence_with_steps():
    factory = SB3SkillFactory(net_arch=[32, 32], steps_per_iteration=64, horizon=HORIZON,
                              num_envs=4, iterations=1, time_feature=True, warm_start="replay",
                              warm_start_epochs=300)
    trained = factory(there_and_back(), make_context(skills=[OneMove(RIGHT), OneMove(LEFT)]))
    assert factory.last_demonstrations.success_rate == 1.0
    assert trained.info == {"replay_success_rate": 1.0, "replay_median_steps": 3.0,
                            "iterations": 1}
    skill = trained.skill
    assert skill.time_horizon == HORIZON
    # executing it from (1, y) with the step count walks right, left, left
    batch = GridWalkerBatch(5, seed=0)
    for i, state in enumerate(there_and_back().start_states):
        batch.set_state(i, state)
    obs = batch.observations()
    for t in range(3):
        obs, _, _ = batch.step(skill.act(obs, np.full(5, t), np.arange(5)))
    assert obs.tolist() == [[0.0, y] for y in range(5)]
    with pytest.raises(ValueError, match="you must pass steps="):
        skill.predict(obs)
    rebuilt = LearnedSkill.from_state_dict(skill.state_dict(), FixedDuration(3))
    assert rebuilt.time_horizon == HORIZON
    np.testing.assert_array_equal(rebuilt.predict(obs, steps=np.zeros(5)),
                                  skill.predict(obs, steps=np.zeros(5)))


def test_factory_warm_start_without_adapter_skills_says_what_to_do():
    factory = SB3SkillFactory(net_arch=[32, 32], steps_per_iteration=64, horizon=HORIZON,
                              num_envs=4, iterations=1, warm_start="replay")
    with pytest.raises(ValueError, match="does not expose its skills.*warm_start: none"):
        factory(there_and_back(), make_context(skills=None))


# -- time feature in the skill-learning env ---------------------------------------------------


def test_vec_env_time_feature_counts_steps_and_restarts_at_zero():
    cand = there_and_back()
    venv = SkillLearningVecEnv(GridWalkerBatch(2), cand.start_states, cand.end_observations,
                               HypercubeReward(0.1), grid_normalizer(), horizon=4, seed=0,
                               time_feature=True)
    assert venv.observation_space.shape == (3,)
    assert (venv.observation_space.low[-1], venv.observation_space.high[-1]) == (0.0, 1.0)
    obs = venv.reset()
    assert obs[:, -1].tolist() == [0.0, 0.0]
    seen = []
    for _ in range(4):  # walking up never reaches (0, y): truncated after 4 steps
        obs, _, dones, infos = venv.step(np.array([2, 2]))
        seen.append(obs[:, -1].tolist())
    assert seen[:3] == [[0.25, 0.25], [0.5, 0.5], [0.75, 0.75]]
    assert dones.all() and seen[3] == [0.0, 0.0]  # restarted copies see 0 again
    assert [info["terminal_observation"][-1] for info in infos] == [1.0, 1.0]
