"""Tests of the HiPPO-like baseline adapter (tiny budgets, toy batched envs)."""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from pydantic import ValidationError

from asa_plugin.adapters import hippo
from asa_plugin.adapters.hippo import (
    ActionDistribution,
    HippoAdapter,
    HippoParams,
    NumpyMLP,
    categorical_log_prob_entropy,
    categorical_sample,
    categorical_sample_torch,
    gae,
    hippo_policy_loss,
    sample_periods,
    time_remaining,
)
from asa_plugin.contracts.protocols import HRLAdapter, TrainedSkill
from asa_plugin.contracts.records import Batch
from asa_plugin.integration.integrators import (
    RandomIntegrator,
    StartObsAvgIntegrator,
    SubpathAvgIntegrator,
)
from asa_plugin.storage.plain_data import checkpointable
from asa_plugin.training.stop_functions import FixedDuration

# --------------------------------------------------------------------------------------------
# A tiny corridor as a VectorEnv: position 0..length, goal at the right end (reward 1, end).
# --------------------------------------------------------------------------------------------


class Corridor:
    """``num_envs`` corridors; Discrete(2) (left, right) or Box([-1, 1]) moves.

    ``multidiscrete``: MultiDiscrete([2, 3]) actions whose first component is the move.
    ``batched_states``: also offer ``get_states(indices)`` (counted in ``get_states_calls``).
    """

    def __init__(self, num_envs: int, seed: int | None = None, length: int = 8,
                 continuous: bool = False, terminal: bool = True, multidiscrete: bool = False,
                 batched_states: bool = False):
        self.num_envs, self.length, self.terminal = num_envs, length, terminal
        self.continuous = continuous
        self.observation_space = gym.spaces.Box(0.0, float(length), (2,), np.float32)
        if continuous:
            self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        elif multidiscrete:
            self.action_space = gym.spaces.MultiDiscrete([2, 3])
        else:
            self.action_space = gym.spaces.Discrete(2)
        if batched_states:
            self.get_states = self._get_states
        self.get_states_calls = 0
        self.pos = np.zeros(num_envs, dtype=np.float64)
        self.seed(seed)

    def seed(self, seed):
        self.rng = np.random.default_rng(seed)

    def _obs(self, idx=slice(None)):
        pos = self.pos[idx]
        return np.stack([pos, np.full_like(pos, 1.0)], axis=-1).astype(np.float32)

    def reset_at(self, indices):
        idx = np.asarray(indices, dtype=np.int64)
        self.pos[idx] = self.rng.integers(0, 2, size=len(idx))
        return self._obs(idx)

    def observations(self):
        return self._obs()

    def step(self, actions, mask=None):
        mask = np.ones(self.num_envs, bool) if mask is None else np.asarray(mask, bool)
        a = np.asarray(actions, dtype=np.float64).reshape(self.num_envs, -1)[:, 0]
        move = a if self.continuous else np.where(a > 0.5, 1.0, -1.0)
        self.pos = np.where(mask, np.clip(self.pos + move, 0, self.length), self.pos)
        at_goal = mask & (self.pos >= self.length) & self.terminal
        return self._obs(), at_goal.astype(np.float32), at_goal

    def get_state(self, index):
        return float(self.pos[index])

    def _get_states(self, indices):
        self.get_states_calls += 1
        return [float(p) for p in self.pos[np.asarray(indices)]]

    def set_state(self, index, state):
        self.pos[index] = float(state)
        return self._obs(np.array([index]))[0]


class CorridorSuite:
    env_id = "toy/Corridor-v0"
    skill_cap = 20

    def __init__(self, n_skills: int = 2, **corridor_kwargs):
        self.n_skills, self.corridor_kwargs = n_skills, corridor_kwargs

    def make_vector_env(self, num_envs, seed=None):
        return Corridor(num_envs, seed, **self.corridor_kwargs)

    def skills(self):
        return [object()] * self.n_skills


@checkpointable  # saved with the adapter's checkpoint, without pickle
class WalkRight:
    """A hand-made skill: move right, stop after ``n`` steps."""

    name = "walk_right"

    def __init__(self, n: int = 3, continuous: bool = False, multidiscrete: bool = False):
        self.stop_function = FixedDuration(n)
        self.continuous, self.multidiscrete = continuous, multidiscrete
        self.began = 0

    def reset(self, num_slots, rng):
        self.stop_function.reset(num_slots, rng)

    def begin(self, slots, start_observations):
        self.began += len(slots)
        self.stop_function.begin(slots, start_observations)

    def act(self, observations, steps, slots):
        if self.continuous:
            return np.ones((len(slots), 1), dtype=np.float32)
        if self.multidiscrete:
            return np.ones((len(slots), 2), dtype=np.int64)
        return np.ones(len(slots), dtype=np.int64)


