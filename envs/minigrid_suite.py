"""MiniGrid's DoorKey as an env suite: a third-party environment with hand-written options.

The task is ``minigrid.envs.DoorKeyEnv`` from the ``minigrid`` package (``pip install
'asa-plugin[minigrid]'``), unchanged: a square room split by a wall with a locked door, a key
on the agent's side, the goal in the bottom-right corner, MiniGrid's seven primitive actions
and its reward ``1 - 0.9 * steps / max_steps`` on reaching the goal. Every episode is a new
layout from MiniGrid's own generator, seeded from the batch's generator.

**The options and the missing one.** The agent chooses among four hand-written options over
MiniGrid's primitive actions:

* ``unlock``: walk a shortest path to face the key, pick it up, walk to face the door, open it
  (stops once the door is open; one no-op step when it already is);
* ``forward``: walk straight ahead until the tile in front is not free (a wall, the closed door,
  the key) or the goal is reached;
* ``turn_left`` and ``turn_right``: one turn each.

The option that walks to the goal, ``to_goal``, is missing. Once ``unlock`` has opened the
door the agent faces it from the left room, and the goal is reached with ``forward`` (through
the door to the east wall), ``turn_right``, ``forward`` (south to the corner): the recurring
sequence ASA should detect, and whose end (the goal tile, facing south) the new skill learns
to reach. The hand-written ``to_goal`` is the ``ideal`` reference skill; ``bad`` takes random
turns and steps.

**Why this task and these options.** The missing option must be worked around by the *same*
sequence of options in every episode, while nothing else in the episode forms a longer or
rarer recurring sequence (the trie detector ranks by ``C / C_H`` and prefers long sequences
of rare options). Object-centred options for every subgoal (go to the key, pick up, go to the
door, toggle) make the whole episode one fixed chain, whose most surprising window is the
beginning of the task, not a missing option. Egocentric moves alone make the key and the door
a navigation problem a high level does not learn in a few minutes. Here the first half of the
task is one option, ``unlock``, whose executions are long (about 10 primitive steps on the 8x8
grid): with ``skill_cap`` 12 and the detector's ``max_duration: t_max``, every sequence that
contains ``unlock`` is longer than a skill may take and is left out, and ``forward,
turn_right, forward`` (3 to 10 steps) is the best candidate. Its end is reachable exactly in
the suite's observation: position, direction, and flags that the sequence does not change.

**The observation** (float32, 10 numbers) is the low-dimensional state the skill reward and
the options read: ``[x, y, direction, carrying, door_open, door_locked, key_x, key_y, door_x,
door_y]`` (MiniGrid's coordinates, x to the east, y to the south; direction 0 east, 1 south,
2 west, 3 north; the key's position is ``(0, 0)`` while it is carried). MiniGrid's own
egocentric image is not computed (the copies' ``gen_obs`` is replaced by a no-op): it cost
about 250 us of the 260 us of a primitive step. Together with the grid's size these numbers
determine the DoorKey layout, so the options plan their paths from the observation alone.

**The state** of a copy is plain data: MiniGrid's ``Grid.encode()`` (a ``(size, size, 3)``
uint8 array; the door's open/closed/locked state and the key's place are in it), the agent's
position and direction, the carried object's encoding and the step count (MiniGrid's reward
depends on it). ``set_state`` rebuilds the grid with ``Grid.decode``. DoorKey draws random
numbers only when it generates a layout (in ``reset``), from a seed the batch's generator
``rng`` draws, so the copies' own generators need no saving.

Speed, measured with :func:`benchmark` (random actions, resets included): a vector env of 64
copies stepped 53,000 primitive steps per second on one core of a machine at load 4 (17,000 at
load 6). In ``asa run examples/minigrid.yaml`` the hierarchy sampler, options included, took
329,120 primitive steps in 36.6 s of sampling (9,000 per second, load 4).
"""

from __future__ import annotations

import functools
import time
from collections import deque
from typing import Any

