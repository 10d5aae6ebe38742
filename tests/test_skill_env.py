"""Tests of the skill-learning MDP (asa_plugin/training/skill_env.py) on a tiny stateful grid walker.

The grid walker moves on a ``size x size`` grid with actions right/left/up/down. With
probability ``slip`` the move is replaced by a pseudo-random one drawn from a counter-based
hash of a per-episode ``key`` and the step counter ``t``, so the full state ``(x, y, t, key)``
(``t`` and ``key`` are hidden from the observation) determines the future exactly. An optional
pit cell terminates the episode. ``GridWalkerBatch`` runs ``num_envs`` copies in numpy.
"""

from __future__ import annotations

import warnings
from typing import ClassVar

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.vec_env import DummyVecEnv

from asa_plugin.training.normalization import RunningNormalizer
from asa_plugin.training.rewards import HypercubeReward
from asa_plugin.training.skill_env import (
    OBS_CLIP,
    SkillLearningEnv,
    SkillLearningVecEnv,
    normalize_observations,
)

MOVES = np.array([[1, 0], [-1, 0], [0, 1], [0, -1]], dtype=np.int64)


def _uniform(key: np.ndarray, t: np.ndarray, salt: int) -> np.ndarray:
    """Deterministic pseudo-random numbers in [0, 1) from (key, t) (vectorised hash)."""
    h = (key.astype(np.uint64) * np.uint64(0x9E3779B97F4A7C15)
         + t.astype(np.uint64) * np.uint64(0xBF58476D1CE4E5B9) + np.uint64(salt))
    h ^= h >> np.uint64(31)
    h *= np.uint64(0x94D049BB133111EB)
    h ^= h >> np.uint64(29)
    return (h >> np.uint64(11)).astype(np.float64) / float(1 << 53)


def _move(pos, t, key, actions, size, slip):
    actions = np.asarray(actions, dtype=np.int64).reshape(-1)
    if slip > 0:
        slipped = _uniform(key, t, 1) < slip
        random_action = np.minimum((_uniform(key, t, 2) * 4).astype(np.int64), 3)
        actions = np.where(slipped, random_action, actions)
    return np.clip(pos + MOVES[actions], 0, size - 1)


