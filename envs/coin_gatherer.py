"""Coin-gatherer: a 68x46 gridworld where coins must be carried to a drop-off area.

The map (``data/coin_gatherer_map.txt``) uses ``#`` wall, ``.`` free, ``S`` start region,
``C`` coin (6 of them) and ``G`` drop-off area; row 0 is the top and tiles are ``(row, col)``
from 0. Actions are N, E, S, W (0..3); a move into a wall leaves the agent in place.

Dynamics of one step (identical in :class:`CoinGathererEnv` and :class:`CoinGathererVectorEnv`):

1. move (or stay when blocked);
2. if the agent now stands on a coin tile whose coin is not picked and it holds nothing, it
   picks the coin up (``picked_i = 1``, ``holding = 1``);
3. if the agent now stands in the drop-off area while holding a coin, it delivers it:
   reward 1, ``holding = 0`` (the coin stays picked), ``delivered += 1``;
4. the episode terminates when all 6 coins are delivered.

Observation (float32, 9 dims): ``[row, col, holding, picked_0, ..., picked_5]``; coins are
numbered in reading order of the map. The restorable state is an int64 array
``[row, col, holding, picked_0, ..., picked_5, delivered]`` (:data:`STATE_SIZE` = 10).

Besides ``step``, :class:`CoinGathererVectorEnv` runs a whole skill execution per copy in one call
(:meth:`CoinGathererVectorEnv.run_table` for a skill that looks its action up in a per-tile table,
:meth:`CoinGathererVectorEnv.run_actions` for a fixed action sequence,
:meth:`CoinGathererVectorEnv.run_mlp_skill` for a learned skill: a deterministic MLP policy on
the normalised observation with an end-region stop): a numba loop applies the same dynamics
step by step, with the skill's stop test inside, so a skill's high-level step costs one call
instead of one ``step`` (and one policy forward and stop test) per primitive action.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np
from numba import njit

from asa_plugin.contracts.records import Trajectory

MAP_ROWS = 46
MAP_COLS = 68
N_COINS = 6
N_ACTIONS = 4
ACTION_NAMES = ("N", "E", "S", "W")
#: (d_row, d_col) of the actions N, E, S, W.
MOVES = np.array([[-1, 0], [0, 1], [1, 0], [0, -1]], dtype=np.int64)
OBS_SIZE = 3 + N_COINS
STATE_SIZE = OBS_SIZE + 1
MAP_CHARS = "#.SCG"


# --------------------------------------------------------------------------------------------
# Map parsing
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class CoinGathererMap:
    """A parsed and validated map with the lookup tables the dynamics use.

    Cells are flat indices ``row * cols + col``.

    Attributes:
        chars: (rows, cols) array of single-character strings.
        free: (rows, cols) bool, True where the agent can stand.
        dropoff: (cells,) bool, True on drop-off tiles.
        start_cells: flat indices of the ``S`` tiles.
        coin_cells: flat indices of the 6 coins in reading order.
        coin_at: (cells,) int64, index of the coin on a cell or -1.
        next_cell: (cells, 4) int64, the cell reached by each action (walls block).
        source: where the map was read from (for error messages).
    """

    chars: np.ndarray
    free: np.ndarray
    dropoff: np.ndarray
    start_cells: np.ndarray
    coin_cells: np.ndarray
    coin_at: np.ndarray
    next_cell: np.ndarray
    source: str

    @property
    def rows(self) -> int:
        return int(self.chars.shape[0])

    @property
    def cols(self) -> int:
        return int(self.chars.shape[1])

    def cell(self, row: int, col: int) -> int:
        """Flat cell index of ``(row, col)``."""
        return int(row) * self.cols + int(col)

    def position(self, cell: int) -> tuple[int, int]:
        """``(row, col)`` of a flat cell index."""
        return divmod(int(cell), self.cols)

    def free_cells(self) -> np.ndarray:
        """Flat indices of every tile the agent can stand on."""
        return np.flatnonzero(self.free.ravel())


def parse_map(text: str, source: str = "<string>") -> CoinGathererMap:
    """Parse and validate a Coin-gatherer map.

    Raises ``ValueError`` naming ``source:line`` when the map has the wrong size, an unknown
    character, an open border, or not exactly 6 coins / no start or drop-off tile.
    """
    lines = text.splitlines()
    while lines and not lines[-1].strip():
        lines.pop()
    if len(lines) != MAP_ROWS:
        raise ValueError(
            f"{source}: the Coin-gatherer map must have {MAP_ROWS} rows, found {len(lines)}"
        )
    for number, line in enumerate(lines, start=1):
        if len(line) != MAP_COLS:
            raise ValueError(
                f"{source}:{number}: every map row must have {MAP_COLS} characters, "
                f"this one has {len(line)}"
            )
        for col, ch in enumerate(line):
            if ch not in MAP_CHARS:
                raise ValueError(
                    f"{source}:{number}: unknown map character {ch!r} at column {col}; "
                    f"use one of {MAP_CHARS!r} (wall, free, start, coin, drop-off)"
                )
        border = (number in (1, MAP_ROWS)) and set(line) != {"#"}
        if border or line[0] != "#" or line[-1] != "#":
            raise ValueError(
                f"{source}:{number}: the map border must be walls ('#') so the agent cannot "
                f"leave the grid"
            )
    chars = np.array([list(line) for line in lines])
    n_coins = int((chars == "C").sum())
    if n_coins != N_COINS:
        raise ValueError(f"{source}: the map must contain exactly {N_COINS} coins 'C', found {n_coins}")
    for ch, what in (("S", "start"), ("G", "drop-off")):
        if not (chars == ch).any():
            raise ValueError(f"{source}: the map needs at least one {what} tile {ch!r}")

    rows, cols = chars.shape
    free = chars != "#"
    flat = chars.ravel()
    coin_cells = np.flatnonzero(flat == "C")
    coin_at = np.full(rows * cols, -1, dtype=np.int64)
    coin_at[coin_cells] = np.arange(N_COINS)

    r, c = np.divmod(np.arange(rows * cols), cols)
    next_cell = np.empty((rows * cols, N_ACTIONS), dtype=np.int64)
    for a, (dr, dc) in enumerate(MOVES):
        nr = np.clip(r + dr, 0, rows - 1)
        nc = np.clip(c + dc, 0, cols - 1)
        target = nr * cols + nc
        next_cell[:, a] = np.where(free.ravel()[target], target, np.arange(rows * cols))
    return CoinGathererMap(
        chars=chars,
        free=free,
        dropoff=flat == "G",
        start_cells=np.flatnonzero(flat == "S"),
        coin_cells=coin_cells,
        coin_at=coin_at,
        next_cell=next_cell,
        source=source,
    )


@functools.lru_cache(maxsize=1)
def load_map() -> CoinGathererMap:
    """The bundled map (package data ``asa_plugin.envs/data/coin_gatherer_map.txt``)."""
    ref = resources.files("asa_plugin.envs").joinpath("data/coin_gatherer_map.txt")
    return parse_map(ref.read_text(encoding="utf-8"), source=str(ref))


def observation_space(game_map: CoinGathererMap) -> gym.spaces.Box:
    """The exact observation box: position over the free tiles' extent, flags in [0, 1]."""
    rows, cols = np.nonzero(game_map.free)
    low = np.zeros(OBS_SIZE, dtype=np.float32)
    high = np.ones(OBS_SIZE, dtype=np.float32)
    low[:2] = (rows.min(), cols.min())
    high[:2] = (rows.max(), cols.max())
    return gym.spaces.Box(low=low, high=high, dtype=np.float32)


