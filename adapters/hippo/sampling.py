"""HiPPO's sampling: a latent chosen for a random period, executed by one skill network.

Per low-level tick of the ``num_envs`` copies, stepped in lockstep: one manager forward for the
copies whose period ended (:func:`sample_periods` draws the next period), one skill-network
forward for every copy executing a latent (``tau`` from :func:`time_remaining`), the skills ASA
added acting for the copies that chose them, and one ``env.step``. The inference runs on float32
numpy copies of the weights (:class:`_NumpySampler`) or through the torch modules
(:class:`_TorchSampler`, the reference). :class:`LatentRollout` keeps what carries over from one
iteration to the next (each copy's latent, period, episode and open trajectory) and records the
decisions as :class:`~asa_plugin.contracts.records.HighLevelStep` with restorable env states.

Why HiPPO has its own loop rather than the core :class:`~asa_plugin.sampling.sampler.HierarchySampler`
is in ``docs/writing_an_adapter.md`` ("Your own sampler").
"""

from __future__ import annotations

import time
from typing import TYPE_CHECKING, Any

import numpy as np
import torch

from asa_plugin.adapter_kit import get_states
from asa_plugin.adapters.hippo.distributions import (
    ActionDistribution,
    categorical_sample,
    categorical_sample_torch,
)
from asa_plugin.adapters.hippo.networks import NumpyMLP, ObservationScaler
from asa_plugin.contracts.protocols import VectorEnv
from asa_plugin.contracts.records import HighLevelStep, Trajectory

if TYPE_CHECKING:
    from asa_plugin.adapters.hippo.adapter import HippoAdapter


def sample_periods(rng: np.random.Generator, n: int, period_min: int, period_max: int) -> np.ndarray:
    """Draw ``n`` periods uniformly from ``{period_min, ..., period_max}`` (both inclusive)."""
    return rng.integers(period_min, period_max + 1, size=n, dtype=np.int64)


def time_remaining(period: np.ndarray, count: np.ndarray, period_max: int) -> np.ndarray:
    """Normalised time remaining ``(p - c) / period_max`` after ``c`` steps of a period ``p``."""
    return ((period - count) / float(period_max)).astype(np.float32)


