"""HierarchicalVecEnv: lockstep sampling equals a per-env reference loop, resets, records."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from asa_plugin.contracts.records import Trajectory
from asa_plugin.sampling.vec_env import HierarchicalVecEnv
from asa_plugin.storage.plain_data import checkpointable

MOVES = np.array([[0, -1], [1, 0], [0, 1], [-1, 0]])  # N, E, S, W as (dx, dy)


class ToyBatch:
    """``num_envs`` copies of a 6x6 grid; reward 0.1*x per move, +1 and termination at (5, 5).

    Resets are deterministic per copy and episode (so a per-env loop can replay them) unless
    ``random_starts``, then they come from the seeded generator.
    """

    size = 6
    goal = (5, 5)

    def __init__(self, num_envs: int, index_offset: int = 0, random_starts: bool = False):
        self.num_envs = num_envs
        self.index_offset = index_offset
        self.random_starts = random_starts
        self.observation_space = spaces.Box(0, self.size - 1, shape=(2,), dtype=np.float32)
        self.action_space = spaces.Discrete(4)
        self.rng = np.random.default_rng(0)
        self.pos = np.zeros((num_envs, 2), dtype=np.int64)
        self.episodes = np.zeros(num_envs, dtype=np.int64)
        self.n_step_calls = 0
        self.reset_at(np.arange(num_envs))
        self.episodes[:] = 0

    def seed(self, seed):
        self.rng = np.random.default_rng(seed)

    def _start(self, i: int) -> tuple[int, int]:
        if self.random_starts:
            return tuple(self.rng.integers(0, self.size - 1, size=2))
        k = i + self.index_offset
        e = int(self.episodes[i])
        return ((k + 2 * e) % (self.size - 1), (3 * k + e) % (self.size - 1))

    def reset_at(self, indices):
        indices = np.asarray(indices, dtype=np.int64)
        for i in indices:
            self.pos[i] = self._start(int(i))
            self.episodes[i] += 1
        return self.pos[indices].astype(np.float32)

    def observations(self):
        return self.pos.astype(np.float32)

    def step(self, actions, mask=None):
        self.n_step_calls += 1
        mask = np.ones(self.num_envs, bool) if mask is None else np.asarray(mask, bool)
        new = np.clip(self.pos + MOVES[np.asarray(actions, dtype=np.int64)], 0, self.size - 1)
        self.pos = np.where(mask[:, None], new, self.pos)
        at_goal = (self.pos[:, 0] == self.goal[0]) & (self.pos[:, 1] == self.goal[1]) & mask
        rewards = np.where(mask, 0.1 * self.pos[:, 0] + at_goal, 0.0)
        return self.pos.astype(np.float32), rewards, at_goal

    def get_state(self, index):
        return (int(self.pos[index, 0]), int(self.pos[index, 1]), int(self.episodes[index]))

    def set_state(self, index, state):
        self.pos[index] = state[:2]
        self.episodes[index] = state[2]
        return self.pos[index].astype(np.float32)


@checkpointable  # the adapters' checkpoints save added skills without pickle
class Duration:
    """Stop after a fixed number of primitive actions."""

    def __init__(self, n):
        self.n = n

    def reset(self, num_slots, rng):
        pass

    def begin(self, slots, start_observations):
        pass

    def should_stop(self, observations, steps, slots):
        return steps >= self.n

    def __call__(self, observations, actions=None):
        return len(observations) - 1 >= self.n


class AtGoal(Duration):
    def __init__(self):
        super().__init__(0)

    def should_stop(self, observations, steps, slots):
        return (observations[:, 0] == ToyBatch.goal[0]) & (observations[:, 1] == ToyBatch.goal[1])


class Never(Duration):
    def should_stop(self, observations, steps, slots):
        return np.zeros(len(slots), dtype=bool)


@checkpointable
class Move:
    """Repeat one direction; counts its calls (one batched call per tick is the point)."""

    def __init__(self, direction, stop_function, name="move"):
        self.direction = direction
        self.stop_function = stop_function
        self.name = name
        self.act_calls = 0
        self.reset_sizes: list[int] = []

    def reset(self, num_slots, rng):
        self.reset_sizes.append(num_slots)
        self.stop_function.reset(num_slots, rng)

    def begin(self, slots, start_observations):
        self.stop_function.begin(slots, start_observations)

    def act(self, observations, steps, slots):
        self.act_calls += 1
        return np.full(len(slots), self.direction, dtype=np.int64)


class ToGoal(Move):
    """Greedy walk to the goal: east first, then south."""

    def __init__(self):
        super().__init__(1, AtGoal(), name="to_goal")

    def act(self, observations, steps, slots):
        self.act_calls += 1
        return np.where(observations[:, 0] < ToyBatch.goal[0], 1, 2).astype(np.int64)


class Zigzag(Move):
    """East on odd steps, west on even ones; never stops by itself (the cap stops it)."""

    def __init__(self):
        super().__init__(1, Never(0), name="zigzag")

    def act(self, observations, steps, slots):
        self.act_calls += 1
        return np.where(steps % 2 == 0, 1, 3).astype(np.int64)


def make_skills():
    return [
        Move(1, Duration(2), "east2"),
        Move(2, Duration(3), "south3"),
        Move(3, Duration(1), "west1"),
        Move(0, Duration(4), "north4"),
        ToGoal(),
        Zigzag(),
    ]


def reference_loop(n_envs, actions, horizon, skill_cap, gamma=0.99):
    """Per env, per primitive step, in plain Python: what the lockstep env must reproduce."""
    T = len(actions)
    rewards = np.zeros((T, n_envs))
    dones = np.zeros((T, n_envs), dtype=bool)
    low = np.zeros((T, n_envs), dtype=np.int64)
    trajectories, stats = [], []
    for i in range(n_envs):
        env = ToyBatch(1, index_offset=i)
        skills = make_skills()
        for s in skills:
            s.reset(1, np.random.default_rng(0))
        slot = np.array([0])
        obs = env.reset_at(np.array([0]))[0]  # the sampler resets every copy when built
        open_steps, ep_len, ep_ret, ep_disc = [], 0, 0.0, 0.0
        for t in range(T):
            skill = skills[actions[t][i]]
            start_obs, start_state = obs.copy(), env.get_state(0)
            skill.begin(slot, obs[None])
            steps, total, term = 0, 0.0, False
            while True:
                a = skill.act(obs[None], np.array([steps]), slot)
                o, r, te = env.step(a)
                obs, steps, total, term = o[0], steps + 1, total + float(r[0]), bool(te[0])
                if term or steps >= skill_cap:
                    break
                if skill.stop_function.should_stop(obs[None], np.array([steps]), slot)[0]:
                    break
            open_steps.append((actions[t][i], start_obs, obs.copy(), start_state, env.get_state(0)))
            ep_disc += gamma**ep_len * total
            ep_len += 1
            ep_ret += total
            rewards[t, i], low[t, i] = total, steps
            if term or ep_len >= horizon:
                dones[t, i] = True
                trajectories.append(open_steps)
                stats.append((ep_ret, ep_disc, ep_len))
                open_steps, ep_len, ep_ret, ep_disc = [], 0, 0.0, 0.0
                obs = env.reset_at(np.array([0]))[0]
        if open_steps:
            trajectories.append(open_steps)
    return rewards, dones, low, trajectories, stats


def signature(steps):
    return tuple(
        (int(k), tuple(np.asarray(so).tolist()), tuple(np.asarray(eo).tolist()), ss, es)
        for k, so, eo, ss, es in steps
    )


def traj_signature(traj: Trajectory):
    return signature(
        [(s.skill, s.start_obs, s.end_obs, s.start_state, s.end_state) for s in traj.steps]
    )


def test_lockstep_matches_per_env_reference_loop():
    n, T, horizon, cap = 7, 23, 6, 5
    rng = np.random.default_rng(3)
    actions = rng.integers(0, 6, size=(T, n))
    ref_rewards, ref_dones, ref_low, ref_traj, ref_stats = reference_loop(n, actions, horizon, cap)

    env = HierarchicalVecEnv(ToyBatch(n), make_skills(), horizon=horizon, skill_cap=cap, seed=0)
    for t in range(T):
        _, rewards, dones, infos = env.step(actions[t])
        np.testing.assert_allclose(rewards, ref_rewards[t], rtol=1e-6)
        np.testing.assert_array_equal(dones, ref_dones[t])
        np.testing.assert_array_equal([info["low_level_steps"] for info in infos], ref_low[t])

    got = sorted(traj_signature(tr) for tr in env.pop_trajectories())
    want = sorted(signature(tr) for tr in ref_traj)
    assert got == want
    got_stats = sorted(
        (s["length"], s["return"], s["discounted_return"]) for s in env.pop_episode_stats()
    )
    want_stats = sorted((n_, r, d) for r, d, n_ in ref_stats)
    assert len(got_stats) == len(want_stats)
    for g, w in zip(got_stats, want_stats):
        assert g == pytest.approx(w, rel=1e-6)
    assert env.pop_trajectories() == [] and env.pop_episode_stats() == []


def test_one_batched_act_and_one_env_step_per_tick():
    n = 5
    batch = ToyBatch(n)
    skills = make_skills()
    env = HierarchicalVecEnv(batch, skills, horizon=50, skill_cap=10, seed=0)
    env.reset()
    batch.n_step_calls = 0
    # every env runs east2 (2 ticks) except env 0 running north4 (4 ticks)
    _, _, _, infos = env.step(np.array([3, 0, 0, 0, 0]))
    assert batch.n_step_calls == 4
    assert skills[0].act_calls == 2  # one call for the 4 slots per tick, not one per slot
    assert skills[3].act_calls == 4
    assert [info["low_level_steps"] for info in infos] == [4, 2, 2, 2, 2]


def test_horizon_truncation_and_auto_reset():
    n = 3
    env = HierarchicalVecEnv(ToyBatch(n), make_skills(), horizon=2, skill_cap=5, seed=0)
    obs = env.reset()
    _, _, dones, infos = env.step(np.array([2, 2, 2]))  # west1
    assert not dones.any() and "terminal_observation" not in infos[0]
    before = env.current_observations.copy()
    obs, _, dones, infos = env.step(np.array([0, 0, 0]))  # east2
    assert dones.all()
    for i in range(n):
        assert infos[i]["TimeLimit.truncated"] is True
        expected_end = np.clip(before[i] + [2, 0], 0, 5)
        np.testing.assert_array_equal(infos[i]["terminal_observation"], expected_end)
    # the returned observations are those of the next reset (the sampler reset every copy
    # when built and in env.reset(); this is the third reset since the batch was created)
    fresh = ToyBatch(n)
    for _ in range(3):
        fresh_obs = fresh.reset_at(np.arange(n))
    np.testing.assert_array_equal(obs, fresh_obs)
    stats = env.pop_episode_stats()
    assert [s["length"] for s in stats] == [2, 2, 2]
    assert all(s["low_level_steps"] == 3 for s in stats)


def test_termination_is_not_truncation_and_skill_cap_stops():
    env = HierarchicalVecEnv(ToyBatch(2), make_skills(), horizon=50, skill_cap=30, seed=0)
    env.reset()
    _, rewards, dones, infos = env.step(np.array([4, 5]))  # to_goal, zigzag
    assert dones[0] and not dones[1]
    assert infos[0]["TimeLimit.truncated"] is False
    np.testing.assert_array_equal(infos[0]["terminal_observation"], [5, 5])
    assert rewards[0] >= 1.0
    assert infos[1]["low_level_steps"] == 30  # zigzag never stops by itself


def test_recorded_states_restore_exactly():
    n, cap = 4, 6
    env = HierarchicalVecEnv(ToyBatch(n), make_skills(), horizon=4, skill_cap=cap, seed=0)
    rng = np.random.default_rng(1)
    env.reset()
    for _ in range(9):
        env.step(rng.integers(0, 6, size=n))
    trajectories = env.pop_trajectories()
    assert sum(len(t) for t in trajectories) == 9 * n
    replay = ToyBatch(1)
    skills = make_skills()
    for traj in trajectories:
        obs = traj.observations
        for j, step in enumerate(traj.steps):
            assert step.start_state is not None and step.end_state is not None
            np.testing.assert_array_equal(replay.set_state(0, step.start_state), obs[j])
            np.testing.assert_array_equal(replay.set_state(0, step.end_state), step.end_obs)
            # re-executing the skill from the restored start state reproduces the step
            replay.set_state(0, step.start_state)
            skill, o, total = skills[step.skill], replay.observations(), 0.0
            for t in range(step.low_level_steps):
                o, r, _ = replay.step(skill.act(o, np.array([t]), np.array([0])))
                total += float(r[0])
            np.testing.assert_array_equal(o[0], step.end_obs)
            assert total == pytest.approx(step.reward)


def test_open_segments_continue_in_a_fresh_segment():
    n = 2
    env = HierarchicalVecEnv(ToyBatch(n), make_skills(), horizon=5, skill_cap=5, seed=0)
    env.reset()
    env.step(np.array([0, 1]))
    env.step(np.array([2, 3]))
    first = env.pop_trajectories()
    assert sorted(len(t) for t in first) == [2, 2]
    env.step(np.array([0, 0]))
    second = env.pop_trajectories()
    assert sorted(len(t) for t in second) == [1, 1]
    # the new segment starts where the old one ended
    ends = sorted(tuple(t.steps[-1].end_obs.tolist()) for t in first)
    starts = sorted(tuple(t.steps[0].start_obs.tolist()) for t in second)
    assert ends == starts


def test_add_skill_grows_action_space_and_is_usable():
    n = 3
    env = HierarchicalVecEnv(ToyBatch(n), make_skills(), horizon=10, skill_cap=5, seed=0)
    env.reset()
    assert env.action_space.n == 6
    new = Move(1, Duration(1), "east1")
    env.add_skill(new)
    assert env.action_space.n == 7 and env.n_skills == 7
    assert new.reset_sizes == [n]
    before = env.current_observations.copy()
    _, _, _, infos = env.step(np.array([6, 6, 6]))
    assert [info["low_level_steps"] for info in infos] == [1, 1, 1]
    np.testing.assert_array_equal(env.current_observations, np.clip(before + [1, 0], 0, 5))
    with pytest.raises(ValueError, match="skill indices"):
        env.step(np.array([7, 0, 0]))


def test_same_seed_same_samples_and_state_dict_round_trip():
    def run(env, actions):
        out = []
        for a in actions:
            obs, r, d, _ = env.step(a)
            out.append((obs.copy(), r.copy(), d.copy()))
        return out

    actions = np.random.default_rng(5).integers(0, 6, size=(12, 4))
    envs = [
        HierarchicalVecEnv(ToyBatch(4, random_starts=True), make_skills(), 3, 5, seed=11)
        for _ in range(2)
    ]
    for e in envs:
        e.reset()
    a, b = run(envs[0], actions), run(envs[1], actions)
    for x, y in zip(a, b):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)

    # state_dict -> fresh env -> identical continuation (including the batch RNG for resets)
    saved = envs[0].state_dict()
    cont_a = run(envs[0], actions)
    other = HierarchicalVecEnv(ToyBatch(4, random_starts=True), make_skills(), 3, 5, seed=99)
    other.load_state_dict(saved)
    cont_b = run(other, actions)
    for x, y in zip(cont_a, cont_b):
        for u, v in zip(x, y):
            np.testing.assert_array_equal(u, v)


def test_bad_arguments_raise_clear_errors():
    with pytest.raises(ValueError, match="skill_cap"):
        HierarchicalVecEnv(ToyBatch(2), make_skills(), horizon=5, skill_cap=None)
    with pytest.raises(ValueError, match="horizon"):
        HierarchicalVecEnv(ToyBatch(2), make_skills(), horizon=0, skill_cap=5)
    with pytest.raises(ValueError, match="one skill index per env"):
        HierarchicalVecEnv(ToyBatch(2), make_skills(), horizon=5, skill_cap=5).step(np.array([0]))


# -- Coin-gatherer -------------------------------------------------------------------------------


def test_coin_gatherer_lockstep_matches_single_env_loop():
    from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite

    suite = CoinGathererSuite()
    n, T, cap = 6, 8, suite.skill_cap
    env = HierarchicalVecEnv(suite.make_vector_env(n, 1), suite.skills(), 50, cap, seed=1)
    env.reset()
    starts = [env.batched_env.get_state(i) for i in range(n)]
    actions = np.random.default_rng(2).integers(0, env.n_skills, size=(T, n))
    results = [env.step(actions[t]) for t in range(T)]

    for i in range(n):  # the same skills, one env and one primitive step at a time
        single = suite.make_env()
        single.reset(seed=0)
        obs = single.set_state(starts[i])
        skills = suite.skills()
        for s in skills:
            s.reset(1, np.random.default_rng(0))
        slot = np.array([0])
        for t in range(T):
            skill = skills[actions[t, i]]
            skill.begin(slot, obs[None])
            steps, total = 0, 0.0
            while True:
                a = skill.act(obs[None], np.array([steps]), slot)
                obs, r, terminated, _, _ = single.step(int(a[0]))
                steps, total = steps + 1, total + r
                if terminated or steps >= cap:
                    break
                if skill.stop_function.should_stop(obs[None], np.array([steps]), slot)[0]:
                    break
            next_obs, rewards, dones, infos = results[t]
            assert infos[i]["low_level_steps"] == steps
            assert rewards[i] == pytest.approx(total)
            assert not dones[i]
            np.testing.assert_array_equal(next_obs[i], obs)


def test_decision_reward_is_charged_per_high_level_step_but_not_on_termination():
    plain = HierarchicalVecEnv(ToyBatch(2), make_skills(), horizon=50, skill_cap=30, seed=0)
    charged = HierarchicalVecEnv(
        ToyBatch(2), make_skills(), horizon=50, skill_cap=30, seed=0, decision_reward=-0.05
    )
    plain.reset(), charged.reset()
    _, r_plain, dones, _ = plain.step(np.array([4, 5]))  # copy 0 reaches the goal, 1 does not
    _, r_charged, _, _ = charged.step(np.array([4, 5]))
    assert dones[0] and not dones[1]
    assert r_charged[0] == pytest.approx(r_plain[0])  # terminating step: no penalty
    assert r_charged[1] == pytest.approx(r_plain[1] - 0.05)  # one decision: one penalty
    (stats,) = charged.pop_episode_stats()
    assert stats["return"] == pytest.approx(r_plain[0])
    (step,) = charged.pop_trajectories()[0].steps
    assert step.reward == pytest.approx(r_plain[0])
