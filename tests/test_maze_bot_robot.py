"""Maze-bot's two robots (``robot: wheels | planar``): short trajectories against the original
Maze-bot's kinematics, walls, state save/restore, seeding and the shared LIDAR."""

from __future__ import annotations

import math

import numpy as np
import pytest

mujoco = pytest.importorskip("mujoco")

from asa_plugin.envs.maze_bot import (
    BUMPER_RADIUS,
    ORIGINAL_STEP,
    ORIGINAL_WIDTH,
    PLANAR_FRAME_SKIP,
    TILE,
    MazeBotEnv,
    MazeBotVectorEnv,
    load_mazes,
)
from asa_plugin.envs.maze_bot_suite import MazeBotSuite, MazeBotSuiteParams

ROBOTS = ("wheels", "planar")
#: how close each robot's skills come to the original's (forward 5 steps = 1 tile, turn_left
#: 3 steps = 90 degrees): the planar robot is the original's kinematics, the wheeled one is
#: calibrated to it (tests/test_maze_bot.py; from maze 0's start it drives 0.975 tile and
#: turns 82.5 degrees)
TILES_TOL = {"wheels": 0.1, "planar": 1e-9}
DEGREES_TOL = {"wheels": 10.0, "planar": 1e-7}


def wrap(angle: float) -> float:
    return (angle + math.pi) % (2 * math.pi) - math.pi


def drive(env: MazeBotEnv, command, steps: int) -> list[tuple[float, float, float]]:
    poses = []
    for _ in range(steps):
        env.step(np.array(command, dtype=np.float32))
        poses.append(env.pose())
    return poses


@pytest.mark.parametrize("robot", ROBOTS)
def test_forward_five_steps_is_one_tile_and_turn_left_three_is_ninety_degrees(robot):
    env = MazeBotEnv(robot=robot)
    env.reset(options={"maze": 0})  # S (5, 2) facing north, free tiles ahead
    x0, y0, yaw0 = env.pose()
    poses = drive(env, (1.0, 1.0), 5)
    x, y, yaw = poses[-1]
    assert (y - y0) / TILE == pytest.approx(1.0, abs=TILES_TOL[robot])
    assert abs(x - x0) < max(TILES_TOL[robot], 1e-12) * TILE
    assert abs(wrap(yaw - yaw0)) < math.radians(max(DEGREES_TOL[robot], 1e-9))
    if robot == "planar":  # the original's 0.2 tile at every step, the first one included
        steps = np.diff([y0] + [p[1] for p in poses]) / TILE
        np.testing.assert_allclose(steps, 0.2, atol=1e-12)
    env.reset(options={"maze": 0})
    poses = drive(env, (-1.0, 1.0), 3)
    assert math.degrees(wrap(poses[-1][2] - yaw0)) == pytest.approx(90, abs=DEGREES_TOL[robot])
    assert math.hypot(poses[-1][0] - x0, poses[-1][1] - y0) < 0.1 * TILE
    if robot == "planar":
        turns = np.degrees(np.diff([yaw0] + [p[2] for p in poses]))
        np.testing.assert_allclose(turns, 30.0, atol=1e-9)


def test_planar_arcs_follow_the_original_differential_drive():
    """Unequal powers drive the original's arc: turn (r - l) / width, chord 2 R sin(turn / 2)
    towards the heading plus half the turn, with R the arc's radius."""
    env = MazeBotEnv(robot="planar")
    env.reset(options={"maze": 5})
    left, right = 0.25, 0.75  # exact in float32, the action dtype
    x0, y0, yaw0 = env.pose()
    (x, y, yaw), = drive(env, (left, right), 1)
    turn = (right - left) * ORIGINAL_STEP / ORIGINAL_WIDTH
    radius = (left + right) / 2 * ORIGINAL_STEP / turn
    chord = 2 * radius * math.sin(turn / 2)
    assert wrap(yaw - yaw0) == pytest.approx(turn, abs=1e-12)
    assert x - x0 == pytest.approx(chord * math.cos(yaw0 + turn / 2), abs=1e-12)
    assert y - y0 == pytest.approx(chord * math.sin(yaw0 + turn / 2), abs=1e-12)


