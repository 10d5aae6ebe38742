"""Tests of the normaliser phi and the hypercube end-region test."""

import json
import pickle

import numpy as np
import pytest
from conftest import unit_normalizer
from hypothesis import given, settings
from hypothesis import strategies as st

from asa_plugin.training import normalization
from asa_plugin.training.normalization import (
    RunningNormalizer,
    hypercube_distance,
    matches_any,
    within_hypercube,
)


def test_fit_matches_numpy_population_statistics():
    x = np.random.default_rng(0).normal(3.0, 2.0, size=(500, 4))
    norm = RunningNormalizer.fit(x)
    assert norm.count == 500
    np.testing.assert_allclose(norm.mean, x.mean(axis=0), rtol=1e-12)
    np.testing.assert_allclose(norm.var, x.var(axis=0), rtol=1e-12)
    np.testing.assert_allclose(norm.std, x.std(axis=0), rtol=1e-12)
    z = norm.normalize(x)
    np.testing.assert_allclose(z.mean(axis=0), 0.0, atol=1e-12)
    np.testing.assert_allclose(z.std(axis=0), 1.0, rtol=1e-12)


@settings(max_examples=40, deadline=None)
@given(
    sizes=st.lists(st.integers(0, 30), min_size=1, max_size=6),
    seed=st.integers(0, 2**16),
)
def test_running_merge_equals_fit_on_everything(sizes, seed):
    rng = np.random.default_rng(seed)
    parts = [rng.normal(rng.uniform(-5, 5), rng.uniform(0.1, 3), size=(n, 3)) for n in sizes]
    everything = np.concatenate(parts)
    if len(everything) == 0:
        return
    running = RunningNormalizer(3)
    for part in parts:
        running.update(part)
    assert running.count == len(everything)
    np.testing.assert_allclose(running.mean, everything.mean(axis=0), rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(running.var, everything.var(axis=0), rtol=1e-9, atol=1e-12)


def test_merge_is_stable_for_large_offsets():
    rng = np.random.default_rng(1)
    noise = rng.normal(0, 1e-3, size=(4000, 2))
    running = RunningNormalizer()
    for chunk in np.split(1e8 + noise, 40):
        running.update(chunk)
    # a naive sum-of-squares formula loses every digit here (1e16 vs 1e-6)
    np.testing.assert_allclose(running.var, noise.var(axis=0), rtol=1e-4)


def test_constant_dimensions_never_divide_by_zero():
    x = np.random.default_rng(2).normal(size=(100, 3))
    x[:, 1] = 7.25
    norm = RunningNormalizer.fit(x)
    assert norm.constant.tolist() == [False, True, False]
    z = norm.normalize(x)
    assert np.all(np.isfinite(z))
    np.testing.assert_array_equal(z[:, 1], 0.0)
    # equal constant value: only the other dims count; differing: infinitely far
    a, b = x[0].copy(), x[0].copy()
    assert hypercube_distance(norm, a, b)[0] == 0.0
    b[1] = 7.25 + 1e-6
    assert hypercube_distance(norm, a, b)[0] == np.inf
    assert not within_hypercube(norm, a, b, eps=1e9)[0]
    assert not matches_any(norm, a[None], b[None], eps=1e9)[0]


def test_constant_tolerance_is_relative_to_the_mean():
    # std 1e-4 on a mean of 1e6 is below 1e-8 * |mean| = 1e-2: constant
    norm = RunningNormalizer.fit(np.array([[1e6 - 1e-4], [1e6 + 1e-4]]))
    assert norm.constant[0]
    # the same std around 0 is a real (tiny) spread
    norm = RunningNormalizer.fit(np.array([[-1e-4], [1e-4]]))
    assert not norm.constant[0]


def test_hypercube_distance_is_max_over_normalised_dimensions():
    rng = np.random.default_rng(3)
    data = rng.normal(0, [1.0, 10.0, 0.1], size=(300, 3))
    norm = RunningNormalizer.fit(data)
    x, t = data[:20], data[20:40]
    expected = np.abs(norm.normalize(x) - norm.normalize(t)).max(axis=1)
    np.testing.assert_allclose(hypercube_distance(norm, x, t), expected, rtol=1e-12)
    # a single target row broadcasts against k rows
    np.testing.assert_allclose(
        hypercube_distance(norm, x, t[0]), hypercube_distance(norm, x, np.repeat(t[:1], 20, 0))
    )


def test_eps_boundary_is_strict():
    norm = unit_normalizer(2)
    target = np.array([[0.0, 0.0]])
    on_boundary = np.array([[0.1, -0.1]])
    just_inside = np.array([[np.nextafter(0.1, 0.0), 0.0]])
    assert hypercube_distance(norm, on_boundary, target)[0] == 0.1
    assert not within_hypercube(norm, on_boundary, target, 0.1)[0]
    assert within_hypercube(norm, just_inside, target, 0.1)[0]
    assert not matches_any(norm, on_boundary, target, 0.1)[0]
    assert matches_any(norm, just_inside, target, 0.1)[0]


def test_every_dimension_must_match():
    norm = unit_normalizer(4)
    target = np.zeros((1, 4))
    x = np.array([[0.0, 0.0, 0.0, 0.5]])  # three perfect dimensions do not make up for one
    assert not within_hypercube(norm, x, target, 0.1)[0]


def brute_force_matches(norm, x, targets, eps):
    return np.array([within_hypercube(norm, np.repeat(row[None], len(targets), 0), targets, eps)
                     .any() for row in x])


@pytest.mark.parametrize("block", [1, 7, 64, 1 << 20])
def test_matches_any_blockwise_equals_brute_force(monkeypatch, block):
    monkeypatch.setattr(normalization, "_BLOCK_ELEMENTS", block)
    rng = np.random.default_rng(4)
    data = rng.normal(size=(200, 3))
    data[:, 2] = 1.0
    norm = RunningNormalizer.fit(data)
    targets = data[:25]
    x = np.concatenate([targets[:10] + rng.normal(0, 0.02, (10, 3)) * [1, 1, 0], data[100:130]])
    got = matches_any(norm, x, targets, 0.1)
    np.testing.assert_array_equal(got, brute_force_matches(norm, x, targets, 0.1))
    assert got[:10].sum() >= 5  # most jittered copies of a target are found
    assert matches_any(norm, x[:0], targets, 0.1).shape == (0,)
    assert not matches_any(norm, x, targets[:0], 0.1).any()


def test_state_dict_round_trips_through_json_and_pickle():
    rng = np.random.default_rng(5)
    norm = RunningNormalizer.fit(rng.normal(size=(50, 3)))
    restored = RunningNormalizer()
    restored.load_state_dict(json.loads(json.dumps(norm.state_dict())))
    np.testing.assert_array_equal(restored.mean, norm.mean)
    np.testing.assert_array_equal(restored.var, norm.var)
    more = rng.normal(size=(20, 3))
    norm.update(more)
    restored.update(more)
    np.testing.assert_array_equal(restored.var, norm.var)
    clone = pickle.loads(pickle.dumps(norm))
    np.testing.assert_array_equal(clone.normalize(more), norm.normalize(more))


def test_clear_errors():
    norm = RunningNormalizer(3)
    with pytest.raises(RuntimeError, match="seen no data"):
        norm.normalize(np.zeros(3))
    with pytest.raises(ValueError, match="3 dimensions but"):
        RunningNormalizer(2).update(np.zeros((4, 3)))
    with pytest.raises(ValueError, match="row 1, dimension 0"):
        norm.update(np.array([[0.0, 0, 0], [np.nan, 0, 0]]))
    fitted = unit_normalizer(2)
    with pytest.raises(ValueError, match="matches_any"):
        hypercube_distance(fitted, np.zeros((3, 2)), np.zeros((2, 2)))
    with pytest.raises(ValueError, match="fitted on 2"):
        matches_any(fitted, np.zeros((3, 4)), np.zeros((2, 2)), 0.1)
    with pytest.raises(KeyError, match="m2"):
        norm.load_state_dict({"dim": 3, "count": 1, "mean": [0, 0, 0]})


def test_ignored_dimensions_leave_phi_and_the_end_region():
    # dims: 0 position (varies), 1 a flag that varies in the batch, 2 a flag constant in it
    batch = np.array([[0.0, 0.0, 0.0], [4.0, 1.0, 0.0], [2.0, 0.0, 0.0], [6.0, 1.0, 0.0]])
    norm = RunningNormalizer.fit(batch)
    masked = norm.ignoring(np.array([False, True, True]))
    assert not norm.ignored.any() and masked.ignored.tolist() == [False, True, True]
    np.testing.assert_array_equal(masked.mean, norm.mean)  # same statistics, a copy
    phi = masked.normalize(np.array([[3.0, 1.0, 1.0]]))
    assert phi[0, 0] == pytest.approx(norm.normalize(np.array([3.0, 0, 0]))[0])
    assert phi[0, 1] == 0.0 and phi[0, 2] == 0.0  # a policy fed phi cannot see them
    target = np.array([[3.0, 0.0, 0.0]])
    other_flags = np.array([[3.0, 1.0, 1.0]])  # a flag combination never in the batch
    assert not within_hypercube(norm, other_flags, target, 0.1)[0]  # the paper's test: no
    assert within_hypercube(masked, other_flags, target, 0.1)[0]
    assert matches_any(masked, other_flags, np.vstack([target, target + 5]), 0.1)[0]
    assert not within_hypercube(masked, np.array([[5.0, 0, 0]]), target, 0.1)[0]  # position counts
    assert masked.exact.tolist() == [False, False, False] and norm.exact.tolist() == [False, False, True]

    restored = RunningNormalizer()
    restored.load_state_dict(json.loads(json.dumps(masked.state_dict())))
    assert restored.ignored.tolist() == [False, True, True]
    old_format = {k: v for k, v in norm.state_dict().items() if k != "ignored"}
    restored.load_state_dict(old_format)
    assert not restored.ignored.any()
    with pytest.raises(ValueError, match="one entry per dimension"):
        norm.ignoring([True])
    with pytest.raises(ValueError, match="every dimension would be ignored"):
        norm.ignoring([True, True, True])


def test_goal_normalizer_ignores_context_the_sequence_never_changed():
    from types import SimpleNamespace

    from asa_plugin.contracts.records import Batch, HighLevelStep, Trajectory

    def step(a, b):
        return HighLevelStep(skill=0, start_obs=np.array(a, float), end_obs=np.array(b, float))

    # batch: dims 0 and 1 move in most steps, dims 2 and 3 are flags that flip once in 8 steps
    walk = [step([r, c, f, 0], [r + 1, c + (r % 2), f, 0]) for r, c, f in
            [(0, 0, 0), (1, 0, 0), (2, 1, 0), (3, 1, 0), (4, 2, 0), (5, 2, 0), (6, 3, 0)]]
    flip = step([7, 3, 0, 0], [7, 3, 1, 1])
    batch = Batch([Trajectory(walk + [flip])], n_skills=1)
    # the sequence moves dim 0 always; dim 1 (a position) and dims 2, 3 (flags) never
    starts = np.array([[0.0, 0, 0, 0], [2.0, 1, 1, 0], [4.0, 2, 0, 1]])
    ends = starts + np.array([3.0, 0, 0, 0])
    candidate = SimpleNamespace(start_observations=starts, end_observations=ends)
    assert not normalization.goal_normalizer(batch, candidate, "all").ignored.any()
    changed = normalization.goal_normalizer(batch, candidate, "changed")
    assert changed.ignored.tolist() == [False, False, True, True]  # dim 1 moves in 3/8 steps
    assert normalization.goal_normalizer(batch, candidate, "changed", 1.0).ignored.tolist() == [
        False, True, True, True
    ]
    nothing_moved = SimpleNamespace(start_observations=starts, end_observations=starts)
    assert not normalization.goal_normalizer(batch, nothing_moved, "changed", 1.0).ignored.any()
    with pytest.raises(ValueError, match="'all' or 'changed'"):
        normalization.goal_normalizer(batch, candidate, "some")


def test_normalizer_pickled_without_the_ignored_mask_still_loads():
    norm = unit_normalizer(3)
    del norm.__dict__["_ignored"]  # the instance layout of checkpoints written before ignoring()
    restored = pickle.loads(pickle.dumps(norm))
    assert not restored.ignored.any()
    np.testing.assert_allclose(restored.normalize(np.ones(3)), 0.0)
