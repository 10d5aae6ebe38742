"""The Coin-gatherer's pre-trained skill sets and the reference skills, fully vectorised.

The paper's hierarchy for Coin-gatherer consists of skills that reach regions of the map plus
four step skills. Every skill here is hand-made and looks its action up per tile, so a whole
execution runs in one compiled call (``run``, see :meth:`~asa_plugin.envs.coin_gatherer.
CoinGathererVectorEnv.run_table`) as well as tick by tick (``act`` + ``stop_function``), with the
same transitions. Two sets of region skills (suite parameter ``skills``):

* ``original`` (the default): the crude walkers of the paper's original experiment. Each tick,
  with ``d = target - position``, the *primary* move is one tile along the axis with the larger
  ``|d|`` (rows win ties) in the sign of ``d``, the *secondary* one tile along the other axis
  (none if ``d`` is 0 there); if the primary move would leave the map or enter a wall and a
  secondary move exists, the walker takes the secondary one; on the target tile itself it moves
  north. It stops on reaching the target, when its last move did not change the position
  (blocked), or at the skill cap. Walls make these walkers fail from many tiles: that crudeness
  is the gap the paper's agent works around and ASA closes.
* ``shortest_path``: walk a breadth-first shortest path (a greedy table over the distance field,
  ties broken N, E, S, W) and stop on arrival; executed on its own target it steps off and back.

A *step skill* repeats one atomic action for 7 steps, stopping early when blocked. The 13 region
skills come first, then the step skills N, E, S, W (17 skills). The two regions of the
bottom-right room (rows 31-44, cols 42-67, with the drop-off area) are deliberately missing, as
in the paper. The reference skills for the skill-quality experiment are ``ideal`` (a walker of
the set's own kind towards (43, 54) in the drop-off area, stopping on entering it) and ``bad``
(uniformly random moves for 25 steps, drawn when the execution begins).
"""

from __future__ import annotations

import functools
from collections import deque
from typing import Any

import numpy as np

from asa_plugin.envs import COIN_GATHERER_ID
from asa_plugin.envs.coin_gatherer import (
    ACTION_NAMES,
    MOVES,
    N_ACTIONS,
    CoinGathererEnv,
    CoinGathererMap,
    CoinGathererVectorEnv,
    load_map,
    plot_heatmap,
)
from asa_plugin.envs.coin_gatherer_params import STEP_LENGTH, CoinGathererSuiteParams
from asa_plugin.storage.plain_data import checkpointable
from asa_plugin.training.stop_functions import StopFunctionBase

#: Targets of the 13 region skills, in high-level action order.
REGION_TARGETS: tuple[tuple[int, int], ...] = (
    (6, 5), (6, 18), (6, 33), (6, 47), (6, 61),
    (21, 5), (21, 18), (21, 33), (21, 47), (21, 61),
    (37, 5), (37, 18), (37, 33),
)
#: Target of the ideal reference skill (inside the drop-off area).
IDEAL_TARGET = (43, 54)
BAD_DURATION = 25


# --------------------------------------------------------------------------------------------
# Navigation tables
# --------------------------------------------------------------------------------------------


def distance_field(game_map: CoinGathererMap, target: tuple[int, int]) -> np.ndarray:
    """Breadth-first shortest-path length (in moves) from every cell to ``target``.

    Returns an int64 array ``(cells,)``; walls and tiles that cannot reach the target are -1.
    """
    row, col = target
    if not (0 <= row < game_map.rows and 0 <= col < game_map.cols) or not game_map.free[row, col]:
        raise ValueError(f"skill target ({row}, {col}) is not a free tile of the map")
    start = game_map.cell(row, col)
    distance = np.full(game_map.rows * game_map.cols, -1, dtype=np.int64)
    distance[start] = 0
    neighbours = game_map.next_cell.tolist()
    queue = deque([start])
    while queue:
        cell = queue.popleft()
        for nxt in neighbours[cell]:  # moves are symmetric, so this is also the reverse graph
            if distance[nxt] < 0:
                distance[nxt] = distance[cell] + 1
                queue.append(nxt)
    return distance


