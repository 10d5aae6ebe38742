"""Sampling without waiting (:meth:`CollectWithoutWaiting.collect`): a copy whose skill has stopped is decided again at once, by one batched ``decide`` call per round for all copies at a decision point, while the other copies' skills keep running; every copy contributes exactly ``n_steps`` consecutive high-level steps of its own episode stream, laid out like an SB3 rollout buffer (:class:`Rollout`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

#: ``decide(observations (k, d), copies (k,)) -> (skills (k,), extras)``: the high-level policy
#: for the copies at a decision point; ``extras`` maps names to per-copy arrays (values,
#: log-probabilities) that :meth:`HierarchySampler.collect` stores next to the decisions.
Decide = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, dict[str, np.ndarray]]]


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


class CollectWithoutWaiting:
    """The collecting half of :class:`~asa_plugin.sampling.sampler.HierarchySampler` (a mixin: it works on the sampler's runner and counters)."""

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