TINY = {"num_envs": 8, "period_min": 2, "period_max": 4, "horizon": 10,
        "low_level_steps_per_iteration": 256, "epochs": 2, "minibatches": 2}


def make(seed=0, suite=None, **kw):
    params = {**TINY, **kw}
    return HippoAdapter(suite=suite or CorridorSuite(), seed=seed, steps_per_iteration=100,
                        **params)


def learning(metrics):
    """``metrics`` (a dict or a list of them) without the wall-clock ``time_*`` entries, the
    only ones that differ between two runs of the same seed."""
    if isinstance(metrics, list):
        return [learning(m) for m in metrics]
    return {k: v for k, v in metrics.items() if not k.startswith("time_")}


# --------------------------------------------------------------------------------------------
# Params, budget, defaults
# --------------------------------------------------------------------------------------------


def test_params_reject_unknown_fields_and_bad_period_range():
    with pytest.raises(ValidationError, match="extra"):
        HippoParams(latent_dims=4)
    with pytest.raises(ValidationError, match="period_min"):
        HippoParams(period_min=9, period_max=3)


def test_budget_defaults_to_high_level_budget_times_mean_period():
    a = HippoAdapter(suite=CorridorSuite(), seed=0, steps_per_iteration=100, num_envs=8,
                     period_min=2, period_max=6)
    assert a.mean_period == 4.0
    assert a.low_level_steps_per_iteration == 400
    assert a.rollout_length == 50
    assert a.latent_dim == 3  # one more than the suite's two skills
    assert math.isclose(a.low_level_gamma, 0.99 ** 0.25)
    b = make(low_level_steps_per_iteration=100)
    assert b.low_level_steps_per_iteration == 104  # rounded up to whole ticks of 8 copies
    assert isinstance(a, HRLAdapter)


def test_period_defaults_are_generic_and_never_keyed_by_env_id():
    # the adapter knows no env by name: the env-specific periods live in the spec (examples)
    assert not hasattr(hippo, "ENV_DEFAULTS")

    class MazeLike(CorridorSuite):
        env_id = "asa/MazeBot-v0"

    a = HippoAdapter(suite=MazeLike(), seed=0, steps_per_iteration=10, num_envs=2)
    default = HippoParams()
    assert (a.period_min, a.period_max) == (default.period_min, default.period_max) == (5, 15)
    b = HippoAdapter(suite=MazeLike(), seed=0, steps_per_iteration=10, num_envs=2,
                     period_min=7, period_max=7, latent_dim=5)
    assert (b.period_min, b.period_max, b.latent_dim) == (7, 7, 5)
    with pytest.raises(ValidationError, match="period_min"):
        HippoParams(period_min=16)  # above the default period_max


# --------------------------------------------------------------------------------------------
# Randomised time commitment
# --------------------------------------------------------------------------------------------


def test_period_sampling_is_uniform_within_bounds_and_seeded():
    p = sample_periods(np.random.default_rng(3), 50_000, 3, 7)
    assert p.min() == 3 and p.max() == 7
    freq = np.bincount(p, minlength=8)[3:] / len(p)
    np.testing.assert_allclose(freq, 0.2, atol=0.01)
    np.testing.assert_array_equal(p, sample_periods(np.random.default_rng(3), 50_000, 3, 7))
    np.testing.assert_allclose(time_remaining(np.array([4, 4]), np.array([0, 3]), 8), [0.5, 0.125])


def test_rollout_periods_and_horizon():
    # no terminal state: every decision lasts its sampled period, episodes last `horizon`.
    a = make(suite=CorridorSuite(terminal=False), period_min=2, period_max=5, horizon=4,
             low_level_steps_per_iteration=400)
    a.train_iteration()
    batch = a.collect_batch()
    lengths = np.array([s.low_level_steps for t in batch.trajectories for s in t.steps])
    assert lengths.min() >= 2 and lengths.max() <= 5
    assert set(np.unique(lengths)) == {2, 3, 4, 5}
    stats = a.pop_episode_stats()
    assert stats and all(s["length"] == 4 for s in stats)
    assert all(2 * 4 <= s["low_level_steps"] <= 5 * 4 for s in stats)


def test_termination_rate_is_the_share_of_episodes_that_reached_the_goal():
    # a short corridor: some episodes reach its end (reward 1, terminal), the rest time out
    a = make(suite=CorridorSuite(length=3), horizon=4, low_level_steps_per_iteration=400)
    m = a.train_iteration()
    stats = a.pop_episode_stats()
    reached = [s["return"] > 0 for s in stats]  # the corridor pays 1 at its end, 0 elsewhere
    assert 0 < sum(reached) < len(stats)
    assert m["termination_rate"] == pytest.approx(np.mean(reached))
    assert [s["terminated"] for s in stats] == reached
    never = make(suite=CorridorSuite(terminal=False), horizon=4, low_level_steps_per_iteration=400)
    assert never.train_iteration()["termination_rate"] == 0.0


