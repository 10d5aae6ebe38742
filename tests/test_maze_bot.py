"""Maze-bot env, batch and skills: physics calibration checked against the true pose."""

from __future__ import annotations

import itertools
import math
import subprocess
import sys

import numpy as np
import pytest

pytest.importorskip("mujoco")

from gymnasium.utils.env_checker import check_env

from asa_plugin.contracts.protocols import EnvSuite, Skill, StatefulEnv, VectorEnv
from asa_plugin.envs.maze_bot import (
    GOAL_REWARD,
    STEP_PENALTY,
    TILE,
    MazeBotEnv,
    MazeBotVectorEnv,
    load_mazes,
    parse_mazes,
    plot_trajectory,
)
from asa_plugin.envs.maze_bot_suite import MazeBotSuite, MazeBotSuiteParams


def wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def run_skill(env: MazeBotEnv, skill) -> tuple[np.ndarray, list[float]]:
    """Execute one skill until its stop function fires; return the observations."""
    skill.reset(1, np.random.default_rng(0))
    obs = env._sim.observation()[None]
    skill.begin(np.array([0]), obs)
    step = 0
    trail = [obs[0]]
    while True:
        action = skill.act(obs, np.array([step]), np.array([0]))[0]
        o, *_ = env.step(action)
        obs = o[None]
        trail.append(o)
        step += 1
        if skill.stop_function.should_stop(obs, np.array([step]), np.array([0]))[0]:
            return np.array(trail), step


def test_mazes_parse_with_start_goal_and_clear_errors():
    mazes = load_mazes()
    assert len(mazes) == 6
    assert [(m.rows, m.cols) for m in mazes] == [(8, 8)] * 5 + [(10, 12)]
    assert mazes[0].start == (5, 2) and mazes[0].goal == (4, 3)
    assert mazes[0].is_wall(-1, 0) and mazes[0].is_wall(5, 3) and not mazes[0].is_wall(0, 0)
    x, y = mazes[5].tile_center(3, 1)
    assert mazes[5].tile_of(x, y) == (3, 1)
    with pytest.raises(ValueError, match="exactly one 'G'"):
        parse_mazes("# maze 0\n..S\n...\n", source="t.txt")
    with pytest.raises(ValueError, match="t.txt:1"):
        parse_mazes("..S\n", source="t.txt")


def test_check_env_and_protocols():
    env = MazeBotEnv()
    check_env(env, skip_render_check=True)
    assert isinstance(env, StatefulEnv)
    obs, info = env.reset(seed=3)
    assert obs.shape == (16,) and obs.dtype == np.float32
    assert np.all((obs >= 0) & (obs <= 1))
    assert {"position", "yaw", "maze"} <= set(info)
    discrete = MazeBotEnv(discrete_actions=True, lidar_rays=8)
    check_env(discrete, skip_render_check=True)
    assert discrete.action_space.nvec.tolist() == [3, 3]
    suite = MazeBotSuite()
    assert isinstance(suite, EnvSuite)
    assert isinstance(suite.make_vector_env(2, seed=0), VectorEnv)
    assert all(isinstance(s, Skill) for s in suite.skills())
    with pytest.raises(Exception, match="extra"):
        MazeBotSuiteParams(lidar=3)


def test_reset_chooses_mazes_uniformly_and_seeded():
    env = MazeBotEnv()
    picks = [env.reset(seed=s)[1]["maze"] for s in range(60)]
    assert set(picks) == set(range(6))
    again = [env.reset(seed=s)[1]["maze"] for s in range(60)]
    assert picks == again
    # robot starts on S facing north
    env.reset(options={"maze": 2})
    x, y, yaw = env.pose()
    assert env.maze.tile_of(x, y) == env.maze.start
    assert yaw == pytest.approx(math.pi / 2, abs=1e-6)