@pytest.mark.parametrize("robot", ROBOTS)
def test_driving_into_a_wall_does_not_pass_it(robot):
    env = MazeBotEnv(robot=robot)
    env.reset(options={"maze": 0})  # the wall tile (5, 3) is east of S (5, 2)
    drive(env, (1.0, -1.0), 3)  # face east
    poses = drive(env, (1.0, 1.0), 8)
    face = 3 * TILE  # the wall tile's west face
    # deepest the bumper may sink into the wall: the planar robot moves up to one substep
    # (a quarter of 0.2 tile) into it before the contact pushes it back out
    sink = {"wheels": 0.005, "planar": ORIGINAL_STEP / PLANAR_FRAME_SKIP}[robot]
    for x, y, _ in poses:
        assert x + BUMPER_RADIUS < face + sink
        assert env.maze.tile_of(x, y) == (5, 2)
    xs = [p[0] for p in poses]
    assert xs[-1] + BUMPER_RADIUS == pytest.approx(face, abs=0.003)  # touching it at the end
    assert abs(xs[-1] - xs[-3]) < 0.001  # and no longer moving into it


def test_planar_slides_along_a_wall_it_drives_into_at_an_angle():
    """The original clips only the part of a move that enters a wall: heading 30 degrees
    north of the wall's normal, the robot keeps going north by the move's sin(30 degrees)."""
    env = MazeBotEnv(robot="planar")
    env.reset(options={"maze": 0})
    state = env.get_state()
    x = 3 * TILE - BUMPER_RADIUS  # touching the west face of the wall tile (5, 3)
    state["qpos"][:] = [x, env.pose()[1] - 0.3 * TILE, math.radians(30)]
    env.set_state(state)
    y0 = env.pose()[1]
    poses = drive(env, (1.0, 1.0), 2)
    assert all(abs(p[0] - x) < ORIGINAL_STEP / PLANAR_FRAME_SKIP for p in poses)
    assert poses[-1][1] - y0 == pytest.approx(2 * ORIGINAL_STEP * 0.5, rel=0.02)


def random_actions(rng: np.random.Generator, n: int, discrete: bool) -> np.ndarray:
    if discrete:
        return rng.integers(0, 3, (n, 2))
    return rng.uniform(-1, 1, (n, 2)).astype(np.float32)


@pytest.mark.parametrize("discrete", [False, True])
def test_planar_state_save_restore_gives_identical_continuation(discrete):
    """What the ASA skill trainer relies on: an episode started from a recorded state
    (another copy's, another maze's) continues exactly as the original did, walls included."""
    n = 4
    env = MazeBotVectorEnv(n, seed=3, robot="planar", discrete_actions=discrete)
    rng = np.random.default_rng(0)
    for _ in range(25):  # long enough that some copies are pressed against walls
        env.step(random_actions(rng, n, discrete))
    states = [env.get_state(i) for i in range(n)]
    future = [random_actions(rng, n, discrete) for _ in range(10)]
    masks = [rng.random(n) < 0.7 for _ in future]
    want = [env.step(a, m) for a, m in zip(future, masks)]
    want_poses = env.poses()
    other = MazeBotVectorEnv(n, seed=99, robot="planar", discrete_actions=discrete)
    for _ in range(3):
        other.step(random_actions(rng, n, discrete))
    order = [2, 0, 3, 1]  # restore each state into another slot
    for slot, i in enumerate(order):
        np.testing.assert_array_equal(other.set_state(slot, states[i]), want_obs0(states[i]))
    for (obs, rewards, terminated), a, m in zip(want, future, masks):
        got = other.step(a[order], m[order])
        np.testing.assert_array_equal(got[0], obs[order])
        np.testing.assert_array_equal(got[1], rewards[order])
        np.testing.assert_array_equal(got[2], terminated[order])
    np.testing.assert_array_equal(other.poses(), want_poses[order])


def want_obs0(state: dict) -> np.ndarray:
    """The observation of ``state`` read by a fresh single planar env."""
    env = MazeBotEnv(robot="planar")
    env.reset(options={"maze": (state["maze"] + 1) % 6})
    return env.set_state(state)


def test_planar_run_commands_equals_masked_steps_and_threads_are_bitwise_the_same():
    n = 5
    ref = MazeBotVectorEnv(n, seed=1, robot="planar")
    rng = np.random.default_rng(2)
    for _ in range(6):
        ref.step(random_actions(rng, n, False))
    starts = [ref.get_state(i) for i in range(n)]
    slots = np.array([4, 0, 2])
    actions = np.array([[1.0, 1.0], [-1.0, 1.0], [0.4, -0.2]], dtype=np.float32)
    lengths = np.array([5, 3, 7])
    stepped = MazeBotVectorEnv(n, seed=1, robot="planar")
    threaded = MazeBotVectorEnv(n, seed=1, robot="planar", strategy="threads", num_threads=2)
    for batch in (stepped, threaded):
        for i, s in enumerate(starts):
            batch.set_state(i, s)
    got = ref.run_commands(slots, actions, lengths)
    full = np.zeros((n, 2), dtype=np.float32)
    full[slots] = actions
    for t in range(int(lengths.max())):
        mask = np.zeros(n, dtype=bool)
        mask[slots[lengths > t]] = True
        stepped.step(full, mask)
    np.testing.assert_array_equal(got[0], lengths)
    np.testing.assert_array_equal(ref.observations(), stepped.observations())
    np.testing.assert_array_equal(ref.poses(), stepped.poses())
    threaded.run_commands(slots, actions, lengths)
    np.testing.assert_array_equal(ref.poses(), threaded.poses())
    threaded.close()