# --------------------------------------------------------------------------------------------
# Loss
# --------------------------------------------------------------------------------------------


def test_loss_shapes_and_manager_term_scaling():
    g = torch.Generator().manual_seed(0)
    k, t = 6, 30
    m_new = torch.randn(k, generator=g, requires_grad=True)
    m_old, m_adv = torch.randn(k, generator=g), torch.randn(k, generator=g)
    s_new = torch.randn(t, generator=g, requires_grad=True)
    s_old, s_adv = torch.randn(t, generator=g), torch.randn(t, generator=g)
    out = hippo_policy_loss(m_new, m_old, m_adv, s_new, s_old, s_adv, 5.0, 0.1)
    assert out["loss"].shape == () and out["manager_term"].shape == ()
    out["loss"].backward()
    assert m_new.grad.shape == (k,) and s_new.grad.shape == (t,)
    twice = hippo_policy_loss(m_new, m_old, m_adv, s_new, s_old, s_adv, 10.0, 0.1)
    torch.testing.assert_close(twice["manager_term"], out["manager_term"] / 2)
    torch.testing.assert_close(twice["skill_term"], out["skill_term"])
    torch.testing.assert_close(out["loss"], -(out["manager_term"] + out["skill_term"]))
    # unclipped ratio 1: the manager term is the mean advantage over the average period
    same = hippo_policy_loss(m_old, m_old, m_adv, s_old, s_old, s_adv, 4.0, 0.1)
    torch.testing.assert_close(same["manager_term"], m_adv.mean() / 4.0)
    torch.testing.assert_close(same["skill_term"], s_adv.mean())


def test_loss_clips_ratio_with_positive_advantage():
    new = torch.tensor([math.log(2.0)], requires_grad=True)  # ratio 2 > 1 + eps
    out = hippo_policy_loss(new, torch.zeros(1), torch.ones(1), torch.zeros(0), torch.zeros(0),
                            torch.zeros(0), 1.0, 0.2)
    torch.testing.assert_close(out["manager_term"], torch.tensor(1.2))
    out["loss"].backward()
    assert new.grad.abs().item() == 0.0


def test_gae_matches_hand_computation_and_cuts_at_episode_end():
    rewards = np.array([[1.0], [0.0], [2.0]], dtype=np.float32)
    values = np.array([[0.5], [0.2], [0.1]], dtype=np.float32)
    ends = np.array([[False], [True], [False]])
    end_values = np.array([[0.0], [0.7], [0.0]], dtype=np.float32)
    adv = gae(rewards, values, ends, end_values, np.array([0.3], np.float32), 0.9, 0.8)
    a2 = 2.0 + 0.9 * 0.3 - 0.1
    a1 = 0.0 + 0.9 * 0.7 - 0.2  # truncated: bootstrap with V(s_T), no carry over the cut
    a0 = (1.0 + 0.9 * 0.2 - 0.5) + 0.9 * 0.8 * a1
    np.testing.assert_allclose(adv[:, 0], [a0, a1, a2], rtol=1e-6)


def test_update_reports_average_period_of_the_batch():
    a = make(suite=CorridorSuite(terminal=False), period_min=3, period_max=3)
    m = a.train_iteration()
    # every decision lasts 3 steps; decisions in flight at the rollout start count too
    assert 2.5 <= m["average_period"] <= 3.0


# --------------------------------------------------------------------------------------------
# Latent growth
# --------------------------------------------------------------------------------------------


@pytest.mark.parametrize("continuous,baseline", [(False, False), (True, True)])
def test_latent_growth_keeps_old_latents_identical(continuous, baseline):
    a = make(suite=CorridorSuite(continuous=continuous), latent_dependent_baseline=baseline)
    a.train_iteration()
    g = torch.Generator().manual_seed(1)
    obs = torch.rand(20, 2, generator=g) * 2 - 1
    tau = torch.rand(20, generator=g)
    before = [a.skill_net(obs, tau, torch.full((20,), z)).detach() for z in range(a.n_skills)]
    logits_before = a.manager(obs).detach()
    values_before = [a.value_net(obs, tau, torch.full((20,), z)).detach() for z in range(2)]
    old_w = a.skill_net.input_layer.weight
    exp_avg = a.optimizer.state[old_w]["exp_avg"].clone()
    n_params = sum(len(g["params"]) for g in a.optimizer.param_groups)

    a.add_skill(TrainedSkill(WalkRight(continuous=continuous)), RandomIntegrator(), None)

    assert a.n_skills == 4 and a.manager.head.out_features == 4
    assert a.skill_net.input_layer.in_features == 2 + 1 + 4
    for z in range(3):
        after = a.skill_net(obs, tau, torch.full((20,), z)).detach()
        torch.testing.assert_close(after, before[z], rtol=0, atol=1e-6)
    for z in range(2):
        torch.testing.assert_close(
            a.value_net(obs, tau, torch.full((20,), z)).detach(), values_before[z],
            rtol=0, atol=1e-6,
        )
    logits_after = a.manager(obs).detach()
    torch.testing.assert_close(logits_after[:, :3], logits_before, rtol=0, atol=1e-6)
    torch.testing.assert_close(
        torch.softmax(logits_after[:, :3], -1), torch.softmax(logits_before, -1)
    )
    new_w = a.skill_net.input_layer.weight
    assert torch.equal(a.optimizer.state[new_w]["exp_avg"][:, :-1], exp_avg)
    assert torch.all(a.optimizer.state[new_w]["exp_avg"][:, -1] == 0)
    assert sum(len(g["params"]) for g in a.optimizer.param_groups) == n_params
    m = a.train_iteration()
    assert m["n_skills"] == 4 and np.isfinite(m["loss"])