def test_state_restore_is_exact_also_across_mazes():
    env = MazeBotEnv()
    rng = np.random.default_rng(0)
    env.reset(options={"maze": 1})
    for _ in range(7):
        env.step(rng.uniform(-1, 1, 2))
    state = env.get_state()
    actions = rng.uniform(-1, 1, (6, 2))
    future = [env.step(a)[0] for a in actions]
    env.reset(options={"maze": 4})  # another maze (another model) in between
    for _ in range(3):
        env.step(rng.uniform(-1, 1, 2))
    restored = env.set_state(state)
    assert env._sim.maze == 1
    replay = [env.step(a)[0] for a in actions]
    np.testing.assert_array_equal(np.array(future), np.array(replay))
    # the observation returned by set_state equals the one the env had in that state
    env.set_state(state)
    env2 = MazeBotEnv()
    env2.reset(options={"maze": 5})
    np.testing.assert_array_equal(env2.set_state(state), restored)
    with pytest.raises(ValueError, match="missing"):
        env.set_state({"maze": 0})


def test_lidar_changes_when_robot_turns_and_sees_walls():
    env = MazeBotEnv()
    obs0, _ = env.reset(options={"maze": 0})
    # maze 0: S at (5, 2), wall tiles at (5, 3), (5, 4): the east ray (index 12 of 16, i.e.
    # -90 degrees from north) hits a wall half a tile away, the ray north sees far
    assert obs0[12] < 0.2
    assert obs0[0] > obs0[12]
    for _ in range(3):
        obs, *_ = env.step([-1.0, 1.0])
    assert np.abs(obs - obs0).max() > 0.1


def test_skills_do_what_they_say_by_true_pose():
    suite = MazeBotSuite(skills=["forward", "backward", "turn_left"])
    forward, backward, turn_left = suite.skills()
    ideal = suite.reference_skills()["ideal"]
    env = MazeBotEnv()
    # maze 0: S (5, 2) facing north, free tiles up to row 0
    env.reset(options={"maze": 0})
    x0, y0, yaw0 = env.pose()
    _, steps = run_skill(env, forward)
    assert steps == 5
    x1, y1, yaw1 = env.pose()
    assert (y1 - y0) / TILE == pytest.approx(1.0, abs=0.1)
    assert abs(x1 - x0) < 0.05 * TILE and abs(wrap(yaw1 - yaw0)) < math.radians(3)
    assert env.maze.tile_of(x1, y1) == (4, 2)
    run_skill(env, backward)  # first brakes the forward momentum, so a little shorter
    _, y2, _ = env.pose()
    assert (y1 - y2) / TILE == pytest.approx(1.0, abs=0.15)
    env.reset(options={"maze": 0})
    run_skill(env, backward)  # from rest, south into the free tile (6, 2)
    assert (y0 - env.pose()[1]) / TILE == pytest.approx(1.0, abs=0.1)
    # turns on the spot, from rest and right after another turn (momentum carried over)
    for skill, sign in ((turn_left, 1), (ideal, -1)):
        env.reset(options={"maze": 0})
        yaws = [env.pose()[2]]
        for _ in range(2):
            _, steps = run_skill(env, skill)
            assert steps == 3
            yaws.append(env.pose()[2])
        x, y, _ = env.pose()
        for before, after in itertools.pairwise(yaws):
            assert math.degrees(wrap(after - before)) == pytest.approx(sign * 90, abs=10)
        assert math.hypot(x - x0, y - y0) < 0.1 * TILE


def test_bad_skill_is_random_but_seeded():
    bad = MazeBotSuite().reference_skills()["bad"]
    bad.reset(4, np.random.default_rng(1))
    a = bad.act(np.zeros((4, 16)), np.zeros(4), np.arange(4))
    bad.reset(4, np.random.default_rng(1))
    b = bad.act(np.zeros((4, 16)), np.zeros(4), np.arange(4))
    np.testing.assert_array_equal(a, b)
    assert a.shape == (4, 2) and np.all(np.abs(a) <= 1) and np.unique(a).size > 4
    assert bad.stop_function.n == 5
    disc = MazeBotSuite(discrete_actions=True)
    assert disc.skills()[1].act(None, np.zeros(1), np.array([0])).tolist() == [[0, 2]]


