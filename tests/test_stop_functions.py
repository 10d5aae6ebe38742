"""Tests of the stop functions."""

import pickle

import numpy as np
import pytest
from conftest import unit_normalizer
from pydantic import ValidationError

from asa_plugin.contracts.protocols import StopFunction
from asa_plugin.training.normalization import RunningNormalizer
from asa_plugin.training.rewards import HypercubeReward
from asa_plugin.training.stop_functions import (
    STOP_FUNCTION_FACTORIES,
    AllOf,
    AnyOf,
    EndRegion,
    FixedDuration,
    Predicate,
    RandomDuration,
    RandomDurationParams,
    StopFunctionContext,
    make_all_of,
    make_any_of,
    make_end_region,
    make_predicate,
)


def right_half(observations):
    return np.asarray(observations)[:, 0] > 0.0


def ask(stop, observations, steps):
    obs = np.asarray(observations, dtype=np.float64)
    return stop.should_stop(obs, np.asarray(steps), np.arange(len(obs)))


def test_fixed_duration():
    stop = FixedDuration(3)
    stop.reset(4, np.random.default_rng(0))
    assert ask(stop, np.zeros((4, 2)), [1, 2, 3, 4]).tolist() == [False, False, True, True]
    with pytest.raises(ValueError, match="n must be >= 1"):
        FixedDuration(0)


def test_end_region_any_end_state_or_timeout():
    norm = unit_normalizer(2)
    ends = np.array([[0.0, 0.0], [1.0, 1.0], [1.0, 1.0]])
    stop = EndRegion(ends, norm, eps=0.1, t_max=5)
    assert stop.end_observations.shape == (2, 2)  # duplicates dropped
    stop.reset(4, np.random.default_rng(0))
    obs = [[0.05, -0.05], [1.0, 1.09], [0.5, 0.5], [0.5, 0.5]]
    assert ask(stop, obs, [1, 1, 4, 5]).tolist() == [True, True, False, True]
    # exactly on the boundary of the hypercube does not count (strict <)
    assert not ask(stop, [[0.1, 0.0]], [1])[0]


def test_end_region_agrees_with_the_training_reward():
    """The stop function fires exactly where the skill was rewarded (paper, Sec. 4.3)."""
    rng = np.random.default_rng(1)
    data = rng.normal(size=(400, 3)) * [1.0, 5.0, 0.2]
    norm = RunningNormalizer.fit(data)
    end = data[:1]
    obs = end + rng.normal(0, 0.08, size=(500, 3)) * norm.std
    stop = EndRegion(end, norm, eps=0.1, t_max=10**6)
    stop.reset(len(obs), rng)
    _, success = HypercubeReward(eps=0.1)(obs, obs, np.repeat(end, len(obs), 0), norm)
    fired = ask(stop, obs, np.ones(len(obs), dtype=int))
    np.testing.assert_array_equal(fired, success)
    assert 0 < fired.sum() < len(obs)


def test_random_duration_is_seeded_uniform_and_per_slot():
    stop = RandomDuration(2, 4)
    stop.reset(3000, np.random.default_rng(7))
    stop.begin(np.arange(3000), np.zeros((3000, 1)))
    durations = stop.durations.copy()
    assert set(np.unique(durations)) == {2, 3, 4}
    assert np.all(np.abs(np.bincount(durations)[2:] / 3000 - 1 / 3) < 0.05)
    again = RandomDuration(2, 4)
    again.reset(3000, np.random.default_rng(7))
    again.begin(np.arange(3000), np.zeros((3000, 1)))
    np.testing.assert_array_equal(again.durations, durations)
    # stopping follows each slot's own duration
    fired = stop.should_stop(np.zeros((3000, 1)), np.full(3000, 3), np.arange(3000))
    np.testing.assert_array_equal(fired, durations <= 3)
    # begin redraws only the given slots
    stop.begin(np.array([0, 1]), np.zeros((2, 1)))
    np.testing.assert_array_equal(stop.durations[2:], durations[2:])
    with pytest.raises(IndexError, match="reset"):
        stop.begin(np.array([3000]), np.zeros((1, 1)))


def test_predicate_any_of_all_of():
    pred = Predicate(right_half)
    fixed = FixedDuration(2)
    obs = np.array([[1.0], [1.0], [-1.0], [-1.0]])
    steps = [1, 2, 1, 2]
    for stop in (pred, AnyOf([pred, fixed]), AllOf([pred, fixed])):
        stop.reset(4, np.random.default_rng(0))
    assert ask(pred, obs, steps).tolist() == [True, True, False, False]
    assert ask(AnyOf([pred, fixed]), obs, steps).tolist() == [True, True, False, True]
    assert ask(AllOf([pred, fixed]), obs, steps).tolist() == [False, True, False, False]
    with pytest.raises(ValueError, match="at least one"):
        AnyOf([])
    with pytest.raises(TypeError, match=r"items\[1\]"):
        AllOf([fixed, 3])


