"""Tests of the sb3 skill factory and LearnedSkill (asa_plugin/training/sb3.py).

The task is the grid walker of tests/test_skill_env.py: from (0, y) walk to (2, y). A random
policy reaches the target within 10 steps only sometimes; a few TRPO iterations suffice.
"""

from __future__ import annotations

import functools
import pickle
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pydantic
import pytest
import torch
from stable_baselines3.common.policies import ActorCriticPolicy

from asa_plugin.contracts.protocols import SkillTrainingContext, TrainedSkill
from asa_plugin.contracts.records import Candidate
from asa_plugin.training.normalization import RunningNormalizer
from asa_plugin.training.rewards import HypercubeReward
from asa_plugin.training.sb3 import (
    LearnedSkill,
    SB3SkillFactory,
    SB3SkillFactoryParams,
    minibatch_size,
)
from asa_plugin.training.skill_env import SkillLearningVecEnv, normalize_observations

sys.path.insert(0, str(Path(__file__).parent))
from test_skill_env import GridWalkerBatch, grid_normalizer, right_twice_task

HORIZON = 10
TINY = {"net_arch": [32, 32], "steps_per_iteration": 256, "horizon": HORIZON, "num_envs": 8,
        "learning_rate": 1e-3}


class CountingStop:
    """Stop function that stops after a fixed number of steps and records its calls."""

    def __init__(self, n: int = 3):
        self.n = n
        self.calls: list[tuple] = []

    def reset(self, num_slots, rng):
        self.calls.append(("reset", num_slots))

    def begin(self, slots, start_observations):
        self.calls.append(("begin", tuple(int(s) for s in slots)))

    def should_stop(self, observations, steps, slots):
        return np.asarray(steps) >= self.n

    def __call__(self, observations, actions=None):
        return len(observations) - 1 >= self.n


def make_candidate() -> Candidate:
    starts, ends = right_twice_task()
    start_obs = np.array([s[:2] for s in starts], dtype=np.float64)
    return Candidate(skills=(0, 0), count=len(starts), null_count=1.0, f_score=float(len(starts)),
                     start_observations=start_obs, end_observations=ends, start_states=starts,
                     end_states=[None] * len(starts))


def make_context(seed: int = 0, progress=None) -> SkillTrainingContext:
    return SkillTrainingContext(
        make_vector_env=lambda n, s: GridWalkerBatch(n, seed=s),
        reward=HypercubeReward(0.1),
        normalizer=grid_normalizer(),
        stop_function=CountingStop(),
        seed=seed,
        name="asa_1",
        progress=progress,
    )


@functools.cache
def trained(algorithm: str = "trpo", iterations: int = 12, seed: int = 0) -> TrainedSkill:
    factory = SB3SkillFactory(algorithm=algorithm, iterations=iterations, **TINY)
    return factory(make_candidate(), make_context(seed))


def success_rate(skill: LearnedSkill, seed: int = 123, ticks: int = 60) -> float:
    """Success rate of ``skill`` on the skill-learning MDP (finished episodes of 8 copies)."""
    starts, ends = right_twice_task()
    venv = SkillLearningVecEnv(GridWalkerBatch(8), starts, ends, HypercubeReward(0.1),
                               grid_normalizer(), HORIZON, normalize_observations=False,
                               seed=seed)
    obs = venv.reset()
    slots = np.arange(8)
    for _ in range(ticks):
        obs, *_ = venv.step(skill.act(obs, np.ones(8, dtype=np.int64), slots))
    return SkillLearningVecEnv.summarize(venv.pop_episode_stats())["success_rate"]


def untrained_skill(algorithm: str = "trpo", seed: int = 0) -> LearnedSkill:
    factory = SB3SkillFactory(algorithm=algorithm, **TINY)
    venv = factory.build_env(make_candidate(), make_context(seed))
    model = factory.build_model(venv, seed)
    return LearnedSkill(model.policy, grid_normalizer(), CountingStop(), name="untrained")


# -- parameters -------------------------------------------------------------------------------