# --------------------------------------------------------------------------------------------
# Learning, determinism, ASA cycle, checkpoints
# --------------------------------------------------------------------------------------------


def test_tiny_training_run_improves_return():
    a = make(seed=0, latent_dim=2, learning_rate=3e-3, epochs=4, horizon=8,
             low_level_steps_per_iteration=512)
    curve = [a.train_iteration()["avg_discounted_return"] for _ in range(9)]
    early, late = np.mean(curve[:2]), np.mean(curve[-2:])
    assert late > early + 0.3, curve


def test_continuous_actions_train_and_same_seed_same_result():
    runs = []
    for _ in range(2):
        a = make(seed=5, suite=CorridorSuite(continuous=True))
        runs.append(learning([a.train_iteration() for _ in range(2)]))
    assert runs[0] == runs[1]
    other = make(seed=6, suite=CorridorSuite(continuous=True)).train_iteration()
    assert learning(other) != runs[0][0]


def test_collect_batch_carries_restorable_states():
    a = make()
    a.train_iteration()
    batch = a.collect_batch()
    assert isinstance(batch, Batch) and batch.n_skills == a.n_skills and batch.iteration == 0
    assert batch.n_steps > 0
    env = Corridor(1, 0)
    for traj in batch.trajectories[:5]:
        for step in traj.steps:
            np.testing.assert_array_equal(env.set_state(0, step.start_state), step.start_obs)
            np.testing.assert_array_equal(env.set_state(0, step.end_state), step.end_obs)
            assert 0 <= step.skill < a.n_skills


def test_one_asa_cycle_on_hippo():
    from asa_plugin.detection.candidates import TrieDetector

    a = make(latent_dim=3, low_level_steps_per_iteration=512)
    a.train_iteration()
    batch = a.collect_batch()
    candidates = TrieDetector(min_count=2, min_f_score=0.0).detect(batch)
    assert candidates
    candidate = candidates[0]
    skill = WalkRight(n=3)
    a.add_skill(TrainedSkill(skill, candidate), StartObsAvgIntegrator(), candidate)
    assert a.n_skills == 4
    for _ in range(2):
        m = a.train_iteration()
    assert m["n_skills"] == 4 and np.isfinite(m["loss"])
    batch = a.collect_batch()
    assert batch.n_skills == 4
    new_steps = [s for t in batch.trajectories for s in t.steps if s.skill == 3]
    assert skill.began > 0 and new_steps
    # the added latent runs the hand-made skill under its own stop function: 3 moves right
    full = [s for s in new_steps if s.low_level_steps == 3]
    assert full and all(s.end_obs[0] >= s.start_obs[0] for s in full)
    assert all(s.low_level_steps <= 3 for s in new_steps)


def test_a_skill_added_without_a_candidate_gets_the_random_integrator():
    # subpath_avg needs a candidate's sequence: without one the adapter warns and the new
    # manager row is the random integrator's (as the options and option-critic adapters do)
    a = make(seed=3, latent_dim=3)
    a.train_iteration()
    probs = a.action_probabilities(np.zeros((4, 2)))
    with pytest.warns(UserWarning, match="random integrator"):
        a.add_skill(TrainedSkill(WalkRight()), SubpathAvgIntegrator(), None)
    assert a.n_skills == 4 and a.manager.head.out_features == 4
    grown = a.action_probabilities(np.zeros((4, 2)))
    np.testing.assert_allclose(grown[:, :3] / grown[:, :3].sum(1, keepdims=True), probs,
                               rtol=1e-5)  # the old latents keep their ratios
    assert math.isfinite(a.train_iteration()["loss"])