import gymnasium as gym
import numpy as np

from asa_plugin.envs import MINIGRID_DOORKEY_ID
from asa_plugin.envs.minigrid_params import MiniGridDoorKeySuiteParams
from asa_plugin.storage.plain_data import checkpointable
from asa_plugin.training.stop_functions import FixedDuration, Predicate, StopFunctionBase

INSTALL_HINT = "pip install 'asa-plugin[minigrid]'"

# MiniGrid's primitive actions
LEFT, RIGHT, FORWARD, PICKUP, DROP, TOGGLE, DONE = range(7)
#: (dx, dy) of the directions east, south, west, north (MiniGrid's DIR_TO_VEC)
DIR_VEC = ((1, 0), (0, 1), (-1, 0), (0, -1))
#: the observation's entries
X, Y, DIR, CARRYING, DOOR_OPEN, DOOR_LOCKED, KEY_X, KEY_Y, DOOR_X, DOOR_Y = range(10)
OBS_SIZE = 10
OBS_NAMES = ("x", "y", "direction", "carrying", "door_open", "door_locked", "key_x", "key_y",
             "door_x", "door_y")
#: what a navigation table holds besides actions
ARRIVED, UNREACHABLE = -1, -2
BAD_STEPS = 4


def _require_minigrid() -> None:
    try:
        import minigrid  # noqa: F401
    except ImportError:
        raise ImportError(
            f"the env {MINIGRID_DOORKEY_ID} needs the minigrid package, which is not "
            f"installed: {INSTALL_HINT}"
        ) from None


def _no_image() -> None:
    """Stands in for a copy's ``gen_obs``: the suite computes its own observation."""
    return


# --------------------------------------------------------------------------------------------
# Layout and navigation, from the observation
# --------------------------------------------------------------------------------------------


def _ints(row: np.ndarray) -> tuple[int, ...]:
    return tuple(int(v) for v in np.rint(row))


def walkable(size: int, door_x: int, door_y: int, door_open: int, key_x: int, key_y: int,
             carrying: int) -> np.ndarray:
    """Bool ``(size, size)`` indexed ``[x, y]``: the tiles the agent can stand on (DoorKey's
    outer walls and dividing wall, the door when open, not the key on the floor)."""
    free = np.zeros((size, size), dtype=bool)
    free[1:-1, 1:-1] = True
    free[door_x, :] = False
    free[door_x, door_y] = bool(door_open)
    if not carrying and key_x > 0:
        free[key_x, key_y] = False
    return free


@functools.lru_cache(maxsize=4096)
def navigation(size: int, layout: tuple[int, ...], mode: str, tx: int, ty: int) -> np.ndarray:
    """Shortest-path table ``(size, size, 4) -> action`` over MiniGrid's turns and forward.

    ``layout`` is ``(door_x, door_y, door_open, key_x, key_y, carrying)``; ``mode`` is
    ``"face"`` (stand next to ``(tx, ty)`` facing it) or ``"on"`` (stand on it). Entries are
    :data:`ARRIVED` at the target poses, :data:`UNREACHABLE` where no path leads there, else the
    first action of a shortest path (forward preferred to turns on ties)."""
    free = walkable(size, *layout)
    dist = np.full((size, size, 4), -1, dtype=np.int64)
    queue: deque[tuple[int, int, int]] = deque()
    for x in range(size):
        for y in range(size):
            if not free[x, y]:
                continue
            for d, (dx, dy) in enumerate(DIR_VEC):
                hit = (x + dx, y + dy) == (tx, ty) if mode == "face" else (x, y) == (tx, ty)
                if hit:
                    dist[x, y, d] = 0
                    queue.append((x, y, d))
    while queue:  # backwards from the targets
        x, y, d = queue.popleft()
        dx, dy = DIR_VEC[d]
        before = [(x, y, (d + 1) % 4), (x, y, (d - 1) % 4), (x - dx, y - dy, d)]
        for bx, by, bd in before:
            if free[bx, by] and dist[bx, by, bd] < 0:
                dist[bx, by, bd] = dist[x, y, d] + 1
                queue.append((bx, by, bd))
    table = np.full((size, size, 4), UNREACHABLE, dtype=np.int64)
    for x in range(size):
        for y in range(size):
            for d in range(4):
                here = dist[x, y, d]
                if not free[x, y] or here < 0:
                    continue
                if here == 0:
                    table[x, y, d] = ARRIVED
                    continue
                dx, dy = DIR_VEC[d]
                ahead = (x + dx, y + dy) if free[x + dx, y + dy] else (x, y)
                for action, (nx, ny, nd) in ((FORWARD, (*ahead, d)), (LEFT, (x, y, (d - 1) % 4)),
                                             (RIGHT, (x, y, (d + 1) % 4))):
                    if dist[nx, ny, nd] == here - 1:
                        table[x, y, d] = action
                        break
    table.setflags(write=False)
    return table