def validate_state(state: Any, game_map: CoinGathererMap) -> np.ndarray:
    """Check a state ``[row, col, holding, picked_0..5, delivered]``; return it as int64."""
    s = np.asarray(state)
    if s.shape != (STATE_SIZE,):
        raise ValueError(
            f"a Coin-gatherer state must have shape ({STATE_SIZE},) "
            f"[row, col, holding, picked_0..picked_5, delivered], not {s.shape}"
        )
    if not np.all(np.equal(np.mod(s, 1), 0)):
        raise ValueError(f"a Coin-gatherer state must hold integers, got {s.tolist()}")
    s = s.astype(np.int64)
    row, col, holding, picked, delivered = s[0], s[1], s[2], s[3:-1], s[-1]
    if not (0 <= row < game_map.rows and 0 <= col < game_map.cols) or not game_map.free[row, col]:
        raise ValueError(f"state position ({row}, {col}) is not a free tile of the map")
    if holding not in (0, 1) or not np.isin(picked, (0, 1)).all():
        raise ValueError(f"state flags holding/picked must be 0 or 1, got {s[2:-1].tolist()}")
    if delivered != picked.sum() - holding:
        raise ValueError(
            f"state delivered count {delivered} must equal sum(picked) - holding = "
            f"{picked.sum() - holding} (a picked coin is either held or delivered)"
        )
    return s


# --------------------------------------------------------------------------------------------
# Single environment
# --------------------------------------------------------------------------------------------