def test_save_load_round_trip_continues_identically(tmp_path):
    a = make(seed=2)
    a.train_iteration()
    a.add_skill(TrainedSkill(WalkRight()), RandomIntegrator(), None)
    a.train_iteration()
    a.save(tmp_path)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["state.npz", "weights.pt"]
    expected = learning([a.train_iteration() for _ in range(2)])
    b = make(seed=2)
    b.load(tmp_path)
    assert b.n_skills == 4 and b.iteration == 2
    got = learning([b.train_iteration() for _ in range(2)])
    assert got == expected
    with pytest.raises(ValueError, match="different HippoParams"):
        make(seed=2, horizon=11).load(tmp_path)
    with pytest.raises(FileNotFoundError, match="no hippo checkpoint"):
        make().load(tmp_path / "missing")


# --------------------------------------------------------------------------------------------
# Sampling inference: numpy copies vs the torch reference, timings
# --------------------------------------------------------------------------------------------


def test_numpy_copies_compute_the_torch_forwards():
    a = make(latent_dim=3)
    a.train_iteration()  # weights moved away from their initialisation
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(30, 2, generator=g) * 2 - 1
    tau = torch.rand(30, generator=g)
    z = torch.randint(0, 3, (30,), generator=g)
    with torch.no_grad():
        logits = a.manager(obs).numpy()
        out = a.skill_net(obs, tau, z).numpy()
    sampler = a._sampler()
    np.testing.assert_allclose(sampler.manager(obs.numpy()), logits, rtol=0, atol=1e-6)
    np.testing.assert_allclose(
        sampler.skill(obs.numpy(), tau.numpy(), z.numpy()), out, rtol=0, atol=1e-6
    )
    # copies: an update of the torch weights shows in the next sampler, not in this one
    with torch.no_grad():
        a.manager.head.bias += 1.0
    np.testing.assert_allclose(sampler.manager(obs.numpy()), logits, rtol=0, atol=1e-6)
    np.testing.assert_allclose(a._sampler().manager(obs.numpy()), logits + 1.0, atol=1e-5)
    mlp = NumpyMLP([m for m in a.value_net.modules() if isinstance(m, torch.nn.Linear)])
    with torch.no_grad():
        v = a.value_net(obs, tau, z).numpy()
    np.testing.assert_allclose(mlp(obs.numpy())[:, 0], v, rtol=0, atol=1e-6)
    # no array of a copy is a view of a torch parameter (not even a (1, n) weight's transpose)
    arrays = [x for net in (sampler.manager, sampler.skill, mlp)
              for x in [net.w_obs, net.b0, *(y for pair in net.rest for y in pair)]]
    arrays += [sampler.skill.w_tau, sampler.skill.w_z, sampler.log_std]
    for param in a._parameters():
        assert not any(np.shares_memory(x, param.detach().numpy()) for x in arrays)


def test_categorical_sampler_draws_the_softmax_distribution():
    rng = np.random.default_rng(0)
    logits = np.array([[0.0, 1.0, -1.0, 2.0]], dtype=np.float32).repeat(200_000, axis=0)
    u = rng.random(len(logits))
    index, logp = categorical_sample(logits, u)
    probs = torch.softmax(torch.as_tensor(logits[0]), -1).numpy()
    np.testing.assert_allclose(np.bincount(index, minlength=4) / len(index), probs, atol=0.003)
    np.testing.assert_allclose(logp, np.log(probs)[index], rtol=0, atol=1e-6)
    # the torch reference turns the same uniforms into the same indices
    index_t, logp_t = categorical_sample_torch(torch.as_tensor(logits), u)
    np.testing.assert_array_equal(index_t, index)
    np.testing.assert_allclose(logp_t, logp, rtol=0, atol=1e-6)
    # u at the CDF's ends stays inside the support
    edge, _ = categorical_sample(logits[:2], np.array([0.0, np.nextafter(1.0, 0.0)]))
    assert edge.tolist() == [0, 3]


