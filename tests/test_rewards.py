"""Tests of the skill-training rewards."""

import itertools

import numpy as np
import pytest
from conftest import unit_normalizer
from pydantic import ValidationError

from asa_plugin.training.normalization import RunningNormalizer
from asa_plugin.training.rewards import (
    REWARDS,
    HypercubeReward,
    L2ThresholdReward,
    ShapedHypercubeReward,
    ShapedParams,
)


def test_hypercube_reward_boundary_and_types():
    norm = unit_normalizer(2)
    targets = np.zeros((3, 2))
    obs = np.array([[0.1, 0.0], [np.nextafter(0.1, 0.0), -0.05], [0.0, 0.3]])
    rewards, success = HypercubeReward(eps=0.1)(obs, obs, targets, norm)
    assert rewards.dtype == np.float32 and success.dtype == bool
    assert success.tolist() == [False, True, False]
    assert rewards.tolist() == [0.0, 1.0, 0.0]


def test_hypercube_reward_uses_normalised_units():
    # dim 0 varies by ~100, dim 1 by ~0.01: the same eps is meaningful in both
    rng = np.random.default_rng(0)
    data = rng.normal(0, [100.0, 0.01], size=(2000, 2))
    norm = RunningNormalizer.fit(data)
    target = np.zeros((1, 2))
    near = np.array([[0.05 * norm.std[0], 0.05 * norm.std[1]]])
    far_in_small_dim = np.array([[0.0, 0.5 * norm.std[1]]])
    reward = HypercubeReward(eps=0.1)
    assert reward(near, near, target, norm)[1][0]
    assert not reward(far_in_small_dim, far_in_small_dim, target, norm)[1][0]


def test_hypercube_reward_constant_dimension_must_match_exactly():
    data = np.random.default_rng(1).normal(size=(100, 2))
    data[:, 1] = 4.0
    norm = RunningNormalizer.fit(data)
    target = np.array([[0.0, 4.0]])
    _, ok = HypercubeReward()(target, target, target, norm)
    _, off = HypercubeReward()(target, target + [0, 1e-5], target, norm)
    assert ok[0] and not off[0]


def test_l2_threshold_reward_on_raw_states():
    targets = np.zeros((3, 2))
    obs = np.array([[0.6, 0.8], [0.6, 0.79], [3.0, 0.0]])  # norms 1.0, <1, 3
    rewards, success = L2ThresholdReward(eps=1.0)(obs, obs, targets, None)
    assert success.tolist() == [False, True, False]
    assert rewards.dtype == np.float32


def test_shaping_sign_follows_progress():
    norm = unit_normalizer(2)
    reward = ShapedHypercubeReward(eps=0.1, gamma=1.0)
    target = np.zeros((2, 2))
    prev = np.array([[1.0, 0.5], [0.5, 0.2]])
    closer = np.array([[0.5, 0.5], [0.5, 0.2]])
    farther = np.array([[2.0, 0.5], [0.5, 0.2]])
    r_closer, _ = reward(prev, closer, target, norm)
    r_farther, _ = reward(prev, farther, target, norm)
    assert r_closer[0] == pytest.approx(0.5)  # Phi from -1.0 to -0.5
    assert r_farther[0] == pytest.approx(-1.0)
    assert r_closer[1] == pytest.approx(0.0)  # no movement, gamma = 1: no shaping
    # with gamma < 1 standing still earns (1 - gamma) |Phi|; over an episode this sums to at
    # most -Phi(s_0), a constant (see the telescoping test), so it cannot beat reaching
    r_still, _ = ShapedHypercubeReward(eps=0.1, gamma=0.9)(prev[1:], prev[1:], target[:1], norm)
    assert r_still[0] == pytest.approx((1 - 0.9) * (0.5 + 0.2))


def test_shaping_rewards_progress_in_one_dimension_while_another_is_worse():
    # a flag that can only flip at the end (distance 2) must not hide progress in position
    norm = unit_normalizer(2)
    reward = ShapedHypercubeReward(eps=0.1, gamma=1.0)
    target = np.zeros((1, 2))
    prev = np.array([[1.5, 2.0]])
    closer = np.array([[1.0, 2.0]])
    r, success = reward(prev, closer, target, norm)
    assert r[0] == pytest.approx(0.5) and not success[0]


def discounted(rewards, gamma):
    return float(sum(gamma**t * r for t, r in enumerate(rewards)))


@pytest.mark.parametrize("gamma", [0.9, 0.99, 1.0])
def test_shaping_telescopes_so_the_optimum_is_kept(gamma):
    """Shaped return = sparse return - Phi(s_0) for every episode ending in success."""
    rng = np.random.default_rng(2)
    norm = RunningNormalizer.fit(rng.normal(size=(500, 3)))
    target = np.zeros((1, 3))
    s0 = np.array([[1.5, -2.0, 0.7]])
    shaped = ShapedHypercubeReward(eps=0.1, gamma=gamma, scale=2.0)
    sparse = HypercubeReward(eps=0.1)
    phi_0 = shaped.potential(s0, target, norm)[0]
    for length in (1, 4, 11):
        path = [s0]
        for t in range(length - 1):
            path.append(rng.normal(size=(1, 3)) * 2)
        path.append(target.copy())  # reach the end region at the last step
        shaped_r, sparse_r = [], []
        for prev, obs in itertools.pairwise(path):
            r, done = shaped(prev, obs, target, norm)
            shaped_r.append(float(r[0]))
            sparse_r.append(float(sparse(prev, obs, target, norm)[0][0]))
            assert done[0] == (obs is path[-1])
        diff = discounted(shaped_r, gamma) - discounted(sparse_r, gamma)
        assert diff == pytest.approx(-phi_0, abs=1e-5)


def test_shaped_potential_is_bounded_with_constant_dims():
    data = np.random.default_rng(3).normal(size=(100, 2))
    data[:, 0] = 1.0
    norm = RunningNormalizer.fit(data)
    shaped = ShapedHypercubeReward(eps=0.1, gamma=0.99, scale=1.0, clip=10.0)
    target = np.array([[1.0, 0.0], [1.0, 0.0]])
    obs = np.array([[2.0, 0.0], [1.0, 1e6]])  # constant dim mismatched; huge outlier
    phi = shaped.potential(obs, target, norm)
    np.testing.assert_allclose(phi, [-10.0, -10.0])
    rewards, success = shaped(obs, obs, target, norm)
    assert np.all(np.isfinite(rewards)) and not success.any()


def test_shape_errors_and_params():
    norm = unit_normalizer(2)
    with pytest.raises(ValueError, match=r"shape \(k, d\)"):
        HypercubeReward()(np.zeros((2, 2)), np.zeros((3, 2)), np.zeros((3, 2)), norm)
    with pytest.raises(ValueError, match="eps must be > 0"):
        HypercubeReward(eps=0)
    with pytest.raises(ValidationError):
        ShapedParams(eps=0.1, kind="shaped")
    with pytest.raises(ValidationError):
        ShapedParams(gamma=1.5)
    for kind, (cls, params) in REWARDS.items():
        built = cls(**params().model_dump())
        _, s = built(np.zeros((1, 2)), np.zeros((1, 2)), np.zeros((1, 2)), norm)
        assert s[0], kind  # at the target every reward reports success