def greedy_policy(game_map: CoinGathererMap, distance: np.ndarray) -> np.ndarray:
    """``policy[cell] -> action`` that decreases ``distance`` by one (first of N, E, S, W).

    On the target itself the first blocked action (staying put) is taken, else N.
    """
    next_distance = distance[game_map.next_cell]  # (cells, 4)
    downhill = (next_distance == distance[:, None] - 1) & (distance[:, None] > 0)
    policy = np.argmax(downhill, axis=1).astype(np.int64)
    at_target = np.flatnonzero(distance == 0)
    blocked = game_map.next_cell[at_target] == at_target[:, None]
    policy[at_target] = np.where(blocked.any(axis=1), np.argmax(blocked, axis=1), 0)
    return policy


@functools.lru_cache(maxsize=32)
def navigation(target: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """Cached ``(distance, policy)`` tables of the bundled map for ``target``."""
    game_map = load_map()
    distance = distance_field(game_map, target)
    policy = greedy_policy(game_map, distance)
    distance.setflags(write=False)
    policy.setflags(write=False)
    return distance, policy


def crude_policy(game_map: CoinGathererMap, target: tuple[int, int]) -> np.ndarray:
    """``policy[cell] -> action`` of the original experiment's crude walker to ``target``
    (see the module docstring); walls' entries are 0."""
    row, col = target
    if not (0 <= row < game_map.rows and 0 <= col < game_map.cols) or not game_map.free[row, col]:
        raise ValueError(f"skill target ({row}, {col}) is not a free tile of the map")
    action_of = {tuple(m): a for a, m in enumerate(MOVES.tolist())}
    policy = np.zeros(game_map.rows * game_map.cols, dtype=np.int64)
    for cell in game_map.free_cells():
        r, c = game_map.position(cell)
        dr, dc = row - r, col - c
        if dr == 0 and dc == 0:
            policy[cell] = 0  # on the target: north
            continue
        vertical = (int(np.sign(dr)), 0)
        horizontal = (0, int(np.sign(dc)))
        if abs(dr) >= abs(dc):
            primary, secondary = vertical, (horizontal if dc else None)
        else:
            primary, secondary = horizontal, (vertical if dr else None)
        nr, nc = r + primary[0], c + primary[1]
        outside = not (0 <= nr < game_map.rows and 0 <= nc < game_map.cols)
        if (outside or not game_map.free[nr, nc]) and secondary is not None:
            primary = secondary
        policy[cell] = action_of[primary]
    return policy


@functools.lru_cache(maxsize=32)
def crude_navigation(target: tuple[int, int]) -> np.ndarray:
    """Cached :func:`crude_policy` table of the bundled map for ``target``."""
    policy = crude_policy(load_map(), target)
    policy.setflags(write=False)
    return policy


def observation_cells(observations: np.ndarray, cols: int) -> np.ndarray:
    """Flat cell indices of observations ``(k, d)`` (row and col are the first two entries)."""
    obs = np.asarray(observations)
    if obs.ndim == 1:
        obs = obs[None, :]
    # positions are non-negative integers: +0.5 and truncation rounds them robustly
    return (obs[:, 0] * cols + obs[:, 1] + 0.5).astype(np.int64)


# --------------------------------------------------------------------------------------------
# Predicates and stop functions
# --------------------------------------------------------------------------------------------


@checkpointable
def in_dropoff(observations: np.ndarray) -> np.ndarray:
    """Bool ``(k,)``: the agent stands in the drop-off area."""
    game_map = load_map()
    return game_map.dropoff[observation_cells(observations, game_map.cols)]


@checkpointable
def holding_coin(observations: np.ndarray) -> np.ndarray:
    """Bool ``(k,)``: the agent carries a coin."""
    obs = np.asarray(observations)
    return (obs[None, :] if obs.ndim == 1 else obs)[:, 2] > 0.5


class TileStop(StopFunctionBase):
    """Stop on one of the ``stop_cells`` (a bool mask over cells), when a move did not change
    the tile (``stop_on_blocked``), or after ``duration`` steps (``None``: no limit)."""

    def __init__(self, stop_cells: np.ndarray | None, cols: int, stop_on_blocked: bool = False,
                 duration: int | None = None, name: str = "tile"):
        super().__init__()
        if duration is not None and int(duration) < 1:
            raise ValueError(f"{type(self).__name__}: duration must be >= 1 primitive steps")
        cells = load_map().rows * load_map().cols
        self.stop_cells = (np.zeros(cells, dtype=bool) if stop_cells is None
                           else np.asarray(stop_cells, dtype=bool))
        self.cols = int(cols)
        self.stop_on_blocked = bool(stop_on_blocked)
        self.duration = None if duration is None else int(duration)
        self.name = name
        self.last_cells = np.zeros(0, dtype=np.int64)

    def reset(self, num_slots, rng):
        super().reset(num_slots, rng)
        self.last_cells = np.zeros(self.num_slots, dtype=np.int64)

    def begin(self, slots, start_observations):
        slots = self._check_slots(slots, "begin")
        self.last_cells[slots] = observation_cells(start_observations, self.cols)

    def should_stop(self, observations, steps, slots):
        slots = self._check_slots(slots, "should_stop")
        cells = observation_cells(observations, self.cols)
        stop = self.stop_cells[cells]
        if self.stop_on_blocked:
            stop = stop | (cells == self.last_cells[slots])
        self.last_cells[slots] = cells
        if self.duration is not None:
            stop = stop | (np.asarray(steps) >= self.duration)
        return stop

    def __call__(self, observations: np.ndarray, actions: np.ndarray | None = None) -> bool:
        obs = np.asarray(observations)
        if obs.ndim == 1:
            obs = obs[None, :]
        cells = observation_cells(obs[-2:], self.cols)
        if self.stop_cells[cells[-1]] and obs.shape[0] >= 2:
            return True
        if obs.shape[0] < 2:
            return False  # no step taken yet
        blocked = self.stop_on_blocked and cells[0] == cells[1]
        return bool(blocked or (self.duration is not None and obs.shape[0] - 1 >= self.duration))

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


class ArrivalStop(TileStop):
    """Stop when the agent stands on one of the ``target_cells`` (a bool mask over cells)."""

    def __init__(self, target_cells: np.ndarray, cols: int, name: str = "arrival"):
        super().__init__(target_cells, cols, name=name)

    def __call__(self, observations: np.ndarray, actions: np.ndarray | None = None) -> bool:
        return bool(self.stop_cells[observation_cells(np.asarray(observations)[-1:], self.cols)[0]])


class BlockedOrDuration(TileStop):
    """Stop after ``n`` steps, or earlier when a move did not change the position."""

    def __init__(self, n: int, cols: int):
        if int(n) < 1:
            raise ValueError(f"BlockedOrDuration(n={n}): n must be >= 1 primitive steps")
        super().__init__(None, cols, stop_on_blocked=True, duration=n, name=f"blocked or {n}")
        self.n = int(n)

    def __repr__(self) -> str:
        return f"BlockedOrDuration(n={self.n})"


# --------------------------------------------------------------------------------------------
# Skills
# --------------------------------------------------------------------------------------------


@checkpointable
class _SkillBase:
    """Per-slot plumbing shared by the skills: ``reset``/``begin`` forward to the stop function."""

    name: str
    stop_function: Any

    def reset(self, num_slots: int, rng: np.random.Generator) -> None:
        """Prepare for ``num_slots`` parallel executions (also resets the stop function)."""
        self.num_slots = int(num_slots)
        self.rng = rng
        self.stop_function.reset(num_slots, rng)

    def begin(self, slots: np.ndarray, start_observations: np.ndarray) -> None:
        """Executions start in ``slots`` (forwarded to the stop function)."""
        self.stop_function.begin(slots, start_observations)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, stop={self.stop_function!r})"