def test_gaussian_and_multicategorical_samplers_match_their_torch_references():
    rng = np.random.default_rng(1)
    box = ActionDistribution(gym.spaces.Box(-1.0, 1.0, (2,), np.float32))
    out = rng.normal(size=(100_000, 2)).astype(np.float32)
    log_std = np.array([-0.5, 0.3], dtype=np.float32)
    noise = box.noise(np.random.default_rng(2), len(out))
    actions, logp = box.sample_numpy(out, log_std, noise)
    np.testing.assert_allclose((actions - out).std(axis=0), np.exp(log_std), rtol=0.01)
    ref = torch.distributions.Normal(torch.as_tensor(out), torch.as_tensor(np.exp(log_std)))
    np.testing.assert_allclose(
        logp, ref.log_prob(torch.as_tensor(actions)).sum(-1).numpy(), rtol=0, atol=2e-5
    )
    actions_t, logp_t = box.sample_torch(torch.as_tensor(out), torch.as_tensor(log_std), noise)
    np.testing.assert_allclose(actions_t, actions, rtol=0, atol=1e-6)
    np.testing.assert_allclose(logp_t, logp, rtol=0, atol=2e-5)

    multi = ActionDistribution(gym.spaces.MultiDiscrete([2, 3]))
    out = rng.normal(size=(1000, 5)).astype(np.float32)
    noise = multi.noise(np.random.default_rng(3), len(out))
    actions, logp = multi.sample_numpy(out, np.zeros(5, np.float32), noise)
    actions_t, logp_t = multi.sample_torch(torch.as_tensor(out), torch.zeros(5), noise)
    np.testing.assert_array_equal(actions_t, actions)
    np.testing.assert_allclose(logp_t, logp, rtol=0, atol=1e-6)
    logp_ref, _ = multi.log_prob_entropy(torch.as_tensor(out), torch.zeros(5),
                                         torch.as_tensor(actions))
    np.testing.assert_allclose(logp, logp_ref.numpy(), rtol=0, atol=1e-6)


def test_update_log_prob_entropy_equals_torch_categorical_exactly():
    g = torch.Generator().manual_seed(0)
    logits = torch.randn(500, 6, generator=g, requires_grad=True)
    actions = torch.randint(0, 6, (500,), generator=g)
    weights = torch.randn(2, generator=g)

    def loss(logp, entropy):
        return weights[0] * logp.mean() + weights[1] * entropy.mean()

    logp, entropy = categorical_log_prob_entropy(logits, actions)
    (grad,) = torch.autograd.grad(loss(logp, entropy), logits)
    dist = torch.distributions.Categorical(logits=logits)
    logp_ref = dist.log_prob(actions)
    entropy_ref = dist.entropy()
    (grad_ref,) = torch.autograd.grad(loss(logp_ref, entropy_ref), logits)
    assert torch.equal(logp, logp_ref) and torch.equal(entropy, entropy_ref)
    assert torch.equal(grad, grad_ref)  # same values and same summation order


@pytest.mark.parametrize("kind", ["discrete", "continuous", "multidiscrete"])
def test_numpy_and_torch_samplers_give_the_same_rollout(kind):
    """Same seed, same random numbers: the same latents, periods and actions on both paths.

    Log-probabilities and values agree to float32 rounding (numpy's and torch's matmul and exp
    round differently); an action could differ only if a uniform fell within that rounding of
    a CDF step, which no draw of this test does.
    """
    suite = CorridorSuite(continuous=kind == "continuous", multidiscrete=kind == "multidiscrete")
    bufs = []
    for sampler in ("numpy", "torch"):
        a = make(seed=3, suite=suite, sampler=sampler, latent_dim=3)
        a.train_iteration()  # the second rollout runs on updated weights
        skill = WalkRight(continuous=kind == "continuous", multidiscrete=kind == "multidiscrete")
        a.add_skill(TrainedSkill(skill), RandomIntegrator(), None)
        with torch.no_grad():
            bufs.append(a._rollout())
    numpy_buf, torch_buf = bufs
    assert numpy_buf["z"].max() == 3  # the added skill ran too
    for key in ("z", "decision", "latent_step", "episode_end", "tau"):
        np.testing.assert_array_equal(numpy_buf[key], torch_buf[key], err_msg=key)
    for key in ("obs", "rewards"):
        if kind == "continuous":  # they follow the actions, which agree to float32 rounding
            np.testing.assert_allclose(numpy_buf[key], torch_buf[key], rtol=0, atol=1e-6, err_msg=key)
        else:
            np.testing.assert_array_equal(numpy_buf[key], torch_buf[key], err_msg=key)
    if kind == "continuous":
        np.testing.assert_allclose(numpy_buf["actions"], torch_buf["actions"], rtol=0, atol=1e-6)
    else:
        np.testing.assert_array_equal(numpy_buf["actions"], torch_buf["actions"])
    for key in ("skill_logp", "manager_logp", "values", "end_values", "last_values"):
        np.testing.assert_allclose(numpy_buf[key], torch_buf[key], rtol=0, atol=2e-5, err_msg=key)


def test_torch_reference_sampler_trains_like_the_numpy_one():
    runs = {}
    for sampler in ("numpy", "torch"):
        a = make(seed=4, sampler=sampler)
        runs[sampler] = learning([a.train_iteration() for _ in range(3)])
    for m_numpy, m_torch in zip(runs["numpy"], runs["torch"]):
        assert m_numpy.keys() == m_torch.keys()
        for key in m_numpy:
            assert m_numpy[key] == pytest.approx(m_torch[key], rel=1e-4, abs=1e-6), key


