"""The ``option_critic`` adapter: a fixed-duration option-critic agent written in plain torch.

This module is meant to be read top to bottom as the model for writing an adapter: it drives
the core :class:`~asa_plugin.sampling.sampler.HierarchySampler` directly (no RL library in between;
``collect`` runs the skills and asks :meth:`OptionCriticAdapter._choose_options` for the next
option of every copy whose option has just ended) and implements
:class:`~asa_plugin.contracts.protocols.HRLAdapter`.

The agent
---------
* **Options** ``w`` are the skills of the suite plus the ones ASA adds. Their intra-option
  policies are frozen (ASA's setting: pre-trained skills are not fine-tuned).
* **Terminations** are not learned: option ``w`` ends when its stop function fires, which for
  a fixed-duration option means after ``n_w`` primitive steps. ``option_durations`` replaces
  the suite skills' own stop functions by ``FixedDuration(n_w)``; skills added by ASA always
  keep their own stop function (``end_region``: end region reached or ``t_max`` steps).
* **Network**: a shared MLP torso ``f(s)`` (``net_arch``, tanh) with two linear heads,
  ``Q(s, .) = W_Q f(s) + b_Q`` (the critic over options) and ``z(s) = W_pi f(s) + b_pi``
  (the logits of the policy over options).
* **Policy over options** ``pi(w | s)``:

  - ``softmax``: ``pi = softmax(z(s) / temperature)``, trained by the actor-critic loss below;
  - ``epsilon_greedy``: ``pi = eps / n + (1 - eps) [w = argmax_w' Q(s, w')]`` (the classic
    option-critic choice); then the logits head is not used for acting and gets no gradient,
    but it is grown with the Q head so that both policies stay interchangeable.

* **Values**: ``V(s) = sum_w pi(w | s) Q(s, w)``, the expectation under the policy that acts,
  for both policies. (For epsilon-greedy this is the on-policy value; ``max_w Q`` would be the
  value of the greedy policy, which is not the one that samples the data.)

The update (advantage actor-critic over SMDP transitions)
-----------------------------------------------------------
One high-level step of env copy ``i`` is the SMDP transition ``(s, w, r, s', k)``: option ``w``
ran ``k`` primitive steps and collected ``r``, the sum of its primitive rewards. The discount
is ``gamma`` per *high-level* step (not ``gamma**k``), the metric the options adapter and
``avg_discounted_return`` use. Every ``n_steps`` high-level steps per env copy:

1. ``delta_t = r_t + gamma * (1 - terminated_t) * V(s_{t+1}) - V(s_t)``; a time-limit
   truncation bootstraps from the value of the terminal observation.
2. ``A_t^GAE = sum_l (gamma * lambda)^l delta_{t+l}`` within an episode, and the
   lambda-return ``G_t = A_t^GAE + V(s_t)`` (the last step bootstraps from ``V(s_T)``).
3. critic loss ``L_Q = mean_t (Q(s_t, w_t) - G_t)^2``;
4. option-policy loss ``L_pi = -mean_t A_t log pi(w_t | s_t)`` with
   ``A_t = Q(s_t, w_t) - V(s_t)`` (``advantage="q_minus_v"``, the option-critic form) or
   ``A_t = A_t^GAE`` (``advantage="gae"``); ``A_t`` is a constant for this loss, standardised
   over the update's transitions when ``normalize_advantage`` is on;
5. loss ``L = L_pi + value_coef * L_Q - entropy_coef * H(pi(. | s_t))``, one Adam step with
   the gradient norm clipped to ``max_grad_norm``.

Observations are standardised by a running mean/std (updated after every update, clipped to
``[-10, 10]``) when ``normalize_observations`` is on.

Adding a skill
--------------
:meth:`OptionCriticAdapter.add_skill` grows *both* heads by one output row with
:func:`asa_plugin.integration.integrators.grow_linear_head`, keeping the Adam state of every parameter.
The integrator initialises the new row of the logits head and, with the same features
``f(s)`` at the candidate's start observations, the new row of the Q head too: a warm start
that says "the new option behaves like these old ones" applies to its value as well (with
``subpath_avg`` the new option's value is the mean of its constituents' values). Old rows are
copied exactly, so the old options keep their Q values and their softmax probability ratios.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from asa_plugin.adapter_kit import (
    VecEnvSkills,
    episode_metrics,
    grow_head,
    integrator_for,
    low_level_steps_of,
    make_sampler,
    mean_of,
    pseudo_features_of,
    read_checkpoint,
    read_pickled_torch,
    skill_cap_of,
    start_features_of,
)
from asa_plugin.adapters.option_critic_params import OptionCriticParams
from asa_plugin.contracts.protocols import EnvSuite, Integrator, Skill, TrainedSkill
from asa_plugin.contracts.records import Batch, Candidate, Trajectory
from asa_plugin.sampling.collect import Rollout
from asa_plugin.sampling.vec_env import HierarchicalVecEnv
from asa_plugin.storage.plain_state import write_state, write_weights
from asa_plugin.training.normalization import RunningNormalizer
from asa_plugin.training.stop_functions import FixedDuration

WEIGHTS_FILE = "weights.pt"  # network and optimizer state dicts (weights only)
STATE_FILE = "state.npz"  # added skills, normaliser, sampler, generator (asa_plugin.storage.plain_state)
CHECKPOINT_FILES = (STATE_FILE, WEIGHTS_FILE)
PICKLED_FILE = "option_critic.pt"  # checkpoints written before these: read by load_pickled only
OBS_CLIP = 10.0


# ---------------------------------------------------------------------------- options


class FixedDurationOption:
    """A skill whose termination is replaced by ``FixedDuration(n)`` (a fixed-duration option).

    The wrapped skill acts as before; only the hierarchy's stop test changes.
    """

    def __init__(self, skill: Skill, n: int):
        self.skill = skill
        self.stop_function = FixedDuration(n)
        self.name = f"{getattr(skill, 'name', 'skill')}[{int(n)}]"

    def reset(self, num_slots: int, rng: np.random.Generator) -> None:
        self.skill.reset(num_slots, rng)
        self.stop_function.reset(num_slots, rng)

    def begin(self, slots: np.ndarray, start_observations: np.ndarray) -> None:
        self.skill.begin(slots, start_observations)
        self.stop_function.begin(slots, start_observations)

    def act(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        return self.skill.act(observations, steps, slots)

    def __repr__(self) -> str:
        return f"FixedDurationOption({self.skill!r}, n={self.stop_function.n})"


def with_durations(skills: Sequence[Skill], durations: int | list[int] | None) -> list[Skill]:
    """The suite skills as fixed-duration options (unchanged when ``durations`` is None)."""
    skills = list(skills)
    if durations is None:
        return skills
    if isinstance(durations, int):
        durations = [durations] * len(skills)
    if len(durations) != len(skills):
        raise ValueError(
            f"option_durations has {len(durations)} entries but the suite has {len(skills)} "
            "skills; give one int for all skills or exactly one duration per suite skill"
        )
    return [FixedDurationOption(s, n) for s, n in zip(skills, durations)]


# ---------------------------------------------------------------------------- network


class OptionCriticNetwork(nn.Module):
    """Shared tanh MLP torso with a Q head and an option-policy (logits) head."""

    def __init__(self, obs_dim: int, n_options: int, net_arch: Sequence[int]):
        super().__init__()
        layers: list[nn.Module] = []
        size = obs_dim
        for hidden in net_arch:
            layers += [nn.Linear(size, hidden), nn.Tanh()]
            size = hidden
        self.torso = nn.Sequential(*layers)
        self.q_head = nn.Linear(size, n_options)
        self.pi_head = nn.Linear(size, n_options)

    @property
    def n_options(self) -> int:
        return self.q_head.out_features

    def forward(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """``(features f(s), Q(s, .), logits z(s))`` for normalised observations ``(k, d)``."""
        features = self.torso(obs)
        return features, self.q_head(features), self.pi_head(features)


def option_probabilities(
    q: torch.Tensor, logits: torch.Tensor, policy: str, temperature: float, epsilon: float
) -> torch.Tensor:
    """``pi(w | s)``, shape ``(k, n)``: softmax of ``logits / temperature``, or epsilon-greedy
    over ``q`` (ties go to the lowest index)."""
    if policy == "softmax":
        return torch.softmax(logits / temperature, dim=-1)
    n = q.shape[-1]
    greedy = torch.nn.functional.one_hot(q.argmax(dim=-1), n).to(q.dtype)
    return epsilon / n + (1.0 - epsilon) * greedy


# ---------------------------------------------------------------------------- rollouts


def lambda_returns(
    rewards: torch.Tensor,
    values: torch.Tensor,
    next_values: torch.Tensor,
    terminated: torch.Tensor,
    done: torch.Tensor,
    gamma: float,
    lam: float,
) -> tuple[torch.Tensor, torch.Tensor]:
    """GAE(lambda) advantages and lambda-returns over ``(T, N)`` SMDP steps.

    ``delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t)``;
    ``A_t = delta_t + gamma lambda (1 - done_t) A_{t+1}``; ``G_t = A_t + V(s_t)``.
    """
    not_terminated = 1.0 - terminated.to(rewards.dtype)
    not_done = 1.0 - done.to(rewards.dtype)
    deltas = rewards + gamma * not_terminated * next_values - values
    advantages = torch.zeros_like(rewards)
    running = torch.zeros_like(rewards[0])
    for t in reversed(range(rewards.shape[0])):
        running = deltas[t] + gamma * lam * not_done[t] * running
        advantages[t] = running
    return advantages, advantages + values


# ---------------------------------------------------------------------------- adapter


class OptionCriticAdapter(VecEnvSkills):
    """Fixed-duration option-critic implementing :class:`~asa_plugin.contracts.protocols.HRLAdapter`.

    Args:
        suite: the env suite (task + pre-trained skills).
        seed: seeds the env copies, the skills' generators, the network init and the option
            sampling; the adapter never touches the global RNGs' state.
        steps_per_iteration: high-level steps per training iteration (all copies together),
            rounded down to a multiple of ``num_envs``.
        **params: fields of :class:`OptionCriticParams`.
    """

    def __init__(
        self, suite: EnvSuite, seed: int = 0, steps_per_iteration: int = 5000, **params: Any
    ):
        self.params = p = OptionCriticParams(**params)
        if steps_per_iteration < p.num_envs:
            raise ValueError(
                f"steps_per_iteration ({steps_per_iteration}) must be at least num_envs "
                f"({p.num_envs}): every env copy takes steps_per_iteration // num_envs "
                "high-level steps per iteration"
            )
        self.suite = suite
        self.seed = int(seed)
        self.skill_cap = skill_cap_of(p.skill_cap, suite)
        self.steps_per_env = steps_per_iteration // p.num_envs
        self.steps_per_iteration = self.steps_per_env * p.num_envs
        self.iteration = 0
        self.added_skills: list[Skill] = []
        self._trajectories: list[Trajectory] = []
        self._batch_n_skills = 0

        self.vec_env = self._make_vec_env(with_durations(suite.skills(), p.option_durations))
        self.obs = self.vec_env.current_observations
        self.rng = np.random.default_rng([self.seed, 1])  # option sampling
        self.normalizer = RunningNormalizer.fit(self.obs) if p.normalize_observations else None
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(self.seed)
            self.net = OptionCriticNetwork(self.obs.shape[1], self.n_skills, p.net_arch)
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=p.lr)

    def _make_vec_env(self, skills: list[Skill]) -> HierarchicalVecEnv:
        p = self.params
        return HierarchicalVecEnv(sampler=make_sampler(
            self.suite, skills, num_envs=p.num_envs, seed=self.seed, horizon=p.horizon,
            skill_cap=self.skill_cap, gamma=p.gamma, record_states=p.record_states))

    # ------------------------------------------------------------------ policy
    @property
    def epsilon(self) -> float:
        """Current epsilon of the epsilon-greedy policy (linear schedule over iterations)."""
        p = self.params
        if p.epsilon_final is None:
            return p.epsilon
        frac = min(1.0, self.iteration / p.epsilon_decay_iterations)
        return p.epsilon + frac * (p.epsilon_final - p.epsilon)

    def _inputs(self, observations: np.ndarray) -> torch.Tensor:
        obs = np.asarray(observations, dtype=np.float64)
        if self.normalizer is not None:
            obs = np.clip(self.normalizer.normalize(obs), -OBS_CLIP, OBS_CLIP)
        return torch.as_tensor(obs, dtype=torch.float32)

    def _evaluate(self, observations: np.ndarray) -> tuple[torch.Tensor, ...]:
        """``(features, Q, logits, pi, V)`` at raw observations ``(k, d)`` (with gradients)."""
        features, q, logits = self.net(self._inputs(observations))
        p = self.params
        pi = option_probabilities(q, logits, p.option_policy, p.temperature, self.epsilon)
        return features, q, logits, pi, (pi * q).sum(-1)

    def action_probabilities(self, observations: np.ndarray) -> np.ndarray:
        """``pi(w | s)`` at ``observations``, shape ``(k, n_skills)``."""
        with torch.no_grad():
            return self._evaluate(observations)[3].numpy().astype(np.float64)

    def q_values(self, observations: np.ndarray) -> np.ndarray:
        """``Q(s, w)`` at ``observations``, shape ``(k, n_skills)``."""
        with torch.no_grad():
            return self._evaluate(observations)[1].numpy().astype(np.float64)

    def start_features(self, observations: np.ndarray) -> torch.Tensor:
        """The heads' input ``f(s)`` at ``observations``, shape ``(k, h)``."""
        with torch.no_grad():
            return self._evaluate(observations)[0]

    def _choose_options(self, observations: np.ndarray, copies: np.ndarray | None = None
                        ) -> tuple[np.ndarray, dict]:
        """Sample ``w ~ pi(. | s)`` per copy with the adapter's generator (inverse CDF)."""
        probs = self.action_probabilities(observations)
        u = self.rng.random(len(probs))[:, None]
        choice = (np.cumsum(probs, axis=1) < u).sum(axis=1)
        return np.minimum(choice, probs.shape[1] - 1).astype(np.int64), {}

    # ------------------------------------------------------------------ sampling
    def collect_rollout(self, n_steps: int) -> Rollout:
        """``n_steps`` high-level steps of every env copy with the current policy; a copy whose
        option ended is given its next one at once, while the others' options keep running."""
        return self.vec_env.collect(n_steps, self._choose_options)

    # ------------------------------------------------------------------ learning
    def losses(self, rollout: Rollout) -> dict[str, torch.Tensor]:
        """The A2C loss terms of ``rollout`` under the current network (see module docstring)."""
        p = self.params
        T, N = rollout.actions.shape
        flat_obs = rollout.observations.reshape(T * N, -1)
        _, q, _, pi, values = self._evaluate(flat_obs)
        with torch.no_grad():
            next_values = self._evaluate(rollout.next_observations.reshape(T * N, -1))[4].reshape(T, N)
            gae, returns = lambda_returns(
                torch.as_tensor(rollout.rewards),
                values.detach().reshape(T, N),
                next_values,
                torch.as_tensor(rollout.terminated),
                torch.as_tensor(rollout.terminated | rollout.truncated),
                p.gamma,
                p.gae_lambda,
            )
        taken = torch.as_tensor(rollout.actions.reshape(-1))
        q_taken = q.gather(1, taken[:, None]).squeeze(1)
        critic_loss = ((q_taken - returns.reshape(-1)) ** 2).mean()
        log_pi = torch.log(pi.clamp_min(1e-12))
        entropy = -(pi * log_pi).sum(-1).mean()
        if p.option_policy == "softmax":
            if p.advantage == "q_minus_v":
                advantage = (q_taken - values).detach()
            else:
                advantage = gae.reshape(-1)
            if p.normalize_advantage and advantage.numel() > 1:
                advantage = (advantage - advantage.mean()) / (advantage.std() + 1e-8)
            policy_loss = -(advantage * log_pi.gather(1, taken[:, None]).squeeze(1)).mean()
            loss = policy_loss + p.value_coef * critic_loss - p.entropy_coef * entropy
        else:  # epsilon-greedy over Q: only the critic learns
            policy_loss = torch.zeros(())
            loss = p.value_coef * critic_loss
        return {"loss": loss, "critic_loss": critic_loss, "policy_loss": policy_loss,
                "entropy": entropy}

    def update(self, rollout: Rollout) -> dict[str, float]:
        """One Adam step on the A2C loss of ``rollout``; returns the loss terms before it."""
        terms = self.losses(rollout)
        self.optimizer.zero_grad()
        terms["loss"].backward()
        nn.utils.clip_grad_norm_(self.net.parameters(), self.params.max_grad_norm)
        self.optimizer.step()
        return {k: float(v.detach()) for k, v in terms.items()}

    def train_iteration(self) -> dict[str, float]:
        """Sample ``steps_per_iteration`` high-level steps in chunks of ``n_steps`` per copy,
        with one A2C update after each chunk.

        Returns ``avg_discounted_return`` (per finished episode, discounted per high-level step),
        ``avg_return``, ``avg_episode_length`` (high-level steps), ``low_level_steps`` (sampled
        in this iteration), ``n_skills``, ``n_episodes`` (NaN averages when no episode ended),
        and the mean ``critic_loss``, ``policy_loss``, ``entropy`` of the updates.
        """
        self.vec_env.pop_trajectories()  # anything sampled outside training is not this batch
        self.vec_env.pop_episode_stats()
        self._batch_n_skills = self.n_skills
        epsilon = self.epsilon  # the schedule moves between iterations
        losses: list[dict[str, float]] = []
        remaining = self.steps_per_env
        while remaining > 0:
            rollout = self.collect_rollout(min(self.params.n_steps, remaining))
            remaining -= rollout.actions.shape[0]
            losses.append(self.update(rollout))
            if self.normalizer is not None:
                obs = rollout.observations
                self.normalizer.update(np.concatenate([obs.reshape(-1, obs.shape[2]),
                                                       rollout.last_observations]))
        self._trajectories = self.vec_env.pop_trajectories()
        stats = self.vec_env.pop_episode_stats()
        self.iteration += 1
        metrics = episode_metrics(stats, low_level_steps=low_level_steps_of(self._trajectories),
                                  n_skills=self._batch_n_skills)
        for key in ("critic_loss", "policy_loss", "entropy"):
            metrics[key] = mean_of(losses, key)
        if self.params.option_policy == "epsilon_greedy":
            metrics["epsilon"] = epsilon
        return metrics

    def collect_batch(self) -> Batch:
        """The trajectories (with env states) of the iteration just trained."""
        return Batch(trajectories=list(self._trajectories), n_skills=self._batch_n_skills,
                     iteration=max(self.iteration - 1, 0))

    # ------------------------------------------------------------------ integration
    def add_skill(
        self, trained: TrainedSkill, integrator: Integrator, candidate: Candidate | None
    ) -> None:
        """Grow the Q and pi heads by one row each (both warm-started by ``integrator``, Adam
        state kept) and execute ``trained.skill`` with its own stop function from now on.

        With ``candidate`` None (a reference skill added without a detection) the integrator
        has nothing to imitate; unless it is a random one, the ``random`` integrator is used.
        """
        n = self.n_skills
        integrator = integrator_for(integrator, candidate)
        features = start_features_of(candidate, self.start_features)
        pseudo = pseudo_features_of(self.collect_batch(), candidate, self.start_features,
                                    seed=self.seed * 1_000_003 + 2 * n)
        for offset, head in enumerate(("pi_head", "q_head")):
            grown = grow_head(getattr(self.net, head), integrator, candidate, features,
                              seed=self.seed * 1_000_003 + 2 * n + offset,
                              optimizer=self.optimizer, pseudo_features=pseudo)
            setattr(self.net, head, grown)
        self.vec_env.add_skill(trained.skill)
        self.added_skills.append(trained.skill)

    # ------------------------------------------------------------------ checkpoints
    def save(self, directory: Path) -> None:
        """Write the network's and optimizer's state dicts (``weights.pt``) and the added
        skills, normaliser, sampler and generator state (``state.npz``), without pickle, each
        written to a temporary name and renamed into place. An added skill that cannot be
        saved without pickle raises :class:`~asa_plugin.storage.plain_data.NotPlainData` naming it."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        state = {
            "format": 2,
            "n_base_skills": self.n_skills - len(self.added_skills),
            "added_skills": self.added_skills,
            "normalizer": None if self.normalizer is None else self.normalizer.state_dict(),
            "vec_env": self.vec_env.state_dict(),
            "rng": self.rng.bit_generator.state,
            "iteration": self.iteration,
            "batch_n_skills": self._batch_n_skills,
        }
        write_state(directory / STATE_FILE, state, f"{type(self).__name__}.save: state")
        write_weights(directory / WEIGHTS_FILE, {"net": self.net.state_dict(),
                                                 "optimizer": self.optimizer.state_dict()})

    def load(self, directory: Path) -> None:
        """Restore what :meth:`save` wrote; sampling and training then continue identically."""
        directory = Path(directory)
        (state,), weights = read_checkpoint(
            directory, "OptionCriticAdapter", (STATE_FILE,), WEIGHTS_FILE, ("net", "optimizer"),
            pickled=(PICKLED_FILE,), label="option_critic")
        self._restore(directory / STATE_FILE, {**state, **weights})

    def load_pickled(self, directory: Path) -> None:
        """Restore a checkpoint of an earlier version (``option_critic.pt``, loaded with
        ``weights_only=False``, which runs any code it holds). Only ``asa convert-checkpoint
        --trust`` calls it, to write it again with :meth:`save`."""
        self._restore(*read_pickled_torch(directory, PICKLED_FILE))

    def _restore(self, path: Path, state: dict[str, Any]) -> None:
        base = with_durations(self.suite.skills(), self.params.option_durations)
        if state["n_base_skills"] != len(base):
            raise ValueError(
                f"{path}: saved with {state['n_base_skills']} suite skills but the suite now has "
                f"{len(base)}; load with the same env suite"
            )
        added = list(state["added_skills"])
        self.vec_env = self._make_vec_env(base + added)
        self.vec_env.load_state_dict(state["vec_env"])
        self.obs = self.vec_env.current_observations
        with torch.random.fork_rng(devices=[]):  # the weights are overwritten below
            self.net = OptionCriticNetwork(self.obs.shape[1], len(base) + len(added),
                                           self.params.net_arch)
        self.net.load_state_dict(state["net"])
        self.optimizer = torch.optim.Adam(self.net.parameters(), lr=self.params.lr)
        self.optimizer.load_state_dict(state["optimizer"])
        if state["normalizer"] is not None:
            self.normalizer = RunningNormalizer()
            self.normalizer.load_state_dict(state["normalizer"])
        self.rng = np.random.default_rng()
        self.rng.bit_generator.state = state["rng"]
        self.added_skills = added
        self.iteration = state["iteration"]
        self._batch_n_skills = state["batch_n_skills"]
        self._trajectories = []
