"""A linear softmax high level over skills, trained by REINFORCE: ``pi(w | s) = softmax(W x + b)``.

``x``: the observation scaled to ``[0, 1]`` by its space's bounds. An iteration samples through
asa-plugin's core ``HierarchySampler`` (``collect`` runs the skills and asks ``_decide`` for the
next skill of every copy whose skill has just stopped) and takes one Adam step on
``-mean(A log pi(w | s))``, ``A`` the standardised discounted return-to-go (cut at episode ends).
The sampler, the metrics and the head's growth come from ``asa_plugin.adapter_kit``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field

from asa_plugin.adapter_kit import (
    episode_metrics,
    grow_head,
    integrator_for,
    low_level_steps_of,
    make_sampler,
    skill_cap_of,
    start_features_of,
)
from asa_plugin.contracts.records import Batch
from asa_plugin.sampling import HierarchySampler
from asa_plugin.storage.plain_state import read_state, read_weights, write_state, write_weights


class LinearSoftmaxParams(BaseModel):
    """Parameters of the ``linear_softmax`` adapter."""

    model_config = ConfigDict(extra="forbid")

    num_envs: int = Field(16, ge=1, description="env copies sampled together")
    horizon: int = Field(20, ge=1, description="high-level steps per episode")
    gamma: float = Field(0.99, gt=0, le=1, description="discount per high-level step")
    lr: float = Field(0.05, gt=0, description="Adam step size")
    skill_cap: int | None = Field(None, ge=1, description="primitive steps per skill; None: suite's")


class LinearSoftmaxAdapter:
    """An :class:`asa_plugin.contracts.protocols.HRLAdapter` built from one ``torch.nn.Linear``."""

    def __init__(self, suite: Any, seed: int = 0, steps_per_iteration: int = 1000, **params: Any):
        self.p = p = LinearSoftmaxParams(**params)
        self.suite, self.seed = suite, int(seed)
        self.steps_per_env = max(1, steps_per_iteration // p.num_envs)
        self.skill_cap = skill_cap_of(p.skill_cap, suite)
        self.sampler = self._make_sampler(list(suite.skills()))
        space = self.sampler.env.observation_space
        finite = np.isfinite(space.low) & np.isfinite(space.high) & (space.high > space.low)
        self.low = np.where(finite, space.low, 0.0)
        self.span = np.where(finite, space.high - space.low, 1.0)
        self.rng = np.random.default_rng(self.seed)
        with torch.random.fork_rng(devices=[]):  # seeded init, global RNG untouched
            torch.manual_seed(self.seed)
            self.head = torch.nn.Linear(space.shape[0], self.n_skills)
        self.optimizer = torch.optim.Adam(self.head.parameters(), lr=p.lr)
        self.iteration, self.added_skills, self._batch = 0, [], Batch([], self.n_skills)

    def _make_sampler(self, skills: list) -> HierarchySampler:  # gamma: for episode stats
        return make_sampler(self.suite, skills, num_envs=self.p.num_envs, seed=self.seed,
                            horizon=self.p.horizon, skill_cap=self.skill_cap, gamma=self.p.gamma)

    @property
    def n_skills(self) -> int:
        return self.sampler.n_skills

    def features(self, observations: np.ndarray) -> torch.Tensor:
        """The head's input ``x`` (what integrators get as ``start_features``)."""
        x = (np.asarray(observations, dtype=np.float64) - self.low) / self.span
        return torch.as_tensor(x, dtype=torch.float32)

    def _decide(self, observations: np.ndarray, copies: np.ndarray) -> tuple[np.ndarray, dict]:
        """Sample the next skill of the copies at a decision point (inverse CDF)."""
        with torch.no_grad():
            probs = torch.softmax(self.head(self.features(observations)), dim=1).numpy()
        u = self.rng.random(len(probs))[:, None]
        return np.minimum((np.cumsum(probs, 1) < u).sum(1), len(probs[0]) - 1), {}

    def train_iteration(self) -> dict[str, float]:
        self.sampler.pop_trajectories()  # drop anything sampled outside training
        self.sampler.pop_episode_stats()
        n_skills = self.n_skills
        rollout = self.sampler.collect(self.steps_per_env, self._decide)  # (T, num_envs) arrays
        rewards, dones = rollout.rewards, rollout.dones
        returns, running = np.zeros(rewards.shape), np.zeros(rewards.shape[1])
        for t in reversed(range(len(rewards))):  # discounted return-to-go within episodes
            running = rewards[t] + self.p.gamma * running * (1.0 - dones[t])
            returns[t] = running
        advantage = torch.as_tensor((returns - returns.mean()) / (returns.std() + 1e-8)).float()
        obs = rollout.observations
        logits = self.head(self.features(obs.reshape(-1, obs.shape[-1])))
        log_pi = torch.log_softmax(logits, dim=1)
        taken = torch.as_tensor(rollout.actions.reshape(-1))
        loss = -(advantage.reshape(-1) * log_pi[torch.arange(len(taken)), taken]).mean()
        self.optimizer.zero_grad(), loss.backward(), self.optimizer.step()

        trajectories = self.sampler.pop_trajectories()  # with env states, for the detector
        self._batch = Batch(trajectories, n_skills=n_skills, iteration=self.iteration)
        self.iteration += 1
        stats = self.sampler.pop_episode_stats()  # the episodes that ended in this iteration
        metrics = episode_metrics(stats, low_level_steps=low_level_steps_of(trajectories),
                                  n_skills=n_skills)
        return {**metrics, "loss": float(loss.detach())}

    def collect_batch(self) -> Batch:
        return self._batch

    def add_skill(self, trained: Any, integrator: Any, candidate: Any) -> None:
        """One more output unit (warm-started by ``integrator``, Adam state kept; the random
        integrator when there is no candidate)."""
        self.head = grow_head(self.head, integrator_for(integrator, candidate), candidate,
                              start_features_of(candidate, self.features), seed=self.seed,
                              optimizer=self.optimizer)
        self.sampler.add_skill(trained.skill)
        self.added_skills.append(trained.skill)

    def save(self, directory: Path) -> None:
        # no pickle, so that loading a checkpoint cannot run code: the weights as state dicts
        # (torch.load(weights_only=True) reads them), the rest as plain data (skills included)
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        write_weights(directory / "weights.pt", {"head": self.head.state_dict(),
                                                 "optimizer": self.optimizer.state_dict()})
        write_state(directory / "state.npz", {  # each file: write, then rename
            "added_skills": self.added_skills, "sampler": self.sampler.state_dict(),
            "rng": self.rng.bit_generator.state, "iteration": self.iteration})

    def load(self, directory: Path) -> None:
        state = {**read_state(Path(directory) / "state.npz"),
                 **read_weights(Path(directory) / "weights.pt")}
        self.added_skills = list(state["added_skills"])
        self.sampler = self._make_sampler(list(self.suite.skills()) + self.added_skills)
        self.sampler.load_state_dict(state["sampler"])
        with torch.random.fork_rng(devices=[]):  # the weights are overwritten below
            self.head = torch.nn.Linear(self.head.in_features, self.n_skills)
        self.head.load_state_dict(state["head"])
        self.optimizer = torch.optim.Adam(self.head.parameters(), lr=self.p.lr)
        self.optimizer.load_state_dict(state["optimizer"])
        self.rng.bit_generator.state = state["rng"]
        self.iteration = state["iteration"]