class _NumpySampler:
    """Manager and skill-network inference on float32 numpy copies of the current weights."""

    def __init__(self, adapter: HippoAdapter):
        self.manager = NumpyMLP(adapter.manager.linears())
        self.skill = NumpyMLP(adapter.skill_net.linears(), obs_dim=adapter.obs_dim)
        self.log_std = adapter.log_std.detach().cpu().numpy().astype(np.float32)
        self.dist = adapter.action_dist

    def decide(self, obs_n: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Latents and their log-probabilities for the rows of ``obs_n``."""
        return categorical_sample(self.manager(obs_n), u)

    def act(
        self, obs_n: np.ndarray, tau: np.ndarray, z: np.ndarray, noise: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Raw actions and their log-probabilities."""
        return self.dist.sample_numpy(self.skill(obs_n, tau, z), self.log_std, noise)


class _TorchSampler:
    """The reference: the same draws through the torch modules (no copies; slower per tick)."""

    def __init__(self, adapter: HippoAdapter):
        self.adapter = adapter

    def decide(self, obs_n: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        with torch.no_grad():
            return categorical_sample_torch(self.adapter.manager(torch.as_tensor(obs_n)), u)

    def act(
        self, obs_n: np.ndarray, tau: np.ndarray, z: np.ndarray, noise: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        a = self.adapter
        with torch.no_grad():
            out = a.skill_net(torch.as_tensor(obs_n), torch.as_tensor(tau), torch.as_tensor(z))
            return a.action_dist.sample_torch(out, a.log_std.detach(), noise)


class LatentRollout:
    """The per-copy state of HiPPO's sampler and its loop over low-level ticks.

    Args:
        env: the ``num_envs`` copies of the task.
        scaler: the observations' scaling for the networks.
        action_dist: the env's action distribution.
        rng: draws the periods (the adapter's generator, shared with the update).
        sample_rng: draws the latents and actions.
        latent_dim: number of latents (added skills have indices from ``latent_dim`` on).
        period_min, period_max: the range of the random period.
        skill_cap: primitive steps of one execution of an added skill at most.
        horizon: decisions per episode.
        gamma: discount per decision of the episodes' ``discounted_return``.
        decision_penalty: the suite's per-decision reward.

    ``added_skills`` are the skills ASA added, in latent order; ``episode_stats`` and
    ``finished_trajectories`` what :meth:`run` recorded since they were last emptied.
    """

    #: the carried state a checkpoint keeps (see :meth:`carry`)
    CARRY = ("obs", "z", "period", "count", "need_decision", "decisions", "episode_return",
             "episode_discounted", "episode_low_steps", "decision_reward", "decision_start_obs",
             "decision_start_state")

    def __init__(self, env: VectorEnv, scaler: ObservationScaler, action_dist: ActionDistribution,
                 rng: np.random.Generator, sample_rng: np.random.Generator, *, latent_dim: int,
                 period_min: int, period_max: int, skill_cap: int, horizon: int, gamma: float,
                 decision_penalty: float):
        self.env, self.scaler, self.action_dist = env, scaler, action_dist
        self.rng, self.sample_rng = rng, sample_rng
        self.num_envs = int(env.num_envs)
        self.obs_dim = int(np.prod(env.observation_space.shape))
        self.latent_dim = latent_dim
        self.period_min, self.period_max = period_min, period_max
        self.skill_cap, self.horizon, self.gamma = skill_cap, horizon, gamma
        self.decision_penalty = decision_penalty
        self.added_skills: list[Any] = []
        self.episode_stats: list[dict[str, float]] = []
        self.finished_trajectories: list[Trajectory] = []
        self.env_time = 0.0
        self.reset_carry()

    def reset_carry(self) -> None:
        """Per-copy sampler state that persists across iterations, at the start of a run."""
        n = self.num_envs
        self.obs = np.asarray(self.env.reset_at(np.arange(n)), dtype=np.float32)
        self.z = np.zeros(n, dtype=np.int64)
        self.period = np.ones(n, dtype=np.int64)
        self.count = np.zeros(n, dtype=np.int64)
        self.need_decision = np.ones(n, dtype=bool)
        self.decisions = np.zeros(n, dtype=np.int64)
        self.episode_return = np.zeros(n, dtype=np.float64)
        self.episode_discounted = np.zeros(n, dtype=np.float64)
        self.episode_low_steps = np.zeros(n, dtype=np.int64)
        self.decision_reward = np.zeros(n, dtype=np.float64)
        self.decision_start_obs = np.zeros_like(self.obs)
        self.decision_start_state: list[Any] = [None] * n
        self.open_trajectories = [Trajectory() for _ in range(n)]

    def carry(self) -> dict[str, Any]:
        """The carried state as plain data, with every copy's env state (for a checkpoint)."""
        state = {name: getattr(self, name) for name in self.CARRY}
        state["env_states"] = get_states(self.env, np.arange(self.num_envs))
        return state

    def restore_carry(self, carry: dict[str, Any]) -> None:
        """Restore :meth:`carry`; the open trajectories start anew."""
        carry = dict(carry)
        for i, state in enumerate(carry.pop("env_states")):
            self.env.set_state(i, state)
        for k, v in carry.items():
            setattr(self, k, v)
        self.open_trajectories = [Trajectory() for _ in range(self.num_envs)]

    def pop_trajectories(self) -> list[Trajectory]:
        """The episodes finished since the last call, then the open part of each running one
        (which continues in a fresh trajectory)."""
        open_parts = [t for t in self.open_trajectories if len(t)]
        out = self.finished_trajectories + open_parts
        self.finished_trajectories = []
        self.open_trajectories = [Trajectory() for _ in range(self.num_envs)]
        return out

    def tau(self) -> np.ndarray:
        tau = time_remaining(self.period, self.count, self.period_max)
        if self.added_skills:
            tau = np.where(self.z < self.latent_dim, tau, np.float32(0.0)).astype(np.float32)
        return tau

    def _decide(
        self, sampler: _NumpySampler | _TorchSampler, idx: np.ndarray, obs_n: np.ndarray
    ) -> np.ndarray:
        """Manager forward for the copies ``idx`` whose period ended; start their executions.

        Returns the log-probabilities of the chosen latents.
        """
        z, logp = sampler.decide(obs_n, self.sample_rng.random(len(idx)))
        self.z[idx] = z
        self.period[idx] = sample_periods(self.rng, len(idx), self.period_min, self.period_max)
        self.count[idx] = 0
        self.need_decision[idx] = False
        self.decision_reward[idx] = 0.0
        self.decision_start_obs[idx] = self.obs[idx]
        for i, state in zip(idx.tolist(), get_states(self.env, idx)):
            self.decision_start_state[i] = state
        for k, skill in enumerate(self.added_skills):
            slots = idx[z == self.latent_dim + k]
            if len(slots):
                skill.begin(slots, self.obs[slots])
        return logp

    def _act(
        self, sampler: _NumpySampler | _TorchSampler, obs_n: np.ndarray, tau: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
        """Primitive actions of every copy: one skill-network forward plus each added skill.

        Returns ``(raw actions, env actions, log-probs, latent mask or None if all latent)``.
        """
        dist = self.action_dist
        if not self.added_skills:  # every copy executes a latent
            raw, logp = sampler.act(obs_n, tau, self.z, dist.noise(self.sample_rng, self.num_envs))
            return raw, dist.to_env(raw), logp, None
        n = self.num_envs
        latent = self.z < self.latent_dim
        raw = np.zeros((n, *dist.action_shape), dtype=dist.action_dtype)
        logp = np.zeros(n, dtype=np.float32)
        idx = np.flatnonzero(latent)
        if len(idx):
            raw[idx], logp[idx] = sampler.act(
                obs_n[idx], tau[idx], self.z[idx], dist.noise(self.sample_rng, len(idx))
            )
        env_actions = dist.to_env(raw).copy()
        for k, skill in enumerate(self.added_skills):
            slots = np.flatnonzero(self.z == self.latent_dim + k)
            if len(slots):
                acts = np.asarray(skill.act(self.obs[slots], self.count[slots], slots))
                env_actions[slots] = acts.reshape(env_actions[slots].shape)
                raw[slots] = acts.reshape(raw[slots].shape)
        return raw, env_actions, logp, latent

    def run(
        self, sampler: _NumpySampler | _TorchSampler, t_len: int
    ) -> tuple[dict[str, np.ndarray], list[tuple[int, np.ndarray, np.ndarray]]]:
        """Sample ``t_len`` low-level ticks of all copies with ``sampler``'s policies.

        Per tick: one manager forward (copies whose period ended), one skill-network forward,
        one ``env.step`` and array bookkeeping. Returns the buffer of the ticks and where
        episodes were truncated (tick, copies, their scaled observations); its value entries
        are left at 0: the value network is not needed to act, so its values are computed after
        the rollout (:func:`asa_plugin.adapters.hippo.update.fill_values`).
        """
        n = self.num_envs
        dist = self.action_dist
        buf = {
            "obs": np.zeros((t_len, n, self.obs_dim), dtype=np.float32),
            "tau": np.zeros((t_len, n), dtype=np.float32),
            "z": np.zeros((t_len, n), dtype=np.int64),
            "actions": np.zeros((t_len, n, *dist.action_shape), dtype=dist.action_dtype),
            "skill_logp": np.zeros((t_len, n), dtype=np.float32),
            "latent_step": np.ones((t_len, n), dtype=bool),
            "decision": np.zeros((t_len, n), dtype=bool),
            "manager_logp": np.zeros((t_len, n), dtype=np.float32),
            "decision_tau": np.zeros((t_len, n), dtype=np.float32),
            "values": np.zeros((t_len, n), dtype=np.float32),
            "rewards": np.zeros((t_len, n), dtype=np.float32),
            "episode_end": np.zeros((t_len, n), dtype=bool),
            "end_values": np.zeros((t_len, n), dtype=np.float32),
        }
        offset, scale = self.scaler.offset, self.scaler.scale
        truncated_at: list[tuple[int, np.ndarray, np.ndarray]] = []
        env_time = 0.0
        clock = time.perf_counter
        for t in range(t_len):
            obs_n = buf["obs"][t]
            np.subtract(self.obs, offset, out=obs_n)
            np.divide(obs_n, scale, out=obs_n)
            if self.need_decision.any():
                idx = np.flatnonzero(self.need_decision)
                buf["manager_logp"][t, idx] = self._decide(sampler, idx, obs_n[idx])
                buf["decision"][t, idx] = True
                buf["decision_tau"][t, idx] = self.period[idx] / self.period_max
            tau = self.tau()
            raw, env_actions, logp_l, latent = self._act(sampler, obs_n, tau)
            buf["tau"][t], buf["z"][t] = tau, self.z
            buf["actions"][t], buf["skill_logp"][t] = raw, logp_l
            if latent is not None:
                buf["latent_step"][t] = latent

            started = clock()
            next_obs, rewards, terminated = self.env.step(env_actions)
            env_time += clock() - started
            next_obs = np.asarray(next_obs, dtype=np.float32)
            rewards = np.asarray(rewards, dtype=np.float64).reshape(n)
            terminated = np.asarray(terminated, dtype=bool).reshape(n)
            self.count += 1
            if self.added_skills:
                decision_end = self._decision_end(next_obs) | terminated
            else:
                decision_end = (self.count >= self.period) | terminated
            if self.decision_penalty:  # the suite's per-decision reward, on the decision's last tick
                rewards = rewards + np.where(decision_end & ~terminated, self.decision_penalty, 0.0)
            buf["rewards"][t] = rewards
            self.decision_reward += rewards
            self.episode_return += rewards
            self.episode_low_steps += 1
            self.obs = next_obs
            if decision_end.any():
                ended, truncated = self._finish_decisions(np.flatnonzero(decision_end), terminated)
                buf["episode_end"][t] = ended
                if truncated.any():
                    tr = np.flatnonzero(truncated)
                    truncated_at.append((t, tr, self.scaler(next_obs[tr])))
                if ended.any():
                    self._reset_episodes(np.flatnonzero(ended), terminated)
        self.env_time = env_time
        return buf, truncated_at
    def _decision_end(self, next_obs: np.ndarray) -> np.ndarray:
        """Which executions end after this tick: period over, or an added skill's stop."""
        latent = self.z < self.latent_dim
        end = latent & (self.count >= self.period)
        for k, skill in enumerate(self.added_skills):
            slots = np.flatnonzero(self.z == self.latent_dim + k)
            if len(slots):
                stop = np.asarray(
                    skill.stop_function.should_stop(next_obs[slots], self.count[slots], slots), dtype=bool
                )
                end[slots] = stop.reshape(-1) | (self.count[slots] >= self.skill_cap)
        return end

    def _finish_decisions(
        self, idx: np.ndarray, terminated: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Record the finished decisions as high-level steps; return (episode ended, truncated)."""
        rewards = self.decision_reward[idx]
        self.episode_discounted[idx] += self.gamma ** self.decisions[idx] * rewards
        self.decisions[idx] += 1
        starts = self.decision_start_obs[idx]  # fancy indexing: fresh arrays, rows not shared
        ends = self.obs[idx]
        end_states = get_states(self.env, idx)
        skills, counts = self.z[idx].tolist(), self.count[idx].tolist()
        for k, (i, reward) in enumerate(zip(idx.tolist(), rewards.tolist())):
            self.open_trajectories[i].steps.append(
                HighLevelStep(
                    skill=skills[k],
                    start_obs=starts[k],
                    end_obs=ends[k],
                    start_state=self.decision_start_state[i],
                    end_state=end_states[k],
                    low_level_steps=counts[k],
                    reward=reward,
                )
            )
        self.need_decision[idx] = True
        finished = np.zeros(self.num_envs, dtype=bool)
        finished[idx] = True
        truncated = finished & ~terminated & (self.decisions >= self.horizon)
        ended = (finished & terminated) | truncated
        return ended, truncated

    def _reset_episodes(self, idx: np.ndarray, terminated: np.ndarray) -> None:
        """Record the episodes of ``idx`` (``terminated``: which reached a terminal state, for
        every slot) and reset their slots."""
        for i in idx.tolist():
            self.episode_stats.append(
                {
                    "return": float(self.episode_return[i]),
                    "discounted_return": float(self.episode_discounted[i]),
                    "length": int(self.decisions[i]),
                    "low_level_steps": int(self.episode_low_steps[i]),
                    "terminated": bool(terminated[i]),
                }
            )
            self.finished_trajectories.append(self.open_trajectories[i])
            self.open_trajectories[i] = Trajectory()
        self.episode_return[idx] = 0.0
        self.episode_discounted[idx] = 0.0
        self.episode_low_steps[idx] = 0
        self.decisions[idx] = 0
        self.obs[idx] = np.asarray(self.env.reset_at(idx), dtype=np.float32)