@pytest.mark.parametrize("robot", ROBOTS)
def test_same_seed_same_observations(robot):
    runs = []
    for _ in range(2):
        env = MazeBotVectorEnv(3, seed=7, robot=robot)
        rng = np.random.default_rng(5)
        obs = [env.observations()]
        for t in range(6):
            obs.append(env.step(random_actions(rng, 3, False))[0])
            if t == 3:
                obs.append(env.reset_at(np.array([1])))
        runs.append((np.concatenate(obs), env.maze_indices()))
    np.testing.assert_array_equal(runs[0][0], runs[1][0])
    np.testing.assert_array_equal(runs[0][1], runs[1][1])


def test_both_robots_read_the_same_lidar_at_the_same_pose():
    wheels, planar = MazeBotEnv(robot="wheels"), MazeBotEnv(robot="planar")
    rng = np.random.default_rng(0)
    for maze in range(len(load_mazes())):
        a, _ = wheels.reset(options={"maze": maze})
        b, _ = planar.reset(options={"maze": maze})
        np.testing.assert_allclose(a, b, atol=1e-6)  # the start pose
        sw, sp = wheels.get_state(), planar.get_state()
        for _ in range(3):  # and other poses on free tiles
            layout = load_mazes()[maze]
            free = [(r, c) for r in range(layout.rows) for c in range(layout.cols)
                    if not layout.is_wall(r, c)]
            x, y = layout.tile_center(*free[int(rng.integers(len(free)))])
            yaw = rng.uniform(-math.pi, math.pi)
            sw["qpos"][0:2] = x, y
            sw["qpos"][3:7] = math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)
            sp["qpos"][:] = x, y, yaw
            np.testing.assert_allclose(wheels.set_state(sw), planar.set_state(sp), atol=1e-6)


def test_a_state_of_one_robot_is_refused_by_the_other_with_the_fix():
    wheels, planar = MazeBotEnv(robot="wheels"), MazeBotEnv(robot="planar")
    wheels.reset(options={"maze": 1})
    planar.reset(options={"maze": 1})
    with pytest.raises(ValueError, match=r"wheels robot.*planar robot.*robot='wheels'"):
        planar.set_state(wheels.get_state())
    with pytest.raises(ValueError, match=r"planar robot.*wheels robot.*robot='planar'"):
        wheels.set_state(planar.get_state())
    with pytest.raises(ValueError, match="robot must be one of wheels, planar"):
        MazeBotEnv(robot="tracks")


def test_suite_robot_parameter_defaults_and_substeps():
    suite = MazeBotSuite()
    assert suite.params.robot == "planar" and suite.params.frame_skip is None
    batch = suite.make_vector_env(2, seed=0)
    assert batch.robot == "planar" and batch.frame_skip == PLANAR_FRAME_SKIP
    assert batch._copies[0].physics.opt.timestep == pytest.approx(0.2 / PLANAR_FRAME_SKIP)
    wheels = MazeBotSuite(robot="wheels").make_vector_env(2, seed=0)
    assert wheels.frame_skip == 20 and wheels._copies[0].physics.opt.timestep == 0.01
    finer = MazeBotSuite(frame_skip=8).make_vector_env(1, seed=0)  # same motion, 8 substeps
    assert finer._copies[0].physics.opt.timestep == pytest.approx(0.025)
    assert MazeBotSuite(robot="wheels").make_env().robot == "wheels"
    with pytest.raises(Exception, match="rollout.*robot: wheels"):
        MazeBotSuiteParams(batch_strategy="rollout")
    MazeBotSuiteParams(batch_strategy="rollout", robot="wheels")
    with pytest.raises(ValueError, match="rollout.*robot='wheels'"):
        MazeBotVectorEnv(1, robot="planar", strategy="rollout")
    with pytest.raises(Exception, match="wheels.*planar"):
        MazeBotSuiteParams(robot="tracks")
