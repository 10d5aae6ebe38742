"""The ``hippo`` adapter: :class:`HippoAdapter`, HiPPO as an
:class:`~asa_plugin.contracts.protocols.HRLAdapter` (the method is described in
:mod:`asa_plugin.adapters.hippo`): its networks, budget, ASA's added latents and checkpoints.
Sampling is :class:`~asa_plugin.adapters.hippo.sampling.LatentRollout`'s, the update
:func:`~asa_plugin.adapters.hippo.update.ppo_update`'s.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from asa_plugin.adapter_kit import (
    episode_metrics,
    grow_head,
    integrator_for,
    mean_of,
    pseudo_features_of,
    read_checkpoint,
    read_pickled_torch,
    skill_cap_of,
    start_features_of,
)
from asa_plugin.adapters.hippo.distributions import ActionDistribution
from asa_plugin.adapters.hippo.networks import (
    LatentConditioned,
    LatentValue,
    Manager,
    ObservationScaler,
    StateValue,
)
from asa_plugin.adapters.hippo.params import HippoParams
from asa_plugin.adapters.hippo.sampling import LatentRollout, _NumpySampler, _TorchSampler
from asa_plugin.adapters.hippo.update import fill_values, ppo_update
from asa_plugin.contracts.optional import Closable
from asa_plugin.contracts.protocols import Integrator, TrainedSkill, decision_reward
from asa_plugin.contracts.records import Batch, Candidate
from asa_plugin.storage.plain_state import write_state, write_weights
from asa_plugin.training.threads import torch_threads

__all__ = ["HippoAdapter", "HippoParams"]

WEIGHTS_FILE = "weights.pt"  # the parameters and the optimizer's state dict (weights only)
STATE_FILE = "state.npz"  # skills, generators, carried sampler state (asa_plugin.storage.plain_state)
CHECKPOINT_FILES = (STATE_FILE, WEIGHTS_FILE)
PICKLED_FILE = "hippo_adapter.pt"  # checkpoints written before these: read by load_pickled only


class HippoAdapter:
    """HiPPO as an :class:`~asa_plugin.contracts.protocols.HRLAdapter` (the method:
    :mod:`asa_plugin.adapters.hippo`).

    Args:
        suite: the env suite (:class:`~asa_plugin.contracts.protocols.EnvSuite`); only ``make_vector_env``,
            ``skill_cap`` and the number of its skills are used (HiPPO learns its skills from
            scratch).
        seed: seeds the networks, the samplers, the periods and the env copies.
        steps_per_iteration: the other agents' high-level budget per iteration (used when
            ``low_level_steps_per_iteration`` is unset).
        **params: :class:`HippoParams` fields.
    """

    def __init__(self, suite: Any, seed: int = 0, steps_per_iteration: int = 5000, **params: Any):
        self.params = HippoParams(**params)
        self.suite = suite
        self.seed = int(seed)
        self.steps_per_iteration = int(steps_per_iteration)
        self._resolve(suite)
        self.env = suite.make_vector_env(self.num_envs, self.seed)
        self.decision_penalty = decision_reward(suite)
        self.action_dist = ActionDistribution(self.env.action_space)
        self.scaler = ObservationScaler(self.env.observation_space)
        self.obs_dim = int(np.prod(self.env.observation_space.shape))
        self._build_networks(self.latent_dim)
        self.optimizer = torch.optim.Adam(
            self._parameters(), lr=self.params.learning_rate, foreach=True
        )
        #: periods and minibatch orders
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 1]))
        #: latents and actions (uniforms / normals, see ActionDistribution.noise)
        self.sample_rng = np.random.default_rng(np.random.SeedSequence([self.seed, 2]))
        self.iteration = 0
        self.total_low_level_steps = 0
        self._last_batch = Batch([], self.n_skills, 0)
        #: rows V was evaluated on per minibatch in the last update (None: the minibatch's own)
        self.value_rows: int | None = None
        #: the sampler's per-copy state, carried across iterations
        self.sampling = LatentRollout(
            self.env, self.scaler, self.action_dist, self.rng, self.sample_rng,
            latent_dim=self.latent_dim, period_min=self.period_min, period_max=self.period_max,
            skill_cap=self.skill_cap, horizon=self.horizon, gamma=self.gamma,
            decision_penalty=self.decision_penalty,
        )

    def _resolve(self, suite: Any) -> None:
        p = self.params
        self.period_min, self.period_max = p.period_min, p.period_max
        self.mean_period = (self.period_min + self.period_max) / 2.0
        if p.latent_dim is not None:
            self.latent_dim = p.latent_dim
        else:
            self.latent_dim = len(suite.skills()) + 1
        self.skill_cap = skill_cap_of(p.skill_cap, suite, default=150)
        self.num_envs = p.num_envs
        self.horizon = p.horizon
        self.gamma = p.gamma
        self.low_level_gamma = (
            p.low_level_gamma
            if p.low_level_gamma is not None
            else p.gamma ** (1.0 / self.mean_period)
        )
        budget = p.low_level_steps_per_iteration or round(
            self.steps_per_iteration * self.mean_period
        )
        self.rollout_length = max(1, math.ceil(budget / self.num_envs))
        self.low_level_steps_per_iteration = self.rollout_length * self.num_envs
        self.n_skills = self.latent_dim

    def _build_networks(self, n_skills: int) -> None:
        p = self.params
        with torch.random.fork_rng(devices=[]), torch_threads(p.torch_threads):
            torch.manual_seed(self.seed)
            self.manager = Manager(self.obs_dim, n_skills, p.manager_net_arch)
            self.skill_net = LatentConditioned(
                self.obs_dim, n_skills, p.skill_net_arch, self.action_dist.out_dim, 0.01
            )
            self.log_std = nn.Parameter(
                torch.full((self.action_dist.out_dim,), float(p.init_log_std))
            )
            if p.latent_dependent_baseline:
                self.value_net: nn.Module = LatentValue(self.obs_dim, n_skills, p.value_net_arch)
            else:
                self.value_net = StateValue(self.obs_dim, p.value_net_arch)

    def _named_parameters(self) -> dict[str, nn.Parameter]:
        named = {f"manager.{k}": v for k, v in self.manager.named_parameters()}
        named.update({f"skill_net.{k}": v for k, v in self.skill_net.named_parameters()})
        named.update({f"value_net.{k}": v for k, v in self.value_net.named_parameters()})
        if self.action_dist.kind == "continuous":
            named["log_std"] = self.log_std
        return named

    def _parameters(self) -> list[nn.Parameter]:
        return list(self._named_parameters().values())

    @property
    def added_skills(self) -> list[Any]:
        """The skills ASA added, in latent order (latent ``latent_dim + k`` runs the k-th)."""
        return self.sampling.added_skills

    # -- sampling and update ---------------------------------------------------------

    def action_probabilities(self, observations: np.ndarray) -> np.ndarray:
        """The manager's skill (latent) probabilities at raw ``observations``, shape ``(k, n)``."""
        obs_n = torch.as_tensor(self.scaler(np.asarray(observations, dtype=np.float32)))
        with torch.no_grad():
            return torch.softmax(self.manager(obs_n), dim=-1).numpy().astype(np.float64)

    def _sampler(self) -> _NumpySampler | _TorchSampler:
        """The inference used while sampling, built from the current weights."""
        if self.params.sampler == "torch":
            return _TorchSampler(self)
        return _NumpySampler(self)

    def _rollout(self) -> dict[str, np.ndarray]:
        """Sample ``rollout_length`` low-level ticks of all copies with the current policies,
        then compute the value network's values of them (:func:`update.fill_values`)."""
        buf, truncated_at = self.sampling.run(self._sampler(), self.rollout_length)
        fill_values(self, buf, truncated_at)
        return buf

    def _update(self, buf: dict[str, np.ndarray]) -> dict[str, float]:
        """PPO epochs over the rollout (:func:`update.ppo_update`)."""
        return ppo_update(self, buf)

    # -- HRLAdapter -----------------------------------------------------------------------

    def train_iteration(self) -> dict[str, float]:
        """Sample ``low_level_steps_per_iteration`` primitive steps and do one PPO update.

        Returns ``avg_discounted_return`` (per finished episode, ``sum_k gamma^k R_k`` over
        manager decisions), ``avg_return``, ``avg_episode_length`` (decisions),
        ``termination_rate`` (the share of episodes that reached a terminal state, e.g. Maze-bot's
        goal, rather than the horizon), ``n_episodes``,
        ``low_level_steps`` (this iteration), ``n_skills`` and loss diagnostics. Averages are NaN
        when no episode finished in this iteration.

        Also the wall-clock split of the iteration in seconds: ``time_sampling`` (the rollout,
        including ``time_env_step`` spent in ``env.step``), ``time_update`` (GAE and the PPO
        epochs) and ``time_other`` (the rest: the batch for ASA, metrics). These ``time_*``
        keys are the only metrics that differ between two runs of the same seed.
        """
        clock = time.perf_counter
        started = clock()
        self.env.seed(_derived_seed(self.seed, self.iteration))
        self.sampling.episode_stats = []
        self.sampling.finished_trajectories = []
        n_skills = self.n_skills
        with torch_threads(self.params.torch_threads):
            sampling_started = clock()
            buf = self._rollout()
            update_started = clock()
            update = self._update(buf)
            update_ended = clock()
        self._last_batch = Batch(self.sampling.pop_trajectories(), n_skills, self.iteration)
        self.total_low_level_steps += self.low_level_steps_per_iteration
        self.iteration += 1
        stats = self.sampling.episode_stats
        metrics = episode_metrics(stats, low_level_steps=self.low_level_steps_per_iteration,
                                  n_skills=self.n_skills)
        metrics["avg_episode_low_level_steps"] = mean_of(stats, "low_level_steps")
        metrics["high_level_steps"] = float(buf["decision"].sum())
        metrics["total_low_level_steps"] = float(self.total_low_level_steps)
        metrics.update(update)
        sampling, updating = update_started - sampling_started, update_ended - update_started
        metrics["time_sampling"] = sampling
        metrics["time_env_step"] = self.sampling.env_time
        metrics["time_update"] = updating
        metrics["time_other"] = clock() - started - sampling - updating
        return metrics

    def pop_episode_stats(self) -> list[dict[str, float]]:
        """Finished episodes of the last iteration (same keys as the hierarchical vec env)."""
        return list(self.sampling.episode_stats)

    def collect_batch(self) -> Batch:
        """The manager decisions of the iteration just trained, one HighLevelStep per decision.

        Finished episodes plus the open part of each running episode (which continues in a new
        segment next iteration); every step carries ``start_state``/``end_state``.
        """
        return self._last_batch

    def add_skill(
        self, trained: TrainedSkill, integrator: Integrator, candidate: Candidate | None
    ) -> None:
        """Add ``trained.skill`` as latent index ``n_skills`` (see the package docstring).

        Without a candidate (here or on ``trained``) the integrator has nothing to imitate;
        unless it is a random one, the ``random`` integrator is used.
        """
        from asa_plugin.integration.integrators import grow_optimizer_state

        skill = trained.skill
        if candidate is None:
            candidate = getattr(trained, "candidate", None)
        seed = _derived_seed(self.seed, 1000 + self.n_skills)
        with torch.no_grad():
            def features(obs):
                return self.manager.features(torch.as_tensor(self.scaler(obs)))

            start_features = start_features_of(candidate, features)
            pseudo = pseudo_features_of(self._last_batch, candidate, features, seed)
        self.manager.head = grow_head(
            self.manager.head, integrator_for(integrator, candidate), candidate, start_features,
            seed=seed, optimizer=self.optimizer, pseudo_features=pseudo,
        )
        nets = [self.skill_net]
        if isinstance(self.value_net, LatentValue):
            nets.append(self.value_net.net)
        for net in nets:
            old = net.input_layer.weight
            with torch.no_grad():
                grown = torch.cat([old, old.new_zeros(old.shape[0], 1)], dim=1)
            new = nn.Parameter(grown)
            grow_optimizer_state(self.optimizer, old, new, rows_added=1, dim=1)
            net.input_layer.weight = new
            net.input_layer.in_features += 1
        skill.reset(self.num_envs, np.random.default_rng(_derived_seed(self.seed, self.n_skills)))
        self.added_skills.append(skill)
        self.n_skills += 1

    # -- checkpoints ----------------------------------------------------------------------

    def close(self) -> None:
        """Close the env copies (when the vector env holds any resource)."""
        if isinstance(self.env, Closable):
            self.env.close()

    def save(self, directory: Path) -> None:
        """Write the whole hierarchy and sampler state to ``directory`` without pickle: the
        parameters and optimizer state dict in ``weights.pt``, the rest (added skills,
        generators, carried decisions, the last batch) in ``state.npz``; each file is written
        to a temporary name and renamed into place."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        named = self._named_parameters()
        names = {id(v): k for k, v in named.items()}
        order = [names[id(q)] for g in self.optimizer.param_groups for q in g["params"]]
        state = {
            "format": 2,
            "params": self.params.model_dump(),
            "seed": self.seed,
            "steps_per_iteration": self.steps_per_iteration,
            "n_skills": self.n_skills,
            "iteration": self.iteration,
            "total_low_level_steps": self.total_low_level_steps,
            "optimizer_order": order,
            "added_skills": self.added_skills,
            "rng": self.rng.bit_generator.state,
            "sample_rng": self.sample_rng.bit_generator.state,
            "carry": self.sampling.carry(),
            "last_batch": self._last_batch,
        }
        write_state(directory / STATE_FILE, state, f"{type(self).__name__}.save: state")
        write_weights(directory / WEIGHTS_FILE, {
            "parameters": {k: v.detach().clone() for k, v in named.items()},
            "optimizer": self.optimizer.state_dict()})

    def load(self, directory: Path) -> None:
        """Restore what :meth:`save` wrote (the adapter must be built with the same params)."""
        (state,), weights = read_checkpoint(
            directory, "HippoAdapter", (STATE_FILE,), WEIGHTS_FILE, ("parameters", "optimizer"),
            pickled=(PICKLED_FILE,), label="hippo")
        self._restore(Path(directory) / STATE_FILE, {**state, **weights})

    def load_pickled(self, directory: Path) -> None:
        """Restore a checkpoint of an earlier version (``hippo_adapter.pt``, loaded with
        ``weights_only=False``, which runs any code it holds). Only ``asa convert-checkpoint
        --trust`` calls it, to write it again with :meth:`save`."""
        self._restore(*read_pickled_torch(directory, PICKLED_FILE))

    def _restore(self, path: Path, payload: dict[str, Any]) -> None:
        if payload["params"] != self.params.model_dump():
            raise ValueError(
                f"{path}: checkpoint was written with different HippoParams; build the adapter "
                "with the params of the saved run before loading"
            )
        self.n_skills = int(payload["n_skills"])
        self._build_networks(self.n_skills)
        named = self._named_parameters()
        with torch.no_grad():
            for k, v in payload["parameters"].items():
                if k not in named or named[k].shape != v.shape:
                    raise ValueError(f"{path}: parameter {k} does not fit this adapter")
                named[k].copy_(v)
        self.optimizer = torch.optim.Adam(
            [named[k] for k in payload["optimizer_order"]], lr=self.params.learning_rate,
            foreach=True,
        )
        self.optimizer.load_state_dict(payload["optimizer"])
        self.sampling.added_skills = list(payload["added_skills"])
        self.iteration = int(payload["iteration"])
        self.total_low_level_steps = int(payload["total_low_level_steps"])
        self.rng.bit_generator.state = payload["rng"]
        self.sample_rng.bit_generator.state = payload["sample_rng"]
        self.sampling.restore_carry(payload["carry"])
        self._last_batch = payload["last_batch"]


def _derived_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])