def test_composites_forward_reset_and_begin():
    inner = RandomDuration(1, 100)
    stop = AnyOf([inner, FixedDuration(1000)])
    stop.reset(5, np.random.default_rng(3))
    stop.begin(np.arange(5), np.zeros((5, 1)))
    assert inner.num_slots == 5 and inner.durations.min() >= 1
    np.testing.assert_array_equal(
        ask(stop, np.zeros((5, 1)), inner.durations), np.ones(5, dtype=bool)
    )


def test_single_trajectory_form():
    stop = FixedDuration(3)
    path = np.arange(10.0).reshape(5, 2)
    assert [stop(path[: c + 1]) for c in range(5)] == [False, False, False, True, True]
    rand = RandomDuration(1, 6)
    rand.reset(1, np.random.default_rng(11))
    first_stop = next(c for c in range(1, 8) if rand(np.zeros((c + 1, 1))))
    assert first_stop == rand.durations[0]
    # a shorter trajectory is a new execution: a fresh duration is drawn
    seen = set()
    for _ in range(30):
        rand(np.zeros((1, 1)))
        seen.add(int(rand.durations[0]))
    assert len(seen) > 1
    assert isinstance(stop, StopFunction) and isinstance(AnyOf([stop]), StopFunction)


def test_factories_use_the_context():
    norm = unit_normalizer(2)
    context = StopFunctionContext(
        end_observations=np.array([[0.0, 0.0]]), normalizer=norm,
        predicates={"right_half": right_half},
    )
    region = make_end_region(context, eps=0.2, t_max=7)
    assert region.eps == 0.2 and region.t_max == 7
    assert make_predicate(context, "right_half").fn is right_half
    with pytest.raises(KeyError, match="right_half"):
        make_predicate(context, "left_half")
    nested = make_any_of(context, [
        {"kind": "end_region", "eps": 0.1},
        {"kind": "all_of", "items": [{"kind": "predicate", "name": "right_half"},
                                     {"kind": "fixed_duration", "n": 3}]},
    ])
    nested.reset(3, np.random.default_rng(0))
    obs = [[0.0, 0.0], [1.0, 1.0], [1.0, 1.0]]
    assert ask(nested, obs, [1, 2, 3]).tolist() == [True, False, True]
    built = make_all_of(context, [FixedDuration(2), region])
    assert isinstance(built.items[1], EndRegion)
    with pytest.raises(ValueError, match="unknown stop-function kind 'sometimes'"):
        make_any_of(context, [{"kind": "sometimes"}])
    with pytest.raises(ValueError, match="StopFunctionContext"):
        make_end_region(None)
    assert set(STOP_FUNCTION_FACTORIES) == {
        "fixed_duration", "end_region", "random_duration", "predicate", "any_of", "all_of"
    }


def test_params_models():
    assert RandomDurationParams().model_dump() == {"min": 5, "max": 15}
    with pytest.raises(ValidationError, match="max"):
        RandomDurationParams(min=6, max=5)
    with pytest.raises(ValidationError):
        RandomDurationParams(kind="random_duration")


def test_everything_pickles_with_its_memory():
    norm = unit_normalizer(2)
    stop = AnyOf([
        EndRegion(np.zeros((3, 2)), norm, eps=0.1, t_max=9),
        RandomDuration(2, 8),
        Predicate(right_half),
    ])
    stop.reset(4, np.random.default_rng(5))
    stop.begin(np.arange(4), np.zeros((4, 2)))
    clone = pickle.loads(pickle.dumps(stop))
    obs = np.array([[0.5, 0.5]] * 4) * [-1, 1]
    for steps in range(1, 9):
        np.testing.assert_array_equal(ask(clone, obs, [steps] * 4), ask(stop, obs, [steps] * 4))
    # the pickled generator continues the same stream
    clone.begin(np.arange(4), np.zeros((4, 2)))
    stop.begin(np.arange(4), np.zeros((4, 2)))
    np.testing.assert_array_equal(clone.items[1].durations, stop.items[1].durations)


def test_end_region_t_max_can_name_the_skill_cap():
    from asa_plugin.training.stop_functions import (
        EndRegionParams,
        StopFunctionContext,
        make_end_region,
    )

    ends = np.zeros((2, 3))
    normalizer = RunningNormalizer.fit(np.random.default_rng(0).normal(size=(20, 3)))
    context = StopFunctionContext(end_observations=ends, normalizer=normalizer, skill_cap=20)
    assert make_end_region(context, t_max="skill_cap").t_max == 20
    assert make_end_region(context, t_max=7).t_max == 7
    with pytest.raises(ValueError, match="skill cap is unknown"):
        make_end_region(StopFunctionContext(ends, normalizer), t_max="skill_cap")
    with pytest.raises(ValueError):
        EndRegionParams(t_max=0)
    with pytest.raises(ValueError):
        EndRegionParams(t_max="cap")
