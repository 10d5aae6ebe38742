"""The numpy version of an SB3 policy that the samplers call per decision or tick."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

from asa_plugin.sampling.numpy_policy import NumpyCategoricalPolicy, numpy_actor, numpy_forward


def make_policy(action_space, net_arch=None, activation=torch.nn.Tanh, seed=0):
    torch.manual_seed(seed)
    obs_space = spaces.Box(-5.0, 5.0, shape=(6,), dtype=np.float32)
    return ActorCriticPolicy(obs_space, action_space, lambda _: 1e-3,
                             net_arch=net_arch or {"pi": [16, 8], "vf": [12]},
                             activation_fn=activation)


@pytest.mark.parametrize("activation", [torch.nn.Tanh, torch.nn.ReLU])
def test_same_actions_from_the_same_generator_and_values_and_log_probs(activation):
    policy = make_policy(spaces.Discrete(5), activation=activation)
    obs = np.random.default_rng(1).normal(size=(300, 6)).astype(np.float32)
    fast = NumpyCategoricalPolicy.of(policy)
    torch.manual_seed(7)
    with torch.no_grad():
        actions, values, log_probs = policy(torch.as_tensor(obs))
    torch.manual_seed(7)
    n_actions, n_values, n_log_probs = fast(obs)
    np.testing.assert_array_equal(n_actions, actions.numpy())
    np.testing.assert_allclose(n_values, values.numpy().reshape(-1), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(n_log_probs, log_probs.numpy(), rtol=1e-5, atol=1e-6)
    assert n_actions.dtype == np.int64 and n_values.shape == n_log_probs.shape == (300,)
    # the torch generator advanced as far as the torch path's
    torch.manual_seed(7)
    fast(obs)
    after_numpy = torch.rand(1)
    torch.manual_seed(7)
    with torch.no_grad():
        policy(torch.as_tensor(obs))
    assert torch.equal(after_numpy, torch.rand(1))


def test_the_actor_layers_give_the_policy_logits():
    policy = make_policy(spaces.Discrete(3))
    obs = np.random.default_rng(2).normal(size=(20, 6)).astype(np.float32)
    with torch.no_grad():
        logits = policy.action_net(policy.mlp_extractor.forward_actor(torch.as_tensor(obs)))
    np.testing.assert_allclose(numpy_forward(numpy_actor(policy), obs), logits.numpy(), rtol=1e-5,
                               atol=1e-6)


def test_other_layouts_keep_the_torch_path():
    assert NumpyCategoricalPolicy.of(make_policy(spaces.Box(-1, 1, shape=(2,)))) is None
    policy = make_policy(spaces.Discrete(3))
    policy.mlp_extractor.policy_net.append(torch.nn.Dropout(0.1))
    assert NumpyCategoricalPolicy.of(policy) is None