class TableSkill(_SkillBase):
    """A skill that looks its action up per tile (``policy[cell]``) and stops by tile.

    The stop function is a :class:`TileStop` over the same ``stop_cells`` / ``stop_on_blocked``
    / ``duration``; :meth:`run` executes the whole skill in one compiled call on a
    :class:`~asa_plugin.envs.coin_gatherer.CoinGathererVectorEnv` (the same transitions as ticking
    it with :meth:`act`), unless the stop function was replaced.
    """

    def __init__(self, name: str, policy: np.ndarray, stop_cells: np.ndarray | None,
                 stop_on_blocked: bool, duration: int | None):
        self.name = name
        self.policy = np.asarray(policy, dtype=np.int64)
        self.cols = load_map().cols
        self.stop_function = TileStop(stop_cells, self.cols, stop_on_blocked, duration, name)
        self._own_stop = self.stop_function

    @property
    def stop_cells(self) -> np.ndarray:
        return self._own_stop.stop_cells

    def act(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        """The table's actions for the observations' tiles."""
        return self.policy[observation_cells(observations, self.cols)]

    def run(self, env: Any, slots: np.ndarray, max_steps: int):
        """Execute to the end in ``slots`` of a CoinGathererVectorEnv in one call (else ``None``)."""
        if not isinstance(env, CoinGathererVectorEnv) or self.stop_function is not self._own_stop:
            return None
        stop = self._own_stop
        limit = max_steps if stop.duration is None else min(stop.duration, max_steps)
        return env.run_table(slots, self.policy, stop.stop_cells, stop.stop_on_blocked, limit)


def _target_cells(game_map: CoinGathererMap, target: tuple[int, int]) -> np.ndarray:
    cells = np.zeros(game_map.rows * game_map.cols, dtype=bool)
    cells[game_map.cell(*target)] = True
    return cells


class GoToSkill(TableSkill):
    """Walk a shortest path to ``target``; stop on arrival (or on ``stop_cells`` if given)."""

    def __init__(self, name: str, target: tuple[int, int], stop_cells: np.ndarray | None = None):
        game_map = load_map()
        self.target = (int(target[0]), int(target[1]))
        self.distance, policy = navigation(self.target)
        self._stop_cells_arg = stop_cells
        cells = _target_cells(game_map, self.target) if stop_cells is None else stop_cells
        super().__init__(name, policy, cells, stop_on_blocked=False, duration=None)

    def __reduce__(self):  # rebuild from the cached tables instead of pickling them
        return (type(self), (self.name, self.target, self._stop_cells_arg))


class CrudeWalkerSkill(TableSkill):
    """The original experiment's crude walker to ``target`` (see the module docstring): stops on
    arrival (or on ``stop_cells`` if given) or when a move was blocked."""

    def __init__(self, name: str, target: tuple[int, int], stop_cells: np.ndarray | None = None):
        game_map = load_map()
        self.target = (int(target[0]), int(target[1]))
        self._stop_cells_arg = stop_cells
        cells = _target_cells(game_map, self.target) if stop_cells is None else stop_cells
        super().__init__(name, crude_navigation(self.target), cells, stop_on_blocked=True,
                         duration=None)

    def __reduce__(self):
        return (type(self), (self.name, self.target, self._stop_cells_arg))


class StepSkill(TableSkill):
    """Repeat one atomic action for ``length`` steps, stopping early when blocked."""

    def __init__(self, action: int, length: int = STEP_LENGTH):
        if not 0 <= int(action) < N_ACTIONS:
            raise ValueError(f"StepSkill action must be in 0..3 (N, E, S, W), not {action}")
        if int(length) < 1:
            raise ValueError(f"StepSkill length must be >= 1 primitive steps, not {length}")
        self.action = int(action)
        self.length = int(length)
        game_map = load_map()
        policy = np.full(game_map.rows * game_map.cols, self.action, dtype=np.int64)
        super().__init__(f"step_{ACTION_NAMES[self.action]}", policy, None,
                         stop_on_blocked=True, duration=self.length)

    def __reduce__(self):
        return (type(self), (self.action, self.length))


class RandomSkill(_SkillBase):
    """Uniformly random moves for ``duration`` steps, drawn from the generator given to
    ``reset`` when an execution begins (so ticking it and :meth:`run` take the same moves)."""

    def __init__(self, name: str = "bad", duration: int = BAD_DURATION):
        if int(duration) < 1:
            raise ValueError(f"RandomSkill duration must be >= 1 primitive steps, not {duration}")
        self.name = name
        self.duration = int(duration)
        self.stop_function = TileStop(None, load_map().cols, duration=self.duration, name=name)
        self._own_stop = self.stop_function
        self.rng = np.random.default_rng(0)
        self.plan = np.zeros((0, self.duration), dtype=np.int64)

    def reset(self, num_slots: int, rng: np.random.Generator) -> None:
        super().reset(num_slots, rng)
        self.plan = np.zeros((self.num_slots, self.duration), dtype=np.int64)

    def begin(self, slots: np.ndarray, start_observations: np.ndarray) -> None:
        super().begin(slots, start_observations)
        slots = np.asarray(slots, dtype=np.int64)
        self.plan[slots] = self.rng.integers(N_ACTIONS, size=(slots.size, self.duration))

    def act(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        steps = np.minimum(np.asarray(steps, dtype=np.int64), self.duration - 1)
        return self.plan[np.asarray(slots, dtype=np.int64), steps]

    def run(self, env: Any, slots: np.ndarray, max_steps: int):
        """Execute the drawn moves in one call on a CoinGathererVectorEnv (else ``None``)."""
        if not isinstance(env, CoinGathererVectorEnv) or self.stop_function is not self._own_stop:
            return None
        slots = np.asarray(slots, dtype=np.int64)
        return env.run_actions(slots, self.plan[slots], self._own_stop.stop_cells, False,
                               min(self.duration, max_steps))


SKILL_SETS = ("original", "shortest_path")


def region_skills(kind: str = "original") -> list[TableSkill]:
    """The 13 region skills ``region_1`` .. ``region_13`` (targets :data:`REGION_TARGETS`) of
    the ``original`` crude walkers or the ``shortest_path`` walkers."""
    if kind not in SKILL_SETS:
        raise ValueError(f"unknown Coin-gatherer skill set {kind!r}; choose one of {SKILL_SETS}")
    cls = CrudeWalkerSkill if kind == "original" else GoToSkill
    return [cls(f"region_{i + 1}", t) for i, t in enumerate(REGION_TARGETS)]


def step_skills(length: int = STEP_LENGTH) -> list[StepSkill]:
    """The 4 step skills N, E, S, W, each ``length`` tiles."""
    return [StepSkill(a, length) for a in range(N_ACTIONS)]


def ideal_skill(kind: str = "original") -> TableSkill:
    """Walk towards (43, 54) with the set's own walker; stop on entering the drop-off area."""
    cls = CrudeWalkerSkill if kind == "original" else GoToSkill
    return cls("ideal", IDEAL_TARGET, stop_cells=load_map().dropoff)


# --------------------------------------------------------------------------------------------
# Suite
# --------------------------------------------------------------------------------------------


class CoinGathererSuite:
    """Coin-gatherer with its deliberately incomplete 17-skill set (``EnvSuite``); the region
    skills are the ``original`` crude walkers unless ``skills: shortest_path``.

    Attributes:
        env_id: ``asa/CoinGatherer-v0``.
        skill_cap: primitive-step cap of a skill execution (applied by the hierarchy).
        predicates: named observation predicates for ``predicate`` stop functions.
    """

    env_id = COIN_GATHERER_ID

    def __init__(self, **params: Any):
        p = CoinGathererSuiteParams(**params)
        self.params = p
        self.skill_cap = p.skill_cap
        self.predicates = {"in_dropoff": in_dropoff, "holding_coin": holding_coin}

    def make_env(self) -> CoinGathererEnv:
        """A single gymnasium env (with ``get_state``/``set_state``)."""
        return CoinGathererEnv()

    def make_vector_env(self, num_envs: int, seed: int | None = None) -> CoinGathererVectorEnv:
        """``num_envs`` copies stepped together."""
        return CoinGathererVectorEnv(num_envs, seed=seed)

    def skills(self) -> list[_SkillBase]:
        """Fresh instances of the 13 region skills then the step skills N, E, S, W."""
        return [*region_skills(self.params.skills), *step_skills(self.params.step_length)]

    def reference_skills(self) -> dict[str, _SkillBase]:
        """``{"ideal": ..., "bad": ...}`` for the skill-quality experiment."""
        return {"ideal": ideal_skill(self.params.skills), "bad": RandomSkill("bad", BAD_DURATION)}

    def plot_batch(self, batch: Any, path: Any, title: str | None = None) -> Any:
        """Visitation heat map (PNG) of a batch's high-level trajectories."""
        return plot_heatmap(batch.trajectories, path, title=title)

    def __repr__(self) -> str:
        p = self.params
        return (f"CoinGathererSuite(skills={p.skills!r}, skill_cap={self.skill_cap}, "
                f"step_length={p.step_length})")
