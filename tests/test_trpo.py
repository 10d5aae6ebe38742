"""asa_plugin.training.trpo.TRPO: the analytic Fisher product is the autograd one, the reference settings
give sb3-contrib's update bit for bit, the critic fits do what they say, and the options adapter
runs it reproducibly."""

from __future__ import annotations

import copy

import gymnasium as gym
import numpy as np
import pytest
import torch
from conftest import assert_same_metrics, untimed
from sb3_contrib import TRPO as ContribTRPO
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.vec_env import DummyVecEnv

from asa_plugin.adapters.options import OptionsAdapter
from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite
from asa_plugin.training.threads import torch_threads
from asa_plugin.training.trpo import TRPO, conjugate_gradient

OBS_DIM = 5
N_ENVS, N_STEPS = 2, 48


class RandomEnv(gym.Env):
    """Observations drawn at random; only the spaces matter (buffers are filled by hand)."""

    def __init__(self, action_space: gym.Space):
        self.observation_space = gym.spaces.Box(-3.0, 3.0, (OBS_DIM,), np.float32)
        self.action_space = action_space

    def reset(self, *, seed=None, options=None):
        return np.zeros(OBS_DIM, np.float32), {}

    def step(self, action):
        return np.zeros(OBS_DIM, np.float32), 0.0, False, False, {}


def make_model(cls, action_space=None, seed=0, **kwargs):
    space = action_space if action_space is not None else gym.spaces.Discrete(4)
    env = DummyVecEnv([lambda: RandomEnv(space)] * N_ENVS)
    model = cls("MlpPolicy", env, n_steps=N_STEPS, batch_size=32, seed=seed, device="cpu",
                policy_kwargs={"net_arch": {"pi": [16, 16], "vf": [16, 16]}}, **kwargs)
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def fill_buffer(model, seed=0):
    """A rollout of random observations and rewards with the policy's own actions."""
    rng = np.random.default_rng(seed)
    buffer = model.rollout_buffer
    buffer.reset()
    starts = np.ones(N_ENVS, dtype=bool)
    for _ in range(N_STEPS):
        obs = rng.normal(size=(N_ENVS, OBS_DIM)).astype(np.float32)
        with torch.no_grad():
            actions, values, log_probs = model.policy(torch.as_tensor(obs))
        buffer.add(obs, actions.numpy(), rng.normal(size=N_ENVS).astype(np.float32), starts,
                   values, log_probs)
        starts = rng.random(N_ENVS) < 0.1
    buffer.compute_returns_and_advantage(last_values=values, dones=np.zeros(N_ENVS))


def clone(source, cls, **kwargs):
    """A model of ``cls`` with ``source``'s weights, optimizer state and rollout buffer (deep
    copies: Adam's state tensors are updated in place)."""
    model = make_model(cls, action_space=source.action_space, **kwargs)
    model.policy.load_state_dict(copy.deepcopy(source.policy.state_dict()))
    model.policy.optimizer.load_state_dict(copy.deepcopy(source.policy.optimizer.state_dict()))
    model.rollout_buffer = copy.deepcopy(source.rollout_buffer)
    return model


def trained(model, seed=7):
    torch.manual_seed(seed)
    np.random.seed(seed)
    with torch_threads(1):
        model.train()
    return model


def batch_and_params(model, n=300, seed=1):
    obs = torch.as_tensor(np.random.default_rng(seed).normal(size=(n, OBS_DIM)) * 2,
                          dtype=torch.float32)
    return obs, model._actor_parameters()


@pytest.mark.parametrize("action_space", [gym.spaces.Discrete(5),
                                          gym.spaces.MultiDiscrete([3, 2, 4]),
                                          gym.spaces.Box(-1.0, 1.0, (3,), np.float32)],
                         ids=["categorical", "multi_categorical", "diag_gaussian"])
def test_analytic_fisher_product_is_the_autograd_one(action_space):
    model = make_model(TRPO, action_space=action_space)
    with torch.no_grad():  # move off the initialisation (a tiny action_net, log_std 0)
        for param in model._actor_parameters():
            param.add_(0.3 * torch.randn_like(param))
    obs, params = batch_and_params(model)
    analytic = model._analytic_fvp(obs, params)
    autograd = model._autograd_fvp(obs, params)
    generator = torch.Generator().manual_seed(0)
    n = sum(p.numel() for p in params)
    for _ in range(3):
        v = torch.randn(n, generator=generator)
        exact, reference = analytic(v), autograd(v)
        # float32 (SB3 casts observations to float32): equal to 1e-5 of the product's size
        assert torch.allclose(exact, reference, rtol=0, atol=1e-5 * reference.abs().max())
        assert reference.abs().max() > 1e-3  # not a product of zeros


def test_reference_settings_give_sb3_contribs_update_bit_for_bit():
    source = make_model(ContribTRPO)
    fill_buffer(source)
    reference = trained(clone(source, ContribTRPO))
    ours = trained(clone(source, TRPO))  # fisher autograd, every sample, minibatch critic
    before = dict(source.policy.named_parameters())
    moved = False
    for (name, a), b in zip(reference.policy.named_parameters(), ours.policy.parameters()):
        assert torch.equal(a, b), name
        moved |= not torch.equal(a, before[name])
    assert moved
    logged = ("train/policy_objective", "train/kl_divergence_loss", "train/value_loss",
              "train/is_line_search_success")
    assert ({k: reference.logger.name_to_value[k] for k in logged}
            == {k: ours.logger.name_to_value[k] for k in logged})


