"""Maze-bot: a two-wheeled differential-drive robot solving one of six mazes (MuJoCo).

The robot starts on the maze's ``S`` tile facing north (towards row 0) and must reach the ``G``
tile. Its only sensor is a horizontal LIDAR of MuJoCo ``rangefinder`` sensors; it knows neither
its position, its orientation nor which of the six mazes (chosen uniformly at every reset) it
is in. Two models of the robot share the mazes, the LIDAR and the bumper sphere that touches
the walls (``robot=``):

* ``wheels`` (the env classes' default; the suite's before the planar robot): two driven
  wheels and two frictionless ball casters on a free body, the wheels driven by MuJoCo
  *velocity* actuators (a command is a target wheel speed as a fraction of the maximum speed),
  20 substeps of 0.01 s per agent step. Calibrated (``tests/test_maze_bot.py``) to drive ~0.2
  tile per agent step at full power and turn ~90 degrees in 3 agent steps.
* ``planar`` (the suite's default): the original Maze-bot's kinematics (holasjuraj/asa,
  ``envs/minibot_env.py``: full power moves exactly 0.2 tile per agent step, the robot is
  2.4/pi tiles wide so +1/-1 turns exactly 30 degrees per step) on slide x, slide y and yaw
  hinge joints, walls by contacts, 4 substeps of 0.05 s; about 5x cheaper per agent step
  (``benchmarks/bench_maze_robot.py`` compares both with the original). See
  :class:`_PlanarCopy`.

One tile is 1.3 robot widths.

* Actions: ``Box([-1, 1]^2)``, the commands (motor powers) of the left and right wheel. With
  ``discrete_actions=True`` the action space is ``MultiDiscrete([3, 3])`` and action ``a``
  means wheel command ``a - 1`` in ``{-1, 0, 1}``.
* Observation: ``lidar_rays`` ranges (evenly spaced, ray 0 straight ahead, counter-clockwise),
  each divided by the range (6 robot widths) and clipped to ``[0, 1]``; no hit reads 1.
* Reward: 1 on reaching the goal tile (the episode terminates), ``step_penalty`` (-0.05) per
  step otherwise. In the hierarchy the suite moves the penalty to the *decision* by default
  (``penalty_per: decision``, see :class:`~asa_plugin.envs.maze_bot_suite.MazeBotSuite`): the
  env then pays 0 per agent step and every high-level step costs -0.05
  (``penalty_per: low_level_step`` keeps the per-step penalty).
* :meth:`MazeBotVectorEnv.run_commands` runs a constant command for several agent steps in one
  call (what the open-loop skills' ``run`` uses), exactly as repeated masked ``step`` calls.
* ``info["position"]`` (x, y), ``info["yaw"]``, ``info["tile"]`` and ``info["maze"]`` carry the
  true pose for plots and diagnostics only.

World frame: x grows with the column, y with decreasing row (north is +y), the maze's
bottom-left corner is the origin, and one tile is ``TILE`` metres.
"""

from __future__ import annotations

import copy
import importlib.resources
import math
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from functools import cache, lru_cache
from pathlib import Path
from typing import Any, ClassVar, Literal

import gymnasium as gym
import numpy as np
from gymnasium import spaces

try:  # the package imports without mujoco; building an env needs it
    import mujoco
except ImportError:  # pragma: no cover - exercised only without the optional dependency
    mujoco = None

# ---------------------------------------------------------------- robot and world geometry (m)
WHEEL_RADIUS = 0.05
WHEEL_HALF_WIDTH = 0.008
#: distance between the wheel centres; with MAX_WHEEL_SPEED it sets the turn rate
WHEEL_BASE = 0.311
ROBOT_WIDTH = WHEEL_BASE + 2 * WHEEL_HALF_WIDTH
CHASSIS_RADIUS = 0.13
#: walls collide only with this invisible sphere around chassis and wheels (sphere-box contacts
#: are analytic and cheap); wheels and casters touch only the floor
BUMPER_RADIUS = math.hypot(WHEEL_BASE / 2 + WHEEL_HALF_WIDTH, WHEEL_RADIUS) + 0.002
#: one tile is ~1.3 robot widths (1.27 with these dimensions)
TILE = 0.416
LIDAR_RANGE = 6.0 * ROBOT_WIDTH
LIDAR_HEIGHT = 0.1  # above the wheel axle
WALL_HEIGHT = 0.35
#: wheel speed (rad/s) of command 1; calibrated for ~0.2 tile per 0.2 s agent step
MAX_WHEEL_SPEED = 8.8
#: 20 physics substeps of 0.01 s per agent step. The skills are defined by this discretisation:
#: the torque-limited wheel servos saturate and alternate at 100 Hz whenever a wheel spins up,
#: so other step sizes move a skill's end pose, coarser ones (0.02 x 10, 0.04 x 5) by tens of
#: degrees and even finer ones by ~12 degrees (99th percentile). No cheaper setting keeps the
#: skills, so these stay (``benchmarks/bench_maze_physics.txt``).
TIMESTEP = 0.01
DEFAULT_FRAME_SKIP = 20
#: velocity-actuator gain (N m per rad/s) and torque limit (N m) of each wheel
WHEEL_KV = 0.5
WHEEL_TORQUE = 1.0

#: every maze model carries this many wall boxes (unused ones hidden below the floor) so that
#: all six models have the same size signature (required by ``mujoco.rollout``)
WALL_SLOTS = 32

GOAL_REWARD = 1.0
STEP_PENALTY = -0.05

BatchStrategy = Literal["loop", "threads", "rollout"]

# ------------------------------------------------------------------------- the planar robot
#: the robots a Maze-bot env can simulate: ``wheels`` (two torque-limited wheel servos on a
#: free-floating body, wheel-floor contacts, 20 substeps of 0.01 s) and ``planar`` (the body on
#: slide x, slide y and yaw hinge joints, its velocities set from the two motor powers by the
#: original Maze-bot's kinematics, contacts with walls only, a few long substeps)
Robot = Literal["wheels", "planar"]
ROBOTS: tuple[str, ...] = ("wheels", "planar")
#: the original's kinematics in this world's units: full power on both motors moves 0.2 tile
#: per agent step, and the robot is 2.4/pi tiles wide, so +1/-1 turns 30 degrees per step
ORIGINAL_STEP = 0.2 * TILE
ORIGINAL_WIDTH = 2.4 / math.pi * TILE
#: the agent step is 0.2 s of simulated time for both robots (wheels: 20 x 0.01 s)
AGENT_STEP_SECONDS = TIMESTEP * DEFAULT_FRAME_SKIP
#: the planar robot's substeps per agent step (0.05 s each); fewer let the robot sink further
#: into a wall within a substep before the contact pushes it out, more cost more
#: (``benchmarks/bench_maze_robot.py``)
PLANAR_FRAME_SKIP = 4
PLANAR_MASS = 2.5


