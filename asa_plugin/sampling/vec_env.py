"""SB3 ``VecEnv`` shells over a :class:`~asa_plugin.contracts.protocols.VectorEnv`.

:class:`VectorEnvShell` is the plumbing both shells share: attribute and method access on the
batched env, seeding at the next reset, closing. Two shells build on it:

* :class:`HierarchicalVecEnv` (here): actions are skills, run in lockstep by a
  :class:`~asa_plugin.sampling.sampler.HierarchySampler` (SB3's ``model.learn`` can drive it; the
  adapters collect without waiting through the same sampler);
* :class:`~asa_plugin.training.skill_env.SkillLearningVecEnv`: the MDP a new skill is trained in.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces
from stable_baselines3.common.vec_env import VecEnv
from stable_baselines3.common.vec_env.base_vec_env import VecEnvIndices

from asa_plugin.contracts.optional import Closable
from asa_plugin.contracts.protocols import Skill, VectorEnv
from asa_plugin.contracts.records import Trajectory
from asa_plugin.sampling.collect import Rollout
from asa_plugin.sampling.sampler import HierarchySampler

#: batched-env methods that act on one copy and take its index first
PER_COPY_METHODS = ("get_state", "set_state")


class VectorEnvShell(VecEnv):
    """VecEnv plumbing over one :class:`VectorEnv` whose copies share attributes.

    Subclasses implement ``reset``, ``step_async`` / ``step_wait`` and ``_apply_seed(seed)``
    (called by :meth:`seed`: store it for the next reset, as gymnasium envs do).
    """

    def __init__(self, batched_env: VectorEnv, observation_space: spaces.Space,
                 action_space: spaces.Space):
        self.batched_env = batched_env
        super().__init__(int(batched_env.num_envs), observation_space, action_space)

    def _indices(self, indices: VecEnvIndices) -> list[int]:
        if indices is None:
            return list(range(self.num_envs))
        if isinstance(indices, (int, np.integer)):
            return [int(indices)]
        return [int(i) for i in indices]

    def close(self) -> None:
        if isinstance(self.batched_env, Closable):
            self.batched_env.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        return [None] * self.num_envs

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        """The batched env's attribute (shared by all copies), once per requested copy."""
        if hasattr(self.batched_env, attr_name):
            value = getattr(self.batched_env, attr_name)
        elif attr_name == "render_mode":
            value = None
        else:
            raise AttributeError(
                f"{type(self).__name__}.get_attr: {type(self.batched_env).__name__} has no "
                f"attribute {attr_name!r}"
            )
        return [value for _ in self._indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        """Set an attribute of the batched env (shared by all copies, so every index)."""
        if sorted(self._indices(indices)) != list(range(self.num_envs)):
            raise ValueError(
                f"{type(self).__name__}.set_attr: the copies of a VectorEnv share attributes; "
                "you must set them for all indices (indices=None)"
            )
        setattr(self.batched_env, attr_name, value)

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None,
                   **method_kwargs) -> list[Any]:
        """Call a batched-env method: once per requested copy with its index first for the
        per-copy methods (``get_state`` / ``set_state``), otherwise once, repeated per copy."""
        method = getattr(self.batched_env, method_name)
        idx = self._indices(indices)
        if method_name in PER_COPY_METHODS:
            return [method(i, *method_args, **method_kwargs) for i in idx]
        result = method(*method_args, **method_kwargs)
        return [result for _ in idx]

    def env_is_wrapped(self, wrapper_class: type[gym.Wrapper],
                       indices: VecEnvIndices = None) -> list[bool]:
        """Copies of a VectorEnv are never gymnasium-wrapped."""
        return [False for _ in self._indices(indices)]

    def seed(self, seed: int | None = None) -> Sequence[int | None]:
        """Seed the batched env (and whatever else the shell draws) at the next :meth:`reset`."""
        if seed is None:
            seed = int(np.random.randint(0, np.iinfo(np.uint32).max, dtype=np.uint32))
        self._apply_seed(int(seed))
        return [int(seed) + i for i in range(self.num_envs)]

    def _apply_seed(self, seed: int) -> None:
        raise NotImplementedError


class HierarchicalVecEnv(VectorEnvShell):
    """SB3 vector env over ``Discrete(n_skills)``: each step runs the chosen skills in lockstep.

    A thin shell over a :class:`~asa_plugin.sampling.sampler.HierarchySampler` (pass one, or the
    sampler's arguments). ``step`` returns when every copy's skill has stopped; finished copies
    are reset automatically and report ``terminal_observation`` / ``TimeLimit.truncated`` /
    ``episode`` in their infos (SB3 semantics), ``low_level_steps`` in every info. The sampler
    stays reachable as ``.sampler`` for collection without waiting (:meth:`collect`).
    """

    def __init__(
        self,
        batched_env: VectorEnv | None = None,
        skills: list[Skill] | None = None,
        horizon: int | None = None,
        skill_cap: int | None = None,
        seed: int | None = None,
        record_states: bool = True,
        gamma: float = 0.99,
        decision_reward: float = 0.0,
        compiled: bool = True,
        *,
        sampler: HierarchySampler | None = None,
    ):
        if sampler is None:
            if batched_env is None or skills is None or horizon is None:
                raise TypeError(
                    "HierarchicalVecEnv needs a sampler=HierarchySampler(...) or the sampler's "
                    "arguments (batched_env, skills, horizon, skill_cap, ...)"
                )
            sampler = HierarchySampler(batched_env, skills, horizon, skill_cap, seed=seed,
                                       record_states=record_states, gamma=gamma,
                                       decision_reward=decision_reward, compiled=compiled)
        self.sampler = sampler
        self._actions: np.ndarray | None = None
        super().__init__(sampler.env, sampler.env.observation_space,
                         spaces.Discrete(sampler.n_skills))

    # -- the sampler's API, for adapters and tests
    @property
    def skills(self) -> list[Skill]:
        return self.sampler.skills

    @property
    def n_skills(self) -> int:
        return self.sampler.n_skills

    @property
    def skill_cap(self) -> int:
        return self.sampler.skill_cap

    @property
    def horizon(self) -> int:
        return self.sampler.horizon

    @property
    def gamma(self) -> float:
        return self.sampler.gamma

    @property
    def current_observations(self) -> np.ndarray:
        """Observations the next high-level step starts from, shape ``(num_envs, d)``."""
        return self.sampler.observations

    def collect(self, n_steps: int, decide) -> Rollout:
        """``n_steps`` high-level steps per copy without waiting (see HierarchySampler.collect)."""
        return self.sampler.collect(n_steps, decide)

    def add_skill(self, skill: Skill) -> None:
        """Append a skill: the action space grows to ``Discrete(n_skills + 1)``."""
        self.sampler.add_skill(skill)
        self.action_space = spaces.Discrete(self.sampler.n_skills)

    def pop_trajectories(self) -> list[Trajectory]:
        return self.sampler.pop_trajectories()

    def pop_episode_stats(self) -> list[dict]:
        return self.sampler.pop_episode_stats()

    def state_dict(self) -> dict[str, Any]:
        return self.sampler.state_dict()

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.sampler.load_state_dict(state)

    # -- VecEnv API
    def reset(self) -> np.ndarray:
        """Reset every copy (applying a seed given to :meth:`seed`); open segments are kept."""
        return self.sampler.reset()

    def _apply_seed(self, seed: int) -> None:
        self.sampler.set_seed(seed)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self):
        if self._actions is None:
            raise RuntimeError("HierarchicalVecEnv.step_wait called without step_async")
        actions, self._actions = self._actions, None
        return self.sampler.step(actions)
