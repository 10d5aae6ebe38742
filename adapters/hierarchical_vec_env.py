"""An SB3 ``VecEnv`` whose actions are skills, executed in lockstep over a :class:`BatchedEnv`.

One high-level step of env copy ``i`` runs skill ``actions[i]`` until its stop function fires,
the copy's episode terminates, or ``skill_cap`` primitive actions were taken. All copies tick
together: per low-level tick every skill that runs somewhere gets ONE batched ``act`` call for
all of its running slots, then the batched env takes ONE ``step`` with a mask of the running
copies. Copies whose skill already stopped wait (masked out) until the slowest one is done.

The high-level reward is the sum of the primitive rewards, plus ``decision_reward`` for every
high-level step that does not end the episode by termination (a time penalty charged per
decision; the suite's ``decision_reward`` attribute, 0 by default). An episode ends when the env
terminates or after ``horizon`` high-level steps (then it is *truncated*, SB3's
``TimeLimit.truncated``); finished copies are reset automatically and report their last
observation in ``infos[i]["terminal_observation"]`` (SB3 semantics).

Every executed skill is recorded as a :class:`~asa_plugin.records.HighLevelStep` (with
restorable env states when ``record_states``) so the detector can analyse the batch:
:meth:`HierarchicalVecEnv.pop_trajectories` hands them out.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv

from asa_plugin.protocols import BatchedEnv, Skill
from asa_plugin.records import HighLevelStep, Trajectory

_RNG_ATTRIBUTES = ("rng", "_rng", "np_random", "_np_random")


def _skill_rng(seed: int | None, index: int) -> np.random.Generator:
    """The generator given to skill ``index``; depends only on the seed and the index."""
    if seed is None:
        return np.random.default_rng()
    return np.random.default_rng([int(seed), int(index)])


def _find_generator(obj: Any) -> tuple[str, np.random.Generator] | None:
    """The numpy Generator a batched env keeps its randomness in, if it exposes one."""
    for name in _RNG_ATTRIBUTES:
        value = getattr(obj, name, None)
        if isinstance(value, np.random.Generator):
            return name, value
    return None


class HierarchicalVecEnv(VecEnv):
    """SB3 vector env over ``Discrete(len(skills))``; see the module docstring.

    Args:
        batched_env: the task, ``num_envs`` copies stepped together (no auto-reset).
        skills: the skill set in high-level action order.
        horizon: high-level steps per episode (then the episode is truncated).
        skill_cap: maximum primitive actions of one skill execution.
        seed: seeds the batched env and every skill's generator (``None``: not seeded).
        record_states: store ``batched_env.get_state(i)`` at every skill start/end.
        gamma: discount per high-level step of the episodes' ``discounted_return``.
        decision_reward: added to the reward of every high-level step whose copy did not
            terminate during it (e.g. -0.05 per decision); 0 leaves the summed rewards alone.
    """

    def __init__(
        self,
        batched_env: BatchedEnv,
        skills: list[Skill],
        horizon: int,
        skill_cap: int,
        seed: int | None = None,
        record_states: bool = True,
        gamma: float = 0.99,
        decision_reward: float = 0.0,
    ):
        if not skills:
            raise ValueError(
                "skills must hold at least one Skill; the high level chooses among them"
            )
        if int(horizon) < 1:
            raise ValueError(f"horizon must be >= 1 high-level step, not {horizon}")
        if skill_cap is None or int(skill_cap) < 1:
            raise ValueError(
                f"skill_cap must be an int >= 1 (low-level steps per skill execution), not "
                f"{skill_cap!r}; use the suite's skill_cap when you have no other value"
            )
        self.batched_env = batched_env
        self.skills: list[Skill] = list(skills)
        self.horizon = int(horizon)
        self.skill_cap = int(skill_cap)
        self.record_states = bool(record_states)
        self.gamma = float(gamma)
        self.decision_reward = float(decision_reward)
        self._seed = seed
        self._pending_seed: int | None = None
        n = int(batched_env.num_envs)
        super().__init__(n, batched_env.observation_space, spaces.Discrete(len(self.skills)))

        low_space = batched_env.action_space
        self._low_actions = np.zeros((n, *low_space.shape), dtype=low_space.dtype)
        if isinstance(self.observation_space, spaces.Box):
            self._obs_dtype = self.observation_space.dtype
        else:
            self._obs_dtype = np.float32

        if seed is not None:
            batched_env.seed(seed)
        self._skill_rngs = [_skill_rng(seed, k) for k in range(len(self.skills))]
        for skill, rng in zip(self.skills, self._skill_rngs):
            skill.reset(n, rng)

        self._actions = np.zeros(n, dtype=np.int64)
        # every copy starts a fresh episode (drawn from the just-seeded generator)
        self._obs = self._as_obs(batched_env.reset_at(np.arange(n)))
        self._states: list[Any] = self._current_states()
        self._reset_episode_counters(np.arange(n))
        self._open: list[list[HighLevelStep]] = [[] for _ in range(n)]
        self._finished: list[Trajectory] = []
        self._episode_stats: list[dict] = []

    # ------------------------------------------------------------------ helpers
    def _as_obs(self, obs: np.ndarray) -> np.ndarray:
        return np.array(obs, dtype=self._obs_dtype, copy=True)

    def _current_states(self, indices: Iterable[int] | None = None) -> list[Any]:
        if not self.record_states:
            return [None] * self.num_envs
        idx = range(self.num_envs) if indices is None else indices
        return [self.batched_env.get_state(int(i)) for i in idx]

    def _reset_episode_counters(self, idx: np.ndarray) -> None:
        if not hasattr(self, "_ep_len"):
            n = self.num_envs
            self._ep_len = np.zeros(n, dtype=np.int64)
            self._ep_return = np.zeros(n, dtype=np.float64)
            self._ep_discounted = np.zeros(n, dtype=np.float64)
            self._ep_discount = np.ones(n, dtype=np.float64)
            self._ep_low_level = np.zeros(n, dtype=np.int64)
        self._ep_len[idx] = 0
        self._ep_return[idx] = 0.0
        self._ep_discounted[idx] = 0.0
        self._ep_discount[idx] = 1.0
        self._ep_low_level[idx] = 0

    @property
    def n_skills(self) -> int:
        """Number of skills, i.e. of high-level actions."""
        return len(self.skills)

    @property
    def current_observations(self) -> np.ndarray:
        """Observations the next high-level step starts from, shape ``(num_envs, d)``."""
        return self._obs.copy()

    # ------------------------------------------------------------------ VecEnv API
    def reset(self) -> np.ndarray:
        """Reset every copy (applying a seed given to :meth:`seed`); open segments are kept."""
        n = self.num_envs
        if self._pending_seed is not None:
            seed, self._pending_seed = self._pending_seed, None
            self._seed = seed
            self.batched_env.seed(seed)
            self._skill_rngs = [_skill_rng(seed, k) for k in range(len(self.skills))]
            for skill, rng in zip(self.skills, self._skill_rngs):
                skill.reset(n, rng)
        for i in range(n):
            if self._open[i]:
                self._finished.append(Trajectory(self._open[i]))
                self._open[i] = []
        self._obs = self._as_obs(self.batched_env.reset_at(np.arange(n)))
        self._states = self._current_states()
        self._reset_episode_counters(np.arange(n))
        return self._obs.copy()

    def step_async(self, actions: np.ndarray) -> None:
        actions = np.asarray(actions).reshape(-1).astype(np.int64)
        if actions.shape[0] != self.num_envs:
            raise ValueError(
                f"step needs one skill index per env ({self.num_envs}), got {actions.shape[0]}"
            )
        if actions.size and (actions.min() < 0 or actions.max() >= len(self.skills)):
            raise ValueError(
                f"skill indices must be in 0..{len(self.skills) - 1} (the current skill set), "
                f"got {actions.min()}..{actions.max()}"
            )
        self._actions = actions

    def step_wait(self):
        """Run the skills chosen in :meth:`step_async` to their ends (see the module docstring)."""
        n = self.num_envs
        actions = self._actions
        start_obs = self._obs
        start_states = self._states
        # active: per running skill, its slots and their current observations
        active = []
        for k in np.unique(actions):
            slots = np.flatnonzero(actions == k)
            skill = self.skills[int(k)]
            skill.begin(slots, start_obs[slots])
            active.append((skill, slots, start_obs[slots]))

        # --- low-level ticks in lockstep: every running execution has taken `tick` actions
        running = np.ones(n, dtype=bool)
        steps = np.zeros(n, dtype=np.int64)
        rewards = np.zeros(n, dtype=np.float64)
        terminated = np.zeros(n, dtype=bool)
        low_actions = self._low_actions
        cap = self.skill_cap
        tick_steps = np.zeros(n, dtype=np.int64)  # `steps` of every live slot (prefix views)
        obs = start_obs
        tick = 0
        while active:
            for skill, live, live_obs in active:
                low_actions[live] = skill.act(live_obs, tick_steps[: live.size], live)
            obs, r, term = self.batched_env.step(low_actions, running)
            rewards += r
            tick += 1
            tick_steps = np.full(n, tick, dtype=np.int64)  # new array: callees may keep views
            term = np.asarray(term, dtype=bool) & running
            any_term = bool(np.count_nonzero(term))
            if any_term:
                terminated |= term
                steps[term] = tick
                running &= ~term
            if tick >= cap:  # skill cap: every execution still running stops now
                steps[running] = tick
                break
            still_active = []
            for skill, live, _ in active:
                if any_term:
                    live = live[running[live]]
                    if not live.size:
                        continue
                live_obs = obs[live]
                fired = np.asarray(
                    skill.stop_function.batch(live_obs, tick_steps[: live.size], live), dtype=bool
                )
                if np.count_nonzero(fired):
                    done = live[fired]
                    steps[done] = tick
                    running[done] = False
                    keep = ~fired
                    live, live_obs = live[keep], live_obs[keep]
                    if not live.size:
                        continue
                still_active.append((skill, live, live_obs))
            active = still_active

        # --- high-level bookkeeping
        if self.decision_reward:
            rewards[~terminated] += self.decision_reward
        end_obs = self._as_obs(obs)
        end_states = self._current_states()
        self._ep_len += 1
        self._ep_return += rewards
        self._ep_discounted += self._ep_discount * rewards
        self._ep_discount *= self.gamma
        self._ep_low_level += steps
        truncated = ~terminated & (self._ep_len >= self.horizon)
        dones = terminated | truncated

        infos: list[dict[str, Any]] = [{"low_level_steps": int(steps[i])} for i in range(n)]
        for i in range(n):
            self._open[i].append(
                HighLevelStep(
                    skill=int(actions[i]),
                    start_obs=start_obs[i],
                    end_obs=end_obs[i],
                    start_state=start_states[i],
                    end_state=end_states[i],
                    low_level_steps=int(steps[i]),
                    reward=float(rewards[i]),
                )
            )

        next_obs = end_obs
        done_idx = np.flatnonzero(dones)
        if done_idx.size:
            next_obs = end_obs.copy()
            for i in done_idx:
                stats = {
                    "return": float(self._ep_return[i]),
                    "discounted_return": float(self._ep_discounted[i]),
                    "length": int(self._ep_len[i]),
                    "low_level_steps": int(self._ep_low_level[i]),
                }
                self._episode_stats.append(stats)
                infos[i]["terminal_observation"] = end_obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i])
                infos[i]["episode"] = {"r": stats["return"], "l": stats["length"], "t": 0.0}
                self._finished.append(Trajectory(self._open[i]))
                self._open[i] = []
            next_obs[done_idx] = self._as_obs(self.batched_env.reset_at(done_idx))
            if self.record_states:
                end_states = list(end_states)
                for i in done_idx:
                    end_states[i] = self.batched_env.get_state(int(i))
            self._reset_episode_counters(done_idx)
        self._obs = next_obs
        self._states = end_states
        return next_obs.copy(), rewards.astype(np.float32), dones, infos

    def close(self) -> None:
        close = getattr(self.batched_env, "close", None)
        if callable(close):
            close()

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the batched env and the skills' generators at the next :meth:`reset`."""
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._pending_seed = int(seed)
        return [int(seed)] * self.num_envs

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs

    def _indices(self, indices) -> list[int]:
        return list(self._get_indices(indices))

    def get_attr(self, attr_name: str, indices=None) -> list[Any]:
        """Attribute of the batched env, repeated per requested copy."""
        if attr_name == "render_mode" and not hasattr(self.batched_env, attr_name):
            value = None
        else:
            value = getattr(self.batched_env, attr_name)
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices=None) -> None:
        setattr(self.batched_env, attr_name, value)

    def env_method(
        self, method_name: str, *method_args, indices=None, **method_kwargs
    ) -> list[Any]:
        """Call a batched-env method once per requested copy with ``index`` as first argument
        when the method is per-copy (``get_state``/``set_state``), else once and repeat."""
        method = getattr(self.batched_env, method_name)
        idx = self._indices(indices)
        if method_name in ("get_state", "set_state"):
            return [method(i, *method_args, **method_kwargs) for i in idx]
        result = method(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper], indices=None) -> list[bool]:
        return [False for _ in self._indices(indices)]

    # ------------------------------------------------------------------ hierarchy API
    def add_skill(self, skill: Skill) -> None:
        """Append a skill: the action space grows to ``Discrete(len(skills) + 1)``."""
        index = len(self.skills)
        rng = _skill_rng(self._seed, index)
        skill.reset(self.num_envs, rng)
        self.skills.append(skill)
        self._skill_rngs.append(rng)
        self.action_space = spaces.Discrete(len(self.skills))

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
        """Stats of episodes finished since the last call:
        ``{"return", "discounted_return", "length", "low_level_steps"}``."""
        out = self._episode_stats
        self._episode_stats = []
        return out

    # ------------------------------------------------------------------ checkpointing
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue sampling identically (picklable)."""
        found = _find_generator(self.batched_env)
        return {
            "seed": self._seed,
            "pending_seed": self._pending_seed,
            "obs": self._obs.copy(),
            "env_states": [self.batched_env.get_state(i) for i in range(self.num_envs)],
            "batched_rng": None if found is None else (found[0], found[1].bit_generator.state),
            "skill_rngs": [rng.bit_generator.state for rng in self._skill_rngs],
            "ep_len": self._ep_len.copy(),
            "ep_return": self._ep_return.copy(),
            "ep_discounted": self._ep_discounted.copy(),
            "ep_discount": self._ep_discount.copy(),
            "ep_low_level": self._ep_low_level.copy(),
            "gamma": float(self.gamma),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (the skill set must already match, added skills included)."""
        if len(state["skill_rngs"]) != len(self.skills):
            raise ValueError(
                f"checkpoint has {len(state['skill_rngs'])} skills but this env has "
                f"{len(self.skills)}; add the saved skills before load_state_dict"
            )
        self._seed = state["seed"]
        self._pending_seed = state["pending_seed"]
        for i, s in enumerate(state["env_states"]):
            self.batched_env.set_state(i, s)
        if state["batched_rng"] is not None:
            name, rng_state = state["batched_rng"]
            getattr(self.batched_env, name).bit_generator.state = rng_state
        for rng, rng_state in zip(self._skill_rngs, state["skill_rngs"]):
            rng.bit_generator.state = rng_state
        self._obs = np.array(state["obs"], dtype=self._obs_dtype, copy=True)
        self._states = self._current_states()
        self._ep_len[:] = state["ep_len"]
        self._ep_return[:] = state["ep_return"]
        self._ep_discounted[:] = state["ep_discounted"]
        self._ep_discount[:] = state["ep_discount"]
        self._ep_low_level[:] = state["ep_low_level"]
        self.gamma = float(state["gamma"])