def test_params_defaults_are_the_papers_budget_and_extra_fields_are_rejected():
    p = SB3SkillFactoryParams()
    assert (p.algorithm, p.net_arch, p.iterations, p.steps_per_iteration, p.horizon,
            p.num_envs, p.gamma, p.learning_rate, p.deterministic) == (
        "trpo", [64, 64], 300, 20000, 800, 16, 0.99, 3e-4, True)
    with pytest.raises(pydantic.ValidationError, match="kind"):
        SB3SkillFactoryParams(kind="sb3")
    with pytest.raises(pydantic.ValidationError):
        SB3SkillFactory(algorithm="sac")


@pytest.mark.parametrize("rollout, n_minibatches", [(20000, 8), (256, 8), (1250 * 16, 3),
                                                    (7, 2), (13, 4), (1, 8)])
def test_minibatch_size_divides_the_rollout(rollout, n_minibatches):
    size = minibatch_size(rollout, n_minibatches)
    assert rollout % size == 0
    assert size >= 2 or rollout == 1
    if (rollout, n_minibatches) == (20000, 8):
        assert size == 2500


# -- training ---------------------------------------------------------------------------------


@pytest.mark.slow  # trains a skill, several seconds
def test_training_raises_success_rate_above_the_untrained_policy():
    result = trained()
    before = success_rate(untrained_skill())
    after = success_rate(result.skill)
    assert after >= 0.9
    assert after > before + 0.3
    # the curve (stochastic policy during training) improves as well
    assert result.curve[-1]["success_rate"] > result.curve[0]["success_rate"] + 0.3
    assert result.candidate.skills == (0, 0)


def test_the_fast_trpo_update_is_the_default_and_sb3_contribs_stays_selectable():
    import sb3_contrib

    from asa_plugin.training.trpo import TRPO as FastTRPO

    venv = SB3SkillFactory(**TINY).build_env(make_candidate(), make_context())
    fast = SB3SkillFactory(**TINY).build_model(venv, 0)
    assert type(fast) is FastTRPO  # adopted by results/learned_skill_check/
    assert (fast.fisher, fast.fvp_sub_sampling, fast.critic_fit, fast.critic_steps) == (
        "analytic", 5, "lbfgs", 10)
    before = SB3SkillFactory(fisher="autograd", fvp_sub_sampling=1, critic_fit="minibatch",
                             **TINY).build_model(venv, 0)
    assert type(before) is sb3_contrib.TRPO  # sb3-contrib's own class, as every run before
    steps = SB3SkillFactory(critic_steps=7, **TINY).build_model(venv, 0)
    assert steps.critic_steps == 7
    with pytest.raises(pydantic.ValidationError, match="critic_fit"):
        SB3SkillFactory(critic_fit="newton")


@pytest.mark.slow  # trains a skill, several seconds
def test_sb3_contribs_update_still_trains_the_skill():
    factory = SB3SkillFactory(iterations=12, fisher="autograd", fvp_sub_sampling=1,
                              critic_fit="minibatch", **TINY)
    result = factory(make_candidate(), make_context())
    assert success_rate(result.skill) >= 0.9
    assert success_rate(result.skill) > success_rate(untrained_skill()) + 0.3


def test_curve_and_progress_report_every_iteration():
    reported = []
    factory = SB3SkillFactory(algorithm="ppo", iterations=2, **TINY)
    result = factory(make_candidate(), make_context(progress=lambda i, m: reported.append((i, m))))
    assert [i for i, _ in reported] == [0, 1]
    for (i, metrics), row in zip(reported, result.curve):
        assert row["iteration"] == i
        assert {"success_rate", "mean_episode_length"} <= set(metrics)
        assert 0.0 <= metrics["success_rate"] <= 1.0
        assert 1.0 <= metrics["mean_episode_length"] <= HORIZON
        assert metrics["episodes"] > 0
    assert [row["low_level_steps"] for row in result.curve] == [256.0, 512.0]


def test_training_restores_torch_thread_count():
    threads = torch.get_num_threads()
    SB3SkillFactory(iterations=1, torch_threads=1, **TINY)(make_candidate(), make_context())
    assert torch.get_num_threads() == threads


