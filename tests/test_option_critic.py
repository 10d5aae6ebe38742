"""The ``option_critic`` adapter: A2C over options, head growth, fixed durations, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import assert_same_metrics
from test_hierarchical_vec_env import Duration, Move, ToyBatch
from test_options_adapter import (
    ToySuite,
    check_reference_skill_without_candidate_uses_random_init,
    check_start_obs_avg_favours_the_new_skill,
)

from asa_plugin.adapters.option_critic import (
    CHECKPOINT_FILES,
    OptionCriticAdapter,
    OptionCriticParams,
    lambda_returns,
    option_probabilities,
)
from asa_plugin.contracts.protocols import TrainedSkill
from asa_plugin.contracts.records import Candidate
from asa_plugin.detection.candidates import TrieDetector
from asa_plugin.integration.integrators import (
    RandomIntegrator,
    StartObsAvgIntegrator,
    SubpathAvgIntegrator,
)
from asa_plugin.training.normalization import RunningNormalizer
from asa_plugin.training.stop_functions import EndRegion

EXPECTED_METRICS = {
    "avg_discounted_return", "avg_return", "avg_episode_length", "low_level_steps",
    "n_skills", "n_episodes", "critic_loss", "policy_loss", "entropy",
}


@pytest.fixture(autouse=True, scope="module")
def one_torch_thread():
    """Tiny networks run fastest (and steadily on a busy machine) on one thread."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


def make_adapter(seed=0, steps=40, **kw):
    params = {"num_envs": 4, "horizon": 5, "net_arch": [8, 8], "n_steps": 5}
    params.update(kw)
    return OptionCriticAdapter(suite=ToySuite(), seed=seed, steps_per_iteration=steps, **params)


def candidate(skills=(0, 1)):
    obs = np.array([[0, 0], [1, 2], [3, 1]], dtype=np.float32)
    return Candidate(skills=tuple(skills), count=3, null_count=1.0, f_score=3.0,
                     start_observations=obs, end_observations=obs + 1)


def grid_obs(n=32):
    return np.random.default_rng(0).uniform(0, 5, size=(n, 2)).astype(np.float32)


@pytest.mark.parametrize("policy", ["softmax", "epsilon_greedy"])
def test_train_iteration_returns_metrics_and_the_batch_with_states(policy):
    adapter = make_adapter(option_policy=policy)
    assert adapter.n_skills == 6 and adapter.steps_per_env == 10
    metrics = adapter.train_iteration()
    assert EXPECTED_METRICS <= set(metrics)
    assert metrics["n_episodes"] >= 8  # 10 steps per copy, horizon 5
    assert 1 <= metrics["avg_episode_length"] <= 5 and metrics["n_skills"] == 6
    batch = adapter.collect_batch()
    assert batch.n_steps == 40 and batch.n_skills == 6 and batch.iteration == 0
    assert metrics["low_level_steps"] == sum(
        s.low_level_steps for t in batch.trajectories for s in t.steps)
    assert all(s.start_state is not None and s.end_state is not None
               for t in batch.trajectories for s in t.steps)
    adapter.train_iteration()
    assert adapter.collect_batch().n_steps == 40 and adapter.collect_batch().iteration == 1


def test_same_seed_same_training_and_global_rngs_untouched():
    torch_state, np_state = torch.get_rng_state(), np.random.get_state()[1].copy()
    a, b = make_adapter(seed=3), make_adapter(seed=3)
    ma, mb = a.train_iteration(), b.train_iteration()
    assert ma == pytest.approx(mb, nan_ok=True)
    for pa, pb in zip(a.net.parameters(), b.net.parameters()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)
    assert torch.equal(torch.get_rng_state(), torch_state)
    np.testing.assert_array_equal(np.random.get_state()[1], np_state)
    c = make_adapter(seed=4)
    c.train_iteration()
    assert not torch.equal(c.net.q_head.weight, a.net.q_head.weight)


