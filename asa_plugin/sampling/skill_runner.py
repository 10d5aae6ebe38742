"""Executing skills in many env copies ("slots") of a
:class:`~asa_plugin.contracts.protocols.VectorEnv` at once (:class:`SkillRunner`).

A skill that can run to its end in one call (``skill.run(env, slots, max_steps)``, e.g. a
table-driven walker compiled with numba) does so the moment it begins; every other skill is
*ticked*: per low-level tick one batched ``skill.act`` per running skill, one masked
``env.step`` for all ticking slots, then one batched stop test per skill. ``compiled=False``
ticks every skill (the plain reference path). :class:`~asa_plugin.sampling.sampler.HierarchySampler`
turns the executions into high-level steps.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from gymnasium import spaces

from asa_plugin.contracts.boundary import (
    NUMERIC_KINDS,
    check_env_flags,
    check_env_observations,
    check_env_rewards,
)
from asa_plugin.contracts.optional import optional_member
from asa_plugin.contracts.protocols import Skill, VectorEnv

_RNG_ATTRIBUTES = ("rng", "_rng", "np_random", "_np_random")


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
    batched = optional_member(env, "get_states", "VectorEnv")
    if batched is not None:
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
        run = optional_member(skill, "run", "Skill")  # on the hot path: no isinstance
        if run is None:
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