class CoinGathererEnv(gym.Env):
    """The Coin-gatherer gridworld as a gymnasium env with exact ``get_state``/``set_state``.

    Args:
        render_mode: ``None`` or ``"rgb_array"`` (4 pixels per tile).
        tile_pixels: pixels per tile of the rendered image.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(self, render_mode: str | None = None, tile_pixels: int = 4):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(
                f"render_mode must be None or 'rgb_array' for CoinGathererEnv, not {render_mode!r}"
            )
        self.render_mode = render_mode
        self.tile_pixels = int(tile_pixels)
        self.map = load_map()
        self.observation_space = observation_space(self.map)
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self._next_cell = self.map.next_cell.tolist()
        self._coin_at = self.map.coin_at.tolist()
        self._dropoff = self.map.dropoff.tolist()
        self._cell = int(self.map.start_cells[0])
        self._holding = 0
        self._picked = [0] * N_COINS
        self._delivered = 0

    # -- state ---------------------------------------------------------------------------------

    def _obs(self) -> np.ndarray:
        row, col = divmod(self._cell, self.map.cols)
        return np.array([row, col, self._holding, *self._picked], dtype=np.float32)

    def get_state(self) -> np.ndarray:
        """``[row, col, holding, picked_0..picked_5, delivered]`` as int64."""
        row, col = divmod(self._cell, self.map.cols)
        return np.array(
            [row, col, self._holding, *self._picked, self._delivered], dtype=np.int64
        )

    def set_state(self, state: Any) -> np.ndarray:
        """Restore a :meth:`get_state` snapshot; return the observation."""
        s = validate_state(state, self.map)
        self._cell = self.map.cell(s[0], s[1])
        self._holding = int(s[2])
        self._picked = [int(p) for p in s[3:-1]]
        self._delivered = int(s[-1])
        return self._obs()

    # -- gymnasium API ---------------------------------------------------------------------------

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start on a uniformly random ``S`` tile (or in ``options["state"]`` if given)."""
        super().reset(seed=seed)
        if options and options.get("state") is not None:
            return self.set_state(options["state"]), {}
        self._cell = int(self.map.start_cells[self.np_random.integers(len(self.map.start_cells))])
        self._holding = 0
        self._picked = [0] * N_COINS
        self._delivered = 0
        return self._obs(), {}

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        a = int(action)
        if not 0 <= a < N_ACTIONS:
            raise ValueError(f"action must be in 0..3 (N, E, S, W), not {action!r}")
        self._cell = cell = self._next_cell[self._cell][a]
        coin = self._coin_at[cell]
        if coin >= 0 and not self._holding and not self._picked[coin]:
            self._picked[coin] = 1
            self._holding = 1
        reward = 0.0
        if self._holding and self._dropoff[cell]:
            self._holding = 0
            self._delivered += 1
            reward = 1.0
        terminated = self._delivered == N_COINS
        return self._obs(), reward, terminated, False, {"delivered": self._delivered}

    def render(self) -> np.ndarray | None:
        if self.render_mode != "rgb_array":
            return None
        return render_rgb(self.map, self.get_state(), self.tile_pixels)


# --------------------------------------------------------------------------------------------
# Batched environment
# --------------------------------------------------------------------------------------------


@njit(cache=True, inline="always")
def _enter(nc, h, picked_row, coin_at, dropoff):  # pragma: no cover - compiled
    """Enter tile ``nc`` holding ``h``: pick up its coin when empty-handed and the coin is still
    there (``picked_row`` is updated), then deliver when holding on a drop-off tile.

    Returns the new holding flag and the coins delivered by this step (0 or 1).
    """
    coin = coin_at[nc]
    if coin >= 0 and not h and not picked_row[coin]:
        picked_row[coin] = True
        h = True
    if h and dropoff[nc]:
        return False, 1
    return h, 0


@njit(cache=True)
def _run_skill(cell, holding, picked, delivered, slots, policy, actions, stop_cells,
               stop_on_blocked, max_steps, next_cell, coin_at, dropoff, n_coins,
               out_steps, out_rewards, out_terminated):  # pragma: no cover - compiled
    """Execute one skill in each copy of ``slots``; the step dynamics of the module docstring.

    Action of step ``t`` of slot ``j``: ``actions[j, t]`` when ``actions`` has columns, else
    ``policy[cell]``. After every step: stop on termination, on a ``stop_cells`` tile, on a move
    that did not change the tile (``stop_on_blocked``), or after ``max_steps`` steps.
    """
    use_table = actions.shape[1] == 0
    for j in range(slots.shape[0]):
        i = slots[j]
        c = cell[i]
        h = holding[i]
        d = delivered[i]
        steps = 0
        reward = 0.0
        term = False
        while steps < max_steps:
            a = policy[c] if use_table else actions[j, steps]
            nc = next_cell[c, a]
            steps += 1
            h, gained = _enter(nc, h, picked[i], coin_at, dropoff)
            d += gained
            reward += gained
            blocked = nc == c
            c = nc
            if d == n_coins:
                term = True
                break
            if stop_cells[c] or (stop_on_blocked and blocked):
                break
        cell[i] = c
        holding[i] = h
        delivered[i] = d
        out_steps[j] = steps
        out_rewards[j] = reward
        out_terminated[j] = term


@njit(cache=True)
def _observe(obs, c, h, picked_row, cols):  # pragma: no cover - compiled
    """Write the observation ``[row, col, holding, picked_0..5]`` of a state into ``obs``."""
    obs[0] = c // cols
    obs[1] = c % cols
    obs[2] = 1.0 if h else 0.0
    for k in range(picked_row.shape[0]):
        obs[3 + k] = 1.0 if picked_row[k] else 0.0


@njit(cache=True, error_model="numpy", inline="always")
def _tanh(x):  # pragma: no cover - compiled
    """``tanh(x)`` in float64 from multiplications, additions and one division, so the loop
    calling it vectorises (a libm ``tanh`` call per unit costs several times the layer's
    products); its float32 rounding is the correctly rounded float32 tanh (measured: the same
    as ``float32(tanh(float64(x)))`` for all but about 4 in 10 million inputs).

    ``e = exp(-2|x|)`` is ``exp(r) ** 128`` with ``r = -|x| / 64`` in ``[-0.3125, 0]`` (``|x|``
    capped at 20, where tanh is 1 to float64 precision): the Taylor series of ``exp(r)`` to
    ``r^12`` (truncation below 1e-16 relative), then seven squarings; ``tanh |x| = (1 - e) /
    (1 + e)``. Below ``|x| = 1e-3``, where ``1 - e`` would cancel, the series ``x - x^3/3 +
    2x^5/15 - 17x^7/315`` is used instead.
    """
    ax = min(abs(x), 20.0)
    r = ax * (-1.0 / 64.0)
    p = 1.0 / 479001600.0  # 1/12!
    p = p * r + 1.0 / 39916800.0
    p = p * r + 1.0 / 3628800.0
    p = p * r + 1.0 / 362880.0
    p = p * r + 1.0 / 40320.0
    p = p * r + 1.0 / 5040.0
    p = p * r + 1.0 / 720.0
    p = p * r + 1.0 / 120.0
    p = p * r + 1.0 / 24.0
    p = p * r + 1.0 / 6.0
    p = p * r + 0.5
    p = p * r + 1.0
    p = p * r + 1.0
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    p = p * p
    t = (1.0 - p) / (1.0 + p)
    x2 = ax * ax
    series = ax * (1.0 + x2 * (-1.0 / 3.0 + x2 * (2.0 / 15.0 + x2 * (-17.0 / 315.0))))
    t = series if ax < 1e-3 else t
    return math.copysign(t, x)