def test_lambda_returns_match_a_hand_computation():
    # one env, 3 steps: episode ends (terminated) at t=1, a new one starts at t=2
    r = torch.tensor([[1.0], [2.0], [3.0]])
    v = torch.tensor([[0.5], [1.0], [2.0]])
    v_next = torch.tensor([[1.0], [9.0], [4.0]])  # 9 is ignored: terminated
    term = torch.tensor([[False], [True], [False]])
    g, lam = 0.9, 0.5
    adv, ret = lambda_returns(r, v, v_next, term, term, g, lam)
    d2 = 3 + g * 4 - 2
    d1 = 2 - 1.0
    d0 = 1 + g * 1.0 - 0.5
    want = torch.tensor([[d0 + g * lam * d1], [d1], [d2]])
    torch.testing.assert_close(adv, want)
    torch.testing.assert_close(ret, want + v)
    # lambda = 1 without terminations: discounted return bootstrapped from the last value
    v_next = torch.tensor([[1.0], [2.0], [4.0]])  # V(s_{t+1}) = V of the next row
    _, ret1 = lambda_returns(r, v, v_next, torch.zeros_like(term), torch.zeros_like(term), g, 1.0)
    torch.testing.assert_close(ret1[0, 0], torch.tensor(1 + g * 2 + g * g * 3 + g**3 * 4))


def test_truncation_bootstraps_from_the_terminal_observation():
    adapter = make_adapter(horizon=2)
    rollout = adapter.collect_rollout(6)
    done = rollout.terminated | rollout.truncated
    assert rollout.truncated.sum() >= 4 and not (rollout.terminated & rollout.truncated).any()
    following = np.concatenate([rollout.observations[1:], rollout.last_observations[None]])
    for t, i in zip(*np.nonzero(done)):
        # the env auto-reset: the next row starts a new episode; s' is the old one's last obs
        np.testing.assert_array_equal(rollout.next_observations[t, i], rollout.terminal_observations[t, i])
    for t, i in zip(*np.nonzero(~done)):
        np.testing.assert_array_equal(rollout.next_observations[t, i], following[t, i])
    assert (rollout.terminal_observations[done] != following[done]).any(axis=1).any()


def test_epsilon_greedy_probabilities_and_schedule():
    q = torch.tensor([[0.0, 2.0, 1.0], [3.0, 3.0, 0.0]])
    pi = option_probabilities(q, torch.zeros(2, 3), "epsilon_greedy", 1.0, 0.3)
    torch.testing.assert_close(pi, torch.tensor([[0.1, 0.8, 0.1], [0.8, 0.1, 0.1]]))
    soft = option_probabilities(q, q, "softmax", 2.0, 0.0)
    torch.testing.assert_close(soft, torch.softmax(q / 2.0, dim=1))
    adapter = make_adapter(option_policy="epsilon_greedy", epsilon=0.5, epsilon_final=0.1,
                           epsilon_decay_iterations=2)
    assert adapter.epsilon == 0.5
    adapter.train_iteration()
    assert adapter.epsilon == pytest.approx(0.3)
    metrics = adapter.train_iteration()
    assert metrics["epsilon"] == pytest.approx(0.3) and adapter.epsilon == pytest.approx(0.1)
    adapter.train_iteration()
    assert adapter.epsilon == pytest.approx(0.1)
    # acting follows the probabilities: greedy option about 1 - eps + eps/n of the time
    probs = adapter.action_probabilities(grid_obs(1))[0]
    picks = np.array([adapter._choose_options(np.repeat(grid_obs(1), 500, 0))[0] for _ in range(4)])
    frac = np.mean(picks == probs.argmax())
    assert abs(frac - probs.max()) < 0.05


