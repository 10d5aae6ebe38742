"""The ``options`` adapter: training, head growth that keeps the old skills, save/load."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from conftest import assert_same_metrics, untimed
from test_hierarchical_vec_env import Duration, Move, ToyBatch, make_skills

from asa_plugin.adapters.options import OptionsAdapter, OptionsAdapterParams
from asa_plugin.contracts.protocols import TrainedSkill
from asa_plugin.contracts.records import Candidate
from asa_plugin.integration.integrators import (
    RandomIntegrator,
    StartObsAvgIntegrator,
    SubpathAvgIntegrator,
)


class ToySuite:
    """Env suite over the toy grid of the sampler tests (random starts from the seed)."""

    env_id = "toy/Grid-v0"
    skill_cap = 6
    batch_class = ToyBatch

    def make_env(self):
        raise NotImplementedError("the adapter only needs batched envs")

    def make_vector_env(self, num_envs, seed=None):
        batch = self.batch_class(num_envs, random_starts=True)
        batch.seed(seed)
        batch.reset_at(np.arange(num_envs))
        return batch

    def skills(self):
        return make_skills()

    def reference_skills(self):
        return {"ideal": make_skills()[4], "bad": make_skills()[5]}


#: sb3-contrib's own TRPO update (the default until results/trpo_check/): the tests below that
#: compare against SB3's optimiser state or its ``learn`` loop use it
SB3_UPDATE = {"fisher": "autograd", "fvp_sub_sampling": 1, "critic_fit": "minibatch"}


def make_adapter(algorithm="trpo", seed=0, **kw):
    params = {"num_envs": 4, "horizon": 5, "net_arch": [8, 8], "algorithm": algorithm}
    params.update(kw)
    return OptionsAdapter(suite=ToySuite(), seed=seed, steps_per_iteration=40, **params)


def candidate_for(adapter, skills=(0, 1)):
    obs = np.array([[0, 0], [1, 2], [3, 1]], dtype=np.float32)
    return Candidate(
        skills=tuple(skills), count=3, null_count=1.0, f_score=3.0,
        start_observations=obs, end_observations=obs + 1,
    )


EXPECTED_METRICS = {
    "avg_discounted_return", "avg_return", "avg_episode_length", "low_level_steps",
    "n_skills", "n_episodes",
}


@pytest.mark.parametrize("algorithm", ["trpo", "ppo"])
def test_train_iteration_returns_metrics_and_the_batch(algorithm):
    adapter = make_adapter(algorithm)
    assert adapter.n_steps == 10 and adapter.n_skills == 6
    metrics = adapter.train_iteration()
    assert EXPECTED_METRICS <= set(metrics)
    # 10 high-level steps per env and horizon 5: at least 2 episodes per env ended
    assert metrics["n_episodes"] >= 8
    assert 1 <= metrics["avg_episode_length"] <= 5
    assert metrics["n_skills"] == 6
    assert adapter.model.num_timesteps == 40
    batch = adapter.collect_batch()
    assert batch.n_steps == 40 and batch.n_skills == 6
    assert metrics["low_level_steps"] == sum(
        s.low_level_steps for t in batch.trajectories for s in t.steps
    )
    # every recorded step carries restorable states
    assert all(s.start_state is not None for t in batch.trajectories for s in t.steps)
    adapter.train_iteration()
    assert adapter.model.num_timesteps == 80 and adapter.collect_batch().n_steps == 40


def test_same_seed_same_training():
    a, b = make_adapter(seed=3), make_adapter(seed=3)
    ma, mb = a.train_iteration(), b.train_iteration()
    assert_same_metrics(untimed(ma), untimed(mb))
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)


@pytest.mark.parametrize("integrator", [RandomIntegrator(), SubpathAvgIntegrator(),
                                        StartObsAvgIntegrator()])
def test_add_skill_keeps_old_ratios_optimizer_and_training(integrator):
    adapter = make_adapter(**SB3_UPDATE)  # the Adam moments of its minibatch critic are kept
    adapter.train_iteration()
    policy = adapter.policy
    optimizer = policy.optimizer
    obs = np.random.default_rng(0).uniform(0, 5, size=(32, 2)).astype(np.float32)
    before = adapter.action_probabilities(obs)
    moments = {id(p): optimizer.state[p]["exp_avg"].clone() for p in policy.value_net.parameters()}
    timesteps = adapter.model.num_timesteps

    adapter.add_skill(TrainedSkill(skill=Move(1, Duration(1), "east1")), integrator,
                      candidate_for(adapter))

    assert adapter.n_skills == 7
    assert [s.name for s in adapter.skills][-1] == "east1"  # what ASA's replay warm start uses
    assert len(adapter.skills) == 7
    assert adapter.model.action_space.n == 7 and adapter.vec_env.action_space.n == 7
    assert adapter.policy is policy and policy.optimizer is optimizer
    assert policy.action_net.out_features == 7
    after = adapter.action_probabilities(obs)
    # the old skills keep their relative probabilities
    np.testing.assert_allclose(after[:, :6] / after[:, :6].sum(1, keepdims=True), before,
                               rtol=1e-5, atol=1e-7)
    # the grown head is in the optimizer, the value function's Adam state is untouched
    params = {id(p) for g in optimizer.param_groups for p in g["params"]}
    assert id(policy.action_net.weight) in params and id(policy.action_net.bias) in params
    for p in policy.value_net.parameters():
        torch.testing.assert_close(optimizer.state[p]["exp_avg"], moments[id(p)])
    assert adapter.model.num_timesteps == timesteps

    metrics = adapter.train_iteration()
    assert metrics["n_skills"] == 7
    assert adapter.model.num_timesteps == timesteps + 40
    used = np.concatenate([t.skills for t in adapter.collect_batch().trajectories])
    assert used.max() <= 6


def test_add_skill_with_the_default_update():
    """The default TRPO update (analytic Fisher products on a sub-sample, L-BFGS critic) trains
    the grown head: the old skills keep their relative probabilities, the new unit moves."""
    adapter = make_adapter(seed=1)
    assert adapter.model.critic_fit == "lbfgs"
    adapter.train_iteration()
    obs = np.random.default_rng(0).uniform(0, 5, size=(32, 2)).astype(np.float32)
    before = adapter.action_probabilities(obs)
    adapter.add_skill(TrainedSkill(skill=Move(1, Duration(1), "east1")), StartObsAvgIntegrator(),
                      candidate_for(adapter))
    after = adapter.action_probabilities(obs)
    np.testing.assert_allclose(after[:, :6] / after[:, :6].sum(1, keepdims=True), before,
                               rtol=1e-5, atol=1e-7)
    head = adapter.policy.action_net.weight[6].detach().clone()
    assert adapter.train_iteration()["n_skills"] == 7
    assert not torch.equal(head, adapter.policy.action_net.weight[6])


def check_start_obs_avg_favours_the_new_skill(adapter, cand):
    """Adding ``Move(1, Duration(1))`` with the ``start_obs_avg`` integrator for ``cand``
    makes the new (seventh) skill at least as likely as the mean of the six at the candidate's
    start observations (the option-critic tests check their adapter with it too)."""
    adapter.add_skill(TrainedSkill(skill=Move(1, Duration(1))), StartObsAvgIntegrator(), cand)
    probs = adapter.action_probabilities(cand.start_observations)
    assert np.all(probs[:, 6] >= probs[:, :6].mean(1) - 1e-6)


def check_reference_skill_without_candidate_uses_random_init(adapter):
    """A reference skill added without a candidate takes the ``random`` integrator, with a
    warning, and training goes on (the option-critic tests check their adapter with it too)."""
    with pytest.warns(UserWarning, match="random integrator"):
        adapter.add_skill(TrainedSkill(skill=Move(0, Duration(2))), SubpathAvgIntegrator(), None)
    assert adapter.n_skills == 7
    adapter.train_iteration()


def test_start_obs_avg_favours_the_new_skill_at_the_start_observations():
    adapter = make_adapter()
    adapter.train_iteration()
    check_start_obs_avg_favours_the_new_skill(adapter, candidate_for(adapter))


def test_reference_skill_without_candidate_uses_random_init():
    check_reference_skill_without_candidate_uses_random_init(make_adapter())


def test_save_load_continues_identically(tmp_path):
    a = make_adapter(seed=5)
    a.train_iteration()
    a.add_skill(TrainedSkill(skill=Move(1, Duration(1), "east1")), SubpathAvgIntegrator(),
                candidate_for(a))
    a.train_iteration()
    a.save(tmp_path / "ckpt")
    assert sorted(p.name for p in (tmp_path / "ckpt").iterdir()) == [
        "policy.pt", "skills.npz", "state.npz"
    ]
    ma = [a.train_iteration() for _ in range(2)]
    batch_a = a.collect_batch()

    b = make_adapter(seed=5)
    torch.manual_seed(123)  # global generators do not leak into the adapter
    np.random.seed(123)
    b.load(tmp_path / "ckpt")
    assert b.n_skills == 7 and b.iteration == 2
    mb = [b.train_iteration() for _ in range(2)]
    batch_b = b.collect_batch()
    assert_same_metrics(untimed(ma), untimed(mb))
    assert [t.skills.tolist() for t in batch_a.trajectories] == [
        t.skills.tolist() for t in batch_b.trajectories
    ]
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters()):
        torch.testing.assert_close(pa, pb, rtol=0, atol=0)
    assert b.model.num_timesteps == a.model.num_timesteps


def test_tensorboard_log_is_written(tmp_path):
    adapter = make_adapter(tensorboard_log=str(tmp_path / "tb"))
    adapter.train_iteration()
    files = list((tmp_path / "tb").rglob("events.out.tfevents*"))
    assert files and files[0].stat().st_size > 0


def test_params_and_errors():
    with pytest.raises(ValueError):
        OptionsAdapterParams(unknown=1)
    assert OptionsAdapterParams().num_envs == 50 and OptionsAdapterParams().net_arch == [32, 32]
    with pytest.raises(ValueError, match="steps_per_iteration"):
        OptionsAdapter(suite=ToySuite(), seed=0, steps_per_iteration=2, num_envs=4)
    with pytest.raises(FileNotFoundError, match="OptionsAdapter.save"):
        make_adapter().load("/nonexistent/dir")


# -- Coin-gatherer -------------------------------------------------------------------------------


def test_options_adapter_on_coin_gatherer():
    from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite

    adapter = OptionsAdapter(
        suite=CoinGathererSuite(), seed=0, steps_per_iteration=60, num_envs=6, horizon=5
    )
    assert adapter.n_skills == 17 and adapter.skill_cap == 150
    metrics = adapter.train_iteration()
    assert metrics["n_episodes"] == 12 and metrics["avg_episode_length"] == 5
    assert 0 <= metrics["avg_return"] <= 6
    batch = adapter.collect_batch()
    assert batch.n_steps == 60 and batch.n_skills == 17
    assert metrics["low_level_steps"] >= 60
    # recorded states restore the recorded observations in a fresh env
    single = CoinGathererSuite().make_env()
    single.reset(seed=0)
    for step in batch.trajectories[0].steps:
        np.testing.assert_array_equal(single.set_state(step.start_state), step.start_obs)
        np.testing.assert_array_equal(single.set_state(step.end_state), step.end_obs)
    ideal = CoinGathererSuite().reference_skills()["ideal"]
    first = batch.trajectories[0]
    cand = Candidate(
        skills=tuple(int(k) for k in first.skills[:2]), count=1, null_count=0.5, f_score=2.0,
        start_observations=first.observations[:1], end_observations=first.observations[2:3],
    )
    adapter.add_skill(TrainedSkill(skill=ideal), StartObsAvgIntegrator(), cand)
    assert adapter.train_iteration()["n_skills"] == 18


class NoGoalBatch(ToyBatch):
    goal = (99, 99)  # never reached: no episode terminates mid-skill


class EqualDurationSuite(ToySuite):
    """Four moves of 2 steps each and no termination: every copy decides in every round, so the
    no-wait sampler draws the policy's samples in the same order as SB3's lockstep
    collect_rollouts (episodes still end by truncation, with the bootstrap)."""

    batch_class = NoGoalBatch

    def skills(self):
        return [Move(d, Duration(2), f"move{d}") for d in range(4)]


@pytest.mark.parametrize("algorithm", ["trpo", "ppo"])
def test_no_wait_collection_learns_exactly_what_sb3_learn_does(algorithm):
    """The same rollout buffer (rewards with the truncation bootstrap, values, log-probs,
    episode starts, GAE) and the same update as ``model.learn`` over the lockstep VecEnv."""
    adapters = {}
    for sampler in ("lockstep", "no_wait"):
        adapter = OptionsAdapter(suite=EqualDurationSuite(), seed=4, steps_per_iteration=40,
                                 num_envs=4, horizon=3, net_arch=[8, 8], algorithm=algorithm,
                                 sampler=sampler, **(SB3_UPDATE if algorithm == "trpo" else {}))
        metrics = [untimed(adapter.train_iteration()) for _ in range(3)]
        adapters[sampler] = (adapter, metrics)
    (a, ma), (b, mb) = adapters["lockstep"], adapters["no_wait"]
    assert_same_metrics(ma, mb)
    buf_a, buf_b = a.model.rollout_buffer, b.model.rollout_buffer
    for name in ("observations", "actions", "rewards", "episode_starts", "values", "log_probs",
                 "advantages", "returns"):
        np.testing.assert_allclose(getattr(buf_b, name), getattr(buf_a, name), rtol=1e-5,
                                   atol=1e-6, err_msg=name)
    for pa, pb in zip(a.policy.parameters(), b.policy.parameters()):
        torch.testing.assert_close(pb, pa, rtol=1e-4, atol=1e-5)
    assert a.model.num_timesteps == b.model.num_timesteps == 120


def test_numpy_decisions_follow_the_torch_forward():
    """``numpy_decide`` draws the same skills from the same generator as SB3's forward; the
    buffers agree to float32 rounding."""
    runs = {}
    for numpy_decide in (True, False):
        adapter = make_adapter(seed=3, numpy_decide=numpy_decide)
        runs[numpy_decide] = (adapter, [untimed(adapter.train_iteration()) for _ in range(3)])
    (a, ma), (b, mb) = runs[True], runs[False]
    assert a._numpy_policy is None and b._numpy_policy is None  # never kept across an update
    assert_same_metrics(ma, mb)
    np.testing.assert_array_equal(a.model.rollout_buffer.actions, b.model.rollout_buffer.actions)
    np.testing.assert_allclose(a.model.rollout_buffer.log_probs, b.model.rollout_buffer.log_probs,
                               rtol=1e-5, atol=1e-6)