#: mjDSBL_MIDPHASE where this MuJoCo has it (see :func:`physics_model`)
_MIDPHASE_OFF = int(getattr(getattr(mujoco, "mjtDisableBit", None), "mjDSBL_MIDPHASE", 0))


def _require_mujoco() -> None:
    if mujoco is None:
        raise ImportError(
            "The Maze-bot env needs the mujoco package: pip install 'asa-plugin[mujoco]'"
        )


# ------------------------------------------------------------------------------------- mazes
@dataclass(frozen=True)
class Maze:
    """One maze grid: ``#`` wall, ``.`` free, ``S`` start, ``G`` goal; outside is wall."""

    index: int
    grid: tuple[str, ...]
    start: tuple[int, int]
    goal: tuple[int, int]

    @property
    def rows(self) -> int:
        return len(self.grid)

    @property
    def cols(self) -> int:
        return len(self.grid[0])

    def is_wall(self, row: int, col: int) -> bool:
        """True for wall tiles and everything outside the grid."""
        if not (0 <= row < self.rows and 0 <= col < self.cols):
            return True
        return self.grid[row][col] == "#"

    def tile_center(self, row: int, col: int) -> tuple[float, float]:
        """World (x, y) of a tile's centre."""
        return (col + 0.5) * TILE, (self.rows - row - 0.5) * TILE

    def tile_of(self, x: float, y: float) -> tuple[int, int]:
        """(row, col) of the tile containing world point (x, y)."""
        return math.floor(self.rows - y / TILE), math.floor(x / TILE)


def parse_mazes(text: str, source: str = "<mazes>") -> list[Maze]:
    """Parse the maze file format: each maze follows a ``# maze N`` header line."""
    blocks: list[tuple[int, list[str]]] = []
    for number, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if line.startswith("# maze"):
            blocks.append((number, []))
        elif line:
            if not blocks:
                raise ValueError(
                    f"{source}:{number}: grid line before the first '# maze N' header; "
                    "every maze must start with a '# maze N' line"
                )
            blocks[-1][1].append(line)
    mazes = []
    for header_line, rows in blocks:
        where = f"{source}:{header_line}"
        if not rows or len({len(r) for r in rows}) != 1:
            raise ValueError(f"{where}: a maze needs one or more rows of equal length")
        bad = {ch for r in rows for ch in r} - set("#.SG")
        if bad:
            raise ValueError(f"{where}: unknown tile characters {sorted(bad)}; use '#', '.', 'S', 'G'")
        found = {}
        for mark in "SG":
            cells = [(i, r.index(mark)) for i, r in enumerate(rows) if mark in r]
            if sum(r.count(mark) for r in rows) != 1:
                raise ValueError(f"{where}: a maze needs exactly one '{mark}' tile")
            found[mark] = cells[0]
        mazes.append(Maze(len(mazes), tuple(rows), found["S"], found["G"]))
    if not mazes:
        raise ValueError(f"{source}: no '# maze N' block found")
    return mazes


@lru_cache(maxsize=1)
def load_mazes() -> tuple[Maze, ...]:
    """The six bundled mazes (package data ``asa_plugin.envs/data/maze_bot_mazes.txt``)."""
    resource = importlib.resources.files("asa_plugin.envs") / "data" / "maze_bot_mazes.txt"
    return tuple(parse_mazes(resource.read_text(), source="maze_bot_mazes.txt"))


def wall_boxes(maze: Maze) -> list[tuple[float, float, float, float]]:
    """Wall boxes ``(x, y, half_x, half_y)``: row runs of ``#`` tiles plus four outer walls."""
    boxes = []
    for row, line in enumerate(maze.grid):
        col = 0
        while col < maze.cols:
            if line[col] != "#":
                col += 1
                continue
            end = col
            while end < maze.cols and line[end] == "#":
                end += 1
            x0, x1 = col * TILE, end * TILE
            y = (maze.rows - row - 0.5) * TILE
            boxes.append(((x0 + x1) / 2, y, (x1 - x0) / 2, TILE / 2))
            col = end
    width, height, t = maze.cols * TILE, maze.rows * TILE, TILE / 2
    boxes += [
        (width / 2, -t / 2, width / 2 + t, t / 2),
        (width / 2, height + t / 2, width / 2 + t, t / 2),
        (-t / 2, height / 2, t / 2, height / 2),
        (width + t / 2, height / 2, t / 2, height / 2),
    ]
    return boxes