def test_a2c_update_reduces_the_critic_loss_on_a_fixed_batch():
    # gamma 0.5: the bootstrapped targets settle quickly (with gamma near 1 and time-limit
    # bootstrapping the values first grow towards r / (1 - gamma), so the loss rises first)
    adapter = make_adapter(lr=1e-2, gamma=0.5, entropy_coef=0.0, net_arch=[16, 16],
                           max_grad_norm=10.0)
    rollout = adapter.collect_rollout(20)
    before = float(adapter.losses(rollout)["critic_loss"].detach())
    for _ in range(60):
        adapter.update(rollout)
    after = float(adapter.losses(rollout)["critic_loss"].detach())
    assert after < 0.3 * before


def test_policy_gradient_moves_pi_towards_the_positive_advantage():
    adapter = make_adapter(advantage="gae", entropy_coef=0.0, lr=5e-2, max_grad_norm=10.0)
    rollout = adapter.collect_rollout(5)
    # pretend only option 2 ever paid off
    rollout.rewards[:] = np.where(rollout.actions == 2, 1.0, -1.0)
    obs = rollout.observations.reshape(-1, 2)
    before = adapter.action_probabilities(obs)[:, 2].mean()
    for _ in range(30):
        adapter.update(rollout)
    assert adapter.action_probabilities(obs)[:, 2].mean() > before + 0.1


@pytest.mark.parametrize("advantage", ["gae", "q_minus_v"])
def test_normalized_advantages_make_the_policy_loss_independent_of_the_reward_scale(advantage):
    def policy_loss(normalize, scale):
        adapter = make_adapter(advantage=advantage, normalize_advantage=normalize)
        with torch.no_grad():  # V = 0: the advantages are linear in the rewards
            adapter.net.q_head.weight.zero_()
            adapter.net.q_head.bias.zero_()
        rollout = adapter.collect_rollout(5)
        rollout.rewards[:] = scale * np.where(rollout.actions == 2, 1.0, -0.5)
        return float(adapter.losses(rollout)["policy_loss"].detach())

    if advantage == "gae":
        assert policy_loss(True, 1e-3) == pytest.approx(policy_loss(True, 1.0), rel=1e-4)
        assert policy_loss(False, 1e-3) == pytest.approx(1e-3 * policy_loss(False, 1.0), rel=1e-4)
        assert abs(policy_loss(True, 1.0)) > 1e-3
    else:  # Q - V = 0 here: all-zero advantages stay zero when standardised (no 0 / 0)
        assert policy_loss(True, 1.0) == policy_loss(False, 1.0) == 0.0


@pytest.mark.parametrize("integrator", [RandomIntegrator(), SubpathAvgIntegrator(),
                                        StartObsAvgIntegrator()])