def test_same_seed_same_metrics_twice_and_timings_reported():
    runs = []
    for _ in range(2):
        a = make(seed=7, latent_dim=3)
        runs.append([a.train_iteration() for _ in range(2)])
    assert learning(runs[0]) == learning(runs[1])
    for m in runs[0]:
        for key in ("time_sampling", "time_env_step", "time_update", "time_other"):
            assert m[key] >= 0.0, key
        assert m["time_env_step"] <= m["time_sampling"]


def test_batched_get_states_is_used_when_the_env_offers_it():
    a = make(suite=CorridorSuite(batched_states=True))
    a.train_iteration()
    assert a.env.get_states_calls > 0
    batch = a.collect_batch()
    env = Corridor(1, 0)
    steps = [s for t in batch.trajectories for s in t.steps]
    assert steps
    for step in steps:
        np.testing.assert_array_equal(env.set_state(0, step.start_state), step.start_obs)
        np.testing.assert_array_equal(env.set_state(0, step.end_state), step.end_obs)
    # the env's get_states gives the same states as get_state one by one
    b = make(suite=CorridorSuite())
    b.train_iteration()
    assert learning(b.train_iteration()) == learning(a.train_iteration())


# --------------------------------------------------------------------------------------------
# The update's forwards: the exact default path, update_tanh and value_inputs
# --------------------------------------------------------------------------------------------


def _plain_forward(linears, x, tanh="exact"):
    """What the modules compute: each linear layer, then tanh into a new tensor (nn.Tanh)."""
    for i, layer in enumerate(linears):
        x = torch.nn.functional.linear(x, layer.weight, layer.bias)
        if i < len(linears) - 1:
            x = torch.tanh(x)
    return x


@pytest.mark.parametrize("baseline", [False, True])
def test_update_forward_is_the_modules_arithmetic_bit_for_bit(baseline):
    a = make(latent_dim=3, latent_dependent_baseline=baseline)
    g = torch.Generator().manual_seed(0)
    obs = torch.rand(50, 2, generator=g) * 2 - 1
    tau = torch.rand(50, generator=g)
    x = a.skill_net.inputs(obs, tau, torch.randint(0, 3, (50,), generator=g))
    value_inputs = x if baseline else obs
    for module, expected, inputs in (
        (a.manager, a.manager(obs), obs),
        (a.skill_net, a.skill_net.forward_inputs(x), x),
        (a.value_net, a.value_net.forward_inputs(value_inputs), value_inputs),
    ):
        out = hippo.mlp_forward(module.linears(), inputs).reshape(expected.shape)
        assert torch.equal(out, expected)
        params = list(module.parameters())
        grads = torch.autograd.grad(out.square().sum(), params)
        grads_ref = torch.autograd.grad(expected.square().sum(), params)
        assert all(torch.equal(g1, g2) for g1, g2 in zip(grads, grads_ref))


@pytest.mark.parametrize("added_skill", [False, True])
def test_default_update_equals_the_plain_forward_update_bit_for_bit(monkeypatch, added_skill):
    runs = []
    for forward in (hippo.mlp_forward, _plain_forward):
        monkeypatch.setattr(hippo.update, "mlp_forward", forward)  # where the update looks it up
        a = make(seed=2, latent_dim=3)
        metrics = learning([a.train_iteration()])
        if added_skill:  # rows executed by an added skill leave the skill term
            a.add_skill(TrainedSkill(WalkRight()), RandomIntegrator(), None)
        metrics.append(learning(a.train_iteration()))
        runs.append((metrics, [q.detach().clone() for q in a._parameters()]))
        assert a.value_rows is None
    assert runs[0][0] == runs[1][0]
    assert all(torch.equal(x, y) for x, y in zip(runs[0][1], runs[1][1]))


def test_sigmoid_tanh_is_tanh_up_to_float32_rounding():
    h = torch.cat([torch.linspace(-20, 20, 40001), torch.tensor([0.0, -1e-30, 1e-8, 88.0, -88.0])])
    ref = h.clone().requires_grad_(True)
    leaf = h.clone().requires_grad_(True)
    y = hippo._SigmoidTanh.apply(leaf * 1.0)  # in place on a non-leaf, as in mlp_forward
    y_ref = torch.tanh(ref)
    assert (y - y_ref).abs().max() <= 3e-7
    w = torch.linspace(-1, 1, len(h))
    (grad,) = torch.autograd.grad((w * y).sum(), leaf)
    (grad_ref,) = torch.autograd.grad((w * y_ref).sum(), ref)
    assert (grad - grad_ref).abs().max() <= 1e-6
    assert not torch.equal(y, y_ref)  # another rounding, so a params field keeps it optional


