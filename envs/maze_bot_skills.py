"""Maze-bot's pre-trained behavioural skills and its :class:`~asa_plugin.protocols.EnvSuite`.

The skills are open-loop wheel-command sequences with fixed durations (the calibration of
``maze_bot.py`` makes full power ~0.2 tile per step and ~30 degrees of turn per step):

* ``forward``: both wheels +1 for 5 steps, about one tile ahead;
* ``backward``: both wheels -1 for 5 steps, about one tile back;
* ``turn_left``: left -1, right +1 for 3 steps, about +90 degrees (counter-clockwise).

There is deliberately no turn-right skill: that is the missing skill ASA should find. The
reference skills are ``ideal`` (turn right, 3 steps) and ``bad`` (uniformly random wheel
commands for 5 steps). Every command is in ``{-1, 0, 1}`` so the skills work unchanged with
``discrete_actions=True`` (where they emit the ``MultiDiscrete`` indices ``command + 1``).
"""

from __future__ import annotations

from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from asa_plugin.envs import MAZE_BOT_ID
from asa_plugin.envs.maze_bot import STEP_PENALTY
from asa_plugin.stop_functions import FixedDuration

FORWARD_STEPS = 5
TURN_STEPS = 3
BAD_STEPS = 5

#: (left, right) wheel commands of each open-loop skill
COMMANDS: dict[str, tuple[float, float]] = {
    "forward": (1.0, 1.0),
    "backward": (-1.0, -1.0),
    "turn_left": (-1.0, 1.0),
    "turn_right": (1.0, -1.0),
}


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


class RandomCommandSkill(_MazeBotSkill):
    """Uniformly random wheel commands (continuous in [-1, 1], or uniform over {-1, 0, 1})."""

    def __init__(self, name: str = "bad", duration: int = BAD_STEPS, discrete_actions: bool = False):
        super().__init__(name, duration, discrete_actions)
        self.rng = np.random.default_rng(0)

    def act(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        if self.discrete_actions:
            return self.rng.integers(0, 3, size=(len(slots), 2)).astype(np.int64)
        return self.rng.uniform(-1.0, 1.0, size=(len(slots), 2)).astype(np.float32)


def make_skill(name: str, discrete_actions: bool = False) -> OpenLoopSkill:
    """One of ``forward``, ``backward``, ``turn_left``, ``turn_right`` (fresh instance)."""
    if name not in COMMANDS:
        raise ValueError(f"unknown Maze-bot skill {name!r}; choose one of {sorted(COMMANDS)}")
    duration = TURN_STEPS if name.startswith("turn") else FORWARD_STEPS
    return OpenLoopSkill(name, COMMANDS[name], duration, discrete_actions)


class MazeBotSuiteParams(BaseModel):
    """Parameters of the ``asa/MazeBot-v0`` env suite."""

    model_config = ConfigDict(extra="forbid")

    lidar_rays: int = Field(16, ge=1, description="number of horizontal LIDAR rays")
    frame_skip: int = Field(
        20, ge=1, description="physics substeps (0.01 s each) per agent step; the skills are "
        "calibrated for 20"
    )
    skill_cap: int = Field(
        20, ge=1, description="maximum primitive steps of one skill execution in the hierarchy"
    )
    discrete_actions: bool = Field(
        False, description="MultiDiscrete([3, 3]) wheel commands {-1, 0, 1} instead of Box([-1, 1]^2)"
    )
    max_episode_steps: int | None = Field(
        None, ge=1, description="primitive-step time limit of the single env (None: no limit; "
        "the hierarchy's horizon ends episodes)"
    )
    penalty_per: Literal["decision", "agent_step"] = Field(
        "decision", description="what the -0.05 time penalty is charged per: 'decision' (one "
        "high-level step, whatever its length; the env pays 0 per agent step) or 'agent_step' "
        "(the flat env's reward, summed over a skill's steps)",
    )
    batch_strategy: str = Field(
        "loop", pattern="^(loop|threads|rollout)$",
        description="how MazeBotBatch steps its copies: loop, threads or rollout "
        "(see benchmarks/bench_maze_bot.py)",
    )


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
        p = MazeBotSuiteParams(**params)
        self.params = p
        self.skill_cap = p.skill_cap
        self.decision_reward = STEP_PENALTY if p.penalty_per == "decision" else 0.0

    def _env_kwargs(self) -> dict[str, Any]:
        p = self.params
        return {
            "lidar_rays": p.lidar_rays,
            "frame_skip": p.frame_skip,
            "discrete_actions": p.discrete_actions,
            "max_episode_steps": p.max_episode_steps,
            "step_penalty": 0.0 if p.penalty_per == "decision" else STEP_PENALTY,
        }

    def make_env(self) -> Any:
        """A single gymnasium env (with ``get_state``/``set_state``)."""
        from asa_plugin.envs.maze_bot import MazeBotEnv

        return MazeBotEnv(**self._env_kwargs())

    def make_batched(self, num_envs: int, seed: int | None = None) -> Any:
        """``num_envs`` copies stepped together."""
        from asa_plugin.envs.maze_bot import MazeBotBatch

        return MazeBotBatch(
            num_envs, seed=seed, strategy=self.params.batch_strategy, **self._env_kwargs()
        )

    def skills(self) -> list[OpenLoopSkill]:
        """Fresh ``forward``, ``backward``, ``turn_left`` (in high-level action order)."""
        d = self.params.discrete_actions
        return [make_skill(name, d) for name in ("forward", "backward", "turn_left")]

    def reference_skills(self) -> dict[str, _MazeBotSkill]:
        """``{"ideal": turn right, "bad": random wheel commands}``."""
        d = self.params.discrete_actions
        return {
            "ideal": make_skill("turn_right", d),
            "bad": RandomCommandSkill("bad", BAD_STEPS, d),
        }

    def __repr__(self) -> str:
        return f"MazeBotSuite({self.params.model_dump()})"