@pytest.mark.slow  # trains skills, several seconds
def test_same_seed_same_result_and_different_seed_differs():
    def run(seed):
        factory = SB3SkillFactory(iterations=3, **TINY)
        return factory(make_candidate(), make_context(seed))

    a, b, c = run(7), run(7), run(8)
    assert a.curve == b.curve
    weights = [r.skill.policy.state_dict() for r in (a, b, c)]
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    assert not all(torch.equal(weights[0][k], weights[2][k]) for k in weights[0])


def test_candidate_without_start_states_is_rejected():
    candidate = make_candidate()
    candidate.start_states = []
    with pytest.raises(ValueError, match="start_state"):
        SB3SkillFactory(iterations=1, **TINY)(candidate, make_context())


# -- LearnedSkill -----------------------------------------------------------------------------


def all_cells() -> np.ndarray:
    return np.array([[x, y] for x in range(5) for y in range(5)], dtype=np.float32)


def test_learned_skill_wraps_the_context():
    result = trained()
    skill = result.skill
    assert skill.name == "asa_1" and isinstance(skill.stop_function, CountingStop)
    skill.reset(4, np.random.default_rng(0))
    skill.begin(np.array([1, 3]), all_cells()[:2])
    assert skill.stop_function.calls[-2:] == [("reset", 4), ("begin", (1, 3))]


def test_learned_skill_trained_policy_walks_right():
    actions = trained().skill.act(all_cells()[:15], np.ones(15), np.arange(15))  # x = 0, 1, 2
    assert actions.dtype == np.int64 and actions.shape == (15,)
    assert np.mean(actions[:10] == 0) >= 0.9  # 'right' from x = 0 and x = 1


def test_learned_skill_batched_act_equals_per_slot_act_and_uses_training_normalisation():
    skill = trained().skill
    obs = all_cells()
    slots = np.arange(len(obs))
    batched = skill.act(obs, np.ones(len(obs)), slots)
    single = np.concatenate([skill.act(obs[i:i + 1], np.ones(1), slots[i:i + 1])
                             for i in range(len(obs))])
    assert np.array_equal(batched, single)
    expected, _ = skill.policy.predict(normalize_observations(grid_normalizer(), obs),
                                       deterministic=True)
    assert np.array_equal(batched, expected)


def test_learned_skill_continuous_actions_batched_equals_per_slot_and_in_bounds():
    obs_space = gym.spaces.Box(-10, 10, (2,), np.float32)
    act_space = gym.spaces.Box(-0.5, 0.5, (3,), np.float32)
    torch.manual_seed(0)
    policy = ActorCriticPolicy(obs_space, act_space, lambda _: 1e-3, net_arch=[8],
                               log_std_init=1.0)
    skill = LearnedSkill(policy, grid_normalizer(), CountingStop(), deterministic=False)
    skill.reset(25, np.random.default_rng(0))
    obs = all_cells()
    sampled = skill.act(obs, np.ones(25), np.arange(25))
    assert sampled.shape == (25, 3) and sampled.dtype == np.float32
    assert np.all(np.abs(sampled) <= 0.5) and np.any(np.abs(sampled) == 0.5)  # clipped
    skill.reset(25, np.random.default_rng(0))
    assert np.array_equal(skill.act(obs, np.ones(25), np.arange(25)), sampled)  # seeded
    mode = skill.predict(obs, deterministic=True)
    per_slot = np.concatenate([skill.predict(obs[i:i + 1], deterministic=True)
                               for i in range(25)])
    assert np.allclose(mode, per_slot, atol=1e-6)


def test_learned_skill_stochastic_sampling_is_seeded():
    skill = pickle.loads(pickle.dumps(untrained_skill()))
    skill.deterministic = False
    obs = np.repeat(all_cells(), 8, axis=0)

    def sample(seed):
        skill.reset(len(obs), np.random.default_rng(seed))
        return skill.act(obs, np.ones(len(obs)), np.arange(len(obs)))

    assert np.array_equal(sample(1), sample(1))
    assert not np.array_equal(sample(1), sample(2))
    assert len(np.unique(sample(1))) > 1