def _layout(o: tuple[int, ...]) -> tuple[int, ...]:
    return (o[DOOR_X], o[DOOR_Y], o[DOOR_OPEN], o[KEY_X], o[KEY_Y], o[CARRYING])


def _toward(size: int, o: tuple[int, ...], mode: str, tx: int, ty: int) -> int:
    return int(navigation(size, _layout(o), mode, tx, ty)[o[X], o[Y], o[DIR]])


# --------------------------------------------------------------------------------------------
# Predicates and stop functions
# --------------------------------------------------------------------------------------------


def _rows(observations: np.ndarray) -> np.ndarray:
    obs = np.asarray(observations)
    return obs[None, :] if obs.ndim == 1 else obs


@checkpointable
def door_open(observations: np.ndarray) -> np.ndarray:
    """Bool ``(k,)``: the door is open."""
    return _rows(observations)[:, DOOR_OPEN] > 0.5


@checkpointable
def carrying_key(observations: np.ndarray) -> np.ndarray:
    """Bool ``(k,)``: the agent carries the key."""
    return _rows(observations)[:, CARRYING] > 0.5


class AheadBlocked(StopFunctionBase):
    """Stop when the tile in front of the agent is not free (``forward``'s stop)."""

    def __init__(self, size: int):
        super().__init__()
        self.size = int(size)

    def should_stop(self, observations, steps, slots):
        out = np.zeros(len(_rows(observations)), dtype=bool)
        for j, row in enumerate(_rows(observations)):
            o = _ints(row)
            dx, dy = DIR_VEC[o[DIR]]
            out[j] = not walkable(self.size, *_layout(o))[o[X] + dx, o[Y] + dy]
        return out

    def __repr__(self) -> str:
        return f"AheadBlocked(size={self.size})"


class OnGoalOrStuck(StopFunctionBase):
    """Stop on the goal tile or where no path leads to it (``to_goal``'s stop)."""

    def __init__(self, size: int):
        super().__init__()
        self.size = int(size)

    def should_stop(self, observations, steps, slots):
        goal = self.size - 2
        return np.array([_toward(self.size, o, "on", goal, goal) in (ARRIVED, UNREACHABLE)
                         for o in map(_ints, _rows(observations))], dtype=bool)

    def __repr__(self) -> str:
        return f"OnGoalOrStuck(size={self.size})"


# --------------------------------------------------------------------------------------------
# Options
# --------------------------------------------------------------------------------------------


@checkpointable
class MiniGridOption:
    """Shared plumbing: ``reset``/``begin`` forward to the stop function."""

    def __init__(self, name: str, size: int, stop_function: Any):
        self.name = name
        self.size = int(size)
        self.stop_function = stop_function

    def reset(self, num_slots: int, rng: np.random.Generator) -> None:
        self.rng = rng
        self.stop_function.reset(num_slots, rng)

    def begin(self, slots: np.ndarray, start_observations: np.ndarray) -> None:
        self.stop_function.begin(slots, start_observations)

    def act(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        return np.array([self.action(o) for o in map(_ints, _rows(observations))],
                        dtype=np.int64)

    def action(self, o: tuple[int, ...]) -> int:
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, size={self.size})"