@njit(cache=True, error_model="numpy")
def _mlp_forward(weights, biases, sizes, activations, x, hidden, out):  # pragma: no cover
    """The outputs of an MLP in the flat layout of :func:`asa_plugin.sampling.numpy_policy.pack_layers`
    for the input ``x``, written to ``hidden[:sizes[-1]]``. ``hidden`` and ``out`` are scratch
    rows at least as wide as the widest layer; everything is computed in the dtype of
    ``weights`` (tanh in float64, then rounded).

    Each layer sums ``x_i * W[i, j]`` over ``i`` in order, then adds the bias and applies the
    activation (0 linear, 1 tanh, 2 relu): the arithmetic of ``x @ W + b`` one row at a time,
    with the products summed in another order than numpy's matrix product.
    """
    zero = weights.dtype.type(0.0)
    for q in range(sizes[0]):
        hidden[q] = x[q]
    w_at = 0
    b_at = 0
    for layer in range(activations.shape[0]):
        n_in = sizes[layer]
        n_out = sizes[layer + 1]
        w = weights[w_at:w_at + n_in * n_out].reshape((n_in, n_out))
        b = biases[b_at:b_at + n_out]
        for j in range(n_out):
            out[j] = zero
        for i in range(n_in):
            xi = hidden[i]
            for j in range(n_out):
                out[j] += xi * w[i, j]
        kind = activations[layer]
        if kind == 1:
            for j in range(n_out):
                hidden[j] = _tanh(np.float64(out[j] + b[j]))
        elif kind == 2:
            for j in range(n_out):
                hidden[j] = max(out[j] + b[j], zero)
        else:
            for j in range(n_out):
                hidden[j] = out[j] + b[j]
        w_at += n_in * n_out
        b_at += n_out


@njit(cache=True, error_model="numpy")
def _mlp_rows(weights, biases, sizes, activations, inputs):  # pragma: no cover - compiled
    """:func:`_mlp_forward` for every row of the float32 ``inputs`` (rows x ``sizes[0]``): the
    outputs the compiled skill runs compute, for checking them against numpy's."""
    width = 0
    for q in range(sizes.shape[0]):
        width = max(width, sizes[q])
    hidden = np.zeros(width, dtype=weights.dtype)
    out = np.zeros(width, dtype=weights.dtype)
    outputs = np.zeros((inputs.shape[0], sizes[-1]), dtype=weights.dtype)
    for r in range(inputs.shape[0]):
        _mlp_forward(weights, biases, sizes, activations, inputs[r], hidden, out)
        for j in range(sizes[-1]):
            outputs[r, j] = hidden[j]
    return outputs


@njit(cache=True, error_model="numpy")
def _mlp_action(weights, biases, sizes, activations, x, hidden, out):  # pragma: no cover
    """Index of the largest output of :func:`_mlp_forward` (the first of equal maxima, as
    ``np.argmax``)."""
    _mlp_forward(weights, biases, sizes, activations, x, hidden, out)
    best = 0
    for j in range(1, sizes[-1]):
        if hidden[j] > hidden[best]:
            best = j
    return best


