"""Maze-bot's pre-trained behavioural skills and its :class:`~asa_plugin.contracts.protocols.EnvSuite`.

The skills are open-loop wheel-command sequences with fixed durations (the calibration of
``maze_bot.py`` makes full power ~0.2 tile per step and ~30 degrees of turn per step):

* ``forward``: both wheels +1 for 5 steps, about one tile ahead;
* ``turn_left``: left -1, right +1 for 3 steps, about +90 degrees (counter-clockwise);
* ``backward``: both wheels -1 for 5 steps, about one tile back (optional);
* ``turn_right``: left +1, right -1 for 3 steps, about -90 degrees (optional; it is the skill
  ASA should find, so a base skill set with it has nothing to discover).

The suite's ``skills`` parameter picks the agent's skill set in high-level action order; the
default is the original experiment's ``[forward, turn_left]``. The reference skills are
``ideal`` (turn right, 3 steps), ``bad`` (uniformly random wheel commands for 5 steps) and
``stall`` (one step with both wheels at 0). Every command is in ``{-1, 0, 1}`` so the skills work
unchanged with ``discrete_actions=True`` (where they emit the ``MultiDiscrete`` indices
``command + 1``).

The open-loop skills also offer ``run(env, slots, max_steps)``: on a
:class:`~asa_plugin.envs.maze_bot.MazeBotVectorEnv` they execute to their end in one call
(:meth:`~asa_plugin.envs.maze_bot.MazeBotVectorEnv.run_commands`), with exactly the transitions of
ticking them with ``act`` and the stop function; on any other env ``run`` returns ``None``.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from asa_plugin.envs import MAZE_BOT_ID
from asa_plugin.envs.maze_bot import STEP_PENALTY
from asa_plugin.envs.maze_bot_params import (  # noqa: F401  (re-exported)
    DEFAULT_SKILLS,
    MazeBotSuiteParams,
    SkillName,
)
from asa_plugin.storage.plain_data import checkpointable
from asa_plugin.training.stop_functions import FixedDuration

FORWARD_STEPS = 5
TURN_STEPS = 3
BAD_STEPS = 5
STALL_STEPS = 1

#: (left, right) wheel commands of each open-loop skill
COMMANDS: dict[str, tuple[float, float]] = {
    "forward": (1.0, 1.0),
    "backward": (-1.0, -1.0),
    "turn_left": (-1.0, 1.0),
    "turn_right": (1.0, -1.0),
}


@checkpointable
class _MazeBotSkill:
    """Shared plumbing: the stop function and per-slot reset."""

    def __init__(self, name: str, duration: int, discrete_actions: bool):
        self.name = name
        self.duration = int(duration)
        self.discrete_actions = bool(discrete_actions)
        self.stop_function = FixedDuration(self.duration)

    def reset(self, num_slots: int, rng: np.random.Generator) -> None:
        self.rng = rng
        self.stop_function.reset(num_slots, rng)

    def begin(self, slots: np.ndarray, start_observations: np.ndarray) -> None:
        self.stop_function.begin(slots, start_observations)

    def _emit(self, commands: np.ndarray) -> np.ndarray:
        """Commands in {-1, 0, 1} (rows of two) -> the env's action format."""
        if self.discrete_actions:
            return (np.rint(commands) + 1).astype(np.int64)
        return commands.astype(np.float32)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r}, duration={self.duration})"