def test_goal_reward_and_termination_from_placed_state():
    env = MazeBotEnv()
    env.reset(options={"maze": 1})
    maze = env.maze  # S (5, 2), G (5, 5); place the robot on (4, 5) facing south
    state = env.get_state()
    gx, gy = maze.tile_center(*maze.goal)
    state["qpos"][0:2] = [gx, gy + TILE * 0.75]
    state["qpos"][3:7] = [math.cos(-math.pi / 4), 0, 0, math.sin(-math.pi / 4)]
    env.set_state(state)
    rewards, terminated = [], False
    for _ in range(8):
        _, r, terminated, _, info = env.step([1.0, 1.0])
        rewards.append(r)
        if terminated:
            break
    assert terminated and info["tile"] == maze.goal
    assert rewards[-1] == GOAL_REWARD and all(r == STEP_PENALTY for r in rewards[:-1])
    assert len(rewards) >= 2


@pytest.mark.parametrize("strategy", ["loop", "threads", "rollout"])
def test_batch_equals_single_env_step_for_step(strategy):
    n = 3
    batch = MazeBotVectorEnv(n, seed=5, strategy=strategy, num_threads=2)
    envs = []
    for i in range(n):
        env = MazeBotEnv()
        env.reset()
        np.testing.assert_array_equal(env.set_state(batch.get_state(i)), batch.observations()[i])
        envs.append(env)
    rng = np.random.default_rng(2)
    for t in range(6):
        actions = rng.uniform(-1, 1, (n, 2))
        mask = np.array([True, t % 2 == 0, True])
        obs, rewards, terminated = batch.step(actions, mask)
        for i, env in enumerate(envs):
            if mask[i]:
                o, r, te, _, _ = env.step(actions[i])
                tol = 0 if strategy != "rollout" else 1e-4
                np.testing.assert_allclose(obs[i], o, atol=tol)
                assert rewards[i] == pytest.approx(r) and terminated[i] == te
            else:
                assert rewards[i] == 0 and not terminated[i]
    batch.close()


def test_batch_reset_at_seeded_and_set_state():
    a, b = MazeBotVectorEnv(6, seed=9), MazeBotVectorEnv(6, seed=9)
    np.testing.assert_array_equal(a.maze_indices(), b.maze_indices())
    np.testing.assert_array_equal(a.reset_at(np.array([1, 4])), b.reset_at(np.array([1, 4])))
    state = a.get_state(2)
    np.testing.assert_array_equal(b.set_state(0, state), a.observations()[2])
    assert b.maze_indices()[0] == a.maze_indices()[2]


def test_plot_trajectory_writes_png(tmp_path):
    env = MazeBotEnv()
    _, info = env.reset(options={"maze": 5})
    positions = [info["position"]]
    for _ in range(10):
        positions.append(env.step([1.0, 0.6])[4]["position"])
    out = plot_trajectory(positions, 5, tmp_path / "traj.png")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


RENDER_SCRIPT = """
import os
os.environ.setdefault("MUJOCO_GL", "egl")
import numpy as np
from asa_plugin.envs.maze_bot import MazeBotEnv
env = MazeBotEnv(render_mode="rgb_array")
env.reset(seed=0)
frame = env.render()
assert frame.shape == (480, 480, 3) and frame.dtype == np.uint8 and frame.std() > 1
print("RENDER_OK")
"""


@pytest.mark.slow  # MuJoCo rendering in a subprocess
def test_render_rgb_array_or_skip_without_gl():
    done = subprocess.run(
        [sys.executable, "-c", RENDER_SCRIPT], capture_output=True, text=True, timeout=120, check=False
    )
    if "RENDER_OK" not in done.stdout:
        if "Traceback" in done.stderr and "AssertionError" in done.stderr:
            pytest.fail(done.stderr[-2000:])
        pytest.skip(f"no working OpenGL for offscreen rendering: {done.stderr[-300:]}")


