"""The core sampler without waiting: decisions as soon as a skill stops, episode ends mid-skill,
records identical to the lockstep path, compiled runs identical to ticking."""

from __future__ import annotations

import numpy as np
import pytest
from test_hierarchical_vec_env import Duration, Move, ToyBatch, make_skills

from asa_plugin.sampling.sampler import HierarchySampler
from asa_plugin.sampling.skill_runner import SkillRunner


class PlannedDecisions:
    """``decide`` that answers copy ``i``'s ``t``-th decision with ``plan[t, i]`` and logs calls."""

    def __init__(self, plan):
        self.plan = np.asarray(plan)
        self.count = np.zeros(self.plan.shape[1], dtype=np.int64)
        self.calls: list[list[int]] = []

    def __call__(self, observations, copies):
        self.calls.append(copies.tolist())
        actions = self.plan[self.count[copies], copies]
        self.count[copies] += 1
        return actions, {"copy": copies.astype(np.float32)}


def test_a_copy_whose_skill_stopped_is_decided_again_while_another_still_runs():
    # copy 0 runs north4 (4 ticks) twice, copy 1 runs west1 (1 tick) repeatedly
    sampler = HierarchySampler(ToyBatch(2), make_skills(), horizon=50, skill_cap=10, seed=0)
    decide = PlannedDecisions(np.array([[3, 2]] * 8))
    rollout = sampler.collect(2, decide)
    # round 0 both decide; copy 1 decides again after its one-tick skill, copy 0 after four
    assert decide.calls[0] == [0, 1] and decide.calls[1] == [1]
    assert rollout.low_level_steps[:, 0].tolist() == [4, 4]
    assert rollout.low_level_steps[:, 1].tolist() == [1, 1]
    assert sum(len(c) for c in decide.calls) == 4
    assert rollout.rounds == 8  # the slowest copy's 2 x 4 ticks; copy 1 idled after 2
    np.testing.assert_array_equal(rollout.extras["copy"], [[0, 1], [0, 1]])


def test_collect_equals_lockstep_records_per_copy():
    """With per-copy planned decisions (and ToyBatch's per-copy deterministic resets), the
    no-wait sampler and the lockstep one produce the same steps, episodes and records."""
    n, T, horizon, cap = 5, 12, 4, 6
    plan = np.random.default_rng(7).integers(0, 6, size=(T, n))
    nowait = HierarchySampler(ToyBatch(n), make_skills(), horizon=horizon, skill_cap=cap, seed=0)
    rollout = nowait.collect(T, PlannedDecisions(plan))
    lock = HierarchySampler(ToyBatch(n), make_skills(), horizon=horizon, skill_cap=cap, seed=0)
    obs = lock.observations
    for t in range(T):
        np.testing.assert_array_equal(rollout.observations[t], obs)
        obs, rewards, dones, infos = lock.step(plan[t])
        np.testing.assert_allclose(rollout.rewards[t], rewards, rtol=1e-6)
        np.testing.assert_array_equal(rollout.dones[t], dones)
        np.testing.assert_array_equal(rollout.low_level_steps[t],
                                      [i["low_level_steps"] for i in infos])
        for i in np.flatnonzero(dones):
            np.testing.assert_array_equal(rollout.terminal_observations[t, i],
                                          infos[i]["terminal_observation"])
            assert rollout.truncated[t, i] == infos[i]["TimeLimit.truncated"]
    np.testing.assert_array_equal(rollout.last_observations, obs)

    def records(sampler):
        return sorted(
            tuple((s.skill, tuple(s.start_obs), tuple(s.end_obs), s.start_state, s.end_state,
                   s.low_level_steps, round(s.reward, 6)) for s in traj.steps)
            for traj in sampler.pop_trajectories()
        )

    def stats(sampler):
        return sorted((s["length"], round(s["return"], 6), round(s["discounted_return"], 6),
                       s["low_level_steps"]) for s in sampler.pop_episode_stats())

    assert records(nowait) == records(lock)
    assert stats(nowait) == stats(lock)


def test_truncation_and_termination_mid_skill_without_waiting():
    # copy 0: to_goal from (0, 0) ends the episode by termination in its first step
    # (10 ticks); copy 1: west1 with horizon 3 is truncated at its third step
    batch = ToyBatch(2)
    sampler = HierarchySampler(batch, make_skills(), horizon=3, skill_cap=30, seed=0)
    start = sampler.observations
    decide = PlannedDecisions(np.array([[4, 2]] * 4))
    rollout = sampler.collect(4, decide)
    assert rollout.terminated[0, 0] and not rollout.truncated[0, 0]
    np.testing.assert_array_equal(rollout.terminal_observations[0, 0], ToyBatch.goal)
    assert rollout.low_level_steps[0, 0] == (5 - start[0, 0]) + (5 - start[0, 1])
    assert rollout.rewards[0, 0] >= 1.0
    assert rollout.truncated[2, 1] and not rollout.terminated[2, 1]
    assert not rollout.dones[:2, 1].any()
    # episode starts: the first step, and the step after every episode end
    assert rollout.episode_starts[:, 1].tolist() == [True, False, False, True]
    assert rollout.terminated[:, 0].all() and rollout.episode_starts[:, 0].all()
    # copy 1 was decided 4 times in 4 rounds while copy 0 was still walking to the goal
    assert decide.calls[:4] == [[0, 1], [1], [1], [1]]
    stats = sampler.pop_episode_stats()
    assert {s["length"] for s in stats} >= {1, 3}