# ------------------------------------------------------------------------------- MJCF model
def maze_xml(
    maze: Maze, lidar_rays: int, timestep: float = TIMESTEP, robot: str = "wheels"
) -> str:
    """MJCF of one maze with the robot (``wheels`` or ``planar``) on its start tile facing
    north. Both robots carry the same LIDAR (rangefinder sites at the same height) and the
    same bumper sphere, the only geom that touches walls."""
    _check_robot(robot)
    boxes = wall_boxes(maze)
    if len(boxes) > WALL_SLOTS:
        raise ValueError(f"maze {maze.index} needs {len(boxes)} wall boxes > WALL_SLOTS={WALL_SLOTS}")
    width, height = maze.cols * TILE, maze.rows * TILE
    walls = []
    for i in range(WALL_SLOTS):
        if i < len(boxes):
            x, y, hx, hy = boxes[i]
            walls.append(
                f'<geom name="wall{i}" type="box" pos="{x:.6f} {y:.6f} {WALL_HEIGHT / 2}" '
                f'size="{hx:.6f} {hy:.6f} {WALL_HEIGHT / 2}" material="wall" contype="0" conaffinity="2"/>'
            )
        else:  # hidden filler: no collisions, far below the horizontal LIDAR plane
            walls.append(
                f'<geom name="wall{i}" type="box" pos="0 0 -10" size="0.01 0.01 0.01" '
                'contype="0" conaffinity="0" rgba="0 0 0 0"/>'
            )
    sites, sensors = [], []
    for i in range(lidar_rays):
        angle = 2 * math.pi * i / lidar_rays
        sites.append(
            f'<site name="lidar{i}" pos="0 0 {LIDAR_HEIGHT}" size="0.005" rgba="1 0 0 0.5" '
            f'zaxis="{math.cos(angle):.9f} {math.sin(angle):.9f} 0"/>'
        )
        sensors.append(f'<rangefinder name="ray{i}" site="lidar{i}"/>')
    sx, sy = maze.tile_center(*maze.start)
    gx, gy = maze.tile_center(*maze.goal)
    yaw = math.pi / 2  # north
    quat = f"{math.cos(yaw / 2):.9f} 0 0 {math.sin(yaw / 2):.9f}"
    nl = "\n      "
    if robot == "wheels":
        option = f'<option timestep="{timestep}" integrator="implicitfast"/>'
        body, actuators = _wheels_xml(sx, sy, quat, nl.join(sites))
    else:
        # no gravity (the body has no vertical or tilting freedom) and no velocity-dependent
        # forces, so explicit Euler integrates the set velocities exactly
        option = f'<option timestep="{timestep}" integrator="Euler" gravity="0 0 0"/>'
        body, actuators = _planar_xml(sx, sy, yaw, quat, nl.join(sites)), ""
    return f"""<mujoco model="maze_bot_{maze.index}">
  <compiler angle="radian"/>
  {option}
  <visual><global offwidth="640" offheight="640"/></visual>
  <asset>
    <texture name="grid" type="2d" builtin="checker" rgb1=".82 .82 .8" rgb2=".74 .74 .72"
             width="64" height="64"/>
    <material name="floor" texture="grid" texrepeat="{maze.cols / 2} {maze.rows / 2}"/>
    <material name="wall" rgba=".35 .4 .5 1"/>
  </asset>
  <worldbody>
    <light pos="{width / 2} {height / 2} 6" dir="0 0 -1" directional="true"/>
    <camera name="top" pos="{width / 2} {height / 2} {1.25 * max(width, height)}"
            xyaxes="1 0 0 0 1 0" fovy="50"/>
    <geom name="floor" type="plane" pos="{width / 2} {height / 2} 0"
          size="{width / 2 + TILE} {height / 2 + TILE} 0.1" material="floor"/>
    {nl.join(walls)}
    <site name="goal" type="sphere" pos="{gx} {gy} 0.15" size="0.12" rgba=".1 .9 .2 .7"/>
    {body}
  </worldbody>
{actuators}  <sensor>
    {nl.join(sensors)}
  </sensor>
</mujoco>
"""


def _wheels_xml(sx: float, sy: float, quat: str, sites: str) -> tuple[str, str]:
    """The wheeled robot's body and its two wheel servos."""
    caster = CHASSIS_RADIUS - 0.03
    r_c = 0.02
    body = f"""<body name="robot" pos="{sx} {sy} {WHEEL_RADIUS}" quat="{quat}">
      <freejoint name="root"/>
      <geom name="chassis" type="cylinder" size="{CHASSIS_RADIUS} 0.03" pos="0 0 0.03"
            contype="0" conaffinity="0" mass="2.0" rgba=".85 .3 .2 1"/>
      <geom name="bumper" type="sphere" size="{BUMPER_RADIUS}" contype="2" conaffinity="0"
            group="3" mass="0.001" rgba="0 0 0 0"/>
      <geom name="nose" type="box" size="0.03 0.02 0.005" pos="{CHASSIS_RADIUS - 0.04} 0 0.065"
            contype="0" conaffinity="0" mass="0.01" rgba="1 1 1 1"/>
      <geom name="caster_back" type="sphere" size="{r_c}" pos="{-caster} 0 {r_c - WHEEL_RADIUS}"
            condim="1" priority="1" mass="0.05"/>
      <geom name="caster_front" type="sphere" size="{r_c}"
            pos="{caster} 0 {r_c - WHEEL_RADIUS}" condim="1" priority="1" mass="0.05"/>
      {sites}
      <body name="left_wheel" pos="0 {WHEEL_BASE / 2} 0">
        <joint name="left" type="hinge" axis="0 1 0" damping="0.001"/>
        <geom type="cylinder" size="{WHEEL_RADIUS} {WHEEL_HALF_WIDTH}" zaxis="0 1 0"
              mass="0.2" friction="1.5 0.005 0.0001" rgba=".1 .1 .1 1"/>
      </body>
      <body name="right_wheel" pos="0 {-WHEEL_BASE / 2} 0">
        <joint name="right" type="hinge" axis="0 1 0" damping="0.001"/>
        <geom type="cylinder" size="{WHEEL_RADIUS} {WHEEL_HALF_WIDTH}" zaxis="0 1 0"
              mass="0.2" friction="1.5 0.005 0.0001" rgba=".1 .1 .1 1"/>
      </body>
    </body>"""
    actuators = f"""  <actuator>
    <velocity name="left" joint="left" kv="{WHEEL_KV}" forcerange="{-WHEEL_TORQUE} {WHEEL_TORQUE}"
              ctrlrange="{-MAX_WHEEL_SPEED} {MAX_WHEEL_SPEED}"/>
    <velocity name="right" joint="right" kv="{WHEEL_KV}" forcerange="{-WHEEL_TORQUE} {WHEEL_TORQUE}"
              ctrlrange="{-MAX_WHEEL_SPEED} {MAX_WHEEL_SPEED}"/>
  </actuator>
"""
    return body, actuators


