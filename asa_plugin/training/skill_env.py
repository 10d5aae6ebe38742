"""The MDP a new skill is trained in (paper, Sec. 4.2).

An episode starts in a *restored* start state ``s_s^(i)`` of the candidate, drawn uniformly
from its recorded start states; the target is the paired end observation ``s_e^(i)``. Each
step the skill reward (``asa_plugin.training.rewards``) compares the new observation with the target;
the episode terminates on success (or when the task itself terminates) and is truncated after
``horizon`` steps.

Two implementations of the same MDP:

* :class:`SkillLearningEnv`, a ``gymnasium.Wrapper`` around one :class:`StatefulEnv`;
* :class:`SkillLearningVecEnv`, an SB3 ``VecEnv`` over a :class:`VectorEnv` that steps all
  copies in one array call and auto-resets finished copies (what the skill factory trains on).

Both hand the policy ``phi(obs)`` clipped to ``[-OBS_CLIP, OBS_CLIP]`` as float32 (see
:func:`normalize_observations`), the same transformation :class:`LearnedSkill` applies later.
With ``time_feature=True`` the policy also sees ``t / horizon``, the share of the episode's
steps taken so far, as one extra last input (see :func:`append_time_feature`): a partially
observable env (Maze-bot's LIDAR) gives the policy no other way to know how far into its
motion it is, while a skill made of recorded skills is largely open loop.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.utils import seeding
from stable_baselines3.common.vec_env.base_vec_env import VecEnvObs, VecEnvStepReturn

from asa_plugin.contracts.boundary import (
    NUMERIC_KINDS,
    check_env_flags,
    check_env_observations,
    check_skill_reward,
)
from asa_plugin.contracts.protocols import StatefulEnv, VectorEnv
from asa_plugin.sampling.vec_env import VectorEnvShell

#: normalised observations are clipped to [-OBS_CLIP, OBS_CLIP] before the policy sees them
OBS_CLIP = 10.0


def normalize_observations(normalizer: Any, observations: np.ndarray) -> np.ndarray:
    """``clip(phi(observations), -OBS_CLIP, OBS_CLIP)`` as float32 (any leading shape)."""
    phi = normalizer.normalize(observations)
    return np.clip(phi, -OBS_CLIP, OBS_CLIP).astype(np.float32)


def normalized_space(space: gym.spaces.Space) -> gym.spaces.Box:
    """The observation space of normalised observations of an env with Box space ``space``."""
    if not isinstance(space, gym.spaces.Box) or len(space.shape) != 1:
        raise TypeError(
            f"You must use an env with a flat Box observation space to normalise observations, "
            f"not {space}; pass normalize_observations=False for other spaces"
        )
    return gym.spaces.Box(-OBS_CLIP, OBS_CLIP, shape=space.shape, dtype=np.float32)


def append_time_feature(policy_obs: np.ndarray, steps: np.ndarray | int,
                        horizon: int) -> np.ndarray:
    """``policy_obs`` (k, d) with ``min(steps / horizon, 1)`` appended as column ``d`` (float32).

    ``steps`` counts the primitive actions taken since the skill (or episode) began, so the
    first action of an execution sees 0.
    """
    obs = np.asarray(policy_obs, dtype=np.float32)
    k = obs.shape[0]
    t = np.broadcast_to(np.asarray(steps, dtype=np.float32), (k,))
    frac = np.minimum(t / np.float32(horizon), np.float32(1.0)).reshape(k, 1)
    return np.concatenate([obs, frac.astype(np.float32)], axis=1)


def policy_observations(normalizer: Any, raw: np.ndarray, normalize: bool = True,
                        steps: np.ndarray | int | None = None,
                        time_horizon: int | None = None) -> np.ndarray:
    """What a skill policy sees for raw observations ``(k, d)``.

    ``clip(phi(raw), -OBS_CLIP, OBS_CLIP)`` as float32 (a copy of ``raw`` when ``normalize`` is
    False), with ``steps / time_horizon`` appended (:func:`append_time_feature`) when
    ``time_horizon`` is given. The skill-learning envs, the replay warm start and
    :class:`~asa_plugin.training.sb3.LearnedSkill` all use this one transformation.
    """
    out = normalize_observations(normalizer, raw) if normalize else np.array(raw, copy=True)
    if time_horizon is not None:
        out = append_time_feature(out, steps, time_horizon)
    return out


def time_feature_space(space: gym.spaces.Box) -> gym.spaces.Box:
    """``space`` with one more dimension in ``[0, 1]`` (the time feature), float32."""
    low = np.append(np.asarray(space.low, dtype=np.float32), np.float32(0.0))
    high = np.append(np.asarray(space.high, dtype=np.float32), np.float32(1.0))
    return gym.spaces.Box(low, high, dtype=np.float32)


def check_pairs(start_states: Sequence[Any], end_observations: np.ndarray) -> np.ndarray:
    """Validate paired start states / end observations; return the end observations (n, d)."""
    targets = np.asarray(end_observations, dtype=np.float64)
    if targets.ndim != 2:
        raise ValueError(f"end_observations must have shape (count, d), not {targets.shape}")
    if len(start_states) == 0:
        raise ValueError("start_states is empty: a skill needs at least one start state")
    if len(start_states) != targets.shape[0]:
        raise ValueError(
            f"start_states ({len(start_states)}) and end_observations ({targets.shape[0]}) must "
            "be paired: one end observation per start state"
        )
    if any(s is None for s in start_states):
        raise ValueError(
            "start_states contains None: the candidate has no restorable env states. You must "
            "record HighLevelStep.start_state with StatefulEnv.get_state() in the sequence source"
        )
    return targets


def _find_stateful(env: gym.Env) -> StatefulEnv:
    """The outermost layer of ``env``'s wrapper chain that has get_state()/set_state()."""
    layer: Any = env
    while True:
        if isinstance(layer, StatefulEnv):
            return layer
        if not isinstance(layer, gym.Wrapper):
            break
        layer = layer.env
    raise TypeError(
        f"You must use an env implementing get_state()/set_state() (asa_plugin.contracts.protocols."
        f"StatefulEnv) to train skills from recorded start states; {type(env).__name__} has "
        "neither it nor any env it wraps"
    )