@njit(cache=True, error_model="numpy")
def _run_mlp_skill(cell, holding, picked, delivered, slots, weights, biases, sizes, activations,
                   in_mean, in_scale, in_clip, time_horizon, ends, end_scale, end_exact, eps,
                   t_max, max_steps, cols, next_cell, coin_at, dropoff, n_coins,
                   out_steps, out_rewards, out_terminated, out_actions):  # pragma: no cover
    """Execute a deterministic MLP skill with an end-region stop in each copy of ``slots``.

    Per step of slot ``j``: the observation ``[row, col, holding, picked_0..5]`` of the current
    state becomes the policy input ``float32(clip((obs - in_mean) / in_scale, -in_clip,
    in_clip))`` (``in_clip`` inf: no clip), with ``min(float32(steps) / float32(time_horizon),
    1)`` appended when ``time_horizon > 0``; the action is the MLP's argmax; the step dynamics
    of the module docstring follow. After every step: stop on termination, after
    ``max_steps`` steps, after ``t_max`` steps, or when the new observation lies in the end
    region of any row of ``ends``: ``|obs_d - end_d| / end_scale_d < eps`` in every dimension
    (a dimension with ``end_exact`` must match exactly), the test of
    :func:`asa_plugin.training.normalization.matches_any`. When ``out_actions`` has columns, row ``j``
    receives slot ``j``'s actions.
    """
    n_obs = in_mean.shape[0]
    record = out_actions.shape[1] > 0
    width = 0
    for q in range(sizes.shape[0]):
        width = max(width, sizes[q])
    x = np.zeros(width, dtype=np.float32)
    hidden = np.zeros(width, dtype=weights.dtype)
    out = np.zeros(width, dtype=weights.dtype)
    obs = np.zeros(n_obs, dtype=np.float64)
    n_ends = ends.shape[0]
    horizon = np.float32(time_horizon)
    one = np.float32(1.0)
    for j in range(slots.shape[0]):
        i = slots[j]
        c = cell[i]
        h = holding[i]
        d = delivered[i]
        steps = 0
        reward = 0.0
        term = False
        _observe(obs, c, h, picked[i], cols)
        while steps < max_steps:
            for q in range(n_obs):
                v = (obs[q] - in_mean[q]) / in_scale[q]
                x[q] = np.float32(min(max(v, -in_clip), in_clip))
            if time_horizon > 0:
                x[n_obs] = min(np.float32(steps) / horizon, one)
            a = _mlp_action(weights, biases, sizes, activations, x, hidden, out)
            if record:
                out_actions[j, steps] = a
            nc = next_cell[c, a]
            steps += 1
            h, gained = _enter(nc, h, picked[i], coin_at, dropoff)
            d += gained
            reward += gained
            c = nc
            if d == n_coins:
                term = True
                break
            if steps >= max_steps or steps >= t_max:
                break
            _observe(obs, c, h, picked[i], cols)
            reached = False
            for e in range(n_ends):
                inside = True
                for q in range(n_obs):
                    diff = obs[q] - ends[e, q]
                    if end_exact[q]:
                        inside = diff == 0.0
                    else:
                        inside = abs(diff) / end_scale[q] < eps
                    if not inside:
                        break
                if inside:
                    reached = True
                    break
            if reached:
                break
        cell[i] = c
        holding[i] = h
        delivered[i] = d
        out_steps[j] = steps
        out_rewards[j] = reward
        out_terminated[j] = term


