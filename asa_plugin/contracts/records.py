"""Typed records for what flows through ASA.

A high-level agent executes skills; each execution is one :class:`HighLevelStep`. Consecutive
steps of one episode (or of the part of an episode sampled in one training iteration) form a
:class:`Trajectory`; the trajectories of one training iteration form a :class:`Batch`, which is
what the detector analyses. The detector answers with :class:`Candidate` records: a sequence of
skills that occurs more often than chance, with the observations and restorable env states in
which its occurrences started and ended.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from asa_plugin.storage.plain_data import checkpointable


@checkpointable
@dataclass
class HighLevelStep:
    """One execution of a skill by the high-level agent.

    Attributes:
        skill: index of the executed skill in the agent's current skill set.
        start_obs: observation when the skill started.
        start_state: restorable env state when the skill started (``StatefulEnv.get_state()``);
            ``None`` when the source cannot provide states (offline logs).
        end_obs: observation when the skill stopped.
        end_state: restorable env state when the skill stopped, or ``None``.
        low_level_steps: number of primitive actions the skill executed.
        reward: sum of the primitive rewards collected during the execution.
    """

    skill: int
    start_obs: np.ndarray
    end_obs: np.ndarray
    start_state: Any = None
    end_state: Any = None
    low_level_steps: int = 0
    reward: float = 0.0


@checkpointable
@dataclass
class Trajectory:
    """Consecutive high-level steps of one episode (or of its part sampled in one iteration)."""

    steps: list[HighLevelStep] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.steps)

    @property
    def skills(self) -> np.ndarray:
        """Skill indices, shape ``(len(self),)``, dtype int64."""
        return np.fromiter((s.skill for s in self.steps), dtype=np.int64, count=len(self.steps))

    @property
    def observations(self) -> np.ndarray:
        """Observations before each skill and after the last one, shape ``(len(self) + 1, d)``."""
        if not self.steps:
            return np.zeros((0, 0), dtype=np.float32)
        obs = [s.start_obs for s in self.steps] + [self.steps[-1].end_obs]
        return np.asarray(obs, dtype=np.float32)

    @property
    def states(self) -> list[Any]:
        """Env states before each skill and after the last one (``len(self) + 1`` entries)."""
        if not self.steps:
            return []
        return [s.start_state for s in self.steps] + [self.steps[-1].end_state]

    @classmethod
    def from_arrays(
        cls,
        skills: Sequence[int],
        observations: np.ndarray | Sequence[Sequence[float]],
        states: Sequence[Any] | None = None,
    ) -> Trajectory:
        """Build a trajectory from a skill list and ``len(skills) + 1`` observations (and states)."""
        obs = np.asarray(observations, dtype=np.float32)
        if obs.shape[0] != len(skills) + 1:
            raise ValueError(
                f"observations must have len(skills) + 1 = {len(skills) + 1} rows "
                f"(one before each skill and one after the last), not {obs.shape[0]}"
            )
        if states is not None and len(states) != len(skills) + 1:
            raise ValueError(
                f"states must have len(skills) + 1 = {len(skills) + 1} entries, not {len(states)}"
            )
        st = list(states) if states is not None else [None] * (len(skills) + 1)
        steps = [
            HighLevelStep(
                skill=int(k),
                start_obs=obs[i],
                end_obs=obs[i + 1],
                start_state=st[i],
                end_state=st[i + 1],
            )
            for i, k in enumerate(skills)
        ]
        return cls(steps)


@checkpointable
@dataclass
class Batch:
    """The high-level trajectories of one training iteration.

    Attributes:
        trajectories: the trajectories (empty ones are allowed and ignored).
        n_skills: size of the skill set the agent chose from during this iteration.
        iteration: index of the training iteration that produced the batch.
    """

    trajectories: list[Trajectory]
    n_skills: int
    iteration: int = 0

    @property
    def n_steps(self) -> int:
        """Total number of high-level steps, ``sum_tau |tau|``."""
        return sum(len(t) for t in self.trajectories)

    def all_observations(self) -> np.ndarray:
        """Every observation of the batch stacked, shape ``(n, d)`` (for normaliser fitting)."""
        parts = [t.observations for t in self.trajectories if len(t)]
        return np.concatenate(parts, axis=0) if parts else np.zeros((0, 0), dtype=np.float32)


@checkpointable
@dataclass
class Candidate:
    """A skill sequence proposed as a new skill.

    Attributes:
        skills: the sequence ``delta`` of skill indices.
        count: ``C(delta)``, how often it occurred in the batch.
        null_count: ``C_H(delta)``, how often a random policy would produce it.
        f_score: ``C / C_H``.
        start_observations: observations where each occurrence started, shape ``(count, d)``.
        end_observations: observations where each occurrence ended, shape ``(count, d)``.
        start_states: env states where each occurrence started (``count`` entries, may be None).
        end_states: env states where each occurrence ended (``count`` entries, may be None).
    """

    skills: tuple[int, ...]
    count: int
    null_count: float
    f_score: float
    start_observations: np.ndarray
    end_observations: np.ndarray
    start_states: list[Any] = field(default_factory=list)
    end_states: list[Any] = field(default_factory=list)

    @property
    def length(self) -> int:
        return len(self.skills)

    def summary(self) -> dict[str, Any]:
        """JSON-serialisable summary (no observations or states)."""
        return {
            "skills": [int(k) for k in self.skills],
            "count": int(self.count),
            "null_count": float(self.null_count),
            "f_score": float(self.f_score),
        }