class PrimitiveOption(MiniGridOption):
    """One primitive action, once (``turn_left``, ``turn_right``)."""

    def __init__(self, name: str, size: int, primitive: int):
        super().__init__(name, size, FixedDuration(1))
        self.primitive = int(primitive)

    def action(self, o):
        return self.primitive


class ForwardOption(MiniGridOption):
    """Walk straight ahead until the tile in front is not free (at least one step)."""

    def __init__(self, size: int):
        super().__init__("forward", size, AheadBlocked(size))

    def action(self, o):
        return FORWARD


class UnlockOption(MiniGridOption):
    """Fetch the key and open the door: face the key, pick it up, face the door, toggle it.

    Stops once the door is open (one no-op step if it already is); without a path it waits
    (no-op steps) until the skill cap ends it."""

    def __init__(self, size: int):
        super().__init__("unlock", size, Predicate(door_open, "door_open"))

    def action(self, o):
        if o[DOOR_OPEN]:
            return DONE
        if o[DOOR_LOCKED] and not o[CARRYING]:
            step = _toward(self.size, o, "face", o[KEY_X], o[KEY_Y])
            return PICKUP if step == ARRIVED else DONE if step == UNREACHABLE else step
        step = _toward(self.size, o, "face", o[DOOR_X], o[DOOR_Y])
        return TOGGLE if step == ARRIVED else DONE if step == UNREACHABLE else step


class ToGoalOption(MiniGridOption):
    """The missing option, hand-written: walk a shortest path onto the goal."""

    def __init__(self, size: int, name: str = "ideal"):
        super().__init__(name, size, OnGoalOrStuck(size))

    def action(self, o):
        goal = self.size - 2
        step = _toward(self.size, o, "on", goal, goal)
        return DONE if step in (ARRIVED, UNREACHABLE) else step


class RandomOption(MiniGridOption):
    """Random turns and forward steps for :data:`BAD_STEPS` steps (the ``bad`` reference),
    drawn from the generator the sampler gives in ``reset``."""

    def __init__(self, size: int, name: str = "bad", steps: int = BAD_STEPS):
        super().__init__(name, size, FixedDuration(steps))
        self.rng = np.random.default_rng(0)

    def act(self, observations, steps, slots):
        return self.rng.integers(0, 3, size=len(slots)).astype(np.int64)  # left, right, forward


def options(size: int) -> list[MiniGridOption]:
    """Fresh instances of the agent's options in high-level action order."""
    return [UnlockOption(size), ForwardOption(size), PrimitiveOption("turn_left", size, LEFT),
            PrimitiveOption("turn_right", size, RIGHT)]


# --------------------------------------------------------------------------------------------
# The vector env and the single env
# --------------------------------------------------------------------------------------------


