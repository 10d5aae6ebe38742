"""Coin-gatherer skills: navigation tables, region/step/reference skills, the suite."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from conftest import assert_compiled_matches_ticked
from pydantic import ValidationError

from asa_plugin.contracts.protocols import EnvSuite, Skill
from asa_plugin.envs.coin_gatherer import N_COINS, CoinGathererEnv, CoinGathererVectorEnv, load_map
from asa_plugin.envs.coin_gatherer_suite import (
    IDEAL_TARGET,
    REGION_TARGETS,
    CoinGathererSuite,
    CoinGathererSuiteParams,
    distance_field,
    in_dropoff,
    navigation,
)

SKILL_CAP = 150


def _state(row, col, holding=0, picked=(0,) * N_COINS):
    picked = list(picked)
    return np.array([row, col, holding, *picked, sum(picked) - holding], dtype=np.int64)


def run_skill(skill, batch: CoinGathererVectorEnv, cap: int = SKILL_CAP, seed: int = 0):
    """Execute ``skill`` once in every copy, as the hierarchical sampler does.

    Returns (end observations, primitive steps per copy, summed rewards, stopped-by-skill flag).
    """
    n = batch.num_envs
    slots = np.arange(n)
    skill.reset(n, np.random.default_rng(seed))
    obs = batch.observations()
    skill.begin(slots, obs)
    running = np.ones(n, dtype=bool)
    steps = np.zeros(n, dtype=np.int64)
    rewards = np.zeros(n)
    fired = np.zeros(n, dtype=bool)
    actions = np.zeros(n, dtype=np.int64)
    while running.any():
        live = slots[running]
        actions[live] = skill.act(obs[live], steps[live], live)
        obs, r, term = batch.step(actions, running)
        rewards += r
        steps += running
        stop = term | (steps >= cap)
        ask = live[~stop[live]]
        if ask.size:
            f = skill.stop_function.should_stop(obs[ask], steps[ask], ask)
            fired[ask] |= f
            stop[ask] |= f
        running &= ~stop
    return obs, steps, rewards, fired


def _batch_at(positions) -> CoinGathererVectorEnv:
    batch = CoinGathererVectorEnv(len(positions), seed=0)
    for i, (row, col) in enumerate(positions):
        batch.set_state(i, _state(row, col))
    return batch


# -- navigation -------------------------------------------------------------------------------


def test_distance_field_is_a_shortest_path_metric():
    game_map = load_map()
    distance = distance_field(game_map, (6, 5))
    assert distance[game_map.cell(6, 5)] == 0
    assert distance[game_map.cell(6, 6)] == 1 and distance[game_map.cell(4, 5)] == 2
    assert distance[game_map.cell(0, 0)] == -1  # wall
    free = game_map.free_cells()
    assert (distance[free] >= 0).all()  # the map is connected
    # neighbours differ by at most one move
    nxt = distance[game_map.next_cell[free]]
    assert np.abs(nxt - distance[free][:, None]).max() == 1
    # going around the wall: (12, 8) is under the room, the door is at cols 5-6 of row 13
    assert distance[game_map.cell(14, 8)] == 8 + 3
    with pytest.raises(ValueError, match=r"\(0, 3\) is not a free tile"):
        distance_field(game_map, (0, 3))


def test_greedy_policy_descends_the_distance_field():
    game_map = load_map()
    for target in REGION_TARGETS + (IDEAL_TARGET,):
        distance, policy = navigation(target)
        free = game_map.free_cells()
        away = free[distance[free] > 0]
        after = game_map.next_cell[away, policy[away]]
        np.testing.assert_array_equal(distance[after], distance[away] - 1)


# -- suite ------------------------------------------------------------------------------------


def test_suite_contract():
    suite = CoinGathererSuite()
    assert isinstance(suite, EnvSuite)
    assert suite.env_id == "asa/CoinGatherer-v0" and suite.skill_cap == 150
    skills = suite.skills()
    assert len(skills) == 17 and all(isinstance(s, Skill) for s in skills)
    assert [s.name for s in skills][-4:] == ["step_N", "step_E", "step_S", "step_W"]
    assert [s.target for s in skills[:13]] == list(REGION_TARGETS)
    # the bottom-right room (rows 31-44, cols 42-67) has no region skill
    assert not any(31 <= r <= 44 and 42 <= c <= 67 for r, c in REGION_TARGETS)
    assert suite.skills()[0] is not skills[0]  # fresh instances (per-slot memory)
    assert set(suite.reference_skills()) == {"ideal", "bad"}
    assert isinstance(suite.make_env(), CoinGathererEnv)
    batch = suite.make_vector_env(5, seed=2)
    assert batch.num_envs == 5
    np.testing.assert_array_equal(batch.observations(), suite.make_vector_env(5, 2).observations())
    assert CoinGathererSuite(skill_cap=40).skill_cap == 40
    with pytest.raises(ValidationError):
        CoinGathererSuite(skill_cap=0)
    with pytest.raises(ValidationError):
        CoinGathererSuiteParams(skil_cap=10)
    obs = np.array([[42, 50, 0] + [0] * 6, [41, 50, 1] + [0] * 6], dtype=np.float32)
    assert suite.predicates["in_dropoff"](obs).tolist() == [True, False]
    assert suite.predicates["holding_coin"](obs).tolist() == [False, True]
    pickle.loads(pickle.dumps(skills))  # skills are checkpointed with the agent


# -- region skills ----------------------------------------------------------------------------


SHORTEST = CoinGathererSuite(skills="shortest_path")


def test_region_skills_reach_their_targets_from_every_start_tile():
    game_map = load_map()
    starts = [game_map.position(c) for c in game_map.start_cells]
    for skill in SHORTEST.skills()[:13]:
        batch = _batch_at(starts)
        obs, steps, _, fired = run_skill(skill, batch)
        assert (obs[:, :2] == skill.target).all(), skill.name
        assert fired.all() and (steps <= SKILL_CAP).all()
        distance, _ = navigation(skill.target)
        expected = distance[game_map.start_cells]
        expected[expected == 0] = 2  # started on the target: off and back
        np.testing.assert_array_equal(steps, expected)


def test_region_skills_reach_their_targets_from_random_free_tiles():
    game_map = load_map()
    rng = np.random.default_rng(0)
    free = game_map.free_cells()
    for skill in SHORTEST.skills()[:13]:
        distance, _ = navigation(skill.target)
        cells = rng.choice(free[distance[free] > 0], size=64, replace=False)
        batch = _batch_at([game_map.position(c) for c in cells])
        obs, steps, _, _ = run_skill(skill, batch)
        assert (obs[:, :2] == skill.target).all(), skill.name
        np.testing.assert_array_equal(steps, distance[cells])  # shortest paths


def test_region_skill_started_on_its_target_returns_to_it():
    skill = SHORTEST.skills()[0]  # (6, 5), an open tile inside a room
    obs, steps, _, fired = run_skill(skill, _batch_at([skill.target]))
    assert obs[0, :2].tolist() == list(skill.target) and steps[0] == 2 and fired[0]
    skill_corner = SHORTEST.skills()[5]  # (21, 5): not next to a wall either
    obs, steps, _, _ = run_skill(skill_corner, _batch_at([skill_corner.target]))
    assert obs[0, :2].tolist() == [21, 5]


def test_region_skill_single_trajectory_stop_form():
    skill = CoinGathererSuite().skills()[0]
    far = np.array([[10, 10, 0] + [0] * 6, [9, 10, 0] + [0] * 6], dtype=np.float32)
    there = np.array([[7, 5, 0] + [0] * 6, [6, 5, 1, 1] + [0] * 5], dtype=np.float32)
    assert not skill.stop_function(far) and skill.stop_function(there)


# -- step skills ------------------------------------------------------------------------------


def test_step_skills_move_seven_or_stop_when_blocked():
    skills = CoinGathererSuite().skills()[13:]
    moves = {"step_N": (-7, 0), "step_E": (0, 7), "step_S": (7, 0), "step_W": (0, -7)}
    for skill in skills:
        batch = _batch_at([(21, 33), (1, 1), (44, 66), (10, 12)])
        obs, steps, _, fired = run_skill(skill, batch)
        dr, dc = moves[skill.name]
        assert obs[0, :2].tolist() == [21 + dr, 33 + dc] and steps[0] == 7 and fired[0]
        assert fired.all() and (steps <= 7).all()
    # blocked at once: N from (1, 1) stays and stops after one step
    obs, steps, _, _ = run_skill(skills[0], _batch_at([(1, 1)]))
    assert obs[0, :2].tolist() == [1, 1] and steps[0] == 1
    # blocked after 2 moves: E from (10, 8) hits the wall at col 11 after (10, 10)
    obs, steps, _, _ = run_skill(skills[1], _batch_at([(10, 8)]))
    assert obs[0, :2].tolist() == [10, 10] and steps[0] == 3
    single = skills[1].stop_function
    path = np.array([[10, 8], [10, 9], [10, 10], [10, 10]], dtype=np.float32)
    assert not single(path[:3]) and single(path)


def test_step_length_one_makes_step_skills_the_atomic_actions():
    skills = CoinGathererSuite(step_length=1).skills()[13:]
    for skill, (dr, dc) in zip(skills, [(-1, 0), (0, 1), (1, 0), (0, -1)]):
        obs, steps, _, fired = run_skill(skill, _batch_at([(21, 33)]))
        assert obs[0, :2].tolist() == [21 + dr, 33 + dc] and steps[0] == 1 and fired[0]
    with pytest.raises(ValueError):
        CoinGathererSuite(step_length=0)


# -- reference skills -------------------------------------------------------------------------


@pytest.mark.parametrize("kind", ["original", "shortest_path"])
def test_ideal_skill_reaches_the_dropoff_from_the_right_middle_corridor(kind):
    ideal = CoinGathererSuite(skills=kind).reference_skills()["ideal"]
    positions = [(r, c) for r in (20, 25, 29) for c in (45, 55, 66)]
    batch = _batch_at(positions)
    for i in range(len(positions)):  # carrying a coin: arrival delivers it
        batch.set_state(i, _state(*positions[i], holding=1, picked=(1, 0, 0, 0, 0, 0)))
    obs, steps, rewards, fired = run_skill(ideal, batch)
    assert in_dropoff(obs).all() and fired.all() and (steps <= SKILL_CAP).all()
    assert (rewards == 1).all() and (obs[:, 2] == 0).all()
    assert (obs[:, 0] == 42).all()  # stops on entering the area, not deep inside it


def test_bad_skill_is_random_for_25_steps_and_seeded():
    bad = CoinGathererSuite().reference_skills()["bad"]
    ends = []
    for seed in (0, 0, 1):
        batch = _batch_at([(21, 33)] * 16)
        obs, steps, _, fired = run_skill(bad, batch, seed=seed)
        assert (steps == 25).all() and fired.all()
        ends.append(obs[:, :2])
    np.testing.assert_array_equal(ends[0], ends[1])
    assert not np.array_equal(ends[0], ends[2])
    assert len({tuple(p) for p in ends[0]}) > 4  # copies walk different random paths


# -- a whole episode --------------------------------------------------------------------------


def test_scripted_episode_delivers_all_six_coins():
    """Coins in order with the region skills, each followed by the ideal skill."""
    suite = SHORTEST
    skills = suite.skills()
    ideal = suite.reference_skills()["ideal"]
    batch = suite.make_vector_env(1, seed=7)
    # regions on the coins; (37, 18) before (37, 5), whose path passes over it
    coin_skills = [skills[i] for i in (0, 1, 2, 11, 10, 12)]
    total, terminated = 0.0, False
    for k, skill in enumerate(coin_skills):
        obs, _, r, _ = run_skill(skill, batch)
        total += r[0]
        assert r[0] == 0 and obs[0, 2] == 1 and obs[0, 3:].sum() == k + 1  # picked one more
        obs, _, r, _ = run_skill(ideal, batch)
        total += r[0]
        terminated = batch.get_state(0)[-1] == N_COINS
    assert total == 6 and terminated
    _, r, term = batch.step(np.array([0]))  # stays terminated, nothing more to earn
    assert term[0] and r[0] == 0


def test_skills_work_in_the_hierarchical_vec_env():
    from asa_plugin.sampling.vec_env import HierarchicalVecEnv

    suite = SHORTEST
    venv = HierarchicalVecEnv(suite.make_vector_env(4, seed=0), suite.skills(), horizon=5,
                              skill_cap=suite.skill_cap, seed=0)
    venv.reset()
    obs, _, _, infos = venv.step(np.array([0, 4, 13, 16]))
    assert obs[0, :2].tolist() == [6, 5] and obs[1, :2].tolist() == [6, 61]
    assert all(1 <= info["low_level_steps"] <= 150 for info in infos)


# -- the original experiment's crude walkers ----------------------------------------------------


def test_crude_walker_follows_the_primary_then_secondary_rule():
    from asa_plugin.envs.coin_gatherer_suite import crude_policy

    game_map = load_map()
    N, E, S, W = range(4)

    def action(target, row, col):
        return int(crude_policy(game_map, target)[game_map.cell(row, col)])

    assert action((6, 5), 21, 33) == W  # |d_col| = 28 > |d_row| = 15: columns first
    assert action((21, 33), 6, 18) == S  # |d_row| = 15 = |d_col|: rows win ties
    assert action((6, 5), 6, 5) == N  # on the target: north
    # primary north from (14, 3) runs into the wall row 13 (cols 1-4): secondary east instead
    assert game_map.chars[13, 3] == "#" and action((6, 10), 14, 3) == E
    # primary north into a wall with no secondary move (same column): north anyway, blocked
    assert action((6, 3), 14, 3) == N


def test_crude_walker_stops_at_the_target_or_when_blocked():
    skills = CoinGathererSuite().skills()
    region_1 = skills[0]  # target (6, 5), the top-left room (door at cols 5-6 of row 13)
    obs, steps, _, fired = run_skill(region_1, _batch_at([(20, 5)]))  # straight up the door
    assert obs[0, :2].tolist() == [6, 5] and steps[0] == 14 and fired[0]
    # from the next room west along row 5, then south-west round the wall at col 11: at
    # (6, 12) the only move left is west, into the wall, so the walker stops there
    obs, steps, _, fired = run_skill(region_1, _batch_at([(5, 20)]))
    assert obs[0, :2].tolist() == [6, 12] and steps[0] == 10 and fired[0]
    # started on its target: north, then back south onto it
    obs, steps, _, _ = run_skill(region_1, _batch_at([(6, 5)]))
    assert obs[0, :2].tolist() == [6, 5] and steps[0] == 2


@pytest.mark.slow  # an exact search, several seconds
def test_exact_search_original_skills_need_40_decisions_for_six_coins():
    """The original experiment's launcher: "ideal path is 40" next to the horizon 50."""
    from asa_plugin.envs.coin_gatherer_search import explore

    suite = CoinGathererSuite()
    graph = explore(suite.skills(), max_depth=40, skill_cap=suite.skill_cap)
    depth_of_delivery = np.broadcast_to(graph.depth[:, None] + 1, graph.terminated.shape)[graph.terminated]
    assert depth_of_delivery.min() == 40  # no sequence of 39 decisions delivers all 6


@pytest.mark.parametrize("kind", ["original", "shortest_path"])
def test_compiled_runs_give_the_tick_path_transitions_for_every_skill(kind):
    """Every bundled skill (region, step, ideal, bad) executed in one compiled call gives the
    same transitions, records and states as ticking it primitive step by primitive step."""
    suite = CoinGathererSuite(skills=kind)
    # the helper also asserts that every bundled skill ran compiled (no primitive step ticked)
    assert_compiled_matches_ticked(suite, lambda: suite.reference_skills().values(),
                                   lambda venv, rng: rng.integers(venv.n_skills, size=24), 20)
