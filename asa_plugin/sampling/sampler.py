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

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from gymnasium import spaces

from asa_plugin.contracts.boundary import (
    NUMERIC_KINDS,
    check_env_flags,
    check_env_observations,
    check_env_rewards,
)
from asa_plugin.contracts.protocols import Skill, VectorEnv
from asa_plugin.contracts.records import HighLevelStep, Trajectory

_RNG_ATTRIBUTES = ("rng", "_rng", "np_random", "_np_random")

#: ``decide(observations (k, d), copies (k,)) -> (skills (k,), extras)``: the high-level policy
#: for the copies at a decision point; ``extras`` maps names to per-copy arrays (values,
#: log-probabilities) that :meth:`HierarchySampler.collect` stores next to the decisions.
Decide = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, dict[str, np.ndarray]]]


def skill_rng(seed: int | None, index: int) -> np.random.Generator:
    """The generator given to skill ``index``; depends only on the seed and the index."""
    if seed is None:
        return np.random.default_rng()
    return np.random.default_rng([int(seed), int(index)])


def find_generator(obj: Any) -> tuple[str, np.random.Generator] | None:
    """The numpy Generator a batched env keeps its randomness in, if it exposes one."""
    for name in _RNG_ATTRIBUTES:
        value = getattr(obj, name, None)
        if isinstance(value, np.random.Generator):
            return name, value
    return None


def get_states(env: VectorEnv, indices: np.ndarray) -> list[Any]:
    """Restorable states of copies ``indices``: the env's batched ``get_states`` when it has one."""
    batched = getattr(env, "get_states", None)
    if callable(batched):
        return list(batched(indices))
    return [env.get_state(int(i)) for i in indices]


# --------------------------------------------------------------------------------------------
# Skill execution
# --------------------------------------------------------------------------------------------