def test_distinct_rows_rebuild_the_input_and_fall_back_on_a_key_collision(monkeypatch):
    g = torch.Generator().manual_seed(0)
    x = torch.randint(0, 3, (300, 4), generator=g).float()
    x[0] = torch.tensor([-0.0, 1.0, 1.0, 1.0])
    x[1] = torch.tensor([0.0, 1.0, 1.0, 1.0])
    rows, index = hippo.distinct_rows(x)
    assert torch.equal(rows[index].view(torch.int32), x.view(torch.int32))  # bit for bit
    assert len({r.numpy().tobytes() for r in rows}) == len(rows) == 3**4 + 1  # -0.0 apart
    again = hippo.distinct_rows(x)
    assert torch.equal(again[0], rows) and torch.equal(again[1], index)
    # every key the same: the check finds different rows under one key -> exact np.unique
    monkeypatch.setattr(hippo.update, "_row_keys",
                        lambda words: np.zeros(len(words), dtype=np.uint64))
    rows, index = hippo.distinct_rows(x)
    assert torch.equal(rows[index], x) and len(rows) == 3**4
    with pytest.raises(ValueError, match="2-D"):
        hippo.distinct_rows(torch.zeros(3))


@pytest.mark.parametrize("option", [{"update_tanh": "sigmoid"}, {"value_inputs": "distinct"}])
def test_cheaper_update_options_train_like_the_exact_update(option):
    exact = make(seed=4, latent_dim=3)
    reference = learning([exact.train_iteration() for _ in range(2)])
    runs = []
    for _ in range(2):
        a = make(seed=4, latent_dim=3, **option)
        runs.append(learning([a.train_iteration() for _ in range(2)]))
    assert runs[0] == runs[1]  # same seed, same result
    if "value_inputs" in option:  # the corridor has at most 9 distinct observations
        assert a.value_rows is not None and 2 <= a.value_rows <= 9
    for m, m_ref in zip(runs[0], reference):
        assert m.keys() == m_ref.keys()
        for key in m:
            assert m[key] == pytest.approx(m_ref[key], rel=1e-4, abs=1e-6), key


def test_distinct_value_inputs_fall_back_to_every_row_when_they_hardly_repeat():
    # minibatches of 4 rows hold fewer than twice the distinct observations: the plain path
    runs = []
    for inputs in ("all", "distinct"):
        a = make(seed=1, value_inputs=inputs, low_level_steps_per_iteration=64, minibatches=16)
        runs.append(learning(a.train_iteration()))
        assert a.value_rows is None
    np.testing.assert_equal(runs[0], runs[1])  # bit for bit (no episode ends here: NaN == NaN)


def test_update_options_reject_unknown_values():
    with pytest.raises(ValidationError, match="update_tanh"):
        HippoParams(update_tanh="fast")
    with pytest.raises(ValidationError, match="value_inputs"):
        HippoParams(value_inputs="unique")


# --------------------------------------------------------------------------------------------
# Real environments (when their suites are installed)
# --------------------------------------------------------------------------------------------


def test_coin_gatherer_iteration():
    mod = pytest.importorskip("asa_plugin.envs.coin_gatherer_suite")
    # the original experiment's Coin-gatherer settings (examples/coin_gatherer_hippo.yaml)
    a = HippoAdapter(suite=mod.CoinGathererSuite(), seed=0, steps_per_iteration=10,
                     num_envs=4, horizon=5, low_level_steps_per_iteration=200, epochs=1,
                     period_min=2, period_max=23)
    assert (a.period_min, a.period_max) == (2, 23) and a.latent_dim == 18
    m = a.train_iteration()
    assert m["low_level_steps"] == 200 and np.isfinite(m["loss"])
    assert a.collect_batch().n_steps > 0


def test_maze_bot_iteration():
    pytest.importorskip("mujoco")
    mod = pytest.importorskip("asa_plugin.envs.maze_bot_suite")
    # the original experiment's Maze-bot settings (examples/maze_bot_hippo.yaml)
    a = HippoAdapter(suite=mod.MazeBotSuite(), seed=0, steps_per_iteration=10,
                     num_envs=2, horizon=5, low_level_steps_per_iteration=40, epochs=1,
                     latent_dim=3, period_min=3, period_max=5)
    assert (a.period_min, a.period_max, a.latent_dim) == (3, 5, 3)
    m = a.train_iteration()
    assert m["low_level_steps"] == 40 and np.isfinite(m["loss"])


def test_registry_builds_hippo_from_a_spec_and_restores_torch_threads():
    from asa_plugin.plugins.registry import get_registry

    threads = torch.get_num_threads()
    a = get_registry().build(
        "adapter", {"kind": "hippo", **TINY, "latent_dim": 2}, suite=CorridorSuite(), seed=1,
        steps_per_iteration=10,
    )
    assert isinstance(a, HippoAdapter) and a.n_skills == 2 and a.params.torch_threads == 1
    a.train_iteration()
    assert torch.get_num_threads() == threads