class CoinGathererVectorEnv:
    """``num_envs`` Coin-gatherer copies stepped in numpy array operations (``VectorEnv``).

    Same dynamics and state format as :class:`CoinGathererEnv`; episodes do not auto-reset.
    All copies start reset (from ``seed``).
    """

    def __init__(self, num_envs: int, seed: int | None = None):
        if int(num_envs) < 1:
            raise ValueError(f"num_envs must be >= 1, not {num_envs}")
        self.num_envs = int(num_envs)
        self.map = load_map()
        self.observation_space = observation_space(self.map)
        self.action_space = gym.spaces.Discrete(N_ACTIONS)
        self.cell = np.zeros(self.num_envs, dtype=np.int64)
        self.holding = np.zeros(self.num_envs, dtype=bool)
        self.picked = np.zeros((self.num_envs, N_COINS), dtype=bool)
        self.delivered = np.zeros(self.num_envs, dtype=np.int64)
        self._rows = np.arange(self.num_envs)
        r, c = np.divmod(np.arange(self.map.rows * self.map.cols), self.map.cols)
        self._positions = np.stack([r, c], axis=1).astype(np.float32)
        self.seed(seed)
        self.reset_at(self._rows)

    def seed(self, seed: int | None) -> None:
        """Seed the generator that draws start tiles."""
        self.rng = np.random.default_rng(seed)

    def reset_at(self, indices: np.ndarray) -> np.ndarray:
        """Reset copies ``indices`` onto uniformly random ``S`` tiles; return their observations."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        starts = self.map.start_cells
        self.cell[idx] = starts[self.rng.integers(len(starts), size=len(idx))]
        self.holding[idx] = False
        self.picked[idx] = False
        self.delivered[idx] = 0
        return self._obs(idx)

    def reset(self) -> np.ndarray:
        """Reset every copy; return all observations."""
        return self.reset_at(self._rows)

    def _obs(self, idx: np.ndarray | slice = slice(None)) -> np.ndarray:
        cell = self.cell[idx]
        obs = np.empty((len(cell), OBS_SIZE), dtype=np.float32)
        obs[:, :2] = self._positions[cell]
        obs[:, 2] = self.holding[idx]
        obs[:, 3:] = self.picked[idx]
        return obs

    def observations(self) -> np.ndarray:
        """Current observations of all copies, shape ``(num_envs, 9)``."""
        return self._obs()

    def step(
        self, actions: np.ndarray, mask: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance the copies where ``mask`` is True by one action (see the module docstring)."""
        actions = np.asarray(actions).reshape(-1)
        if actions.shape[0] != self.num_envs:
            raise ValueError(
                f"actions must have one entry per copy ({self.num_envs}), got {actions.shape[0]}"
            )
        if mask is None:
            idx = self._rows
        else:
            mask = np.asarray(mask, dtype=bool).reshape(-1)
            if mask.shape[0] != self.num_envs:
                raise ValueError(
                    f"mask must have one entry per copy ({self.num_envs}), got {mask.shape[0]}"
                )
            idx = np.flatnonzero(mask)
        a = actions[idx].astype(np.int64, copy=False)
        if a.size and (a.min() < 0 or a.max() >= N_ACTIONS):
            raise ValueError(f"actions must be in 0..3 (N, E, S, W), got {a.tolist()}")
        # 1. move (walls leave the agent in place)
        cell = self.map.next_cell[self.cell[idx], a]
        self.cell[idx] = cell
        # 2. pick up an unpicked coin on the tile when empty-handed
        coin = self.map.coin_at[cell]
        holding = self.holding[idx]
        pick = (coin >= 0) & ~holding
        if pick.any():
            pick &= ~self.picked[idx, coin]  # coin -1 rows are already False in pick
            self.picked[idx[pick], coin[pick]] = True
            holding = holding | pick
        # 3. deliver in the drop-off area
        deliver = holding & self.map.dropoff[cell]
        self.holding[idx] = holding & ~deliver
        self.delivered[idx] += deliver
        rewards = np.zeros(self.num_envs, dtype=np.float32)
        rewards[idx] = deliver
        # 4. all coins delivered
        terminated = np.zeros(self.num_envs, dtype=bool)
        terminated[idx] = self.delivered[idx] == N_COINS
        return self._obs(), rewards, terminated

    def get_state(self, index: int) -> np.ndarray:
        """Snapshot of copy ``index`` in the single env's state format."""
        i = int(index)
        row, col = divmod(int(self.cell[i]), self.map.cols)
        return np.array(
            [row, col, int(self.holding[i]), *self.picked[i].astype(int), int(self.delivered[i])],
            dtype=np.int64,
        )

    def set_state(self, index: int, state: Any) -> np.ndarray:
        """Restore copy ``index`` to a snapshot; return its observation."""
        s = validate_state(state, self.map)
        i = int(index)
        self.cell[i] = self.map.cell(s[0], s[1])
        self.holding[i] = bool(s[2])
        self.picked[i] = s[3:-1].astype(bool)
        self.delivered[i] = s[-1]
        return self._obs(np.array([i]))[0]

    def get_states(self, indices: np.ndarray) -> list[np.ndarray]:
        """Snapshots of copies ``indices`` (rows of one fresh int64 array)."""
        idx = np.asarray(indices, dtype=np.int64).reshape(-1)
        states = np.empty((idx.size, STATE_SIZE), dtype=np.int64)
        states[:, 0], states[:, 1] = np.divmod(self.cell[idx], self.map.cols)
        states[:, 2] = self.holding[idx]
        states[:, 3:-1] = self.picked[idx]
        states[:, -1] = self.delivered[idx]
        return list(states)

    # -- whole skill executions in one call -------------------------------------------------------

    def run_table(self, slots: np.ndarray, policy: np.ndarray, stop_cells: np.ndarray,
                  stop_on_blocked: bool, max_steps: int) -> tuple[np.ndarray, ...]:
        """Run a table skill to its end in copies ``slots``: each step takes ``policy[cell]``;
        it stops on termination, on a ``stop_cells`` tile, on a blocked move when
        ``stop_on_blocked``, or after ``max_steps`` steps. Returns ``(steps, rewards,
        terminated)``, one entry per slot; the same transitions as stepping one action at a time."""
        return self._run(slots, policy, np.zeros((len(slots), 0), dtype=np.int64), stop_cells,
                         stop_on_blocked, max_steps)

    def run_actions(self, slots: np.ndarray, actions: np.ndarray, stop_cells: np.ndarray,
                    stop_on_blocked: bool, max_steps: int) -> tuple[np.ndarray, ...]:
        """Like :meth:`run_table`, with the fixed action sequence ``actions[j]`` of slot ``j``
        (shape ``(len(slots), >= max_steps)``) instead of a table."""
        actions = np.ascontiguousarray(actions, dtype=np.int64)
        if actions.ndim != 2 or actions.shape[0] != len(slots) or actions.shape[1] < max_steps:
            raise ValueError(
                f"run_actions needs one row of at least max_steps={max_steps} actions per slot "
                f"({len(slots)}), got shape {actions.shape}"
            )
        if actions.size and (actions.min() < 0 or actions.max() >= N_ACTIONS):
            raise ValueError("actions must be in 0..3 (N, E, S, W)")
        return self._run(slots, np.zeros(0, dtype=np.int64), actions, stop_cells,
                         stop_on_blocked, max_steps)

    def _run(self, slots, policy, actions, stop_cells, stop_on_blocked, max_steps):
        slots = np.ascontiguousarray(slots, dtype=np.int64).reshape(-1)
        k = slots.size
        steps = np.zeros(k, dtype=np.int64)
        rewards = np.zeros(k, dtype=np.float64)
        terminated = np.zeros(k, dtype=bool)
        if k and int(max_steps) >= 1:
            _run_skill(self.cell, self.holding, self.picked, self.delivered, slots,
                       np.ascontiguousarray(policy, dtype=np.int64), actions,
                       np.ascontiguousarray(stop_cells, dtype=np.bool_), bool(stop_on_blocked),
                       int(max_steps), self.map.next_cell, self.map.coin_at, self.map.dropoff,
                       N_COINS, steps, rewards, terminated)
        return steps, rewards, terminated

    def run_mlp_skill(self, slots: np.ndarray, max_steps: int, *, layers: Sequence[np.ndarray],
                      input_mean: np.ndarray, input_scale: np.ndarray,
                      input_clip: float | None, time_horizon: int | None,
                      end_region: Sequence[Any],
                      actions_out: np.ndarray | None = None) -> tuple[np.ndarray, ...]:
        """Run a learned skill to its end in copies ``slots``: a deterministic MLP policy with an
        end-region stop, all in one compiled call.

        Args:
            slots: the copies to run.
            max_steps: the most primitive steps of one execution (the skill cap).
            layers: ``(weights, biases, sizes, activations)`` of the policy's MLP, the flat
                layout of :func:`asa_plugin.sampling.numpy_policy.pack_layers` (float32 or float64);
                its input is the observation plus the time feature, its outputs one logit per
                action; the action is the first largest logit.
            input_mean, input_scale: the policy input is ``(obs - input_mean) / input_scale``
                in float64 (``input_scale`` inf leaves a dimension out: 0), clipped to
                ``[-input_clip, input_clip]`` (``None``: not clipped), then cast to float32.
            time_horizon: append ``min(steps / time_horizon, 1)`` in float32 (steps taken so
                far in this execution); ``None``: no time feature.
            end_region: ``(end_observations (m, 9), scale (9,), exact (9,), eps, t_max)``:
                stop once the observation lies within ``eps`` of any end observation
                (``|obs_d - end_d| / scale_d < eps`` per dimension, an ``exact`` dimension must
                match), or after ``t_max`` steps (:class:`asa_plugin.training.stop_functions.EndRegion`).
            actions_out: optional int64 ``(len(slots), max_steps)`` array; row ``j`` receives the
                actions slot ``j`` took (the entries after its last step are left as they were).

        Returns ``(steps, rewards, terminated)``, one entry per slot: the transitions of
        stepping the policy one action at a time with the same stop test after every step that
        does not end the episode.
        """
        weights, biases, sizes, activations = layers
        weights = np.ascontiguousarray(weights)
        if weights.dtype not in (np.float32, np.float64):
            raise ValueError(
                f"run_mlp_skill: layers weights must be float32 or float64, not {weights.dtype}"
            )
        biases = np.ascontiguousarray(biases, dtype=weights.dtype)
        sizes = np.ascontiguousarray(sizes, dtype=np.int64)
        activations = np.ascontiguousarray(activations, dtype=np.int64)
        n_in = OBS_SIZE + (0 if time_horizon is None else 1)
        if (sizes.ndim != 1 or sizes.size != activations.size + 1 or sizes[0] != n_in
                or sizes[-1] != N_ACTIONS):
            raise ValueError(
                f"run_mlp_skill: layers must map {n_in} inputs (the {OBS_SIZE} observation dims"
                f"{'' if time_horizon is None else ' and the time feature'}) to {N_ACTIONS} "
                f"action logits, got sizes {sizes.tolist()} with {activations.size} activations"
            )
        if (weights.size != int(np.sum(sizes[:-1] * sizes[1:]))
                or biases.size != int(np.sum(sizes[1:]))):
            raise ValueError(
                f"run_mlp_skill: layers hold {weights.size} weights and {biases.size} biases, but "
                f"sizes {sizes.tolist()} need {int(np.sum(sizes[:-1] * sizes[1:]))} and "
                f"{int(np.sum(sizes[1:]))}; build them with pack_layers"
            )
        mean = np.ascontiguousarray(input_mean, dtype=np.float64).reshape(-1)
        scale = np.ascontiguousarray(input_scale, dtype=np.float64).reshape(-1)
        ends, end_scale, end_exact, eps, t_max = end_region
        ends = np.ascontiguousarray(ends, dtype=np.float64)
        end_scale = np.ascontiguousarray(end_scale, dtype=np.float64).reshape(-1)
        end_exact = np.ascontiguousarray(end_exact, dtype=np.bool_).reshape(-1)
        for name, arr in (("input_mean", mean), ("input_scale", scale),
                          ("end_region scale", end_scale), ("end_region exact", end_exact)):
            if arr.shape != (OBS_SIZE,):
                raise ValueError(
                    f"run_mlp_skill: {name} must have one entry per observation dimension "
                    f"({OBS_SIZE}), got shape {arr.shape}"
                )
        if ends.ndim != 2 or ends.shape[1] != OBS_SIZE:
            raise ValueError(
                f"run_mlp_skill: end_region end observations must have shape (m, {OBS_SIZE}), "
                f"got {ends.shape}"
            )
        if time_horizon is not None and int(time_horizon) < 1:
            raise ValueError(f"run_mlp_skill: time_horizon must be >= 1 or None, not {time_horizon}")
        slots = np.ascontiguousarray(slots, dtype=np.int64).reshape(-1)
        k = slots.size
        steps = np.zeros(k, dtype=np.int64)
        rewards = np.zeros(k, dtype=np.float64)
        terminated = np.zeros(k, dtype=bool)
        if actions_out is None:
            actions_out = np.zeros((k, 0), dtype=np.int64)
        elif (not isinstance(actions_out, np.ndarray) or actions_out.dtype != np.int64
              or actions_out.shape != (k, int(max_steps)) or not actions_out.flags.c_contiguous):
            raise ValueError(
                f"run_mlp_skill: actions_out must be a C-contiguous int64 array of shape "
                f"({k}, {int(max_steps)}) (slots, max_steps), got "
                f"{getattr(actions_out, 'dtype', type(actions_out))} {np.shape(actions_out)}"
            )
        if k and int(max_steps) >= 1:
            _run_mlp_skill(self.cell, self.holding, self.picked, self.delivered, slots, weights,
                           biases, sizes, activations, mean, scale,
                           np.inf if input_clip is None else float(input_clip),
                           0 if time_horizon is None else int(time_horizon), ends, end_scale,
                           end_exact, float(eps), int(t_max), int(max_steps), self.map.cols,
                           self.map.next_cell, self.map.coin_at, self.map.dropoff, N_COINS,
                           steps, rewards, terminated, actions_out)
        return steps, rewards, terminated