def test_add_skill_grows_both_heads_keeping_old_options_and_optimizer(integrator):
    adapter = make_adapter()
    adapter.train_iteration()
    net, optimizer = adapter.net, adapter.optimizer
    obs = grid_obs()
    pi_before, q_before = adapter.action_probabilities(obs), adapter.q_values(obs)
    torso_moments = {id(p): optimizer.state[p]["exp_avg"].clone() for p in net.torso.parameters()}
    head_moments = {h: optimizer.state[getattr(net, h).weight]["exp_avg"].clone()
                    for h in ("q_head", "pi_head")}
    steps = {id(p): optimizer.state[p]["step"].clone() for p in net.parameters()}

    adapter.add_skill(TrainedSkill(skill=Move(1, Duration(1), "east1")), integrator, candidate())

    assert adapter.n_skills == 7 and adapter.vec_env.action_space.n == 7
    assert adapter.net is net and adapter.optimizer is optimizer
    assert net.q_head.out_features == 7 and net.pi_head.out_features == 7
    pi_after, q_after = adapter.action_probabilities(obs), adapter.q_values(obs)
    np.testing.assert_allclose(pi_after[:, :6] / pi_after[:, :6].sum(1, keepdims=True),
                               pi_before, rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(q_after[:, :6], q_before, rtol=1e-6, atol=1e-7)
    if isinstance(integrator, SubpathAvgIntegrator):  # Q of the new option: mean of Q_0, Q_1
        np.testing.assert_allclose(q_after[:, 6], q_before[:, :2].mean(1), rtol=1e-5, atol=1e-6)
    # every grown parameter is in the optimizer, old moments kept, new rows start at zero
    params = {id(p) for g in optimizer.param_groups for p in g["params"]}
    assert {id(p) for p in net.parameters()} == params
    for p in net.torso.parameters():
        torch.testing.assert_close(optimizer.state[p]["exp_avg"], torso_moments[id(p)])
    for h, old in head_moments.items():
        moment = optimizer.state[getattr(net, h).weight]["exp_avg"]
        torch.testing.assert_close(moment[:6], old)
        assert torch.all(moment[6] == 0)
        assert optimizer.state[getattr(net, h).weight]["step"] == steps[id(net.torso[0].weight)]

    metrics = adapter.train_iteration()
    assert metrics["n_skills"] == 7 and not np.isnan(metrics["critic_loss"])
    used = np.concatenate([t.skills for t in adapter.collect_batch().trajectories])
    assert used.max() == 6  # the new option is chosen and runs


def test_start_obs_avg_makes_the_new_option_likely_at_the_start_states():
    adapter = make_adapter()
    adapter.train_iteration()
    check_start_obs_avg_favours_the_new_skill(adapter, candidate())


def test_reference_skill_without_candidate_falls_back_to_random_init():
    check_reference_skill_without_candidate_uses_random_init(make_adapter())


def test_fixed_durations_are_honoured_and_added_skills_keep_their_stop_function():
    durations = [3, 1, 2, 4, 2, 5]
    adapter = make_adapter(option_durations=durations, steps=80)
    adapter.train_iteration()
    adapter.add_skill(TrainedSkill(skill=Move(2, Duration(1), "south1")), RandomIntegrator(),
                      candidate())
    adapter.train_iteration()
    seen = set()
    for traj in adapter.collect_batch().trajectories:
        for s in traj.steps:
            want = 1 if s.skill == 6 else durations[s.skill]
            at_goal = tuple(s.end_obs) == ToyBatch.goal  # termination cuts an option short
            assert s.low_level_steps == want or (at_goal and s.low_level_steps < want)
            seen.add(s.skill)
    assert 6 in seen and len(seen) >= 5
    # (Zigzag, skill 5, never stops by itself: only the fixed duration ends it before the cap)
    assert OptionCriticParams(option_durations=3).option_durations == 3
    with pytest.raises(ValueError, match="one duration per suite skill"):
        make_adapter(option_durations=[3, 3])


def test_save_load_continues_identically(tmp_path):
    a = make_adapter(seed=5)
    a.train_iteration()
    a.add_skill(TrainedSkill(skill=Move(1, Duration(1), "east1")), SubpathAvgIntegrator(),
                candidate())
    a.train_iteration()
    a.save(tmp_path / "ckpt")
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == sorted(CHECKPOINT_FILES)
    ma = [a.train_iteration() for _ in range(2)]
    batch_a = a.collect_batch()

    b = make_adapter(seed=5)
    torch.manual_seed(123)
    np.random.seed(123)
    b.load(tmp_path / "ckpt")
    assert b.n_skills == 7 and b.iteration == 2 and b.vec_env.skills[6].name == "east1"
    mb = [b.train_iteration() for _ in range(2)]
    assert_same_metrics(ma, mb)
    assert [t.skills.tolist() for t in batch_a.trajectories] == [
        t.skills.tolist() for t in b.collect_batch().trajectories]
    for pa, pb in zip(a.net.parameters(), b.net.parameters()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)
    with pytest.raises(FileNotFoundError, match="OptionCriticAdapter.save"):
        make_adapter().load(tmp_path / "nowhere")


def test_detect_then_hand_made_skill_then_add_then_continue():
    adapter = make_adapter(steps=200, num_envs=8, horizon=10)
    adapter.train_iteration()
    batch = adapter.collect_batch()
    candidates = TrieDetector(min_count=3, min_f_score=1.0).detect(batch)
    assert candidates
    chosen = candidates[0]
    normalizer = RunningNormalizer.fit(batch.all_observations())
    stop = EndRegion(chosen.end_observations, normalizer, eps=0.5, t_max=6)
    # hand-made skill: walk the first skill's direction until the end region (or t_max)
    first = adapter.vec_env.skills[chosen.skills[0]]
    skill = Move(getattr(first, "direction", 1), stop, name="asa_1")
    adapter.add_skill(TrainedSkill(skill=skill, candidate=chosen), StartObsAvgIntegrator(),
                      chosen)
    metrics = adapter.train_iteration()
    assert metrics["n_skills"] == 7
    new_steps = [s for t in adapter.collect_batch().trajectories for s in t.steps if s.skill == 6]
    assert new_steps and all(1 <= s.low_level_steps <= 6 for s in new_steps)


def test_runs_on_coin_gatherer():
    from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite

    adapter = OptionCriticAdapter(suite=CoinGathererSuite(skill_cap=10), seed=0,
                                  steps_per_iteration=12, num_envs=3, horizon=4, n_steps=2)
    metrics = adapter.train_iteration()
    assert metrics["n_skills"] == 17 and metrics["n_episodes"] == 3
    batch = adapter.collect_batch()
    assert batch.n_steps == 12 and batch.all_observations().shape[1] == 9
    adapter.add_skill(TrainedSkill(skill=CoinGathererSuite().reference_skills()["ideal"]),
                      RandomIntegrator(), None)
    assert adapter.train_iteration()["n_skills"] == 18


def test_runs_on_maze_bot():
    pytest.importorskip("mujoco")
    from asa_plugin.envs.maze_bot_suite import MazeBotSuite

    adapter = OptionCriticAdapter(suite=MazeBotSuite(skill_cap=5), seed=0, steps_per_iteration=6,
                                  num_envs=2, horizon=3, n_steps=3,
                                  option_policy="epsilon_greedy")
    metrics = adapter.train_iteration()
    assert metrics["n_skills"] == 2 and metrics["n_episodes"] == 2  # forward, turn_left
    assert adapter.collect_batch().n_steps == 6


def test_params_and_errors():
    with pytest.raises(ValueError):
        OptionCriticParams(unknown=1)
    p = OptionCriticParams()
    assert (p.num_envs, p.net_arch, p.option_policy, p.skill_cap) == (50, [32, 32], "softmax",
                                                                       None)
    with pytest.raises(ValueError, match="steps_per_iteration"):
        OptionCriticAdapter(suite=ToySuite(), seed=0, steps_per_iteration=2, num_envs=4)


def test_the_maze_bot_example_spec_validates_and_builds_this_adapter():
    from pathlib import Path

    from asa_plugin.plugins.registry import get_registry
    from asa_plugin.spec.models import load_spec

    path = Path(__file__).resolve().parents[1] / "examples" / "maze_bot_option_critic.yaml"
    spec, _ = load_spec(path)
    assert spec.adapter.kind == "option_critic" and spec.env.kind == "asa/MazeBot-v0"
    reg = get_registry().get("adapter", "option_critic")
    assert reg.factory is OptionCriticAdapter and reg.params is OptionCriticParams
    params = {k: v for k, v in spec.adapter.model_dump().items() if k != "kind"}
    adapter = OptionCriticAdapter(suite=ToySuite(), seed=0, steps_per_iteration=8,
                                  **{**params, "num_envs": 2, "horizon": 3})
    assert adapter.params.option_policy == "softmax" and adapter.params.n_steps == 10