def test_learned_skill_pickle_and_state_dict_round_trip():
    skill = trained().skill
    obs = all_cells()
    expected = skill.act(obs, np.ones(25), np.arange(25))
    restored = pickle.loads(pickle.dumps(skill))
    assert restored.name == skill.name and isinstance(restored.stop_function, CountingStop)
    assert restored.policy is not skill.policy
    assert np.array_equal(restored.act(obs, np.ones(25), np.arange(25)), expected)
    rebuilt = LearnedSkill.from_state_dict(skill.state_dict(), CountingStop())
    assert np.array_equal(rebuilt.act(obs, np.ones(25), np.arange(25)), expected)
    assert np.array_equal(rebuilt.normalizer.mean, skill.normalizer.mean)
    with pytest.raises(ValueError, match="normaliser"):
        LearnedSkill(skill.policy, None, CountingStop())


# -- with the real parts: EndRegion stop function, Coin-gatherer batch -------------------------


def test_factory_on_coin_gatherer_with_end_region_stop_function_pickles():
    coin = pytest.importorskip("asa_plugin.envs.coin_gatherer")
    stop_functions = pytest.importorskip("asa_plugin.training.stop_functions")
    batch = coin.CoinGathererVectorEnv(4, seed=0)
    starts = [batch.get_state(i) for i in range(4)]
    seen = [batch.observations()]
    rng = np.random.default_rng(0)
    for _ in range(3):
        seen.append(batch.step(rng.integers(4, size=4))[0])
    ends = np.asarray(seen[-1], dtype=np.float64)
    normalizer = RunningNormalizer.fit(np.concatenate(seen))
    stop = stop_functions.EndRegion(ends, normalizer, eps=0.1, t_max=20)
    candidate = Candidate(skills=(1, 2), count=4, null_count=1.0, f_score=4.0,
                          start_observations=seen[0], end_observations=ends,
                          start_states=starts, end_states=[None] * 4)
    context = SkillTrainingContext(
        make_vector_env=lambda n, s: coin.CoinGathererVectorEnv(n, seed=s),
        reward=HypercubeReward(0.1), normalizer=normalizer, stop_function=stop, seed=3,
        name="asa_coin")
    result = SB3SkillFactory(iterations=2, **TINY)(candidate, context)
    assert len(result.curve) == 2 and result.skill.stop_function is stop
    restored = pickle.loads(pickle.dumps(result.skill))
    obs = np.asarray(seen[1])
    assert np.array_equal(restored.act(obs, np.ones(4), np.arange(4)),
                          result.skill.act(obs, np.ones(4), np.arange(4)))
    restored.reset(4, np.random.default_rng(0))
    restored.begin(np.arange(4), seen[0])
    assert restored.stop_function.should_stop(ends, np.ones(4, dtype=np.int64), np.arange(4)).all()


@pytest.mark.slow  # trains a skill, several seconds
def test_early_stop_ends_training_once_the_success_rate_holds():
    full = SB3SkillFactory(iterations=12, **TINY)(make_candidate(), make_context())
    rates = [c["success_rate"] for c in full.curve]
    level, patience = 0.5, 2
    expected = next(
        (i + 1 for i in range(patience - 1, len(rates))
         if all(r >= level for r in rates[i - patience + 1 : i + 1])),
        None,
    )
    assert expected is not None and expected < 12, rates  # the tiny task is learnt early
    stopped = SB3SkillFactory(
        iterations=12, early_stop_success_rate=level, early_stop_patience=patience, **TINY
    )(make_candidate(), make_context())
    # same seed, same curve up to the stop; then no further iterations
    assert [c["success_rate"] for c in stopped.curve] == rates[:expected]
    assert stopped.info["early_stop_iteration"] == expected - 1
    assert "success rate >= 0.5" in stopped.info["early_stop"]
    assert stopped.info["iterations"] == expected and "early_stop" not in full.info