# --------------------------------------------------------------------------------------------
# Rendering and heat maps
# --------------------------------------------------------------------------------------------

_COLOURS = {
    "#": (60, 60, 60),
    ".": (245, 245, 245),
    "S": (200, 220, 255),
    "C": (245, 245, 245),
    "G": (170, 230, 170),
}
_COIN = (240, 200, 30)
_AGENT = (220, 40, 40)


def render_rgb(game_map: CoinGathererMap, state: np.ndarray, tile_pixels: int = 4) -> np.ndarray:
    """RGB image (rows*px, cols*px, 3) uint8: walls, start, drop-off, unpicked coins, agent."""
    tiles = np.zeros((game_map.rows, game_map.cols, 3), dtype=np.uint8)
    for ch, colour in _COLOURS.items():
        tiles[game_map.chars == ch] = colour
    picked = np.asarray(state[3:-1], dtype=bool)
    for k, cell in enumerate(game_map.coin_cells):
        if not picked[k]:
            tiles[game_map.position(cell)] = _COIN
    tiles[int(state[0]), int(state[1])] = _AGENT
    return np.repeat(np.repeat(tiles, tile_pixels, axis=0), tile_pixels, axis=1)


def _positions(trajectories_or_positions: Sequence[Trajectory] | np.ndarray) -> np.ndarray:
    if isinstance(trajectories_or_positions, np.ndarray):
        pos = trajectories_or_positions
    else:
        items = list(trajectories_or_positions)
        if items and not isinstance(items[0], Trajectory):
            pos = np.asarray(items)
        else:
            parts = [t.observations[:, :2] for t in items if len(t)]
            pos = np.concatenate(parts) if parts else np.zeros((0, 2))
    pos = np.asarray(pos, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] < 2:
        raise ValueError(
            "plot_heatmap needs a list of Trajectory or an (n, 2) array of (row, col) positions, "
            f"got an array of shape {pos.shape}"
        )
    return np.rint(pos[:, :2]).astype(np.int64)