def _planar_xml(sx: float, sy: float, yaw: float, quat: str, sites: str) -> str:
    """The planar robot: one body on slide x, slide y and a yaw hinge, ordered so that
    ``qpos`` is the world pose (x, y, yaw). The body frame faces north, so world x is its -y
    axis; each joint's ``ref`` is the start pose, so ``qpos0`` is the start and
    ``qpos - ref`` the displacement from it. Its mass sits on the hinge axis (no centrifugal
    forces on the slides); the frictionless bumper (``condim 1``, ``priority`` over the walls'
    condim) slides along walls as the original robot does; the chassis, nose and wheels are
    drawn only."""
    wheel = (
        f'type="cylinder" size="{WHEEL_RADIUS} {WHEEL_HALF_WIDTH}" zaxis="0 1 0" contype="0" '
        'conaffinity="0" mass="0" rgba=".1 .1 .1 1"'
    )
    return f"""<body name="robot" pos="{sx} {sy} {WHEEL_RADIUS}" quat="{quat}">
      <joint name="x" type="slide" axis="0 -1 0" ref="{sx}"/>
      <joint name="y" type="slide" axis="1 0 0" ref="{sy}"/>
      <joint name="yaw" type="hinge" axis="0 0 1" ref="{yaw}"/>
      <inertial pos="0 0 0" mass="{PLANAR_MASS}" diaginertia="0.03 0.03 0.03"/>
      <geom name="chassis" type="cylinder" size="{CHASSIS_RADIUS} 0.03" pos="0 0 0.03"
            contype="0" conaffinity="0" mass="0" rgba=".85 .3 .2 1"/>
      <geom name="bumper" type="sphere" size="{BUMPER_RADIUS}" contype="2" conaffinity="0"
            condim="1" priority="1" group="3" mass="0" rgba="0 0 0 0"/>
      <geom name="nose" type="box" size="0.03 0.02 0.005" pos="{CHASSIS_RADIUS - 0.04} 0 0.065"
            contype="0" conaffinity="0" mass="0" rgba="1 1 1 1"/>
      <geom name="left_wheel" pos="0 {WHEEL_BASE / 2} 0" {wheel}/>
      <geom name="right_wheel" pos="0 {-WHEEL_BASE / 2} 0" {wheel}/>
      {sites}
    </body>"""


def _check_robot(robot: str) -> None:
    if robot not in ROBOTS:
        raise ValueError(f"robot must be one of {', '.join(ROBOTS)}, not {robot!r}")


@cache
def maze_model(
    index: int, lidar_rays: int, timestep: float = TIMESTEP, robot: str = "wheels"
) -> Any:
    """The compiled ``MjModel`` of maze ``index`` (cached; treat it as read-only)."""
    _require_mujoco()
    mazes = load_mazes()
    if not 0 <= index < len(mazes):
        raise ValueError(f"maze index must be in [0, {len(mazes) - 1}], not {index}")
    return mujoco.MjModel.from_xml_string(maze_xml(mazes[index], lidar_rays, timestep, robot))


@cache
def physics_model(
    index: int, lidar_rays: int, timestep: float = TIMESTEP, robot: str = "wheels"
) -> Any:
    """:func:`maze_model` with sensors and the collision midphase disabled, for the substeps.

    The LIDAR is read once per agent step, so evaluating its rays in every substep would be
    wasted work; both models have the same sizes and share every MjData. The midphase (a
    bounding-volume tree over each body's geoms) only culls geom pairs; with the world's 33
    boxes and planes against the robot's 5 geoms it costs more than it saves, and turning it off
    leaves every state bitwise the same and a substep ~10% cheaper
    (``benchmarks/bench_maze_physics.py``; checked in ``tests/test_maze_bot_physics.py``).
    The planar robot's model is treated the same way.
    """
    model = copy.copy(maze_model(index, lidar_rays, timestep, robot))
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_SENSOR) | _MIDPHASE_OFF
    return model


# ------------------------------------------------------------------------------ simulation
class _Copy:
    """One simulated robot: its current maze, one MjData per visited maze, its episode step.

    This class is the wheeled robot; :class:`_PlanarCopy` the planar one."""

    robot = "wheels"

    def __init__(self, lidar_rays: int, timestep: float):
        self.lidar_rays = lidar_rays
        self.timestep = timestep
        self.datas: dict[int, Any] = {}
        self.maze = 0
        self.elapsed = 0
        self.switch(0)

    def _data(self, maze: int) -> Any:
        if maze not in self.datas:
            self.datas[maze] = mujoco.MjData(
                maze_model(maze, self.lidar_rays, self.timestep, self.robot)
            )
        return self.datas[maze]

    def switch(self, maze: int) -> None:
        self.maze = maze
        self.model = maze_model(maze, self.lidar_rays, self.timestep, self.robot)
        self.physics = physics_model(maze, self.lidar_rays, self.timestep, self.robot)
        self.data = self._data(maze)
        layout = load_mazes()[maze]
        self._rows = layout.rows
        self._goal = layout.goal

    def reset(self, maze: int) -> None:
        """Robot at rest on the start tile facing north; computes the sensors."""
        self.switch(maze)
        mujoco.mj_resetData(self.model, self.data)
        self.elapsed = 0
        self.sense()

    def get_state(self) -> dict[str, Any]:
        d = self.data
        return {
            "maze": self.maze,
            "qpos": d.qpos.copy(),
            "qvel": d.qvel.copy(),
            "act": d.act.copy(),
            "time": float(d.time),
            "qacc_warmstart": d.qacc_warmstart.copy(),
            "ctrl": d.ctrl.copy(),
            "elapsed_steps": self.elapsed,
        }

    def set_state(self, state: dict[str, Any]) -> None:
        missing = {"maze", "qpos", "qvel", "act", "time"} - set(state)
        if missing:
            raise ValueError(
                f"Maze-bot state is missing {sorted(missing)}; pass a dict from get_state()"
            )
        self.switch(int(state["maze"]))
        d = self.data
        if np.shape(state["qpos"]) != (self.model.nq,):
            kinds = {7 + 2: "wheels", 3: "planar"}
            other = kinds.get(int(np.size(state["qpos"])), "another")
            raise ValueError(
                f"Maze-bot state has qpos of size {np.size(state['qpos'])} (the {other} robot's), "
                f"but this env simulates the {self.robot} robot (qpos size {self.model.nq}); "
                f"restore it into an env built with robot={other!r}"
            )
        mujoco.mj_resetData(self.model, d)
        d.qpos[:] = state["qpos"]
        d.qvel[:] = state["qvel"]
        d.act[:] = state["act"]
        d.time = state["time"]
        if "qacc_warmstart" in state:
            d.qacc_warmstart[:] = state["qacc_warmstart"]
        if "ctrl" in state:
            d.ctrl[:] = state["ctrl"]
        self.elapsed = int(state.get("elapsed_steps", 0))
        self.sense()

    def step(self, ctrl: np.ndarray, frame_skip: int) -> None:
        """One agent step: ``frame_skip`` physics substeps (sensors off), then one LIDAR reading."""
        self.advance(ctrl, frame_skip)
        self.sense()

    def advance(self, ctrl: np.ndarray, frame_skip: int) -> None:
        """One agent step without reading the LIDAR: ``frame_skip`` substeps in one C call
        (bitwise the same as ``frame_skip`` separate ``mj_step`` calls)."""
        d = self.data
        d.ctrl[:] = ctrl
        mujoco.mj_step(self.physics, d, nstep=frame_skip)
        self.elapsed += 1

    def sense(self) -> None:
        """Evaluate the rangefinders at the current state (derived quantities only; the
        next mj_step recomputes everything from qpos/qvel, so the future is unaffected:
        ``tests/test_maze_bot_physics.py`` checks that skipping it changes no later state)."""
        mujoco.mj_kinematics(self.model, self.data)
        mujoco.mj_sensorPos(self.model, self.data)

    def observation(self) -> np.ndarray:
        ranges = self.data.sensordata[: self.lidar_rays]
        ranges = np.where((ranges < 0) | (ranges > LIDAR_RANGE), LIDAR_RANGE, ranges)
        return (ranges / LIDAR_RANGE).astype(np.float32)

    def pose(self) -> tuple[float, float, float]:
        """True (x, y, yaw) of the robot (diagnostics only)."""
        q = self.data.qpos
        w, z = q[3], q[6]
        x, y = q[4], q[5]
        yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
        return float(q[0]), float(q[1]), yaw

    def tile(self) -> tuple[int, int]:
        x, y, _ = self.pose()
        return load_mazes()[self.maze].tile_of(x, y)

    def at_goal(self) -> bool:
        """The robot's centre is on the goal tile (reads qpos only; no sensing needed)."""
        q = self.data.qpos
        return (
            math.floor(self._rows - q[1] / TILE) == self._goal[0]
            and math.floor(q[0] / TILE) == self._goal[1]
        )

    def info(self) -> dict[str, Any]:
        x, y, yaw = self.pose()
        return {
            "position": np.array([x, y]),
            "yaw": yaw,
            "tile": load_mazes()[self.maze].tile_of(x, y),
            "maze": self.maze,
        }