class SkillRunner:
    """Executes skills in the slots (env copies) of a batched env; see the module docstring.

    Args:
        batched_env: the task, ``num_envs`` copies (no auto-reset).
        skills: the skill set in high-level action order.
        skill_cap: maximum primitive actions of one execution.
        seed: seeds every skill's generator (``skill_rng(seed, index)``); ``None``: unseeded.
        compiled: let skills that offer ``run`` execute to their end in one call; ``False``
            ticks every skill (the reference path; both give the same transitions).

    ``obs`` holds every copy's current observation; :meth:`begin` starts executions,
    :meth:`tick` advances the ticking ones by one primitive step, :meth:`pop_finished` hands out
    the executions that ended, with their primitive-step count, summed reward and termination.
    """

    def __init__(
        self,
        batched_env: VectorEnv,
        skills: Sequence[Skill],
        skill_cap: int,
        seed: int | None = None,
        compiled: bool = True,
    ):
        self.env = batched_env
        self.skills: list[Skill] = list(skills)
        self.skill_cap = int(skill_cap)
        self.compiled = bool(compiled)
        n = int(batched_env.num_envs)
        self.num_envs = n
        space = batched_env.observation_space
        self.obs_dtype = space.dtype if isinstance(space, spaces.Box) else np.float32
        self.obs = np.zeros((n, *getattr(space, "shape", ())), dtype=self.obs_dtype)
        low = batched_env.action_space
        self._low_actions = np.zeros((n, *low.shape), dtype=low.dtype)
        self.steps = np.zeros(n, dtype=np.int64)
        self.reward = np.zeros(n, dtype=np.float64)
        self.terminated = np.zeros(n, dtype=bool)
        self.skill_of = np.full(n, -1, dtype=np.int64)
        self.cap_of = np.full(n, self.skill_cap, dtype=np.int64)
        self._ticking: dict[int, np.ndarray] = {}
        self._finished: list[np.ndarray] = []
        self.ticks = 0  # masked env.step calls (for the benchmarks)
        self.busy_slot_ticks = 0  # slots advanced by those calls
        self.reseed(seed)

    def reseed(self, seed: int | None) -> None:
        """New skill generators from ``seed``; resets every skill's per-slot memory."""
        if self.n_running:
            raise RuntimeError("SkillRunner.reseed: executions are still running")
        self.seed = seed
        self.rngs = [skill_rng(seed, k) for k in range(len(self.skills))]
        for skill, rng in zip(self.skills, self.rngs):
            skill.reset(self.num_envs, rng)

    def add_skill(self, skill: Skill) -> None:
        """Append a skill (its generator is ``skill_rng(seed, new index)``)."""
        rng = skill_rng(self.seed, len(self.skills))
        skill.reset(self.num_envs, rng)
        self.skills.append(skill)
        self.rngs.append(rng)

    @property
    def n_running(self) -> int:
        """Executions begun and not yet handed out by :meth:`pop_finished`."""
        return int(np.count_nonzero(self.skill_of >= 0))

    @property
    def n_ticking(self) -> int:
        return sum(len(s) for s in self._ticking.values())

    def set_observations(self, indices: np.ndarray, observations: np.ndarray) -> None:
        self.obs[indices] = observations

    # -- starting executions ------------------------------------------------------------------
    def begin(self, slots: np.ndarray, skill_indices: np.ndarray,
              max_steps: np.ndarray | None = None) -> None:
        """Start skill ``skill_indices[j]`` in slot ``slots[j]`` (slots must be idle), for at
        most ``max_steps[j]`` primitive steps (default and upper bound: the skill cap)."""
        slots = np.asarray(slots, dtype=np.int64)
        skill_indices = np.asarray(skill_indices, dtype=np.int64)
        if np.any(self.skill_of[slots] >= 0):
            busy = slots[self.skill_of[slots] >= 0]
            raise RuntimeError(f"SkillRunner.begin: slot {int(busy[0])} is still executing a skill")
        caps = np.full(slots.size, self.skill_cap, dtype=np.int64)
        if max_steps is not None:
            caps = np.minimum(caps, np.asarray(max_steps, dtype=np.int64))
            if caps.size and caps.min() < 1:
                raise ValueError("SkillRunner.begin: max_steps must be >= 1 for every slot")
        self.skill_of[slots] = skill_indices
        self.cap_of[slots] = caps
        self.steps[slots] = 0
        self.reward[slots] = 0.0
        self.terminated[slots] = False
        ran: list[np.ndarray] = []
        for k in np.unique(skill_indices):
            in_group = skill_indices == k
            group = slots[in_group]
            skill = self.skills[int(k)]
            skill.begin(group, self.obs[group])
            result = None
            if self.compiled and (caps[in_group] == caps[in_group][0]).all():
                result = self._run_to_end(skill, group, int(caps[in_group][0]))
            if result is None:
                if int(k) in self._ticking:
                    self._ticking[int(k)] = np.sort(np.concatenate([self._ticking[int(k)], group]))
                else:
                    self._ticking[int(k)] = group
                continue
            steps, rewards, terminated = result
            self.steps[group] = steps
            self.reward[group] = rewards
            self.terminated[group] = terminated
            ran.append(group)
        if ran:
            done = np.concatenate(ran)
            obs = np.asarray(self.env.observations())
            if obs.shape != self.obs.shape or obs.dtype.kind not in NUMERIC_KINDS or \
                    not np.isfinite(obs[done]).all():
                check_env_observations(self.env, "observations() after a skill's run",
                                       obs, self.obs.shape, rows=done)
            self.obs[done] = obs[done]
            self._finished.append(done)

    def _run_to_end(self, skill: Any, group: np.ndarray, cap: int) -> tuple[np.ndarray, ...] | None:
        run = getattr(skill, "run", None)
        if not callable(run):
            return None
        result = run(self.env, group, cap)
        if result is None:
            return None
        steps, rewards, terminated = (np.asarray(x) for x in result)
        k = group.size
        if steps.shape != (k,) or rewards.shape != (k,) or terminated.shape != (k,):
            raise ValueError(
                f"{type(skill).__name__}.run must return (steps, rewards, terminated) with one "
                f"entry per slot ({k}), got shapes {steps.shape}, {rewards.shape}, {terminated.shape}"
            )
        if k and (steps.min() < 1 or steps.max() > cap):
            raise ValueError(
                f"{type(skill).__name__}.run returned step counts outside 1..{cap} "
                "(max_steps); a run must take at least one and at most max_steps steps"
            )
        return steps.astype(np.int64), rewards.astype(np.float64), terminated.astype(bool)

    # -- ticking ------------------------------------------------------------------------------
    def tick(self, record: Callable[..., None] | None = None) -> None:
        """One primitive step of every ticking execution (one batched act per skill, one env
        step). ``record(slots, observations, steps, actions)``, if given, sees every slot's
        observation, step count and action before the step (demonstrations are made of these)."""
        if not self._ticking:
            return
        groups = list(self._ticking.items())
        live_all = groups[0][1] if len(groups) == 1 else np.concatenate([g for _, g in groups])
        low = self._low_actions
        for k, live in groups:
            low[live] = self.skills[k].act(self.obs[live], self.steps[live], live)
        if record is not None:
            record(live_all, self.obs[live_all].copy(), self.steps[live_all].copy(),
                   low[live_all].copy())
        mask = np.zeros(self.num_envs, dtype=bool)
        mask[live_all] = True
        obs, rewards, terminated = self.env.step(low, mask)
        self.ticks += 1
        self.busy_slot_ticks += live_all.size
        # the env's output checked where it enters (cheap tests first; see asa_plugin.contracts.boundary);
        # the rewards' finiteness is checked once per execution, on their sums (pop_finished)
        obs, rewards, terminated = np.asarray(obs), np.asarray(rewards), np.asarray(terminated)
        if obs.shape != self.obs.shape or obs.dtype.kind not in NUMERIC_KINDS or \
                not np.isfinite(obs).all():
            check_env_observations(self.env, "step(actions, mask)", obs, self.obs.shape,
                                   rows=live_all)
        if rewards.shape != self.reward.shape or rewards.dtype.kind not in NUMERIC_KINDS:
            check_env_rewards(self.env, "step(actions, mask)", rewards, self.num_envs)
        if terminated.shape != self.terminated.shape or terminated.dtype != bool:
            terminated = check_env_flags(self.env, "step(actions, mask)", terminated,
                                         self.num_envs)
        self.obs[live_all] = obs[live_all]
        self.reward[live_all] += rewards.astype(np.float64, copy=False)[live_all]
        self.steps[live_all] += 1
        ended_all = []
        for k, live in groups:
            term = terminated[live]
            if term.any():
                self.terminated[live[term]] = True
            ended = term | (self.steps[live] >= self.cap_of[live])
            rest = live[~ended]
            if rest.size:
                fired = np.asarray(
                    self.skills[k].stop_function.should_stop(self.obs[rest], self.steps[rest], rest),
                    dtype=bool,
                ).reshape(-1)
                stopped = np.concatenate([live[ended], rest[fired]]) if fired.any() else live[ended]
                rest = rest[~fired]
            else:
                stopped = live
            if stopped.size:
                ended_all.append(stopped)
            if rest.size:
                self._ticking[k] = rest
            else:
                del self._ticking[k]
        if ended_all:
            self._finished.append(np.concatenate(ended_all))

    def pop_finished(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Executions ended since the last call, in slot order: ``(slots, steps, rewards,
        terminated)``; the slots become idle."""
        if not self._finished:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty, np.zeros(0), np.zeros(0, dtype=bool)
        slots = np.sort(np.concatenate(self._finished))
        self._finished = []
        rewards = self.reward[slots]  # a copy; non-finite if any step's reward was
        if not np.isfinite(rewards).all():
            bad = int(np.flatnonzero(~np.isfinite(rewards))[0])
            skill = int(self.skill_of[slots[bad]])
            check_env_rewards(self.env, f"step (the rewards of one execution of skill {skill} "
                              "summed)", self.reward, self.num_envs, rows=slots)
        self.skill_of[slots] = -1
        return slots, self.steps[slots].copy(), rewards, self.terminated[slots].copy()

    def run_until_stopped(self, record: Callable[..., None] | None = None) -> None:
        """Tick until no execution is ticking (lockstep: everything begun has ended)."""
        while self._ticking:
            self.tick(record)


# --------------------------------------------------------------------------------------------
# High-level steps, episodes and records
# --------------------------------------------------------------------------------------------


@dataclass
class Rollout:
    """``T`` consecutive high-level steps of each of ``N`` copies (arrays ``(T, N, ...)``).

    ``observations[t, i]`` is where decision ``t`` of copy ``i`` was taken; ``rewards`` include
    the decision reward; ``terminal_observations[t, i]`` is the last observation of an episode
    that ended at step ``t`` (the copy was reset, so ``observations[t + 1, i]`` starts the next
    one). ``extras`` are what the ``decide`` callback returned per decision (values, log-probs).
    ``episode_starts[t, i]``: step ``t`` is the first of an episode (SB3's ``episode_starts``).
    """

    observations: np.ndarray
    actions: np.ndarray
    rewards: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    terminal_observations: np.ndarray
    episode_starts: np.ndarray
    low_level_steps: np.ndarray
    last_observations: np.ndarray
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    seconds: float = 0.0
    rounds: int = 0
    slot_use: float = 1.0  # share of (copy, round) pairs in which the copy's skill advanced

    @property
    def dones(self) -> np.ndarray:
        return self.terminated | self.truncated

    @property
    def next_observations(self) -> np.ndarray:
        """``s_{t+1}`` per step: the terminal observation where an episode ended."""
        nxt = np.concatenate([self.observations[1:], self.last_observations[None]], axis=0)
        return np.where(self.dones[..., None], self.terminal_observations, nxt)


class HierarchySampler:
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

    def collect(self, n_steps: int, decide: Decide) -> Rollout:
        """No waiting: ``n_steps`` high-level steps of every copy (see the module docstring).

        ``decide`` is called once per round with the observations of all copies at a decision
        point (and their indices) and returns their skills plus per-decision extras.
        """
        started = time.perf_counter()
        T, N = int(n_steps), self.num_envs
        if T < 1:
            raise ValueError(f"collect needs n_steps >= 1, not {n_steps}")
        obs_shape = self.runner.obs.shape[1:]
        observations = np.zeros((T, N, *obs_shape), dtype=self.runner.obs_dtype)
        terminal = np.zeros_like(observations)
        actions = np.zeros((T, N), dtype=np.int64)
        rewards = np.zeros((T, N), dtype=np.float64)
        terminated = np.zeros((T, N), dtype=bool)
        truncated = np.zeros((T, N), dtype=bool)
        starts = np.zeros((T, N), dtype=bool)
        low = np.zeros((T, N), dtype=np.int64)
        extras: dict[str, np.ndarray] = {}
        issued = np.zeros(N, dtype=np.int64)
        ready = np.ones(N, dtype=bool)
        runner = self.runner
        rounds = busy = 0
        while True:
            deciders = np.flatnonzero(ready & (issued < T))
            if deciders.size:
                obs = runner.obs[deciders]
                chosen, extra = decide(obs, deciders)
                chosen = self._check_actions(chosen, deciders.size)
                t = issued[deciders]
                observations[t, deciders] = obs
                actions[t, deciders] = chosen
                starts[t, deciders] = self.episode_starts[deciders]
                for key, value in (extra or {}).items():
                    value = np.asarray(value)
                    if key not in extras:
                        extras[key] = np.zeros((T, N, *value.shape[1:]), dtype=value.dtype)
                    extras[key][t, deciders] = value
                issued[deciders] += 1
                ready[deciders] = False
                self._begin(deciders, chosen)
            elif runner.n_running == 0:
                break
            rounds += 1
            busy += runner.n_running
            runner.tick()
            slots, steps, reward, term = runner.pop_finished()
            if slots.size:
                reward, trunc, end_obs, _ = self._finish(slots, steps, reward, term)
                t = issued[slots] - 1
                rewards[t, slots] = reward
                terminated[t, slots] = term
                truncated[t, slots] = trunc
                low[t, slots] = steps
                done = term | trunc
                terminal[t[done], slots[done]] = end_obs[done]
                ready[slots] = True
        return Rollout(
            observations=observations, actions=actions, rewards=rewards, terminated=terminated,
            truncated=truncated, terminal_observations=terminal, episode_starts=starts,
            low_level_steps=low, last_observations=self.observations, extras=extras,
            seconds=time.perf_counter() - started, rounds=rounds,
            slot_use=busy / max(1, rounds * N),
        )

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