class OpenLoopSkill(_MazeBotSkill):
    """Constant wheel commands for a fixed number of steps."""

    def __init__(
        self, name: str, command: tuple[float, float], duration: int, discrete_actions: bool = False
    ):
        super().__init__(name, duration, discrete_actions)
        self.command = np.asarray(command, dtype=np.float64)

    def act(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        return self._emit(np.tile(self.command, (len(slots), 1)))

    def run(
        self, env: Any, slots: np.ndarray, max_steps: int
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Execute the skill to its end in the copies ``slots`` of ``env`` in one call.

        Runs until the stop function would fire (after ``duration`` primitive steps), the env
        terminates, or ``max_steps`` primitive steps; returns ``(steps int64 (k,), rewards
        float64 (k,) summed primitive rewards, terminated bool (k,))`` with
        ``env.observations()[slots]`` the end observations. The transitions are exactly those
        of ticking the skill with :meth:`act` and ``stop_function.batch``. Returns ``None``
        (tick me instead) when ``env`` is not a :class:`~asa_plugin.envs.maze_bot.MazeBotVectorEnv`
        or the stop function is no longer this skill's fixed duration.
        """
        from asa_plugin.envs.maze_bot import MazeBotVectorEnv

        stop = self.stop_function
        if not isinstance(env, MazeBotVectorEnv) or type(stop) is not FixedDuration:
            return None
        slots = np.asarray(slots, dtype=np.int64).reshape(-1)
        actions = self.act(None, np.zeros(slots.size, dtype=np.int64), slots)
        return env.run_commands(slots, actions, min(stop.n, int(max_steps)))


class RandomCommandSkill(_MazeBotSkill):
    """Uniformly random wheel commands (continuous in [-1, 1], or uniform over {-1, 0, 1})."""

    def __init__(self, name: str = "bad", duration: int = BAD_STEPS, discrete_actions: bool = False):
        super().__init__(name, duration, discrete_actions)
        self.rng = np.random.default_rng(0)

    def act(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        if self.discrete_actions:
            return self.rng.integers(0, 3, size=(len(slots), 2)).astype(np.int64)
        return self.rng.uniform(-1.0, 1.0, size=(len(slots), 2)).astype(np.float32)

    def run(self, env: Any, slots: np.ndarray, max_steps: int) -> None:
        """Always ``None``: a fresh random command every step stays on the tick path."""
        return


def make_skill(name: str, discrete_actions: bool = False) -> OpenLoopSkill:
    """One of ``forward``, ``backward``, ``turn_left``, ``turn_right`` (fresh instance)."""
    if name not in COMMANDS:
        raise ValueError(f"unknown Maze-bot skill {name!r}; choose one of {sorted(COMMANDS)}")
    duration = TURN_STEPS if name.startswith("turn") else FORWARD_STEPS
    return OpenLoopSkill(name, COMMANDS[name], duration, discrete_actions)


class MazeBotSuite:
    """Maze-bot with its deliberately incomplete skill set (``EnvSuite``).

    Attributes:
        env_id: ``asa/MazeBot-v0``.
        skill_cap: primitive-step cap of a skill execution (applied by the hierarchy).
        decision_reward: reward the hierarchy adds to every high-level step that does not reach
            the goal: -0.05 with ``penalty_per="decision"`` (the default), else 0.

    Why the penalty is charged per decision by default: summed per agent step, a turn (3 steps,
    -0.15) is cheaper than a move (5 steps, -0.25), and a TRPO high level at the paper's set-up
    settled on turning on the spot for the whole episode (return exactly 100 x -0.15) instead of
    looking for the goal. The paper reports its gain as "fewer high-level steps", which is the
    per-decision reading.
    """

    env_id = MAZE_BOT_ID

    def __init__(self, **params: Any):
        from asa_plugin.envs.maze_bot import _require_mujoco

        _require_mujoco()  # a clear message when asa-plugin[mujoco] is not installed
        p = MazeBotSuiteParams(**params)
        self.params = p
        self.skill_cap = p.skill_cap
        self.decision_reward = STEP_PENALTY if p.penalty_per == "decision" else 0.0

    def _env_kwargs(self) -> dict[str, Any]:
        p = self.params
        return {
            "lidar_rays": p.lidar_rays,
            "robot": p.robot,
            "frame_skip": p.frame_skip,
            "discrete_actions": p.discrete_actions,
            "max_episode_steps": p.max_episode_steps,
            "step_penalty": 0.0 if p.penalty_per == "decision" else STEP_PENALTY,
        }

    def make_env(self) -> Any:
        """A single gymnasium env (with ``get_state``/``set_state``)."""
        from asa_plugin.envs.maze_bot import MazeBotEnv

        return MazeBotEnv(**self._env_kwargs())

    def make_vector_env(self, num_envs: int, seed: int | None = None) -> Any:
        """``num_envs`` copies stepped together."""
        from asa_plugin.envs.maze_bot import MazeBotVectorEnv

        return MazeBotVectorEnv(
            num_envs, seed=seed, strategy=self.params.batch_strategy, **self._env_kwargs()
        )

    def skills(self) -> list[OpenLoopSkill]:
        """Fresh instances of the ``skills`` parameter (default ``forward``, ``turn_left``), in
        high-level action order."""
        d = self.params.discrete_actions
        return [make_skill(name, d) for name in self.params.skills]

    def reference_skills(self) -> dict[str, _MazeBotSkill]:
        """``{"ideal": turn right (3 steps), "bad": random wheel commands (5 steps), "stall":
        both wheels 0 for one step}``."""
        d = self.params.discrete_actions
        return {
            "ideal": make_skill("turn_right", d),
            "bad": RandomCommandSkill("bad", BAD_STEPS, d),
            "stall": OpenLoopSkill("stall", (0.0, 0.0), STALL_STEPS, d),
        }

    def __repr__(self) -> str:
        return f"MazeBotSuite({self.params.model_dump()})"