class _PlanarCopy(_Copy):
    """The planar robot: the original Maze-bot's kinematics in MuJoCo, walls by contacts.

    Every substep sets the body's velocities to those that move it, within the substep, along
    the chord of the arc the two motor powers drive (the original's differential drive:
    ``ORIGINAL_STEP`` per agent step at full power, track ``ORIGINAL_WIDTH``); ``mj_step``
    then integrates them, and a wall contact removes the part of the motion into the wall
    (the frictionless bumper slides along it). Chords end on the arc, so in free space every
    substep, and so every agent step, ends exactly on the original's pose. Nothing carries
    over between agent steps but the pose: the robot has no momentum, as the original.

    ``ctrl`` is what the wheels robot receives (target wheel speeds, ``MAX_WHEEL_SPEED`` per
    unit command); the planar robot reads ``ctrl / MAX_WHEEL_SPEED`` as its motor powers.
    """

    robot = "planar"

    def __init__(self, lidar_rays: int, timestep: float):
        self._motion_key: tuple | None = None
        super().__init__(lidar_rays, timestep)

    def _substep_motion(self, ctrl: np.ndarray, frame_skip: int) -> tuple[float, float, float]:
        """Velocities (forward, leftward, yaw rate) in the body frame at a substep's start."""
        key = (float(ctrl[0]), float(ctrl[1]), frame_skip)
        if key != self._motion_key:
            left, right = (c / MAX_WHEEL_SPEED * ORIGINAL_STEP / frame_skip for c in key[:2])
            turn = (right - left) / ORIGINAL_WIDTH  # radians per substep
            arc = (left + right) / 2
            chord = arc if turn == 0.0 else arc * math.sin(turn / 2) / (turn / 2)
            h = self.physics.opt.timestep
            self._motion = (
                chord * math.cos(turn / 2) / h, chord * math.sin(turn / 2) / h, turn / h
            )
            self._motion_key = key
        return self._motion

    def advance(self, ctrl: np.ndarray, frame_skip: int) -> None:
        """One agent step without reading the LIDAR: ``frame_skip`` substeps, each with the
        velocities of its chord set from the heading at its start."""
        forward, left, turn = self._substep_motion(ctrl, frame_skip)
        m, d = self.physics, self.data
        q, v = d.qpos, d.qvel
        for _ in range(frame_skip):
            c, s = math.cos(q[2]), math.sin(q[2])
            v[0] = forward * c - left * s
            v[1] = forward * s + left * c
            v[2] = turn
            mujoco.mj_step(m, d)
        self.elapsed += 1

    def pose(self) -> tuple[float, float, float]:
        """True (x, y, yaw) of the robot, yaw wrapped to [-pi, pi) (diagnostics only)."""
        q = self.data.qpos
        return float(q[0]), float(q[1]), (float(q[2]) + math.pi) % (2 * math.pi) - math.pi


def _make_copy(robot: str, lidar_rays: int, timestep: float) -> _Copy:
    _check_robot(robot)
    return (_PlanarCopy if robot == "planar" else _Copy)(lidar_rays, timestep)


def _robot_defaults(
    robot: str, frame_skip: int | None, timestep: float | None
) -> tuple[int, float]:
    """``frame_skip`` and ``timestep`` with ``None`` replaced by the robot's own: wheels 20
    substeps of 0.01 s; planar ``PLANAR_FRAME_SKIP`` substeps of ``AGENT_STEP_SECONDS /
    frame_skip`` (its motion per agent step is fixed; the substeps only split it)."""
    _check_robot(robot)
    if frame_skip is None:
        frame_skip = DEFAULT_FRAME_SKIP if robot == "wheels" else PLANAR_FRAME_SKIP
    _check_frame_skip(frame_skip)
    if timestep is None:
        timestep = TIMESTEP if robot == "wheels" else AGENT_STEP_SECONDS / int(frame_skip)
    return int(frame_skip), float(timestep)