@pytest.mark.slow  # trains a skill, several seconds
def test_plateau_early_stop_ends_training_when_the_success_rate_stops_rising():
    full = SB3SkillFactory(iterations=12, **TINY)(make_candidate(), make_context())
    rates = [c["success_rate"] for c in full.curve]
    window, delta = 3, 0.01
    best, since, expected = -1.0, 0, None
    for i, rate in enumerate(rates):  # the rule, written out independently
        if rate > best + delta:
            best, since = rate, 0
        else:
            since += 1
        if since >= window:
            expected = i + 1
            break
    assert expected is not None and expected < 12, rates
    stopped = SB3SkillFactory(iterations=12, early_stop_plateau=window,
                              early_stop_min_delta=delta, **TINY)(make_candidate(), make_context())
    assert [c["success_rate"] for c in stopped.curve] == rates[:expected]
    assert "plateaued" in stopped.info["early_stop"]


@pytest.mark.parametrize("kind", ["discrete", "continuous", "multidiscrete"])
def test_numpy_fast_path_equals_the_torch_policy(kind):
    from stable_baselines3.common.policies import ActorCriticPolicy

    continuous = kind == "continuous"
    obs_space = gym.spaces.Box(-10, 10, (5,), np.float32)
    act_space = {"continuous": gym.spaces.Box(-1, 1, (2,), np.float32),
                 "discrete": gym.spaces.Discrete(4),
                 "multidiscrete": gym.spaces.MultiDiscrete([3, 3])}[kind]
    torch.manual_seed(0)
    policy = ActorCriticPolicy(obs_space, act_space, lambda _: 3e-4, net_arch=[16, 16])
    skill = LearnedSkill(policy, None, CountingStop(), normalize_observations=False)
    assert skill._actor is not None  # the plain MLP layout is converted
    obs = np.random.default_rng(0).normal(size=(64, 5)).astype(np.float32) * 3
    fast = skill.predict(obs)
    with torch.no_grad():
        reference = policy.get_distribution(torch.as_tensor(obs)).mode().numpy()
    if continuous:
        np.testing.assert_allclose(fast, np.clip(reference, -1, 1), atol=1e-5)
    else:
        np.testing.assert_array_equal(fast, reference)


class FailsLater(HypercubeReward):
    """The hypercube reward until ``calls`` vector steps have been judged, then never a success."""

    def __init__(self, eps: float, calls: int):
        super().__init__(eps)
        self.calls, self.seen = calls, 0

    def __call__(self, prev_obs, obs, targets, normalizer):
        rewards, success = super().__call__(prev_obs, obs, targets, normalizer)
        self.seen += 1
        if self.seen > self.calls:
            return np.zeros_like(rewards), np.zeros_like(success)
        return rewards, success


@pytest.mark.slow  # trains a skill, several seconds
def test_keep_best_ends_with_the_policy_of_the_best_iteration_when_training_got_worse():
    def run(keep_best: bool, iterations: int = 8):
        context = make_context()
        context.reward = FailsLater(0.1, calls=6 * 32)  # 32 vector steps per iteration
        return SB3SkillFactory(iterations=iterations, keep_best=keep_best, **TINY)(
            make_candidate(), context)

    kept, plain = run(True), run(False)
    rates = [c["success_rate"] for c in kept.curve]
    assert rates == [c["success_rate"] for c in plain.curve]
    assert rates[-1] == 0.0 and max(rates[:6]) > 0.0
    best = max(i for i in range(6) if rates[i] == max(rates))  # latest of ties
    assert kept.info == {"restored_iteration": best, "restored_success_rate": rates[best],
                         "iterations": 8}
    assert plain.info == {"iterations": 8}
    # the restored weights are those after `best` updates: a run that stops there has them
    reference = run(False, iterations=best) if best else None
    for name, value in kept.skill.policy.state_dict().items():
        if reference is not None:
            torch.testing.assert_close(value, reference.skill.policy.state_dict()[name])
    assert any(not torch.equal(v, plain.skill.policy.state_dict()[k])
               for k, v in kept.skill.policy.state_dict().items())