class MiniGridDoorKeyVectorEnv:
    """``num_envs`` copies of MiniGrid's ``DoorKeyEnv`` (a list of envs) as a ``VectorEnv``:
    masked steps, no auto-reset, plain-data states."""

    def __init__(self, num_envs: int, size: int = 8, max_steps: int | None = None,
                 seed: int | None = None):
        _require_minigrid()
        from minigrid.envs.doorkey import DoorKeyEnv

        self.num_envs, self.size = int(num_envs), int(size)
        kwargs = {} if max_steps is None else {"max_steps": int(max_steps)}
        self.envs = [DoorKeyEnv(size=self.size, **kwargs) for _ in range(self.num_envs)]
        for env in self.envs:
            env.gen_obs = _no_image  # the egocentric image is not used (see the module doc)
        high = np.array([size - 1, size - 1, 3, 1, 1, 1, size - 1, size - 1, size - 1, size - 1],
                        dtype=np.float32)
        self.observation_space = gym.spaces.Box(np.zeros(OBS_SIZE, np.float32), high,
                                                dtype=np.float32)
        self.action_space = gym.spaces.Discrete(7)
        # every random draw of every copy comes from this generator (saved by the sampler)
        self.rng = np.random.default_rng(seed)
        self._obs = np.zeros((self.num_envs, OBS_SIZE), dtype=np.float32)
        self._codes: list[np.ndarray | None] = [None] * self.num_envs  # Grid.encode() cache
        self._doors = [(0, 0)] * self.num_envs
        self.reset_at(np.arange(self.num_envs))

    def seed(self, seed: int | None) -> None:
        self.rng = np.random.default_rng(seed)

    def reset_at(self, indices: np.ndarray) -> np.ndarray:
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        for i in idx.tolist():
            self.envs[i].reset(seed=int(self.rng.integers(2**31 - 1)))
            self._codes[i] = None
            self._update(i, rescan=True)
        return self._obs[idx].copy()

    def _update(self, i: int, rescan: bool) -> None:
        env, row = self.envs[i], self._obs[i]
        if rescan:  # the door's and the key's tiles
            width = env.grid.width
            row[KEY_X] = row[KEY_Y] = 0.0
            for cell, obj in enumerate(env.grid.grid):
                if obj is None:
                    continue
                if obj.type == "door":
                    self._doors[i] = (cell % width, cell // width)
                elif obj.type == "key":
                    row[KEY_X], row[KEY_Y] = cell % width, cell // width
            row[DOOR_X], row[DOOR_Y] = self._doors[i]
            door = env.grid.get(*self._doors[i])
            row[DOOR_OPEN] = float(door is not None and door.is_open)
            row[DOOR_LOCKED] = float(door is not None and door.is_locked)
            row[CARRYING] = float(env.carrying is not None)
        row[X], row[Y] = env.agent_pos
        row[DIR] = env.agent_dir

    def step(self, actions: np.ndarray, mask: np.ndarray | None = None):
        moving = np.ones(self.num_envs, bool) if mask is None else np.asarray(mask, dtype=bool)
        acts = np.asarray(actions).reshape(self.num_envs, -1)[:, 0].astype(np.int64)
        rewards = np.zeros(self.num_envs, dtype=np.float64)
        terminated = np.zeros(self.num_envs, dtype=bool)
        for i in np.flatnonzero(moving).tolist():
            a = int(acts[i])
            _, reward, done, _, _ = self.envs[i].step(a)
            rewards[i], terminated[i] = float(reward), bool(done)
            changes_grid = a in (PICKUP, DROP, TOGGLE)
            if changes_grid:
                self._codes[i] = None
            self._update(i, rescan=changes_grid)
        return self._obs.copy(), rewards, terminated

    def observations(self) -> np.ndarray:
        return self._obs.copy()

    def get_state(self, index: int) -> dict[str, Any]:
        env = self.envs[index]
        code = self._codes[index]
        if code is None:
            code = self._codes[index] = env.grid.encode()
        carried = [] if env.carrying is None else [int(v) for v in env.carrying.encode()]
        return {"grid": code.copy(), "agent": [int(env.agent_pos[0]), int(env.agent_pos[1]),
                                               int(env.agent_dir)],
                "carrying": carried, "step_count": int(env.step_count)}

    def get_states(self, indices: np.ndarray) -> list[dict[str, Any]]:
        return [self.get_state(i) for i in np.asarray(indices).reshape(-1).tolist()]

    def set_state(self, index: int, state: dict[str, Any]) -> np.ndarray:
        from minigrid.core.grid import Grid
        from minigrid.core.world_object import WorldObj

        code = np.asarray(state["grid"], dtype=np.uint8) if isinstance(state, dict) else None
        if code is None or code.shape != (self.size, self.size, 3):
            raise ValueError(
                f"{MINIGRID_DOORKEY_ID} state: expected a dict with 'grid' of shape "
                f"({self.size}, {self.size}, 3) (Grid.encode() of a size-{self.size} DoorKey), "
                f"'agent', 'carrying' and 'step_count', as get_state returns"
            )
        env = self.envs[index]
        env.grid, _ = Grid.decode(code)
        x, y, d = (int(v) for v in state["agent"])
        env.agent_pos, env.agent_dir = (x, y), d
        env.carrying = WorldObj.decode(*state["carrying"]) if len(state["carrying"]) else None
        env.step_count = int(state["step_count"])
        self._codes[index] = code.copy()
        self._update(index, rescan=True)
        return self._obs[index].copy()


class MiniGridDoorKeyEnv(gym.Env):
    """One copy as a gymnasium env with ``get_state``/``set_state`` (what ``make_env`` gives;
    also ``gymnasium.make("asa/MiniGridDoorKey-v0")``)."""

    def __init__(self, size: int = 8, max_steps: int | None = None):
        self.copies = MiniGridDoorKeyVectorEnv(1, size, max_steps)
        self.observation_space = self.copies.observation_space
        self.action_space = self.copies.action_space

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is not None:
            self.copies.seed(seed)
        return self.copies.reset_at(np.arange(1))[0], {}

    def step(self, action):
        obs, reward, terminated = self.copies.step(np.array([action]))
        return obs[0], float(reward[0]), bool(terminated[0]), False, {}

    def get_state(self) -> dict[str, Any]:
        return self.copies.get_state(0)

    def set_state(self, state: dict[str, Any]) -> np.ndarray:
        return self.copies.set_state(0, state)


# --------------------------------------------------------------------------------------------
# The suite
# --------------------------------------------------------------------------------------------


class MiniGridDoorKeySuite:
    """MiniGrid's DoorKey with four options and no ``to_goal`` (``EnvSuite``).

    Attributes:
        env_id: ``asa/MiniGridDoorKey-v0``.
        skill_cap: primitive-step cap of a skill execution (applied by the hierarchy).
        decision_reward: ``-decision_cost``, added to every high-level step that does not end
            the episode.
        predicates: ``door_open`` and ``carrying_key``, for ``predicate`` stop functions.
    """

    env_id = MINIGRID_DOORKEY_ID

    def __init__(self, **params: Any):
        _require_minigrid()  # a clear message when asa-plugin[minigrid] is not installed
        p = MiniGridDoorKeySuiteParams(**params)
        self.params = p
        self.skill_cap = p.skill_cap
        self.decision_reward = -p.decision_cost
        self.predicates = {"door_open": door_open, "carrying_key": carrying_key}

    def make_vector_env(self, num_envs: int, seed: int | None = None) -> MiniGridDoorKeyVectorEnv:
        return MiniGridDoorKeyVectorEnv(num_envs, self.params.size, self.params.max_steps, seed)

    def make_env(self) -> MiniGridDoorKeyEnv:
        return MiniGridDoorKeyEnv(self.params.size, self.params.max_steps)

    def skills(self) -> list[MiniGridOption]:
        """Fresh ``unlock``, ``forward``, ``turn_left``, ``turn_right``."""
        return options(self.params.size)

    def reference_skills(self) -> dict[str, MiniGridOption]:
        """``{"ideal": the missing to_goal, "bad": random turns and steps}``."""
        return {"ideal": ToGoalOption(self.params.size), "bad": RandomOption(self.params.size)}

    def __repr__(self) -> str:
        return f"MiniGridDoorKeySuite({self.params.model_dump()})"


def benchmark(num_envs: int = 64, steps: int = 2000, seed: int = 0) -> float:
    """Primitive steps per second of a vector env stepping random actions, resets included."""
    env = MiniGridDoorKeyVectorEnv(num_envs, seed=seed)
    rng = np.random.default_rng(seed)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, done = env.step(rng.integers(0, 7, size=num_envs))
        if done.any():
            env.reset_at(np.flatnonzero(done))
    return num_envs * steps / (time.perf_counter() - start)