def _action_to_ctrl(actions: np.ndarray, discrete: bool) -> np.ndarray:
    """Wheel commands in [-1, 1] (rows of two) -> target wheel speeds (rad/s)."""
    a = np.asarray(actions, dtype=np.float64)
    commands = a - 1.0 if discrete else np.clip(a, -1.0, 1.0)
    return commands * MAX_WHEEL_SPEED


def _check_frame_skip(frame_skip: int) -> None:
    if int(frame_skip) < 1:
        raise ValueError(f"frame_skip must be a positive integer, not {frame_skip}")


def _spaces(lidar_rays: int, discrete_actions: bool) -> tuple[spaces.Space, spaces.Space]:
    if lidar_rays < 1:
        raise ValueError(f"lidar_rays must be >= 1, not {lidar_rays}")
    observation_space = spaces.Box(0.0, 1.0, shape=(lidar_rays,), dtype=np.float32)
    if discrete_actions:
        action_space: spaces.Space = spaces.MultiDiscrete([3, 3])
    else:
        action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
    return observation_space, action_space


def _set_robot(
    env: Any, robot: str, frame_skip: int | None, timestep: float | None, step_penalty: float
) -> tuple[int, float]:
    """Check that MuJoCo is there, set ``env.robot`` and ``env.step_penalty``, and return
    ``frame_skip`` and ``timestep`` with the robot's defaults filled in (:func:`_robot_defaults`)."""
    _require_mujoco()
    frame_skip, timestep = _robot_defaults(robot, frame_skip, timestep)
    env.robot = robot
    env.step_penalty = float(step_penalty)
    return frame_skip, timestep


def _configure(
    env: Any,
    lidar_rays: int,
    frame_skip: int,
    discrete_actions: bool,
    max_episode_steps: int | None,
    mazes: list[int] | None,
) -> None:
    """Set the settings the single and the batched env share on ``env`` (``mazes`` None: all
    mazes) and its observation and action spaces."""
    env.lidar_rays = int(lidar_rays)
    env.frame_skip = int(frame_skip)
    env.discrete_actions = bool(discrete_actions)
    env.max_episode_steps = max_episode_steps
    env.mazes = list(range(len(load_mazes()))) if mazes is None else list(mazes)
    env.observation_space, env.action_space = _spaces(env.lidar_rays, discrete_actions)