class GridWalkerEnv(gym.Env):
    """Single grid walker; a :class:`StatefulEnv` (state = int64 ``[x, y, t, key]``)."""

    metadata: ClassVar[dict] = {"render_modes": []}

    def __init__(self, size: int = 5, slip: float = 0.0, pit: tuple[int, int] | None = None):
        self.size, self.slip, self.pit = size, slip, pit
        self.observation_space = gym.spaces.Box(0.0, size - 1.0, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(4)
        self._state = np.zeros(4, dtype=np.int64)

    def _obs(self) -> np.ndarray:
        return self._state[:2].astype(np.float32)

    def get_state(self) -> np.ndarray:
        return self._state.copy()

    def set_state(self, state) -> np.ndarray:
        self._state = np.asarray(state, dtype=np.int64).copy()
        return self._obs()

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        start = self.np_random.integers(self.size, size=2)
        self._state = np.array([*start, 0, self.np_random.integers(2**31)], dtype=np.int64)
        return self._obs(), {}

    def step(self, action):
        s = self._state
        pos = _move(s[None, :2], s[2:3], s[3:4], [action], self.size, self.slip)[0]
        self._state = np.array([pos[0], pos[1], s[2] + 1, s[3]], dtype=np.int64)
        in_pit = self.pit is not None and tuple(pos) == tuple(self.pit)
        return self._obs(), -1.0 if in_pit else 0.0, bool(in_pit), False, {}


class GridWalkerBatch:
    """``num_envs`` grid walkers stepped in one numpy call (a :class:`VectorEnv`)."""

    def __init__(self, num_envs: int, seed: int | None = None, size: int = 5,
                 slip: float = 0.0, pit: tuple[int, int] | None = None):
        self.num_envs, self.size, self.slip, self.pit = num_envs, size, slip, pit
        self.observation_space = gym.spaces.Box(0.0, size - 1.0, shape=(2,), dtype=np.float32)
        self.action_space = gym.spaces.Discrete(4)
        self.states = np.zeros((num_envs, 4), dtype=np.int64)
        self.set_state_calls = 0
        self.seed(seed)

    def seed(self, seed):
        self.rng = np.random.default_rng(seed)

    def reset_at(self, indices):
        indices = np.asarray(indices, dtype=np.int64)
        self.states[indices, :2] = self.rng.integers(self.size, size=(len(indices), 2))
        self.states[indices, 2] = 0
        self.states[indices, 3] = self.rng.integers(2**31, size=len(indices))
        return self.states[indices, :2].astype(np.float32)

    def observations(self):
        return self.states[:, :2].astype(np.float32)

    def step(self, actions, mask=None):
        mask = np.ones(self.num_envs, dtype=bool) if mask is None else np.asarray(mask, bool)
        s = self.states
        pos = _move(s[:, :2], s[:, 2], s[:, 3], actions, self.size, self.slip)
        s[mask, :2] = pos[mask]
        s[mask, 2] += 1
        terminated = np.zeros(self.num_envs, dtype=bool)
        if self.pit is not None:
            terminated = mask & np.all(s[:, :2] == np.asarray(self.pit), axis=1)
        rewards = np.where(terminated, -1.0, 0.0).astype(np.float32)
        return self.observations(), rewards, terminated

    def get_state(self, index):
        return self.states[index].copy()

    def set_state(self, index, state):
        self.set_state_calls += 1
        self.states[index] = np.asarray(state, dtype=np.int64)
        return self.states[index, :2].astype(np.float32)


def grid_normalizer(size: int = 5) -> RunningNormalizer:
    """phi fitted on every cell of the grid once."""
    cells = np.array([[x, y] for x in range(size) for y in range(size)], dtype=np.float64)
    return RunningNormalizer.fit(cells)


def right_twice_task(size: int = 5):
    """Start states (0, y, 0, key) with targets (2, y): 'walk two cells to the right'."""
    starts = [np.array([0, y, 0, 1000 + y], dtype=np.int64) for y in range(size)]
    ends = np.array([[2.0, y] for y in range(size)])
    return starts, ends


RIGHT, LEFT, UP, DOWN = 0, 1, 2, 3


# -- SkillLearningEnv ---------------------------------------------------------------------------


def make_single(horizon=6, slip=0.0, pit=None, normalize=True):
    starts, ends = right_twice_task()
    env = GridWalkerEnv(slip=slip, pit=pit)
    return SkillLearningEnv(env, starts, ends, HypercubeReward(0.1), grid_normalizer(), horizon,
                            normalize_observations=normalize)


def test_skill_learning_env_passes_gymnasium_env_checker():
    env = make_single(slip=0.3)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # "different from the unwrapped version" is expected
        check_env(env, skip_render_check=True)


def test_non_stateful_env_is_rejected_with_clear_message():
    class Plain(gym.Env):
        observation_space = gym.spaces.Box(0, 1, shape=(2,))
        action_space = gym.spaces.Discrete(2)

    starts, ends = right_twice_task()
    with pytest.raises(TypeError, match=r"You must use an env implementing get_state\(\)"):
        SkillLearningEnv(Plain(), starts, ends, HypercubeReward(), grid_normalizer(), 5)


def test_stateful_env_behind_a_wrapper_is_found():
    starts, ends = right_twice_task()
    inner = gym.wrappers.RecordEpisodeStatistics(GridWalkerEnv())
    env = SkillLearningEnv(inner, starts, ends, HypercubeReward(), grid_normalizer(), 5)
    _, info = env.reset(seed=1)
    assert np.array_equal(env.unwrapped.get_state(), starts[info["start_index"]])


def test_unpaired_or_stateless_candidates_are_rejected():
    starts, ends = right_twice_task()
    with pytest.raises(ValueError, match="paired"):
        SkillLearningEnv(GridWalkerEnv(), starts[:-1], ends, HypercubeReward(),
                         grid_normalizer(), 5)
    with pytest.raises(ValueError, match="start_state"):
        SkillLearningEnv(GridWalkerEnv(), [None] * len(ends), ends, HypercubeReward(),
                         grid_normalizer(), 5)


def test_reset_restores_start_state_exactly_and_replays_the_same_future():
    # record a slippery trajectory, then train from its intermediate states
    env = GridWalkerEnv(slip=0.5)
    env.reset(seed=3)
    actions = [RIGHT, UP, RIGHT, DOWN, RIGHT, UP, LEFT, RIGHT]
    states, observations = [env.get_state()], [env._obs()]
    for a in actions:
        obs, *_ = env.step(a)
        states.append(env.get_state())
        observations.append(obs)
    normalizer = RunningNormalizer.fit(np.array(observations))
    wrapper = SkillLearningEnv(GridWalkerEnv(slip=0.5), states[:4], np.array(observations[2:6]),
                               HypercubeReward(0.1), normalizer, horizon=50,
                               normalize_observations=False)
    seen = set()
    for seed in range(12):
        obs, info = wrapper.reset(seed=seed)
        i = info["start_index"]
        seen.add(i)
        assert np.array_equal(wrapper.unwrapped.get_state(), states[i])  # hidden t, key too
        assert np.array_equal(obs, observations[i])
        for j, a in enumerate(actions[i:i + 3]):
            obs, *_ = wrapper.step(a)
            assert np.array_equal(obs, observations[i + j + 1])
    assert len(seen) > 1  # the start state is drawn, not fixed


def test_reward_termination_on_success():
    env = make_single(horizon=6)
    obs, info = env.reset(seed=0)
    y = info["start_index"]
    normalizer = grid_normalizer()
    assert np.allclose(obs, normalize_observations(normalizer, np.array([0.0, y])))
    obs, r, term, trunc, info = env.step(RIGHT)
    assert (r, term, trunc, info["is_success"]) == (0.0, False, False, False)
    obs, r, term, trunc, info = env.step(RIGHT)
    assert (r, term, trunc, info["is_success"]) == (1.0, True, False, True)
    assert np.allclose(obs, normalize_observations(normalizer, np.array([2.0, y])))


def test_truncation_at_horizon_without_success():
    env = make_single(horizon=3)
    env.reset(seed=0)
    for t in range(1, 4):
        _, r, term, trunc, info = env.step(LEFT)
        assert r == 0.0 and not term and not info["is_success"]
        assert trunc == (t == 3)


def test_env_termination_ends_the_skill_episode_without_success():
    env = make_single(horizon=6, pit=None)
    _, info = env.reset(seed=0)
    y = info["start_index"]
    env = make_single(horizon=6, pit=(1, y))
    env.reset(seed=0)
    _, r, term, trunc, info = env.step(RIGHT)
    assert (r, term, trunc, info["is_success"]) == (0.0, True, False, False)


def test_observation_space_and_clipping():
    env = make_single()
    assert env.observation_space == gym.spaces.Box(-OBS_CLIP, OBS_CLIP, (2,), np.float32)
    narrow = RunningNormalizer.fit(np.array([[0.0, 0.0], [0.01, 0.01]]))
    starts, ends = right_twice_task()
    env = SkillLearningEnv(GridWalkerEnv(), starts, ends, HypercubeReward(), narrow, 5)
    obs, _ = env.reset(seed=0)
    obs, *_ = env.step(RIGHT)  # x = 1 is 199 std away from the mean: clipped
    assert obs.dtype == np.float32 and obs[0] == OBS_CLIP
    raw = make_single(normalize=False)
    assert raw.observation_space == GridWalkerEnv().observation_space


# -- SkillLearningVecEnv ------------------------------------------------------------------------


def make_vec(num_envs=6, horizon=4, seed=0, pit=None, starts=None, ends=None, slip=0.0):
    if starts is None:
        starts, ends = right_twice_task()
    batch = GridWalkerBatch(num_envs, seed=seed, slip=slip, pit=pit)
    return SkillLearningVecEnv(batch, starts, ends, HypercubeReward(0.1), grid_normalizer(),
                               horizon, seed=seed)


def test_vec_reset_restores_start_states_exactly():
    venv = make_vec(num_envs=16, slip=0.3)
    obs = venv.reset()
    starts, _ = right_twice_task()
    indices = [info["start_index"] for info in venv.reset_infos]
    assert len(set(indices)) > 1
    for i, j in enumerate(indices):
        assert np.array_equal(venv.batched_env.get_state(i), starts[j])
        expected = normalize_observations(venv.normalizer, starts[j][:2].astype(float))
        assert np.array_equal(obs[i], expected)


def test_vec_step_rewards_success_truncation_and_auto_reset():
    venv = make_vec(num_envs=4, horizon=3)
    obs0 = venv.reset()
    normalizer = venv.normalizer
    rows = [int(info["start_index"]) for info in venv.reset_infos]
    # copies 0, 1 walk right (succeed at t=2); copies 2, 3 walk left (truncated at t=3)
    actions = np.array([RIGHT, RIGHT, LEFT, LEFT])
    obs1, r1, d1, infos1 = venv.step(actions)
    assert not d1.any() and not r1.any()
    assert all(info["is_success"] is False for info in infos1)
    assert np.array_equal(obs1[2:], obs0[2:])  # walking into the wall
    obs2, r2, d2, infos2 = venv.step(actions)
    assert r2.tolist() == [1.0, 1.0, 0.0, 0.0] and r2.dtype == np.float32
    assert d2.tolist() == [True, True, False, False]
    for i in (0, 1):
        info = infos2[i]
        assert info["is_success"] and info["TimeLimit.truncated"] is False
        target = normalize_observations(normalizer, np.array([2.0, rows[i]]))
        assert np.array_equal(info["terminal_observation"], target)
        assert info["episode"]["l"] == 2 and info["episode"]["r"] == 1.0
        # auto-reset: the returned observation is a fresh start state (x = 0)
        new_state = venv.batched_env.get_state(i)
        assert new_state[0] == 0 and new_state[2] == 0
        assert np.array_equal(obs2[i], normalize_observations(normalizer, new_state[:2]))
    assert "terminal_observation" not in infos2[2]
    _, r3, d3, infos3 = venv.step(np.array([LEFT, LEFT, LEFT, LEFT]))
    assert d3.tolist() == [False, False, True, True] and not r3.any()
    assert all(infos3[i]["TimeLimit.truncated"] is True for i in (2, 3))
    assert all(infos3[i]["is_success"] is False for i in (2, 3))
    stats = venv.pop_episode_stats()
    assert [(e["success"], e["length"]) for e in stats] == [(1.0, 2), (1.0, 2), (0.0, 3),
                                                            (0.0, 3)]
    assert venv.pop_episode_stats() == []
    summary = SkillLearningVecEnv.summarize(stats)
    assert summary == {"success_rate": 0.5, "mean_episode_length": 2.5, "episodes": 4.0}


def test_vec_env_termination_is_not_a_truncation():
    starts = [np.array([0, 0, 0, 7], dtype=np.int64)]
    ends = np.array([[2.0, 0.0]])
    venv = make_vec(num_envs=2, horizon=5, pit=(1, 0), starts=starts, ends=ends)
    venv.reset()
    _, r, d, infos = venv.step(np.array([RIGHT, UP]))
    assert d.tolist() == [True, False] and r.tolist() == [0.0, 0.0]
    assert infos[0]["TimeLimit.truncated"] is False and infos[0]["is_success"] is False
    assert venv.pop_episode_stats()[0]["success"] == 0.0


def test_vec_env_matches_single_env_mdp():
    starts = [np.array([1, 1, 0, 99], dtype=np.int64)]
    ends = np.array([[3.0, 2.0]])
    venv = make_vec(num_envs=1, horizon=5, starts=starts, ends=ends, slip=0.4)
    single = SkillLearningEnv(GridWalkerEnv(slip=0.4), starts, ends, HypercubeReward(0.1),
                              grid_normalizer(), 5)
    rng = np.random.default_rng(5)
    v_obs = venv.reset()
    s_obs, _ = single.reset(seed=0)
    for _ in range(40):
        a = int(rng.integers(4))
        v_obs, v_r, v_d, v_info = venv.step(np.array([a]))
        s_obs, s_r, term, trunc, s_info = single.step(a)
        if term or trunc:
            assert v_d[0] and np.array_equal(v_info[0]["terminal_observation"], s_obs)
            assert v_info[0]["TimeLimit.truncated"] == trunc
            s_obs, _ = single.reset()
        assert np.array_equal(v_obs[0], s_obs) and v_r[0] == s_r and bool(v_d[0]) == (term or
                                                                                    trunc)
        assert v_info[0]["is_success"] == s_info["is_success"]


def test_vec_env_is_seeded():
    def rollout(seed):
        venv = make_vec(num_envs=8, horizon=3, seed=seed, slip=0.3)
        out = [venv.reset()]
        rng = np.random.default_rng(0)
        for _ in range(10):
            out.append(venv.step(rng.integers(4, size=8))[0])
        return np.array(out)

    assert np.array_equal(rollout(1), rollout(1))
    assert not np.array_equal(rollout(1), rollout(2))
    venv = make_vec(num_envs=8, seed=None)
    venv.seed(4)  # what SB3's set_random_seed does
    first = venv.reset()
    venv.seed(4)
    assert np.array_equal(venv.reset(), first)


def test_vec_env_plumbing():
    venv = make_vec(num_envs=3)
    venv.reset()
    assert venv.render_mode is None
    assert venv.get_attr("size") == [5, 5, 5]
    assert venv.get_attr("size", indices=1) == [5]
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        venv.get_attr("nope")
    assert not venv.has_attr("nope")
    states = venv.env_method("get_state", indices=[0, 2])
    assert np.array_equal(states[1], venv.batched_env.get_state(2))
    assert venv.env_is_wrapped(gym.Wrapper) == [False, False, False]
    venv.set_attr("slip", 0.25)
    assert venv.batched_env.slip == 0.25
    with pytest.raises(ValueError, match="all indices"):
        venv.set_attr("slip", 0.5, indices=[0])
    assert venv.observation_space.contains(venv.reset()[0])


def test_dummy_vec_env_over_single_envs_runs_the_same_mdp():
    """The reference implementation (used in the benchmark) is a valid SB3 VecEnv too."""
    dummy = DummyVecEnv([lambda: make_single(horizon=3) for _ in range(2)])
    dummy.seed(0)
    dummy.reset()
    _, r, d, infos = dummy.step(np.array([RIGHT, LEFT]))
    _, r, d, infos = dummy.step(np.array([RIGHT, LEFT]))
    assert r.tolist() == [1.0, 0.0] and d.tolist() == [True, False]
    assert infos[0]["is_success"] and "terminal_observation" in infos[0]