def _set_task(obj: Any, start_states, end_observations, reward, normalizer, horizon: int,
              normalize_observations: bool, time_feature: bool) -> None:
    """Validate and store the skill-learning MDP shared by both env forms."""
    obj.start_states = list(start_states)
    obj.end_observations = check_pairs(obj.start_states, end_observations)
    if int(horizon) < 1:
        raise ValueError(f"horizon must be >= 1, not {horizon}")
    obj.reward = reward
    obj.normalizer = normalizer
    obj.horizon = int(horizon)
    obj.normalize_observations = bool(normalize_observations)
    obj.time_feature = bool(time_feature)


class SkillLearningEnv(gym.Wrapper):
    """Skill-training MDP around one stateful env.

    Args:
        env: the task env; it (or an env it wraps) must be a :class:`StatefulEnv`.
        start_states: recorded env states ``S_start`` (``count`` entries).
        end_observations: paired end observations ``S_end``, shape ``(count, d)``.
        reward: a :class:`~asa_plugin.training.rewards.SkillReward`.
        normalizer: phi (``RunningNormalizer``) fitted on the detection batch.
        horizon: episodes are truncated after this many steps.
        normalize_observations: hand the policy ``phi(obs)`` (clipped, float32) instead of obs.
        time_feature: append ``t / horizon`` to the policy observation.

    ``reset(seed=...)`` resets the wrapped env (seeding it), then restores a start state drawn
    uniformly with a generator seeded from the same seed. ``info["is_success"]`` is set on
    every step; ``info["start_index"]`` on reset names the chosen start state.
    """

    def __init__(
        self,
        env: gym.Env,
        start_states: Sequence[Any],
        end_observations: np.ndarray,
        reward: Any,
        normalizer: Any,
        horizon: int,
        normalize_observations: bool = True,
        time_feature: bool = False,
    ):
        super().__init__(env)
        self._stateful = _find_stateful(env)
        _set_task(self, start_states, end_observations, reward, normalizer, horizon,
                  normalize_observations, time_feature)
        if self.normalize_observations:
            self.observation_space = normalized_space(env.observation_space)
        if self.time_feature:
            self.observation_space = time_feature_space(self.observation_space)
        self._start_rng: np.random.Generator | None = None
        self._target: np.ndarray = self.end_observations[0]
        self._prev_obs: np.ndarray = self.end_observations[0]
        self._t = 0

    def _policy_obs(self, obs: np.ndarray) -> np.ndarray:
        return policy_observations(self.normalizer, np.asarray(obs)[None],
                                   self.normalize_observations, self._t,
                                   self.horizon if self.time_feature else None)[0]

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Restore a uniformly drawn start state; return ``(policy observation, info)``."""
        _, info = self.env.reset(seed=seed, options=options)
        if seed is not None or self._start_rng is None:
            self._start_rng, _ = seeding.np_random(seed)
        index = int(self._start_rng.integers(len(self.start_states)))
        obs = np.asarray(self._stateful.set_state(self.start_states[index]))
        check_env_observations(self._stateful, "set_state(state)", obs[None],
                               (1, self.end_observations.shape[1]))
        self._target = self.end_observations[index]
        self._prev_obs = obs
        self._t = 0
        return self._policy_obs(obs), {**info, "start_index": index}

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """One primitive step; reward and success from the skill reward against the target."""
        obs, _, env_terminated, env_truncated, info = self.env.step(action)
        obs = np.asarray(obs)
        if obs.shape != self._prev_obs.shape or obs.dtype.kind not in NUMERIC_KINDS or \
                not np.isfinite(obs).all():
            check_env_observations(self.env, "step(action)", obs[None],
                                   (1, *self._prev_obs.shape))
        rewards, success = check_skill_reward(self.reward, self.reward(
            self._prev_obs[None], obs[None], self._target[None], self.normalizer), 1)
        self._prev_obs = obs
        self._t += 1
        succeeded = bool(success[0])
        terminated = succeeded or bool(env_terminated)
        truncated = not terminated and (self._t >= self.horizon or bool(env_truncated))
        info = {**info, "is_success": succeeded}
        return self._policy_obs(obs), float(rewards[0]), terminated, truncated, info


class SkillLearningVecEnv(VectorEnvShell):
    """Skill-training MDP over a :class:`VectorEnv`: all copies step in one array call.

    Args:
        batched_env: ``num_envs`` copies of the task (:class:`VectorEnv`).
        start_states, end_observations, reward, normalizer, horizon, normalize_observations:
            as in :class:`SkillLearningEnv`.
        seed: seeds the batched env and the start-state draws at the next :meth:`reset`
            (SB3's ``model.set_random_seed`` overrides it through :meth:`seed`).

    Finished copies are reset at once to a new random start state (SB3 semantics): their
    ``infos[i]`` carry ``terminal_observation``, ``TimeLimit.truncated`` and ``episode``
    (``{"r", "l", "t"}`` as SB3's Monitor writes it). Every info has ``is_success``.
    Finished episodes are recorded for the training curve, see :meth:`pop_episode_stats`.
    """

    def __init__(
        self,
        batched_env: VectorEnv,
        start_states: Sequence[Any],
        end_observations: np.ndarray,
        reward: Any,
        normalizer: Any,
        horizon: int,
        normalize_observations: bool = True,
        seed: int | None = None,
        time_feature: bool = False,
    ):
        for method in ("step", "get_state", "set_state", "observations"):
            if not callable(getattr(batched_env, method, None)):
                raise TypeError(
                    f"You must use a VectorEnv (asa_plugin.contracts.protocols) with a {method}() "
                    f"method for SkillLearningVecEnv; {type(batched_env).__name__} has none"
                )
        _set_task(self, start_states, end_observations, reward, normalizer, horizon,
                  normalize_observations, time_feature)
        num_envs = int(batched_env.num_envs)
        space = batched_env.observation_space
        obs_space = normalized_space(space) if self.normalize_observations else space
        if self.time_feature:
            obs_space = time_feature_space(obs_space)
        super().__init__(batched_env, obs_space, batched_env.action_space)

        self._pending_seed = seed
        self._start_rng, _ = seeding.np_random(seed)
        self._start_index = np.zeros(num_envs, dtype=np.int64)
        self._targets = np.zeros((num_envs, self.end_observations.shape[1]), dtype=np.float64)
        self._prev_obs = np.zeros_like(self._targets)
        self._t = np.zeros(num_envs, dtype=np.int64)
        self._returns = np.zeros(num_envs, dtype=np.float64)
        self._actions: np.ndarray | None = None
        self._episodes: list[dict[str, float]] = []
        self._t_start = time.time()

    # -- MDP ------------------------------------------------------------------------------------

    def _policy_obs(self, obs: np.ndarray, indices: np.ndarray | None = None) -> np.ndarray:
        """Policy observations of raw ``obs`` of copies ``indices`` (default: all copies)."""
        t = self._t if indices is None else self._t[indices]
        return policy_observations(self.normalizer, obs, self.normalize_observations, t,
                                   self.horizon if self.time_feature else None)

    def _restart(self, indices: np.ndarray) -> np.ndarray:
        """Restore a fresh random start state in copies ``indices``; return their raw obs."""
        chosen = self._start_rng.integers(len(self.start_states), size=len(indices))
        rows = [np.asarray(self.batched_env.set_state(int(i), self.start_states[int(j)]))
                for i, j in zip(indices, chosen)]
        try:  # rows of shape (d,) or (1, d) alike, as before
            obs = np.asarray(rows, dtype=np.float64).reshape(len(indices), -1)
        except (TypeError, ValueError):
            obs = rows  # ragged or not numbers: the check says which
        obs = check_env_observations(self.batched_env, "set_state(index, state)", obs,
                                     (len(indices), self.end_observations.shape[1]))
        self._start_index[indices] = chosen
        self._targets[indices] = self.end_observations[chosen]
        self._prev_obs[indices] = obs
        self._t[indices] = 0
        self._returns[indices] = 0.0
        return obs

    def reset(self) -> VecEnvObs:
        """Restore a random start state in every copy (applying a pending seed first)."""
        if self._pending_seed is not None:
            self.batched_env.seed(self._pending_seed)
            self._start_rng, _ = seeding.np_random(self._pending_seed)
            self._pending_seed = None
        obs = self._restart(np.arange(self.num_envs))
        self.reset_infos = [{"start_index": int(j)} for j in self._start_index]
        return self._policy_obs(obs)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("SkillLearningVecEnv.step_wait called without step_async")
        obs, _, env_terminated = self.batched_env.step(self._actions)
        self._actions = None
        # the env's and the reward's output checked where they enter (asa_plugin.contracts.boundary)
        obs, env_terminated = np.asarray(obs), np.asarray(env_terminated)
        if obs.shape != self._prev_obs.shape or obs.dtype.kind not in NUMERIC_KINDS or \
                not np.isfinite(obs).all():
            check_env_observations(self.batched_env, "step(actions)", obs,
                                   self._prev_obs.shape)
        if env_terminated.shape != (self.num_envs,) or env_terminated.dtype != bool:
            env_terminated = check_env_flags(self.batched_env, "step(actions)", env_terminated,
                                             self.num_envs)
        obs = obs.astype(np.float64, copy=False)
        rewards, success = check_skill_reward(
            self.reward, self.reward(self._prev_obs, obs, self._targets, self.normalizer),
            self.num_envs)
        self._prev_obs = obs
        self._t += 1
        self._returns += rewards
        terminated = success | env_terminated
        truncated = ~terminated & (self._t >= self.horizon)
        dones = terminated | truncated

        policy_obs = self._policy_obs(obs)
        infos: list[dict[str, Any]] = [{"is_success": bool(s)} for s in success]
        finished = np.flatnonzero(dones)
        if finished.size:
            elapsed = round(time.time() - self._t_start, 6)
            for i in finished:
                infos[i]["terminal_observation"] = policy_obs[i].copy()
                infos[i]["TimeLimit.truncated"] = bool(truncated[i])
                infos[i]["episode"] = {"r": float(self._returns[i]), "l": int(self._t[i]),
                                       "t": elapsed}
                self._episodes.append({
                    "success": float(success[i]),
                    "length": float(self._t[i]),
                    "return": float(self._returns[i]),
                    "start_index": float(self._start_index[i]),
                })
            policy_obs[finished] = self._policy_obs(self._restart(finished), finished)
        return policy_obs, rewards, dones, infos

    # -- statistics for the training curve ------------------------------------------------------

    def pop_episode_stats(self) -> list[dict[str, float]]:
        """Episodes finished since the last call: ``{"success", "length", "return",
        "start_index"}`` each (success is 1.0 or 0.0)."""
        episodes, self._episodes = self._episodes, []
        return episodes

    @staticmethod
    def summarize(episodes: list[dict[str, float]]) -> dict[str, float]:
        """``{"success_rate", "mean_episode_length", "episodes"}`` of finished episodes.

        With no finished episode both rates are reported as 0.0; check ``episodes``.
        """
        if not episodes:
            return {"success_rate": 0.0, "mean_episode_length": 0.0, "episodes": 0.0}
        return {
            "success_rate": float(np.mean([e["success"] for e in episodes])),
            "mean_episode_length": float(np.mean([e["length"] for e in episodes])),
            "episodes": float(len(episodes)),
        }

    # -- VecEnv plumbing (the rest is VectorEnvShell's) ------------------------------------------

    def _apply_seed(self, seed: int) -> None:
        """Seed the batched env and the start-state draws at the next :meth:`reset`."""
        self._pending_seed = int(seed)