# ------------------------------------------------------------------------------- single env
class MazeBotEnv(gym.Env):
    """The Maze-bot gymnasium env (see the module docstring)."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        lidar_rays: int = 16,
        frame_skip: int | None = None,
        discrete_actions: bool = False,
        max_episode_steps: int | None = None,
        render_mode: str | None = None,
        mazes: list[int] | None = None,
        timestep: float | None = None,
        step_penalty: float = STEP_PENALTY,
        robot: Robot = "wheels",
    ):
        frame_skip, timestep = _set_robot(self, robot, frame_skip, timestep, step_penalty)
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', not {render_mode!r}")
        self.render_mode = render_mode
        _configure(self, lidar_rays, frame_skip, discrete_actions, max_episode_steps, mazes)
        self._sim = _make_copy(robot, self.lidar_rays, timestep)
        self._renderer = None

    # -- gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        maze = self.mazes[int(self.np_random.integers(len(self.mazes)))]
        if options and "maze" in options:
            maze = int(options["maze"])
        self._sim.reset(maze)
        return self._sim.observation(), self._sim.info()

    def step(self, action):
        ctrl = _action_to_ctrl(np.asarray(action).reshape(2), self.discrete_actions)
        self._sim.step(ctrl, self.frame_skip)
        terminated = self._sim.at_goal()
        reward = GOAL_REWARD if terminated else self.step_penalty
        truncated = (
            self.max_episode_steps is not None and self._sim.elapsed >= self.max_episode_steps
        )
        return self._sim.observation(), reward, terminated, bool(truncated), self._sim.info()

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        if self._renderer is None or self._renderer.model is not self._sim.model:
            self.close()
            self._renderer = _make_renderer(self._sim.model)
        self._renderer.update_scene(self._sim.data, camera="top")
        return self._renderer.render()

    def close(self):
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # -- StatefulEnv
    def get_state(self) -> dict[str, Any]:
        """Maze index, qpos, qvel, act, time (plus solver warm start, ctrl, step count)."""
        return self._sim.get_state()

    def set_state(self, state: dict[str, Any]) -> np.ndarray:
        """Restore :meth:`get_state` output (switching maze if needed); return the observation."""
        self._sim.set_state(state)
        return self._sim.observation()

    # -- diagnostics
    @property
    def maze(self) -> Maze:
        return load_mazes()[self._sim.maze]

    def pose(self) -> tuple[float, float, float]:
        """True (x, y, yaw); never part of the observation."""
        return self._sim.pose()


def _make_renderer(model: Any, size: int = 480) -> Any:
    return mujoco.Renderer(model, height=size, width=size)


# ---------------------------------------------------------------------------------- batched
class MazeBotVectorEnv:
    """``num_envs`` Maze-bot copies (one MjData per copy and maze) stepped in one call.

    :meth:`step` advances masked copies by one agent step; :meth:`run_commands` advances
    copies by a whole constant command (a skill's execution) in one call, reading the LIDAR
    only at the end, with bitwise the same result.

    ``strategy`` picks how the copies are advanced: ``"loop"`` (plain Python loop),
    ``"threads"`` (a thread pool; MuJoCo releases the GIL while stepping) or ``"rollout"``
    (``mujoco.rollout`` over per-copy models). ``benchmarks/bench_maze_bot.py`` and
    ``benchmarks/bench_maze_physics.py`` measure them; the default, ``loop``, is the fastest
    for one process on one core. ``loop`` and ``threads`` give bitwise identical results;
    ``rollout`` agrees up to the solver tolerance (it does not return the solver warm start).
    """

    def __init__(
        self,
        num_envs: int,
        seed: int | None = None,
        *,
        lidar_rays: int = 16,
        frame_skip: int | None = None,
        discrete_actions: bool = False,
        max_episode_steps: int | None = None,
        strategy: BatchStrategy = "loop",
        num_threads: int | None = None,
        mazes: list[int] | None = None,
        timestep: float | None = None,
        step_penalty: float = STEP_PENALTY,
        robot: Robot = "wheels",
    ):
        frame_skip, timestep = _set_robot(self, robot, frame_skip, timestep, step_penalty)
        if num_envs < 1:
            raise ValueError(f"num_envs must be >= 1, not {num_envs}")
        if strategy not in ("loop", "threads", "rollout"):
            raise ValueError(f"strategy must be 'loop', 'threads' or 'rollout', not {strategy!r}")
        if strategy == "rollout" and robot != "wheels":
            raise ValueError(
                "strategy 'rollout' needs robot='wheels': the planar robot sets its velocities "
                "before every substep, which mujoco.rollout cannot do; use 'loop' or 'threads'"
            )
        self.num_envs = int(num_envs)
        self.strategy = strategy
        _configure(self, lidar_rays, frame_skip, discrete_actions, max_episode_steps, mazes)
        self._copies = [
            _make_copy(robot, self.lidar_rays, timestep) for _ in range(self.num_envs)
        ]
        self._obs = np.ones((self.num_envs, self.lidar_rays), dtype=np.float32)
        self._pool: ThreadPoolExecutor | None = None
        self._num_threads = num_threads
        self._rollout: Any = None
        self.seed(seed)
        self.reset_at(np.arange(self.num_envs))

    def seed(self, seed: int | None) -> None:
        """Seed the maze choice of future resets."""
        self._rng = np.random.default_rng(seed)

    def reset_at(self, indices: np.ndarray) -> np.ndarray:
        indices = np.asarray(indices, dtype=np.int64).reshape(-1)
        for i in indices:
            copy = self._copies[i]
            copy.reset(self.mazes[int(self._rng.integers(len(self.mazes)))])
            self._obs[i] = copy.observation()
        return self._obs[indices].copy()

    def step(
        self, actions: np.ndarray, mask: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        actions = np.asarray(actions)
        if actions.shape[0] != self.num_envs:
            raise ValueError(
                f"actions must have one row per copy ({self.num_envs}), not shape {actions.shape}"
            )
        active = (
            np.arange(self.num_envs)
            if mask is None
            else np.flatnonzero(np.asarray(mask, dtype=bool))
        )
        ctrl = _action_to_ctrl(actions.reshape(self.num_envs, 2), self.discrete_actions)
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        terminated = np.zeros(self.num_envs, dtype=bool)
        if active.size:
            self._advance(active, ctrl)
        for i in active:
            copy = self._copies[i]
            self._obs[i] = copy.observation()
            terminated[i] = copy.at_goal()
            rewards[i] = GOAL_REWARD if terminated[i] else self.step_penalty
        return self._obs.copy(), rewards, terminated

    def _advance(self, active: np.ndarray, ctrl: np.ndarray) -> None:
        if self.strategy == "loop" or active.size == 1:
            for i in active:
                self._copies[i].step(ctrl[i], self.frame_skip)
        elif self.strategy == "threads":
            self._advance_threads(active, ctrl)
        else:
            self._advance_rollout(active, ctrl)

    def _advance_threads(self, active: np.ndarray, ctrl: np.ndarray) -> None:
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self._threads())
        chunks = np.array_split(active, min(self._threads(), active.size))

        def run(chunk: np.ndarray) -> None:
            for i in chunk:
                self._copies[i].step(ctrl[i], self.frame_skip)

        for future in [self._pool.submit(run, c) for c in chunks]:
            future.result()

    def _advance_rollout(self, active: np.ndarray, ctrl: np.ndarray) -> None:
        """One ``mujoco.rollout`` call over the active copies (one model per copy)."""
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        copies = [self._copies[i] for i in active]
        control = np.repeat(ctrl[active][:, None, :], self.frame_skip, axis=1)
        state = self._rollout_from_now(copies, control)
        # rollout runs the same mj_step substeps as _Copy.step, but it does not return the
        # solver warm start of its last substep, so later steps differ by solver tolerance
        for row, c in enumerate(copies):
            mujoco.mj_setState(c.model, c.data, state[row, -1], spec)
            c.data.ctrl[:] = ctrl[active[row]]
            c.elapsed += 1
            c.sense()

    def _rollout_from_now(self, copies: list, control: np.ndarray) -> np.ndarray:
        """``mujoco.rollout`` of ``copies`` from their current states (and solver warm starts)
        under ``control`` (copies, substeps, nu): the full-physics state after every substep."""
        from mujoco import rollout

        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        models = [c.physics for c in copies]
        initial = np.empty((len(copies), mujoco.mj_stateSize(models[0], spec)))
        warm = np.empty((len(copies), models[0].nv))
        for row, c in enumerate(copies):
            mujoco.mj_getState(c.model, c.data, initial[row], spec)
            warm[row] = c.data.qacc_warmstart
        if self._rollout is None:
            threads = self._threads()
            self._rollout = rollout.Rollout(nthread=threads)
            self._rollout_datas = [mujoco.MjData(models[0]) for _ in range(threads)]
        state, _ = self._rollout.rollout(
            models, self._rollout_datas, initial, control, initial_warmstart=warm
        )
        return state

    def _threads(self) -> int:
        import os

        return int(self._num_threads or os.cpu_count() or 1)

    # -- whole commands in one call (skills' ``run``)
    def run_commands(
        self, slots: np.ndarray, actions: np.ndarray, n_steps: np.ndarray | int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance copy ``slots[j]`` by up to ``n_steps[j]`` agent steps of the constant action
        ``actions[j]`` (a row in :meth:`step`'s format), stopping it early when it reaches the
        goal (tested after every agent step, as :meth:`step` does).

        Returns ``(steps, rewards, terminated)``: the agent steps taken (int64), the sum of the
        per-step rewards exactly as :meth:`step` reports them (float64, summed in step order)
        and whether the copy terminated. Afterwards :meth:`observations` and :meth:`get_state`
        of those copies hold the end observations and states; other copies are untouched.
        The LIDAR is read only once per copy, at its end (reading it never changes the future).

        With the ``loop`` and ``threads`` strategies the result is bitwise the same as calling
        ``step(actions, mask)`` ``n_steps`` times with a mask of the copies still running;
        ``rollout`` agrees up to the solver tolerance (``mujoco.rollout`` does not hand back
        the solver warm start).
        """
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        k = slots.size
        n = np.broadcast_to(np.asarray(n_steps, dtype=np.int64), (k,)).copy()
        steps = np.zeros(k, dtype=np.int64)
        rewards = np.zeros(k, dtype=np.float64)
        terminated = np.zeros(k, dtype=bool)
        if k == 0:
            return steps, rewards, terminated
        if slots.min() < 0 or slots.max() >= self.num_envs or np.unique(slots).size != k:
            raise ValueError(
                f"slots must be distinct copy indices in [0, {self.num_envs - 1}], got {slots}"
            )
        if n.min() < 0:
            raise ValueError(f"n_steps must be >= 0 agent steps, got {n}")
        actions = np.asarray(actions)
        if actions.shape[0] != k:
            raise ValueError(
                f"actions must have one row per slot ({k}), not shape {actions.shape}"
            )
        ctrl = _action_to_ctrl(actions.reshape(k, 2), self.discrete_actions)
        todo = np.flatnonzero(n > 0)
        if self.strategy == "loop" or todo.size <= 1:
            self._run_rows(todo, slots, ctrl, n, steps, rewards, terminated)
        elif self.strategy == "threads":
            if self._pool is None:
                self._pool = ThreadPoolExecutor(self._threads())
            chunks = np.array_split(todo, min(self._threads(), todo.size))
            futures = [
                self._pool.submit(self._run_rows, c, slots, ctrl, n, steps, rewards, terminated)
                for c in chunks
            ]
            for future in futures:
                future.result()
        else:
            self._run_rollout(todo, slots, ctrl, n, steps, rewards, terminated)
        return steps, rewards, terminated

    def _run_rows(self, rows, slots, ctrl, n, steps, rewards, terminated) -> None:
        """The loop strategy of :meth:`run_commands` for entries ``rows``."""
        fs = self.frame_skip
        penalty = float(np.float32(self.step_penalty))  # what step() reports, as float64
        goal = float(np.float32(GOAL_REWARD))
        for j in rows:
            i = slots[j]
            copy = self._copies[i]
            total, t, limit, done = 0.0, 0, int(n[j]), False
            while t < limit:
                copy.advance(ctrl[j], fs)
                t += 1
                if copy.at_goal():
                    total += goal
                    done = True
                    break
                total += penalty
            copy.sense()
            self._obs[i] = copy.observation()
            steps[j], rewards[j], terminated[j] = t, total, done

    def _run_rollout(self, rows, slots, ctrl, n, steps, rewards, terminated) -> None:
        """The rollout strategy of :meth:`run_commands`: one ``mujoco.rollout`` call over
        the longest command; each copy then takes the state of its last agent step."""
        spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        fs = self.frame_skip
        copies = [self._copies[slots[j]] for j in rows]
        horizon = int(n[rows].max()) * fs
        control = np.repeat(ctrl[rows][:, None, :], horizon, axis=1)
        state = self._rollout_from_now(copies, control)
        x_at = mujoco.mj_stateSize(copies[0].physics, mujoco.mjtState.mjSTATE_TIME)  # qpos[0]
        penalty = float(np.float32(self.step_penalty))
        goal = float(np.float32(GOAL_REWARD))
        for r, (j, c) in enumerate(zip(rows, copies)):
            ends = state[r, fs - 1 : int(n[j]) * fs : fs]  # state after every agent step
            tiles_r = np.floor(c._rows - ends[:, x_at + 1] / TILE)
            tiles_c = np.floor(ends[:, x_at] / TILE)
            hit = np.flatnonzero((tiles_r == c._goal[0]) & (tiles_c == c._goal[1]))
            t = int(hit[0]) + 1 if hit.size else int(n[j])
            total = 0.0
            for _ in range(t - 1 if hit.size else t):
                total += penalty
            if hit.size:
                total += goal
            mujoco.mj_setState(c.model, c.data, ends[t - 1], spec)
            c.data.ctrl[:] = ctrl[j]
            c.elapsed += t
            c.sense()
            self._obs[slots[j]] = c.observation()
            steps[j], rewards[j], terminated[j] = t, total, bool(hit.size)

    def observations(self) -> np.ndarray:
        return self._obs.copy()

    def get_state(self, index: int) -> dict[str, Any]:
        return self._copies[index].get_state()

    def set_state(self, index: int, state: dict[str, Any]) -> np.ndarray:
        copy = self._copies[index]
        copy.set_state(state)
        self._obs[index] = copy.observation()
        return self._obs[index].copy()

    # -- diagnostics (never observations)
    def poses(self) -> np.ndarray:
        """True (x, y, yaw) of every copy, shape (num_envs, 3)."""
        return np.array([c.pose() for c in self._copies])

    def maze_indices(self) -> np.ndarray:
        return np.array([c.maze for c in self._copies])

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        if self._rollout is not None:
            self._rollout.close()
            self._rollout = None


# -------------------------------------------------------------------------------- plotting
def plot_trajectory(
    positions: np.ndarray | list, maze_index: int, path: str | Path, title: str | None = None
) -> Path:
    """Draw a robot path (``info["position"]`` rows) over maze ``maze_index``; write a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    maze = load_mazes()[maze_index]
    xy = np.asarray(positions, dtype=float).reshape(-1, 2)
    fig, ax = plt.subplots(figsize=(0.5 * maze.cols + 1, 0.5 * maze.rows + 1))
    for x, y, hx, hy in wall_boxes(maze):
        ax.add_patch(Rectangle((x - hx, y - hy), 2 * hx, 2 * hy, color="#59667f"))
    for (row, col), colour, label in ((maze.start, "#3060d0", "S"), (maze.goal, "#20b040", "G")):
        cx, cy = maze.tile_center(row, col)
        ax.add_patch(Rectangle((cx - TILE / 2, cy - TILE / 2), TILE, TILE, color=colour, alpha=0.3))
        ax.text(cx, cy, label, ha="center", va="center", fontsize=9)
    if len(xy):
        ax.plot(xy[:, 0], xy[:, 1], "-", color="#d04020", lw=1.5)
        ax.plot(xy[0, 0], xy[0, 1], "o", color="#d04020", ms=4)
        ax.plot(xy[-1, 0], xy[-1, 1], "x", color="#d04020", ms=6)
    t = TILE / 2
    ax.set_xlim(-t, maze.cols * TILE + t)
    ax.set_ylim(-t, maze.rows * TILE + t)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title or f"Maze-bot, maze {maze_index}")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)
    return path
