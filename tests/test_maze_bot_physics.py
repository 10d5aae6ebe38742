"""Maze-bot: whole commands in one call (``MazeBotVectorEnv.run_commands``, ``OpenLoopSkill.run``)
give exactly the transitions of stepping them one agent step at a time."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from asa_plugin.envs.maze_bot import (
    TILE,
    MazeBotEnv,
    MazeBotVectorEnv,
    _Copy,
    load_mazes,
    physics_model,
)
from asa_plugin.envs.maze_bot_suite import (
    MazeBotSuite,
    OpenLoopSkill,
    RandomCommandSkill,
    make_skill,
)

STATE_KEYS = ("qpos", "qvel", "act", "qacc_warmstart", "ctrl")


def assert_same_states(a: MazeBotVectorEnv, b: MazeBotVectorEnv) -> None:
    np.testing.assert_array_equal(a.observations(), b.observations())
    for i in range(a.num_envs):
        sa, sb = a.get_state(i), b.get_state(i)
        assert sa["maze"] == sb["maze"] and sa["time"] == sb["time"]
        assert sa["elapsed_steps"] == sb["elapsed_steps"]
        for key in STATE_KEYS:
            np.testing.assert_array_equal(sa[key], sb[key], err_msg=key)


def near_goal_state(batch: MazeBotVectorEnv, index: int) -> dict:
    """A state of maze 1 three quarters of a tile north of G, facing south (G in 2-3 steps)."""
    env = MazeBotEnv()
    env.reset(options={"maze": 1})
    state = env.get_state()
    gx, gy = env.maze.tile_center(*env.maze.goal)
    state["qpos"][0:2] = [gx, gy + 0.75 * TILE]
    state["qpos"][3:7] = [math.cos(-math.pi / 4), 0, 0, math.sin(-math.pi / 4)]
    batch.set_state(index, state)
    return state


def make_pair(n: int = 5, **kwargs) -> tuple[MazeBotVectorEnv, MazeBotVectorEnv]:
    a, b = MazeBotVectorEnv(n, seed=3, **kwargs), MazeBotVectorEnv(n, seed=3, **kwargs)
    # leave the start pose: a few random steps (same in both), so copies carry momentum
    rng = np.random.default_rng(0)
    for _ in range(3):
        actions = rng.uniform(-1, 1, (n, 2))
        if kwargs.get("discrete_actions"):
            actions = rng.integers(0, 3, (n, 2))
        a.step(actions)
        b.step(actions)
    return a, b


def stepped(batch: MazeBotVectorEnv, slots, actions, n_steps):
    """The reference: masked ``step`` calls, summing float32 rewards into float64 as the
    samplers do, and stopping a copy at termination."""
    slots = np.asarray(slots)
    n_steps = np.broadcast_to(np.asarray(n_steps), slots.shape)
    full = np.zeros((batch.num_envs, 2), dtype=np.asarray(actions).dtype)
    full[slots] = actions
    running = n_steps > 0
    steps = np.zeros(slots.size, dtype=np.int64)
    rewards = np.zeros(slots.size, dtype=np.float64)
    terminated = np.zeros(slots.size, dtype=bool)
    while running.any():
        mask = np.zeros(batch.num_envs, dtype=bool)
        mask[slots[running]] = True
        _, r, term = batch.step(full, mask)
        rewards[running] += r[slots[running]].astype(np.float64)
        steps[running] += 1
        terminated |= running & term[slots]
        running &= ~term[slots] & (steps < n_steps)
    return steps, rewards, terminated


def test_nstep_and_separate_substeps_are_bitwise_the_same():
    m = physics_model(0, 16)
    one, many = mujoco.MjData(m), mujoco.MjData(m)
    for d in (one, many):
        d.ctrl[:] = [8.8, -8.8]
    for _ in range(10):
        for _ in range(20):
            mujoco.mj_step(m, one)
        mujoco.mj_step(m, many, nstep=20)
    for name in ("qpos", "qvel", "qacc_warmstart", "time"):
        np.testing.assert_array_equal(getattr(one, name), getattr(many, name))


def test_midphase_off_leaves_the_physics_bitwise_the_same_also_at_walls():
    fast = physics_model(0, 16)
    assert fast.opt.disableflags & int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)
    plain = copy.copy(fast)
    plain.opt.disableflags &= ~int(mujoco.mjtDisableBit.mjDSBL_MIDPHASE)
    a, b = mujoco.MjData(fast), mujoco.MjData(plain)
    bumper = mujoco.mj_name2id(fast, mujoco.mjtObj.mjOBJ_GEOM, "bumper")
    touched = 0
    # maze 0: from S turn right to face the wall tile (5, 3), drive into it, then back off
    for command, steps in (((1, -1), 3), ((1, 1), 6), ((-1, 1), 2), ((-1, -1), 3)):
        for _ in range(steps):
            for d, m in ((a, fast), (b, plain)):
                d.ctrl[:] = np.array(command) * 8.8
                mujoco.mj_step(m, d, nstep=20)
            touched += any(bumper in (c.geom1, c.geom2) for c in a.contact[: a.ncon])
            for name in ("qpos", "qvel", "qacc_warmstart"):
                np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert touched >= 2


def test_sensing_does_not_change_the_future():
    rng = np.random.default_rng(4)
    sensed, blind = _Copy(16, 0.01), _Copy(16, 0.01)
    sensed.reset(5)
    blind.reset(5)
    for _ in range(12):
        ctrl = rng.choice([-8.8, 0.0, 8.8], size=2)
        sensed.step(ctrl, 20)  # reads the LIDAR after every agent step
        blind.advance(ctrl, 20)  # never does
    for name in ("qpos", "qvel", "qacc_warmstart", "time"):
        np.testing.assert_array_equal(getattr(sensed.data, name), getattr(blind.data, name))
    blind.sense()
    np.testing.assert_array_equal(sensed.observation(), blind.observation())


@pytest.mark.parametrize(
    "command", [(1.0, 1.0), (-1.0, 1.0), (1.0, -1.0), (-1.0, -1.0)],
    ids=["forward", "turn_left", "turn_right", "backward"],
)
def test_run_commands_equals_masked_steps(command):
    a, b = make_pair()
    slots = np.array([0, 2, 3])
    actions = np.tile(np.array(command, dtype=np.float32), (3, 1))
    near_goal_state(a, 2)
    near_goal_state(b, 2)
    got = a.run_commands(slots, actions, 5)
    want = stepped(b, slots, actions, 5)
    for g, w in zip(got, want):
        assert g.dtype == w.dtype
        np.testing.assert_array_equal(g, w)
    assert_same_states(a, b)
    if command == (1.0, 1.0):  # the copy next to the goal stopped there, mid-command
        assert got[2][1] and 1 < got[0][1] < 5
        assert got[1][1] == 1.0 + (got[0][1] - 1) * float(np.float32(-0.05))


def test_run_commands_mixed_actions_lengths_and_discrete_actions():
    a, b = make_pair(6, discrete_actions=True, step_penalty=-0.05)
    slots = np.array([5, 1, 4, 0])
    actions = np.array([[2, 2], [0, 2], [1, 1], [2, 0]])
    n_steps = np.array([3, 1, 0, 7])
    near_goal_state(a, 1)
    near_goal_state(b, 1)
    got = a.run_commands(slots, actions, n_steps)
    want = stepped(b, slots, actions, n_steps)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    assert got[0].tolist() == [3, 1, 0, 7]  # the copy with 0 steps is left alone
    assert_same_states(a, b)
    # a later command continues identically too
    got = a.run_commands(np.array([4]), np.array([[2, 2]]), 4)
    want = stepped(b, np.array([4]), np.array([[2, 2]]), 4)
    for g, w in zip(got, want):
        np.testing.assert_array_equal(g, w)
    assert_same_states(a, b)


def test_run_commands_threads_bitwise_and_rollout_close():
    ref, _ = make_pair()
    slots = np.array([1, 2, 4])
    actions = np.array([[1.0, 1.0], [-1.0, 1.0], [1.0, 1.0]], dtype=np.float32)
    near_goal_state(ref, 4)
    starts = [ref.get_state(i) for i in range(5)]
    want = ref.run_commands(slots, actions, np.array([5, 3, 5]))
    for strategy, exact in (("threads", True), ("rollout", False)):
        other = MazeBotVectorEnv(5, seed=3, strategy=strategy, num_threads=2)
        for i, state in enumerate(starts):
            other.set_state(i, state)
        got = other.run_commands(slots, actions, np.array([5, 3, 5]))
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1])
        np.testing.assert_array_equal(got[2], want[2])
        if exact:
            assert_same_states(other, ref)
        else:
            np.testing.assert_allclose(other.observations(), ref.observations(), atol=1e-4)
        other.close()


def test_run_commands_rejects_bad_arguments():
    batch = MazeBotVectorEnv(3, seed=0)
    with pytest.raises(ValueError, match="distinct"):
        batch.run_commands(np.array([1, 1]), np.zeros((2, 2)), 2)
    with pytest.raises(ValueError, match="one row per slot"):
        batch.run_commands(np.array([0, 1]), np.zeros((3, 2)), 2)
    with pytest.raises(ValueError, match="n_steps"):
        batch.run_commands(np.array([0]), np.zeros((1, 2)), -1)
    steps, rewards, terminated = batch.run_commands(np.zeros(0, dtype=int), np.zeros((0, 2)), 3)
    assert steps.shape == rewards.shape == terminated.shape == (0,)


def tick_path(env, skill, slots: np.ndarray, cap: int):
    """What a sampler does without ``run``: act, one masked step, stop tests, per tick."""
    n = env.num_envs
    low = np.zeros((n, 2), dtype=env.action_space.dtype)
    obs = env.observations()
    steps = np.zeros(slots.size, dtype=np.int64)
    rewards = np.zeros(slots.size, dtype=np.float64)
    terminated = np.zeros(slots.size, dtype=bool)
    running = np.ones(slots.size, dtype=bool)
    while running.any():
        live = slots[running]
        low[live] = skill.act(obs[live], steps[running], live)
        mask = np.zeros(n, dtype=bool)
        mask[live] = True
        obs, r, term = env.step(low, mask)
        rewards[running] += r[live].astype(np.float64)
        steps[running] += 1
        term = running & term[slots]
        terminated |= term
        running &= ~term & (steps < cap)
        idx = np.flatnonzero(running)
        if idx.size:
            fired = skill.stop_function.should_stop(obs[slots[idx]], steps[idx], slots[idx])
            running[idx[np.asarray(fired, dtype=bool)]] = False
    return steps, rewards, terminated


@pytest.mark.parametrize("discrete", [False, True])
def test_open_loop_skill_run_equals_the_tick_path(discrete):
    suite = MazeBotSuite(
        discrete_actions=discrete, skills=["forward", "backward", "turn_left", "turn_right"]
    )
    skills = [*suite.skills(), suite.reference_skills()["stall"]]
    a, b = make_pair(5, discrete_actions=discrete)
    near_goal_state(a, 3)
    near_goal_state(b, 3)
    slots = np.array([0, 3, 4])
    for cap in (20, 2):
        for skill in skills:
            for batch in (a, b):
                skill.reset(batch.num_envs, np.random.default_rng(0))
                skill.begin(slots, batch.observations()[slots])
            got = skill.run(a, slots, cap)
            want = tick_path(b, skill, slots, cap)
            assert got is not None
            for g, w in zip(got, want):
                assert g.dtype == w.dtype
                np.testing.assert_array_equal(g, w)
            assert got[0].max() <= min(skill.duration, cap)
            assert_same_states(a, b)


def test_run_returns_none_where_it_cannot_run():
    forward = make_skill("forward")
    assert forward.run(MazeBotEnv(), np.array([0]), 5) is None  # not a MazeBotVectorEnv

    class OtherBatch:
        num_envs = 2

    assert forward.run(OtherBatch(), np.array([0]), 5) is None
    bad = RandomCommandSkill()
    assert bad.run(MazeBotVectorEnv(2, seed=0), np.array([0]), 5) is None
    # a skill whose stop function was replaced is ticked, not run
    custom = OpenLoopSkill("custom", (1.0, 1.0), 5)
    custom.stop_function = type("Never", (), {"should_stop": lambda self, o, s, sl: s < 0})()
    assert custom.run(MazeBotVectorEnv(2, seed=0), np.array([0]), 5) is None


def test_goal_test_matches_the_tile_of_the_true_pose():
    rng = np.random.default_rng(1)
    copy = _Copy(16, 0.01)
    for maze in range(len(load_mazes())):
        copy.reset(maze)
        for _ in range(30):
            copy.data.qpos[0:2] = rng.uniform(0, 12 * TILE, 2)
            assert copy.at_goal() == (copy.tile() == load_mazes()[maze].goal)
        gx, gy = load_mazes()[maze].tile_center(*load_mazes()[maze].goal)
        copy.data.qpos[0:2] = [gx, gy]
        assert copy.at_goal()