def test_next_observations_use_the_terminal_observation():
    sampler = HierarchySampler(ToyBatch(2), make_skills(), horizon=2, skill_cap=5, seed=0)
    rollout = sampler.collect(3, PlannedDecisions(np.zeros((3, 2), dtype=np.int64)))
    nxt = rollout.next_observations
    np.testing.assert_array_equal(nxt[1], rollout.terminal_observations[1])  # truncated at 2
    np.testing.assert_array_equal(nxt[0], rollout.observations[1])
    np.testing.assert_array_equal(nxt[2], rollout.last_observations)


class CompiledMove(Move):
    """Move that can also run to its end in one call (by looping env.step itself)."""

    def run(self, env, slots, max_steps):
        steps = np.zeros(len(slots), dtype=np.int64)
        rewards = np.zeros(len(slots))
        terminated = np.zeros(len(slots), dtype=bool)
        live = np.arange(len(slots))
        actions = np.zeros(env.num_envs, dtype=np.int64)
        while live.size:
            mask = np.zeros(env.num_envs, dtype=bool)
            mask[slots[live]] = True
            actions[slots[live]] = self.direction
            obs, r, term = env.step(actions, mask)
            steps[live] += 1
            rewards[live] += r[slots[live]]
            terminated[live] |= term[slots[live]]
            stop = term[slots[live]] | (steps[live] >= max_steps)
            rest = ~stop
            if rest.any():
                fired = self.stop_function.should_stop(obs[slots[live[rest]]], steps[live[rest]],
                                                 slots[live[rest]])
                stop[np.flatnonzero(rest)[fired]] = True
            live = live[~stop]
        return steps, rewards, terminated


def test_compiled_and_ticked_runs_give_the_same_samples():
    def make():
        skills = make_skills()
        skills[0] = CompiledMove(1, Duration(2), "east2")
        skills[3] = CompiledMove(0, Duration(4), "north4")
        return skills

    plan = np.random.default_rng(2).integers(0, 6, size=(10, 4))
    out = []
    for compiled in (True, False):
        sampler = HierarchySampler(ToyBatch(4), make(), horizon=3, skill_cap=5, seed=0,
                                   compiled=compiled)
        out.append([sampler.step(a) for a in plan])
    for (o1, r1, d1, i1), (o2, r2, d2, i2) in zip(*out):
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        assert [i["low_level_steps"] for i in i1] == [i["low_level_steps"] for i in i2]


def test_runner_checks_what_a_compiled_run_returns():
    class Broken(Move):
        def run(self, env, slots, max_steps):
            return np.zeros(len(slots), dtype=np.int64), np.zeros(len(slots)), np.zeros(1)

    runner = SkillRunner(ToyBatch(3), [Broken(1, Duration(1))], skill_cap=5, seed=0)
    with pytest.raises(ValueError, match="one entry per slot"):
        runner.begin(np.arange(3), np.zeros(3, dtype=np.int64))
    runner = SkillRunner(ToyBatch(2), make_skills(), skill_cap=5, seed=0)
    runner.begin(np.array([0]), np.array([3]))
    with pytest.raises(RuntimeError, match="still executing"):
        runner.begin(np.array([0]), np.array([1]))


def test_collect_rejects_bad_decisions():
    sampler = HierarchySampler(ToyBatch(2), make_skills(), horizon=3, skill_cap=5, seed=0)
    with pytest.raises(ValueError, match="skill indices"):
        sampler.collect(1, lambda obs, copies: (np.full(len(copies), 9), {}))
    with pytest.raises(ValueError, match="one skill index per env"):
        sampler.collect(1, lambda obs, copies: (np.zeros(1, dtype=np.int64), {}))


def test_added_skill_use_rows_count_uses_cap_hits_and_low_level_share():
    """benchmarks/new_skill_in_hierarchy.py: per added skill, its uses, median length, share at
    the cap and share of the batch's low-level steps."""
    import importlib.util
    from pathlib import Path

    from asa_plugin.contracts.records import HighLevelStep

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location(
        "new_skill_in_hierarchy", root / "benchmarks" / "new_skill_in_hierarchy.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    obs = np.zeros(2)
    lengths = {0: [5, 5], 1: [3], 2: [20, 20, 7]}  # skill 2 is the added one; cap 20
    steps = [HighLevelStep(skill=k, start_obs=obs, end_obs=obs, low_level_steps=n)
             for k, ns in lengths.items() for n in ns]
    (row,) = module.skill_use_rows(steps, first=2, n_skills=3, cap=20)
    assert row["uses"] == 3 and row["decisions"] == 6
    assert row["median_length"] == 20.0
    assert row["share_at_cap"] == pytest.approx(2 / 3)
    assert row["low_level_share"] == pytest.approx(47 / 60)
    (unused,) = module.skill_use_rows(steps[:3], first=2, n_skills=3, cap=20)
    assert unused["uses"] == 0 and np.isnan(unused["median_length"])
    assert unused["low_level_share"] == 0.0