def execute(suite: MazeBotSuite, skill, num_envs: int = 2):
    """Run ``skill`` once in every copy of a fresh batch; return (steps, rewards, terminated)."""
    batch = suite.make_vector_env(num_envs, seed=0)
    slots = np.arange(num_envs)
    skill.reset(num_envs, np.random.default_rng(0))
    skill.begin(slots, batch.observations())
    return skill.run(batch, slots, suite.skill_cap)


def test_default_skill_set_is_forward_and_turn_left_and_configurable():
    suite = MazeBotSuite()
    assert [s.name for s in suite.skills()] == ["forward", "turn_left"]
    assert [s.duration for s in suite.skills()] == [5, 3]
    four = MazeBotSuite(skills=["turn_left", "backward", "forward", "turn_right"])
    assert [s.name for s in four.skills()] == ["turn_left", "backward", "forward", "turn_right"]
    assert [s.stop_function.n for s in four.skills()] == [3, 5, 5, 3]
    with pytest.raises(Exception, match="forward.*backward.*turn_left.*turn_right"):
        MazeBotSuiteParams(skills=["forward", "sideways"])
    with pytest.raises(Exception, match="distinct.*forward"):
        MazeBotSuiteParams(skills=["forward", "forward"])
    with pytest.raises(Exception, match="at least 1"):
        MazeBotSuiteParams(skills=[])


def test_reference_skills_ideal_bad_and_stall():
    refs = MazeBotSuite().reference_skills()
    assert set(refs) == {"ideal", "bad", "stall"}
    assert refs["ideal"].name == "turn_right" and refs["ideal"].duration == 3
    assert refs["bad"].duration == 5
    stall = refs["stall"]
    assert stall.duration == 1 and stall.stop_function.n == 1
    assert stall.act(None, np.zeros(2), np.arange(2)).tolist() == [[0, 0], [0, 0]]
    disc = MazeBotSuite(discrete_actions=True).reference_skills()["stall"]
    assert disc.act(None, np.zeros(1), np.array([0])).tolist() == [[1, 1]]
    # one low-level step standing still: the robot stays where it is
    batch = MazeBotSuite().make_vector_env(1, seed=0)
    before = batch.poses()[0]
    steps, _, _ = execute(MazeBotSuite(), stall, 1)
    assert steps.tolist() == [1]
    steps, _, _ = stall.run(batch, np.array([0]), 20)
    assert steps.tolist() == [1]
    assert np.abs(batch.poses()[0][:2] - before[:2]).max() < 0.01 * TILE


def test_time_penalty_per_decision_or_per_low_level_step():
    penalty = float(np.float32(STEP_PENALTY))  # the env reports float32 rewards
    suite = MazeBotSuite()
    assert suite.params.penalty_per == "decision" and suite.decision_reward == STEP_PENALTY
    forward, turn_left = suite.skills()
    steps, rewards, _ = execute(suite, forward)
    # per decision: the env pays 0 per step; the hierarchy adds one -0.05 per decision
    assert steps.tolist() == [5, 5] and rewards.tolist() == [0.0, 0.0]
    assert rewards[0] + suite.decision_reward == pytest.approx(-0.05)

    for name in ("low_level_step", "agent_step"):  # agent_step: the old name, an alias
        per_step = MazeBotSuite(penalty_per=name)
        assert per_step.params.penalty_per == "low_level_step"
        assert per_step.decision_reward == 0.0
        forward, turn_left = per_step.skills()
        _, rewards, _ = execute(per_step, forward)
        np.testing.assert_array_equal(rewards, [sum([penalty] * 5)] * 2)  # summed step by step
        assert rewards[0] == pytest.approx(5 * -0.05)
        _, rewards, _ = execute(per_step, turn_left)
        assert rewards[0] == pytest.approx(3 * -0.05)
    with pytest.raises(Exception, match="low_level_step"):
        MazeBotSuiteParams(penalty_per="step")
