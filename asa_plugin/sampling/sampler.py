"""Executing skills over a :class:`~asa_plugin.contracts.protocols.VectorEnv`: the sampler every adapter shares.

A hierarchical agent's high level chooses a skill; the skill then takes primitive actions until
its stop function fires, the episode terminates, or ``skill_cap`` primitive steps were taken.
That execution is one *high-level step*. This module runs many env copies ("slots") at once:

* :class:`SkillRunner` executes skills in slots. A skill that can run to its end in one call
  (``skill.run(env, slots, max_steps)``, e.g. a table-driven walker compiled with numba) does so
  the moment it begins; every other skill is *ticked*: per low-level tick one batched
  ``skill.act`` per running skill, one masked ``env.step`` for all ticking slots, then one batched
  stop test per skill. ``compiled=False`` ticks every skill (the plain reference path).
* :class:`HierarchySampler` turns executions into high-level steps: the summed reward (plus the
  suite's per-decision reward), episodes that end on termination or after ``horizon`` decisions
  (truncation), automatic resets, episode statistics, and the records the detector reads
  (:class:`~asa_plugin.contracts.records.HighLevelStep` with restorable env states). It samples in two ways:

  - :meth:`HierarchySampler.collect`: **no waiting**. A copy whose skill has stopped is decided
    again at once, by one batched ``decide`` call per round for all copies at a decision point,
    while the other copies' skills keep running. Every copy contributes exactly ``n_steps``
    consecutive high-level steps of its own episode stream, so the result is laid out like an
    SB3 rollout buffer (``(n_steps, num_envs)``) and per-copy GAE is unchanged;
  - :meth:`HierarchySampler.step`: lockstep, every copy runs one skill and the call returns when
    the slowest has stopped (what an SB3 ``VecEnv.step`` must do; see
    :class:`~asa_plugin.sampling.vec_env.HierarchicalVecEnv`).

Rewards of a high-level step are ``sum of primitive rewards`` plus ``decision_reward`` unless the
step terminated the episode. The discount used for the reported ``discounted_return`` is
``gamma`` per high-level step.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from asa_plugin.contracts.boundary import (
    NUMERIC_KINDS,
    check_env_observations,
)
from asa_plugin.contracts.protocols import Skill, VectorEnv
from asa_plugin.contracts.records import HighLevelStep, Trajectory
from asa_plugin.sampling.collect import CollectWithoutWaiting
from asa_plugin.sampling.skill_runner import SkillRunner, find_generator, get_states


class HierarchySampler(CollectWithoutWaiting):
    """High-level episodes over a :class:`SkillRunner`; see the module docstring.

    Args:
        batched_env: the task, ``num_envs`` copies (no auto-reset).
        skills: the skill set in high-level action order.
        horizon: high-level steps per episode (then it is truncated).
        skill_cap: maximum primitive actions of one skill execution.
        seed: seeds the batched env and every skill's generator (``None``: not seeded).
        record_states: store restorable env states at every skill start/end (the detector's
            candidates need them to train new skills).
        gamma: discount per high-level step of the episodes' ``discounted_return``.
        decision_reward: added to every high-level step that does not terminate its episode.
        compiled: see :class:`SkillRunner`.
    """

    def __init__(
        self,
        batched_env: VectorEnv,
        skills: Sequence[Skill],
        horizon: int,
        skill_cap: int,
        seed: int | None = None,
        record_states: bool = True,
        gamma: float = 0.99,
        decision_reward: float = 0.0,
        compiled: bool = True,
    ):
        if not skills:
            raise ValueError("skills must hold at least one Skill; the high level chooses among them")
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1 high-level step, not {horizon}")
        if skill_cap is None or int(skill_cap) < 1:
            raise ValueError(
                f"skill_cap must be an int >= 1 (low-level steps per skill execution), not "
                f"{skill_cap!r}; use the suite's skill_cap when you have no other value"
            )
        self.env = batched_env
        self.horizon = int(horizon)
        self.record_states = bool(record_states)
        self.gamma = float(gamma)
        self.decision_reward = float(decision_reward)
        self.num_envs = n = int(batched_env.num_envs)
        if seed is not None:
            batched_env.seed(seed)
        self.runner = SkillRunner(batched_env, skills, skill_cap, seed, compiled)
        self._pending_seed: int | None = None
        self._action = np.zeros(n, dtype=np.int64)
        self._start_obs: list[Any] = [None] * n
        self._start_states: list[Any] = [None] * n
        self._ep_len = np.zeros(n, dtype=np.int64)
        self._ep_return = np.zeros(n, dtype=np.float64)
        self._ep_discounted = np.zeros(n, dtype=np.float64)
        self._ep_discount = np.ones(n, dtype=np.float64)
        self._ep_low_level = np.zeros(n, dtype=np.int64)
        self.episode_starts = np.ones(n, dtype=bool)
        self._open: list[list[HighLevelStep]] = [[] for _ in range(n)]
        self._finished: list[Trajectory] = []
        self._episode_stats: list[dict[str, Any]] = []
        self._reset_all()

    # ------------------------------------------------------------------ properties
    @property
    def skills(self) -> list[Skill]:
        return self.runner.skills

    @property
    def n_skills(self) -> int:
        return len(self.runner.skills)

    @property
    def skill_cap(self) -> int:
        return self.runner.skill_cap

    @property
    def seed(self) -> int | None:
        return self.runner.seed

    @property
    def observations(self) -> np.ndarray:
        """Every copy's current observation (where its next decision is taken), a copy."""
        return self.runner.obs.copy()

    # ------------------------------------------------------------------ episodes
    def _states_of(self, indices: np.ndarray) -> list[Any]:
        if not self.record_states:
            return [None] * len(indices)
        return get_states(self.env, indices)

    def _reset_counters(self, idx: np.ndarray) -> None:
        self._ep_len[idx] = 0
        self._ep_return[idx] = 0.0
        self._ep_discounted[idx] = 0.0
        self._ep_discount[idx] = 1.0
        self._ep_low_level[idx] = 0
        self.episode_starts[idx] = True

    def _reset_at(self, indices: np.ndarray) -> np.ndarray:
        """``env.reset_at(indices)``: the observations, checked (one finite row per index)."""
        obs = np.asarray(self.env.reset_at(indices))
        shape = (len(indices), *self.runner.obs.shape[1:])
        if obs.shape != shape or obs.dtype.kind not in NUMERIC_KINDS or not np.isfinite(obs).all():
            check_env_observations(self.env, "reset_at(indices)", obs, shape)
        return obs

    def _reset_all(self) -> None:
        idx = np.arange(self.num_envs)
        self.runner.set_observations(idx, self._reset_at(idx))
        states = self._states_of(idx)
        for i in idx:
            self._start_states[i] = states[i]
        self._reset_counters(idx)

    def reset(self) -> np.ndarray:
        """Reset every copy (applying a seed given to :meth:`seed` first); open segments are
        closed into finished trajectories. Returns the observations."""
        if self.runner.n_running:
            raise RuntimeError("HierarchySampler.reset: skills are still executing")
        if self._pending_seed is not None:
            seed, self._pending_seed = self._pending_seed, None
            self.env.seed(seed)
            self.runner.reseed(seed)
        for i in range(self.num_envs):
            if self._open[i]:
                self._finished.append(Trajectory(self._open[i]))
                self._open[i] = []
        self._reset_all()
        return self.observations

    def set_seed(self, seed: int) -> None:
        """Seed the batched env and the skill generators at the next :meth:`reset`."""
        self._pending_seed = int(seed)

    def add_skill(self, skill: Skill) -> None:
        """Append a skill: it becomes high-level action ``n_skills``."""
        self.runner.add_skill(skill)

    def _check_actions(self, actions: np.ndarray, k: int) -> np.ndarray:
        actions = np.asarray(actions).reshape(-1).astype(np.int64)
        if actions.shape[0] != k:
            raise ValueError(f"step needs one skill index per env ({k}), got {actions.shape[0]}")
        if actions.size and (actions.min() < 0 or actions.max() >= self.n_skills):
            raise ValueError(
                f"skill indices must be in 0..{self.n_skills - 1} (the current skill set), "
                f"got {actions.min()}..{actions.max()}"
            )
        return actions

    def _begin(self, slots: np.ndarray, actions: np.ndarray) -> np.ndarray:
        """Start the chosen skills; returns the start observations (a fresh (k, d) array)."""
        start = self.runner.obs[slots].copy()
        self._action[slots] = actions
        start_obs = self._start_obs
        for i, row in zip(slots.tolist(), list(start)):
            start_obs[i] = row
        self.runner.begin(slots, actions)
        return start

    def _finish(self, slots: np.ndarray, steps: np.ndarray, rewards: np.ndarray,
                terminated: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """Book the executions that ended in ``slots`` as high-level steps; reset finished
        episodes. Returns ``(rewards incl. decision reward, truncated, end observations,
        stats of the episodes that ended, in slot order)``."""
        if self.decision_reward:
            rewards = rewards + np.where(terminated, 0.0, self.decision_reward)
        end_obs = self.runner.obs[slots].copy()
        end_states = self._states_of(slots)
        self._ep_len[slots] += 1
        self._ep_return[slots] += rewards
        self._ep_discounted[slots] += self._ep_discount[slots] * rewards
        self._ep_discount[slots] *= self.gamma
        self._ep_low_level[slots] += steps
        truncated = ~terminated & (self._ep_len[slots] >= self.horizon)
        dones = terminated | truncated
        start_obs, start_states, open_ = self._start_obs, self._start_states, self._open
        for i, skill, end, end_state, n, r in zip(slots.tolist(), self._action[slots].tolist(),
                                                  list(end_obs), end_states, steps.tolist(),
                                                  rewards.tolist()):
            open_[i].append(HighLevelStep(skill, start_obs[i], end, start_states[i], end_state,
                                          n, r))
            start_states[i] = end_state
        self.episode_starts[slots] = False
        stats: list[dict] = []
        ended = slots[dones]
        if ended.size:
            for i, term in zip(ended, terminated[dones].tolist()):
                record = {
                    "return": float(self._ep_return[i]),
                    "discounted_return": float(self._ep_discounted[i]),
                    "length": int(self._ep_len[i]),
                    "low_level_steps": int(self._ep_low_level[i]),
                    "terminated": bool(term),
                }
                stats.append(record)
                self._episode_stats.append(record)
                self._finished.append(Trajectory(self._open[i]))
                self._open[i] = []
            self.runner.set_observations(ended, self._reset_at(ended))
            for i, state in zip(ended, self._states_of(ended)):
                self._start_states[i] = state
            self._reset_counters(ended)
        return rewards, truncated, end_obs, stats

    # ------------------------------------------------------------------ sampling
    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
        """Lockstep: every copy runs ``actions[i]`` to its end. Returns SB3's
        ``(next observations, rewards, dones, infos)``; finished copies are reset, with
        ``terminal_observation`` / ``TimeLimit.truncated`` / ``episode`` in their infos."""
        n = self.num_envs
        actions = self._check_actions(actions, n)
        slots = np.arange(n)
        self._begin(slots, actions)
        self.runner.run_until_stopped()
        done_slots, steps, rewards, terminated = self.runner.pop_finished()
        rewards, truncated, end_obs, stats = self._finish(done_slots, steps, rewards, terminated)
        # done_slots == arange(n): everything begun has ended
        dones = terminated | truncated
        infos: list[dict[str, Any]] = [{"low_level_steps": int(s)} for s in steps]
        for j, record in zip(np.flatnonzero(dones), stats):
            infos[j]["terminal_observation"] = end_obs[j]
            infos[j]["TimeLimit.truncated"] = bool(truncated[j])
            infos[j]["episode"] = {"r": record["return"], "l": record["length"], "t": 0.0}
        return self.observations, rewards.astype(np.float32), dones, infos


    # ------------------------------------------------------------------ records
    def pop_trajectories(self) -> list[Trajectory]:
        """Segments recorded since the last call: finished episodes, then the open parts of
        running episodes (which continue in a fresh segment)."""
        out = self._finished
        self._finished = []
        for i in range(self.num_envs):
            if self._open[i]:
                out.append(Trajectory(self._open[i]))
                self._open[i] = []
        return out

    def pop_episode_stats(self) -> list[dict]:
        """Stats of episodes finished since the last call: ``{"return", "discounted_return",
        "length", "low_level_steps", "terminated"}`` (terminated: the task ended it, e.g. the
        goal was reached; otherwise the horizon cut it)."""
        out = self._episode_stats
        self._episode_stats = []
        return out

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue sampling identically, as plain data (what
        :func:`asa_plugin.storage.plain_state.write_state` saves; taken between rollouts)."""
        found = find_generator(self.env)
        return {
            "seed": self.runner.seed,
            "pending_seed": self._pending_seed,
            "obs": self.runner.obs.copy(),
            "env_states": [self.env.get_state(i) for i in range(self.num_envs)],
            "batched_rng": None if found is None else (found[0], found[1].bit_generator.state),
            "skill_rngs": [rng.bit_generator.state for rng in self.runner.rngs],
            "ep_len": self._ep_len.copy(),
            "ep_return": self._ep_return.copy(),
            "ep_discounted": self._ep_discounted.copy(),
            "ep_discount": self._ep_discount.copy(),
            "ep_low_level": self._ep_low_level.copy(),
            "episode_starts": self.episode_starts.copy(),
            "gamma": float(self.gamma),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the skill set must already match, added skills included)."""
        if len(state["skill_rngs"]) != self.n_skills:
            raise ValueError(
                f"checkpoint has {len(state['skill_rngs'])} skills but this sampler has "
                f"{self.n_skills}; add the saved skills before load_state_dict"
            )
        self.runner.seed = state["seed"]
        self._pending_seed = state["pending_seed"]
        for i, s in enumerate(state["env_states"]):
            self.env.set_state(i, s)
        if state["batched_rng"] is not None:
            name, rng_state = state["batched_rng"]
            getattr(self.env, name).bit_generator.state = rng_state
        for rng, rng_state in zip(self.runner.rngs, state["skill_rngs"]):
            rng.bit_generator.state = rng_state
        self.runner.obs[:] = np.asarray(state["obs"], dtype=self.runner.obs_dtype)
        states = self._states_of(np.arange(self.num_envs))
        for i in range(self.num_envs):
            self._start_states[i] = states[i]
        self._ep_len[:] = state["ep_len"]
        self._ep_return[:] = state["ep_return"]
        self._ep_discounted[:] = state["ep_discounted"]
        self._ep_discount[:] = state["ep_discount"]
        self._ep_low_level[:] = state["ep_low_level"]
        if "episode_starts" in state:
            self.episode_starts[:] = state["episode_starts"]
        self.gamma = float(state["gamma"])