def test_analytic_update_is_the_autograd_one_to_float_rounding():
    source = make_model(ContribTRPO)
    fill_buffer(source)
    autograd = trained(clone(source, TRPO))
    analytic = trained(clone(source, TRPO, fisher="analytic"))
    for a, b in zip(autograd._actor_parameters(), analytic._actor_parameters()):
        assert torch.allclose(a, b, rtol=0, atol=1e-5)
    assert analytic.logger.name_to_value["train/is_line_search_success"] == 1.0


def test_fvp_sub_sampling_uses_every_kth_sample():
    model = make_model(TRPO, fisher="analytic")
    obs, params = batch_and_params(model, n=301)
    v = torch.randn(sum(p.numel() for p in params), generator=torch.Generator().manual_seed(3))
    thin = model._analytic_fvp(obs[::4], params)(v)
    assert thin.shape == v.shape
    assert not torch.allclose(thin, model._analytic_fvp(obs, params)(v))
    fill_buffer(model)
    trained(model)  # the update runs with it
    model.fvp_sub_sampling = 4
    fill_buffer(model, seed=1)
    trained(model)


def test_conjugate_gradient_solves_a_positive_definite_system():
    generator = torch.Generator().manual_seed(0)
    a = torch.randn(6, 6, generator=generator, dtype=torch.float64)
    matrix = a @ a.T + 0.5 * torch.eye(6, dtype=torch.float64)
    b = torch.randn(6, generator=generator, dtype=torch.float64)
    x = conjugate_gradient(lambda v: matrix @ v, b, max_steps=12)
    assert torch.allclose(matrix @ x, b, atol=1e-8)


def count_critic_steps(model):
    calls = []
    step = model.policy.optimizer.step
    model.policy.optimizer.step = lambda *a, **k: (calls.append(1), step(*a, **k))[1]
    return calls


@pytest.mark.parametrize("critic_batch_size", [None, 40])
def test_adam_critic_takes_critic_steps_steps(critic_batch_size):
    model = make_model(TRPO, critic_fit="adam", critic_steps=7,
                       critic_batch_size=critic_batch_size)
    fill_buffer(model)
    calls = count_critic_steps(model)
    trained(model)
    assert len(calls) == 7


def value_loss(model):
    buffer = model.rollout_buffer
    obs = torch.as_tensor(buffer.observations.reshape(-1, OBS_DIM))
    with torch.no_grad():
        values = model.policy.predict_values(obs).flatten()
    return float(((values - torch.as_tensor(buffer.returns.reshape(-1))) ** 2).mean())


def test_lbfgs_critic_lowers_the_value_loss_and_leaves_the_actor_to_the_step():
    source = make_model(ContribTRPO)
    fill_buffer(source)
    model = clone(source, TRPO, fisher="analytic", critic_fit="lbfgs", critic_steps=20)
    before = value_loss(model)
    adam = trained(clone(source, TRPO, fisher="analytic", critic_fit="adam", critic_steps=20))
    trained(model)
    assert value_loss(model) < 0.9 * before
    assert value_loss(model) < value_loss(adam)  # 20 L-BFGS iterations fit more than 20 Adam
    for a, b in zip(adam._actor_parameters(), model._actor_parameters()):
        assert torch.equal(a, b)  # the critic fit does not move the actor


@pytest.mark.parametrize("kwargs, field", [
    ({"fisher": "exact"}, "fisher"),
    ({"critic_fit": "sgd"}, "critic_fit"),
    ({"critic_steps": 0}, "critic_steps"),
    ({"fvp_sub_sampling": 0}, "fvp_sub_sampling"),
    ({"critic_batch_size": 0}, "critic_batch_size"),
    ({"sub_sampling_factor": 2}, "fvp_sub_sampling"),
])
def test_bad_settings_name_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        make_model(TRPO, **kwargs)


def test_analytic_fisher_refuses_other_distributions():
    with pytest.raises(ValueError, match="fisher='autograd'"):
        make_model(TRPO, action_space=gym.spaces.MultiBinary(3), fisher="analytic")


FAST = {"fisher": "analytic", "fvp_sub_sampling": 3, "critic_fit": "lbfgs", "critic_steps": 4}


def coin_adapter(seed=0, **params):
    return OptionsAdapter(CoinGathererSuite(), seed=seed, steps_per_iteration=120, num_envs=12,
                          horizon=10, **params)


def test_options_adapter_runs_the_new_class_same_seed_same_metrics():
    runs = []
    for _ in range(2):
        adapter = coin_adapter(seed=2, **FAST)
        assert type(adapter.model) is TRPO
        assert (adapter.model.fisher, adapter.model.critic_fit) == ("analytic", "lbfgs")
        start = [p.detach().clone() for p in adapter.policy.parameters()]
        runs.append(untimed([adapter.train_iteration() for _ in range(2)]))
        assert any(not torch.equal(a, b) for a, b in zip(start, adapter.policy.parameters()))
    assert_same_metrics(runs[0], runs[1])
    default = coin_adapter().model  # the defaults chosen by results/trpo_check/
    assert type(default) is TRPO
    assert (default.fisher, default.fvp_sub_sampling, default.critic_fit, default.critic_steps) \
        == ("analytic", 5, "lbfgs", 10)
    before = coin_adapter(fisher="autograd", fvp_sub_sampling=1, critic_fit="minibatch").model
    assert type(before) is ContribTRPO  # the earlier update: sb3-contrib's class, bit for bit


def test_options_adapter_checkpoint_keeps_the_update(tmp_path):
    adapter = coin_adapter(seed=1, **FAST)
    adapter.train_iteration()
    adapter.save(tmp_path)
    restored = coin_adapter(seed=1, **FAST)
    restored.load(tmp_path)
    assert type(restored.model) is TRPO
    assert (restored.model.fisher, restored.model.critic_steps) == ("analytic", 4)
    assert_same_metrics(untimed([adapter.train_iteration()]),
                        untimed([restored.train_iteration()]))