def visitation_counts(
    trajectories_or_positions: Sequence[Trajectory] | np.ndarray,
    game_map: CoinGathererMap | None = None,
) -> np.ndarray:
    """(rows, cols) visit counts of the positions (trajectory start/end observations)."""
    game_map = game_map or load_map()
    pos = _positions(trajectories_or_positions)
    inside = (
        (pos[:, 0] >= 0) & (pos[:, 0] < game_map.rows) & (pos[:, 1] >= 0) & (pos[:, 1] < game_map.cols)
    )
    if not inside.all():
        bad = pos[~inside][0].tolist()
        raise ValueError(f"position {bad} lies outside the {game_map.rows}x{game_map.cols} map")
    counts = np.zeros((game_map.rows, game_map.cols), dtype=np.int64)
    np.add.at(counts, (pos[:, 0], pos[:, 1]), 1)
    return counts


def plot_heatmap(
    trajectories_or_positions: Sequence[Trajectory] | np.ndarray,
    path: str | Path,
    title: str | None = None,
) -> Path:
    """Write a PNG visitation heat map over the map; return the path.

    Accepts a list of :class:`~asa_plugin.contracts.records.Trajectory` (every step's start and end
    observation counts as a visit) or an ``(n, 2)`` array of ``(row, col)`` positions.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm

    game_map = load_map()
    counts = visitation_counts(trajectories_or_positions, game_map)
    background = np.where(game_map.free, 1.0, 0.25)
    background[game_map.dropoff.reshape(game_map.free.shape)] = 0.85
    fig, ax = plt.subplots(figsize=(6.8, 4.8), dpi=100)
    ax.imshow(background, cmap="gray", vmin=0.0, vmax=1.0, interpolation="nearest")
    masked = np.ma.masked_where(counts == 0, counts)
    if counts.max() > 0:
        image = ax.imshow(
            masked, cmap="inferno", norm=LogNorm(vmin=1, vmax=max(counts.max(), 2)),
            interpolation="nearest", alpha=0.9,
        )
        fig.colorbar(image, ax=ax, shrink=0.8, label="visits")
    coin_rows, coin_cols = np.divmod(game_map.coin_cells, game_map.cols)
    ax.scatter(coin_cols, coin_rows, marker="o", s=18, c="gold", edgecolors="black", linewidths=0.5)
    ax.set_title(title or f"Coin-gatherer visitation ({int(counts.sum())} visits)")
    ax.set_xticks([])
    ax.set_yticks([])
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    plt.close(fig)
    return path
