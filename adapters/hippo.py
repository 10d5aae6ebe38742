"""HiPPO-like baseline: latent skills and a manager trained jointly from scratch.

The adapter follows hierarchical proximal policy optimisation (HiPPO): a manager
``pi(z | s)`` picks a latent skill ``z`` (one-hot of ``latent_dim``) and commits to it for a
*random* period ``p ~ U{period_min, ..., period_max}`` (drawn anew at every decision); a single
skill network ``pi(a | s, z, tau)`` acts at every low-level step, where ``tau`` is the
normalised time remaining in the period, ``(p - c) / period_max`` after ``c`` steps.

Both levels are trained together with one clipped PPO loss on the approximate hierarchical
policy gradient, which treats the manager's latent as part of the skill's observation::

    L = mean_k clip_h(k) / average_period + mean_t clip_l(t) - entropy bonuses + vf_coef * L_V

``clip_h(k)`` is the clipped surrogate of the manager ratio ``pi(z_k | s_k) / pi_old`` at the
decision steps ``k``, ``clip_l(t)`` the one of the skill ratio ``pi(a_t | s_t, z, tau_t)`` at
every step. Dividing the manager mean by the average period (low-level steps per decision in
the batch) makes the two terms the per-step average of the paper's sum over one trajectory
(``sum_k + sum_t``). The baseline is ``V(s)`` or, with ``latent_dependent_baseline``,
``V(s, z, tau)`` for the skill term and its manager expectation ``sum_z pi(z|s) V(s, z, tau)``
for the manager term (both unbiased). Advantages are GAE over low-level steps.

Sampling runs ``num_envs`` copies of a :class:`~asa_plugin.protocols.BatchedEnv` in lockstep:
per low-level tick one manager forward for the copies whose period ended, one skill-network
forward for every copy executing a latent, one value forward and one ``env.step``.

ASA on HiPPO: :meth:`HippoAdapter.add_skill` appends a new latent index executed by the trained
skill (its stop function ends the execution instead of the period, capped at ``skill_cap``
low-level steps). The manager head grows by one row through
:func:`asa_plugin.integrators.grow_linear_head`, and the skill network's (and a latent-dependent
value network's) latent input grows by one zero-initialised column, so the old latents behave
exactly as before; the Adam state is grown, not rebuilt.

Budget and metrics (so HiPPO is compared with the SMDP agents on equal terms):

* a *high-level step* is one manager decision (one latent executed for one period); episodes
  end when the env terminates or after ``horizon`` decisions (high-level horizon semantics);
* the budget of one iteration is ``low_level_steps_per_iteration`` primitive steps; when unset
  it is ``steps_per_iteration * (period_min + period_max) / 2``, i.e. the high-level budget of
  the other agents converted with HiPPO's mean period;
* ``avg_discounted_return`` discounts each decision's summed reward by ``gamma`` per decision
  (``sum_k gamma^k R_k``), the same metric the SMDP agents report per skill execution;
  training itself discounts per low-level step with ``low_level_gamma`` (default
  ``gamma ** (1 / mean period)``, so both horizons agree).
"""

from __future__ import annotations

import math
import os
import tempfile
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from pydantic import BaseModel, ConfigDict, Field, model_validator
from torch import nn

from asa_plugin.protocols import IntegrationContext, Integrator, TrainedSkill, decision_reward
from asa_plugin.records import Batch, Candidate, HighLevelStep, Trajectory
from asa_plugin.threads import torch_threads

CHECKPOINT_FILE = "hippo_adapter.pt"

#: Per-environment defaults for the fields left at ``None`` (see :class:`HippoParams`). The
#: periods follow the skill lengths of each env's own pre-trained skill set (Coin-gatherer region
#: and step skills take ~7-40 moves; Maze-bot skills 3-5 steps), so a latent lasts about as long
#: as a skill of the SMDP agents.
ENV_DEFAULTS: dict[str, dict[str, int]] = {
    "asa/CoinGatherer-v0": {"period_min": 10, "period_max": 30},
    "asa/MazeBot-v0": {"period_min": 3, "period_max": 6},
}
#: Defaults for environments not listed in :data:`ENV_DEFAULTS` (the range around the HiPPO
#: paper's fixed period of 10).
GENERIC_DEFAULTS: dict[str, int] = {"period_min": 5, "period_max": 15}


class HippoParams(BaseModel):
    """Parameters of the ``hippo`` adapter (YAML: ``adapter: {kind: hippo, <field>: ...}``).

    Fields left at ``None`` are resolved per environment when the adapter is built: the period
    range from :data:`ENV_DEFAULTS` (by ``suite.env_id``), ``latent_dim`` from the suite's skill
    set, ``skill_cap`` from the suite. Set them explicitly in the YAML to override.
    """

    model_config = ConfigDict(extra="forbid")

    latent_dim: int | None = Field(
        default=None,
        ge=1,
        description="Number of latent skills z. None: one more than the env suite's pre-trained "
        "skill set, i.e. as many skills as the ASA agent has after adding one (the paper's "
        "comparison; HiPPO's only structural choice).",
    )
    period_min: int | None = Field(
        default=None,
        ge=1,
        description="Shortest time commitment p (low-level steps). None: per-env default "
        "(ENV_DEFAULTS), chosen to match the length of the env's own skills.",
    )
    period_max: int | None = Field(
        default=None,
        ge=1,
        description="Longest time commitment p; p ~ U{period_min..period_max} at every decision "
        "(HiPPO's randomised period makes skills robust to when they are stopped).",
    )
    num_envs: int = Field(
        default=16, ge=1, description="Parallel env copies (16: enough decisions per tick to "
        "amortise the batched forwards, small enough for 2 CPU cores)."
    )
    horizon: int = Field(
        default=50,
        ge=1,
        description="Manager decisions per episode (high-level horizon; 50 like the SMDP agents).",
    )
    low_level_steps_per_iteration: int | None = Field(
        default=None,
        ge=1,
        description="Primitive steps sampled per iteration. None: steps_per_iteration (high-level "
        "budget of the other agents) times the mean period (period_min + period_max) / 2.",
    )
    gamma: float = Field(
        default=0.99, gt=0.0, le=1.0,
        description="Discount per manager decision (reported avg_discounted_return, and the "
        "default training discount through low_level_gamma).",
    )
    low_level_gamma: float | None = Field(
        default=None, gt=0.0, le=1.0,
        description="Training discount per primitive step. None: gamma ** (1 / mean period), "
        "so the training horizon in decisions equals the reported one.",
    )
    gae_lambda: float = Field(default=0.95, ge=0.0, le=1.0, description="GAE lambda (PPO's).")
    clip_range: float = Field(
        default=0.1, gt=0.0,
        description="PPO clip epsilon for both ratios (0.1 as in the HiPPO paper: the manager and "
        "skill ratios move together, so a tighter clip than PPO's 0.2 keeps updates stable).",
    )
    epochs: int = Field(default=10, ge=1, description="PPO epochs per iteration (PPO default).")
    minibatches: int = Field(
        default=4, ge=1, description="Minibatches per epoch over the iteration's low-level steps "
        "(4: each minibatch still holds a few hundred decisions at default budgets)."
    )
    learning_rate: float = Field(default=3e-4, gt=0.0, description="Adam step size (HiPPO's).")
    ent_coef_manager: float = Field(
        default=0.01, ge=0.0,
        description="Entropy bonus of the manager (keeps all latents in use while they differ "
        "little early on).",
    )
    ent_coef_skill: float = Field(
        default=0.0, ge=0.0, description="Entropy bonus of the skill network."
    )
    vf_coef: float = Field(default=0.5, ge=0.0, description="Value-loss weight (PPO default).")
    max_grad_norm: float = Field(default=0.5, gt=0.0, description="Gradient-norm clip.")
    normalize_advantage: bool = Field(
        default=True, description="Standardise the skill and manager advantages per batch."
    )
    latent_dependent_baseline: bool = Field(
        default=False,
        description="Use V(s, z, tau) (HiPPO's latent-dependent baseline) instead of V(s).",
    )
    skill_net_arch: list[int] = Field(
        default=[64, 64], description="Hidden layers of the skill network pi(a | s, z, tau)."
    )
    manager_net_arch: list[int] = Field(
        default=[32, 32], description="Hidden layers of the manager pi(z | s)."
    )
    value_net_arch: list[int] = Field(default=[64, 64], description="Hidden layers of V.")
    init_log_std: float = Field(
        default=0.0, description="Initial log standard deviation of continuous actions."
    )
    torch_threads: int | None = Field(
        default=1, ge=1,
        description="Torch intra-op threads while sampling/updating (restored afterwards); 1 "
        "because the networks are tiny and called once per tick. None: leave torch's setting.",
    )
    skill_cap: int | None = Field(
        default=None, ge=1,
        description="Low-level step cap of added (ASA) skills. None: the suite's skill_cap, "
        "else 150.",
    )

    @model_validator(mode="after")
    def _check_periods(self) -> HippoParams:
        if (
            self.period_min is not None
            and self.period_max is not None
            and self.period_min > self.period_max
        ):
            raise ValueError(
                f"period_min ({self.period_min}) must be <= period_max ({self.period_max}); "
                "swap them or set both"
            )
        return self


# --------------------------------------------------------------------------------------------
# Randomised time commitment
# --------------------------------------------------------------------------------------------


def sample_periods(rng: np.random.Generator, n: int, period_min: int, period_max: int) -> np.ndarray:
    """Draw ``n`` periods uniformly from ``{period_min, ..., period_max}`` (both inclusive)."""
    return rng.integers(period_min, period_max + 1, size=n, dtype=np.int64)


def time_remaining(period: np.ndarray, count: np.ndarray, period_max: int) -> np.ndarray:
    """Normalised time remaining ``(p - c) / period_max`` after ``c`` steps of a period ``p``."""
    return ((period - count) / float(period_max)).astype(np.float32)


# --------------------------------------------------------------------------------------------
# Networks
# --------------------------------------------------------------------------------------------


def _linear(in_dim: int, out_dim: int, gain: float) -> nn.Linear:
    layer = nn.Linear(in_dim, out_dim)
    nn.init.orthogonal_(layer.weight, gain=gain)
    nn.init.zeros_(layer.bias)
    return layer


def _trunk(in_dim: int, hidden: list[int]) -> tuple[nn.Sequential, int]:
    layers: list[nn.Module] = []
    for h in hidden:
        layers += [_linear(in_dim, h, math.sqrt(2.0)), nn.Tanh()]
        in_dim = h
    return nn.Sequential(*layers), in_dim


class Manager(nn.Module):
    """``pi(z | s)``: an MLP body and a categorical ``head`` with one row per skill."""

    def __init__(self, obs_dim: int, n_skills: int, hidden: list[int]):
        super().__init__()
        self.body, h = _trunk(obs_dim, hidden)
        self.head = _linear(h, n_skills, 0.01)

    def features(self, obs: torch.Tensor) -> torch.Tensor:
        """The head's input features (what integrators see as ``start_features``)."""
        return self.body(obs)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(obs))


class LatentConditioned(nn.Module):
    """An MLP on ``[obs, tau, one_hot(z)]``; the latent columns come last so they can grow."""

    def __init__(self, obs_dim: int, n_latents: int, hidden: list[int], out_dim: int, gain: float):
        super().__init__()
        if not hidden:
            raise ValueError("net_arch must have at least one hidden layer, e.g. [64, 64]")
        self.obs_dim = obs_dim
        self.input_layer = _linear(obs_dim + 1 + n_latents, hidden[0], math.sqrt(2.0))
        rest, h = _trunk(hidden[0], hidden[1:])
        self.trunk = nn.Sequential(nn.Tanh(), rest)
        self.out = _linear(h, out_dim, gain)

    @property
    def n_latents(self) -> int:
        return self.input_layer.in_features - self.obs_dim - 1

    def forward(self, obs: torch.Tensor, tau: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        one_hot = nn.functional.one_hot(z, self.n_latents).to(obs.dtype)
        x = torch.cat([obs, tau.unsqueeze(-1), one_hot], dim=-1)
        return self.out(self.trunk(self.input_layer(x)))


class StateValue(nn.Module):
    """``V(s)``: the latent-independent baseline."""

    def __init__(self, obs_dim: int, hidden: list[int]):
        super().__init__()
        self.body, h = _trunk(obs_dim, hidden)
        self.out = _linear(h, 1, 1.0)

    def forward(self, obs: torch.Tensor, tau: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.out(self.body(obs)).squeeze(-1)


class LatentValue(nn.Module):
    """``V(s, z, tau)``: HiPPO's latent-dependent baseline."""

    def __init__(self, obs_dim: int, n_latents: int, hidden: list[int]):
        super().__init__()
        self.net = LatentConditioned(obs_dim, n_latents, hidden, 1, 1.0)

    def forward(self, obs: torch.Tensor, tau: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.net(obs, tau, z).squeeze(-1)


class ActionDistribution:
    """Categorical, multi-categorical or diagonal-Gaussian actions from a network output."""

    def __init__(self, space: gym.Space):
        if isinstance(space, gym.spaces.Discrete):
            self.kind, self.out_dim = "discrete", int(space.n)
        elif isinstance(space, gym.spaces.MultiDiscrete):
            self.kind = "multidiscrete"
            self.nvec = [int(n) for n in np.asarray(space.nvec).reshape(-1)]
            self.out_dim = sum(self.nvec)
        elif isinstance(space, gym.spaces.Box):
            self.kind, self.out_dim = "continuous", int(np.prod(space.shape))
            self.low = np.asarray(space.low, dtype=np.float32).reshape(-1)
            self.high = np.asarray(space.high, dtype=np.float32).reshape(-1)
        else:
            raise TypeError(
                f"the hippo adapter supports Discrete, MultiDiscrete and Box action spaces, not "
                f"{type(space).__name__}"
            )

    def _categoricals(self, out: torch.Tensor) -> list[torch.distributions.Categorical]:
        if self.kind == "discrete":
            return [torch.distributions.Categorical(logits=out)]
        return [torch.distributions.Categorical(logits=o) for o in out.split(self.nvec, dim=-1)]

    def sample(
        self, out: torch.Tensor, log_std: torch.Tensor, generator: torch.Generator
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Sample actions (seeded) and return ``(actions, log_prob)``."""
        if self.kind == "continuous":
            std = log_std.exp().expand_as(out)
            actions = out + std * torch.randn(out.shape, generator=generator)
        else:
            parts = [
                torch.multinomial(c.probs, 1, generator=generator).squeeze(-1)
                for c in self._categoricals(out)
            ]
            actions = parts[0] if self.kind == "discrete" else torch.stack(parts, dim=-1)
        logp, _ = self.log_prob_entropy(out, log_std, actions)
        return actions, logp

    def log_prob_entropy(
        self, out: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(log pi(a), entropy)`` per row."""
        if self.kind == "continuous":
            dist = torch.distributions.Normal(out, log_std.exp().expand_as(out))
            return dist.log_prob(actions).sum(-1), dist.entropy().sum(-1)
        cats = self._categoricals(out)
        if self.kind == "discrete":
            return cats[0].log_prob(actions), cats[0].entropy()
        logp = sum(c.log_prob(actions[..., i]) for i, c in enumerate(cats))
        return logp, sum(c.entropy() for c in cats)

    def to_env(self, actions: np.ndarray) -> np.ndarray:
        """Env actions: continuous samples clipped to the Box bounds."""
        if self.kind == "continuous":
            return np.clip(actions, self.low, self.high).astype(np.float32)
        return actions


class ObservationScaler:
    """Maps finite Box bounds onto [-1, 1] (fixed, so the policies do not drift); else identity."""

    def __init__(self, space: gym.Space):
        low = np.asarray(space.low, dtype=np.float64).reshape(-1)
        high = np.asarray(space.high, dtype=np.float64).reshape(-1)
        finite = np.isfinite(low) & np.isfinite(high) & (high > low)
        self.offset = np.where(finite, (high + low) / 2.0, 0.0).astype(np.float32)
        self.scale = np.where(finite, (high - low) / 2.0, 1.0).astype(np.float32)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        return ((np.asarray(obs, dtype=np.float32) - self.offset) / self.scale).astype(np.float32)


# --------------------------------------------------------------------------------------------
# The HiPPO loss
# --------------------------------------------------------------------------------------------


def clipped_surrogate(
    logp_new: torch.Tensor, logp_old: torch.Tensor, advantages: torch.Tensor, clip_range: float
) -> torch.Tensor:
    """PPO's per-sample ``min(r A, clip(r, 1 - eps, 1 + eps) A)`` with ``r = exp(new - old)``."""
    ratio = torch.exp(logp_new - logp_old)
    return torch.minimum(ratio * advantages, ratio.clamp(1 - clip_range, 1 + clip_range) * advantages)


def hippo_policy_loss(
    manager_logp_new: torch.Tensor,
    manager_logp_old: torch.Tensor,
    manager_advantages: torch.Tensor,
    skill_logp_new: torch.Tensor,
    skill_logp_old: torch.Tensor,
    skill_advantages: torch.Tensor,
    average_period: float,
    clip_range: float,
) -> dict[str, torch.Tensor]:
    """The joint clipped HiPPO policy loss (to minimise) and its two terms.

    ``manager_*`` have one entry per decision, ``skill_*`` one per low-level step executed by
    the skill network. ``manager_term = mean_k clip_h(k) / average_period``,
    ``skill_term = mean_t clip_l(t)``, ``loss = -(manager_term + skill_term)``. Empty inputs
    contribute 0.
    """
    zero = manager_logp_new.new_zeros(())
    manager_term = (
        clipped_surrogate(manager_logp_new, manager_logp_old, manager_advantages, clip_range).mean()
        / average_period
        if manager_logp_new.numel()
        else zero
    )
    skill_term = (
        clipped_surrogate(skill_logp_new, skill_logp_old, skill_advantages, clip_range).mean()
        if skill_logp_new.numel()
        else zero
    )
    return {
        "loss": -(manager_term + skill_term),
        "manager_term": manager_term,
        "skill_term": skill_term,
    }


def gae(
    rewards: np.ndarray,
    values: np.ndarray,
    episode_end: np.ndarray,
    end_values: np.ndarray,
    last_values: np.ndarray,
    gamma: float,
    lam: float,
) -> np.ndarray:
    """Generalised advantage estimates over ``(T, N)`` low-level steps.

    ``episode_end[t]`` marks a terminal or truncated step, after which ``end_values[t]`` (0 on
    termination, ``V(s_T)`` on truncation) replaces the next value; ``last_values`` (N,)
    bootstraps the rollout's end.
    """
    steps = rewards.shape[0]
    advantages = np.zeros_like(rewards, dtype=np.float32)
    running = np.zeros(rewards.shape[1], dtype=np.float32)
    for t in reversed(range(steps)):
        next_values = last_values if t == steps - 1 else values[t + 1]
        next_values = np.where(episode_end[t], end_values[t], next_values)
        delta = rewards[t] + gamma * next_values - values[t]
        running = delta + gamma * lam * (~episode_end[t]) * running
        advantages[t] = running
    return advantages


# --------------------------------------------------------------------------------------------
# The adapter
# --------------------------------------------------------------------------------------------


class HippoAdapter:
    """HiPPO as an :class:`~asa_plugin.protocols.HRLAdapter` (see the module docstring).

    Args:
        suite: the env suite (:class:`~asa_plugin.protocols.EnvSuite`); only ``make_batched``,
            ``env_id``, ``skill_cap`` and the number of its skills are used (HiPPO learns its
            skills from scratch).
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
        self.env = suite.make_batched(self.num_envs, self.seed)
        self.decision_penalty = decision_reward(suite)
        self.action_dist = ActionDistribution(self.env.action_space)
        self.scaler = ObservationScaler(self.env.observation_space)
        self.obs_dim = int(np.prod(self.env.observation_space.shape))
        self._build_networks(self.latent_dim)
        self.optimizer = torch.optim.Adam(self._parameters(), lr=self.params.learning_rate)
        self.rng = np.random.default_rng(np.random.SeedSequence([self.seed, 1]))
        self.generator = torch.Generator().manual_seed(self.seed + 2)
        self.added_skills: list[Any] = []
        self.iteration = 0
        self.total_low_level_steps = 0
        self._last_batch = Batch([], self.n_skills, 0)
        self._episode_stats: list[dict[str, float]] = []
        self._finished_trajectories: list[Trajectory] = []
        self._init_carry()

    # -- set-up ---------------------------------------------------------------------------

    def _resolve(self, suite: Any) -> None:
        p = self.params
        defaults = ENV_DEFAULTS.get(getattr(suite, "env_id", ""), GENERIC_DEFAULTS)
        self.period_min = p.period_min if p.period_min is not None else defaults["period_min"]
        self.period_max = p.period_max if p.period_max is not None else defaults["period_max"]
        if p.period_max is None and self.period_max < self.period_min:
            self.period_max = self.period_min
        if self.period_min > self.period_max:
            raise ValueError(
                f"period_min ({self.period_min}) must be <= period_max ({self.period_max}) for "
                f"env {getattr(suite, 'env_id', '?')}; set both in the adapter spec"
            )
        self.mean_period = (self.period_min + self.period_max) / 2.0
        if p.latent_dim is not None:
            self.latent_dim = p.latent_dim
        else:
            self.latent_dim = len(suite.skills()) + 1
        self.skill_cap = p.skill_cap or getattr(suite, "skill_cap", None) or 150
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

    def _init_carry(self) -> None:
        """Per-copy sampler state that persists across iterations."""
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
        self.decision_start_obs: list[np.ndarray | None] = [None] * n
        self.decision_start_state: list[Any] = [None] * n
        self.open_trajectories = [Trajectory() for _ in range(n)]

    # -- evaluation helpers ---------------------------------------------------------------

    def _tau(self) -> np.ndarray:
        latent = self.z < self.latent_dim
        tau = np.where(latent, time_remaining(self.period, self.count, self.period_max), 0.0)
        return tau.astype(np.float32)

    def _state_value(self, obs_n: torch.Tensor) -> torch.Tensor:
        """Value of a state where the manager is about to decide.

        ``V(s)``, or for the latent-dependent baseline ``sum_z pi(z|s) V(s, z, tau)`` with the
        mean period's ``tau`` for the latents (0 for added skills).
        """
        if not self.params.latent_dependent_baseline:
            zeros = torch.zeros(obs_n.shape[0])
            return self.value_net(obs_n, zeros, torch.zeros(obs_n.shape[0], dtype=torch.long))
        tau_mean = self.mean_period / self.period_max
        return self._expected_latent_value(obs_n, lambda z: tau_mean if z < self.latent_dim else 0.0)

    def _expected_latent_value(self, obs_n: torch.Tensor, tau_of: Any) -> torch.Tensor:
        probs = torch.softmax(self.manager(obs_n), dim=-1)
        k = obs_n.shape[0]
        total = torch.zeros(k)
        for z in range(self.n_skills):
            tau = tau_of(z)
            tau_t = tau if isinstance(tau, torch.Tensor) else torch.full((k,), float(tau))
            v = self.value_net(obs_n, tau_t, torch.full((k,), z, dtype=torch.long))
            total = total + probs[:, z] * v
        return total

    # -- sampling -------------------------------------------------------------------------

    def _decide(self, idx: np.ndarray, obs_n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Manager forward for the copies ``idx`` whose period ended; start their executions."""
        with torch.no_grad():
            logits = self.manager(torch.as_tensor(obs_n[idx]))
            dist = torch.distributions.Categorical(logits=logits)
            z = torch.multinomial(dist.probs, 1, generator=self.generator).squeeze(-1)
            logp = dist.log_prob(z)
        z_np = z.numpy().astype(np.int64)
        self.z[idx] = z_np
        self.period[idx] = sample_periods(self.rng, len(idx), self.period_min, self.period_max)
        self.count[idx] = 0
        self.need_decision[idx] = False
        self.decision_reward[idx] = 0.0
        for i in idx:
            self.decision_start_obs[i] = self.obs[i].copy()
            self.decision_start_state[i] = self.env.get_state(int(i))
        for k, skill in enumerate(self.added_skills):
            slots = idx[z_np == self.latent_dim + k]
            if len(slots):
                skill.begin(slots, self.obs[slots])
        return z_np, logp.numpy()

    def _act(self, obs_n: np.ndarray, tau: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Primitive actions of every copy: one skill-network forward plus each added skill."""
        n = self.num_envs
        latent = self.z < self.latent_dim
        kind = self.action_dist.kind
        shape = (n,) if kind == "discrete" else (n, self.action_dist.out_dim)
        if kind == "multidiscrete":
            shape = (n, len(self.action_dist.nvec))
        raw = np.zeros(shape, dtype=np.float32 if kind == "continuous" else np.int64)
        logp = np.zeros(n, dtype=np.float32)
        idx = np.flatnonzero(latent)
        if len(idx):
            with torch.no_grad():
                out = self.skill_net(
                    torch.as_tensor(obs_n[idx]),
                    torch.as_tensor(tau[idx], dtype=torch.float32),
                    torch.as_tensor(self.z[idx]),
                )
                a, lp = self.action_dist.sample(out, self.log_std.detach(), self.generator)
            raw[idx] = a.numpy()
            logp[idx] = lp.numpy()
        env_actions = self.action_dist.to_env(raw).copy()
        for k, skill in enumerate(self.added_skills):
            slots = np.flatnonzero(self.z == self.latent_dim + k)
            if len(slots):
                acts = np.asarray(skill.act(self.obs[slots], self.count[slots], slots))
                env_actions[slots] = acts.reshape(env_actions[slots].shape)
                raw[slots] = acts.reshape(raw[slots].shape)
        return raw, env_actions, logp

    def _rollout(self) -> dict[str, np.ndarray]:
        """Sample ``rollout_length`` low-level ticks of all copies with the current policies."""
        t_len, n = self.rollout_length, self.num_envs
        kind = self.action_dist.kind
        act_shape = () if kind == "discrete" else (
            (len(self.action_dist.nvec),) if kind == "multidiscrete" else (self.action_dist.out_dim,)
        )
        buf = {
            "obs": np.zeros((t_len, n, self.obs_dim), dtype=np.float32),
            "tau": np.zeros((t_len, n), dtype=np.float32),
            "z": np.zeros((t_len, n), dtype=np.int64),
            "actions": np.zeros(
                (t_len, n, *act_shape), dtype=np.float32 if kind == "continuous" else np.int64
            ),
            "skill_logp": np.zeros((t_len, n), dtype=np.float32),
            "latent_step": np.zeros((t_len, n), dtype=bool),
            "decision": np.zeros((t_len, n), dtype=bool),
            "manager_logp": np.zeros((t_len, n), dtype=np.float32),
            "decision_tau": np.zeros((t_len, n), dtype=np.float32),
            "values": np.zeros((t_len, n), dtype=np.float32),
            "rewards": np.zeros((t_len, n), dtype=np.float32),
            "episode_end": np.zeros((t_len, n), dtype=bool),
            "end_values": np.zeros((t_len, n), dtype=np.float32),
        }
        for t in range(t_len):
            obs_n = self.scaler(self.obs)
            idx = np.flatnonzero(self.need_decision)
            if len(idx):
                _, logp_h = self._decide(idx, obs_n)
                buf["decision"][t, idx] = True
                buf["manager_logp"][t, idx] = logp_h
                buf["decision_tau"][t, idx] = self.period[idx] / self.period_max
            tau = self._tau()
            raw, env_actions, logp_l = self._act(obs_n, tau)
            with torch.no_grad():
                values = self.value_net(
                    torch.as_tensor(obs_n), torch.as_tensor(tau), torch.as_tensor(self.z)
                )
            buf["obs"][t], buf["tau"][t], buf["z"][t] = obs_n, tau, self.z
            buf["actions"][t], buf["skill_logp"][t] = raw, logp_l
            buf["latent_step"][t] = self.z < self.latent_dim
            buf["values"][t] = values.numpy()

            next_obs, rewards, terminated = self.env.step(env_actions)
            next_obs = np.asarray(next_obs, dtype=np.float32)
            rewards = np.asarray(rewards, dtype=np.float64).reshape(n)
            terminated = np.asarray(terminated, dtype=bool).reshape(n)
            self.count += 1
            decision_end = self._decision_end(next_obs) | terminated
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
                    with torch.no_grad():
                        v = self._state_value(torch.as_tensor(self.scaler(next_obs[tr])))
                    buf["end_values"][t, tr] = v.numpy()
                if ended.any():
                    self._reset_episodes(np.flatnonzero(ended))
        with torch.no_grad():
            obs_n = torch.as_tensor(self.scaler(self.obs))
            last = self.value_net(obs_n, torch.as_tensor(self._tau()), torch.as_tensor(self.z))
            if self.need_decision.any():
                last = torch.where(
                    torch.as_tensor(self.need_decision), self._state_value(obs_n), last
                )
        buf["last_values"] = last.numpy()
        return buf

    def _decision_end(self, next_obs: np.ndarray) -> np.ndarray:
        """Which executions end after this tick: period over, or an added skill's stop."""
        latent = self.z < self.latent_dim
        end = latent & (self.count >= self.period)
        for k, skill in enumerate(self.added_skills):
            slots = np.flatnonzero(self.z == self.latent_dim + k)
            if len(slots):
                stop = np.asarray(
                    skill.stop_function.batch(next_obs[slots], self.count[slots], slots), dtype=bool
                )
                end[slots] = stop.reshape(-1) | (self.count[slots] >= self.skill_cap)
        return end

    def _finish_decisions(
        self, idx: np.ndarray, terminated: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Record the finished decisions as high-level steps; return (episode ended, truncated)."""
        for i in idx:
            reward = float(self.decision_reward[i])
            self.open_trajectories[i].steps.append(
                HighLevelStep(
                    skill=int(self.z[i]),
                    start_obs=self.decision_start_obs[i],
                    end_obs=self.obs[i].copy(),
                    start_state=self.decision_start_state[i],
                    end_state=self.env.get_state(int(i)),
                    low_level_steps=int(self.count[i]),
                    reward=reward,
                )
            )
            self.episode_discounted[i] += self.gamma ** int(self.decisions[i]) * reward
            self.decisions[i] += 1
        self.need_decision[idx] = True
        finished = np.zeros(self.num_envs, dtype=bool)
        finished[idx] = True
        truncated = finished & ~terminated & (self.decisions >= self.horizon)
        ended = (finished & terminated) | truncated
        return ended, truncated

    def _reset_episodes(self, idx: np.ndarray) -> None:
        for i in idx:
            self._episode_stats.append(
                {
                    "return": float(self.episode_return[i]),
                    "discounted_return": float(self.episode_discounted[i]),
                    "length": int(self.decisions[i]),
                    "low_level_steps": int(self.episode_low_steps[i]),
                }
            )
            self._finished_trajectories.append(self.open_trajectories[i])
            self.open_trajectories[i] = Trajectory()
        self.episode_return[idx] = 0.0
        self.episode_discounted[idx] = 0.0
        self.episode_low_steps[idx] = 0
        self.decisions[idx] = 0
        self.obs[idx] = np.asarray(self.env.reset_at(idx), dtype=np.float32)

    # -- update ---------------------------------------------------------------------------

    def _update(self, buf: dict[str, np.ndarray]) -> dict[str, float]:
        p = self.params
        advantages = gae(
            buf["rewards"], buf["values"], buf["episode_end"], buf["end_values"],
            buf["last_values"], self.low_level_gamma, p.gae_lambda,
        )
        returns = advantages + buf["values"]
        flat = {k: v.reshape(-1, *v.shape[2:]) for k, v in buf.items() if k != "last_values"}
        obs = torch.as_tensor(flat["obs"])
        tau = torch.as_tensor(flat["tau"])
        z = torch.as_tensor(flat["z"])
        actions = torch.as_tensor(flat["actions"])
        decision = torch.as_tensor(flat["decision"])
        latent_step = torch.as_tensor(flat["latent_step"])
        returns_t = torch.as_tensor(returns.reshape(-1))
        skill_adv = torch.as_tensor(advantages.reshape(-1))
        manager_adv = skill_adv.clone()
        if p.latent_dependent_baseline and bool(decision.any()):
            with torch.no_grad():
                d = decision.nonzero().squeeze(-1)
                tau_d = torch.as_tensor(flat["decision_tau"])[d]
                baseline = self._expected_latent_value(
                    obs[d], lambda zz: tau_d if zz < self.latent_dim else 0.0
                )
            manager_adv[d] = returns_t[d] - baseline
        if p.normalize_advantage:
            skill_adv = _standardise(skill_adv, latent_step)
            manager_adv = _standardise(manager_adv, decision)
        n_total = obs.shape[0]
        n_decisions = int(decision.sum())
        average_period = n_total / max(1, n_decisions)
        old_skill_logp = torch.as_tensor(flat["skill_logp"])
        old_manager_logp = torch.as_tensor(flat["manager_logp"])

        mb_size = max(1, n_total // p.minibatches)
        logs: dict[str, list[float]] = {k: [] for k in ("loss", "manager_term", "skill_term",
                                                         "value_loss", "manager_entropy",
                                                         "skill_entropy", "clip_fraction")}
        for _ in range(p.epochs):
            order = torch.as_tensor(self.rng.permutation(n_total))
            for start in range(0, n_total, mb_size):
                mb = order[start:start + mb_size]
                dm = mb[decision[mb]]
                lm = mb[latent_step[mb]]
                logits = self.manager(obs[dm])
                dist_h = torch.distributions.Categorical(logits=logits)
                logp_h = dist_h.log_prob(z[dm])
                out = self.skill_net(obs[lm], tau[lm], z[lm])
                logp_l, ent_l = self.action_dist.log_prob_entropy(out, self.log_std, actions[lm])
                terms = hippo_policy_loss(
                    logp_h, old_manager_logp[dm], manager_adv[dm],
                    logp_l, old_skill_logp[lm], skill_adv[lm],
                    average_period, p.clip_range,
                )
                v = self.value_net(obs[mb], tau[mb], z[mb])
                value_loss = 0.5 * ((returns_t[mb] - v) ** 2).mean()
                ent_h = dist_h.entropy().mean() if len(dm) else logits.new_zeros(())
                ent_l_mean = ent_l.mean() if len(lm) else out.new_zeros(())
                loss = (
                    terms["loss"]
                    - p.ent_coef_manager * ent_h
                    - p.ent_coef_skill * ent_l_mean
                    + p.vf_coef * value_loss
                )
                self.optimizer.zero_grad()
                loss.backward()
                nn.utils.clip_grad_norm_(self._parameters(), p.max_grad_norm)
                self.optimizer.step()
                with torch.no_grad():
                    ratio = torch.exp(logp_l - old_skill_logp[lm])
                    clipped = ((ratio - 1).abs() > p.clip_range).float()
                logs["loss"].append(float(loss.detach()))
                logs["manager_term"].append(float(terms["manager_term"].detach()))
                logs["skill_term"].append(float(terms["skill_term"].detach()))
                logs["value_loss"].append(float(value_loss.detach()))
                logs["manager_entropy"].append(float(ent_h.detach()))
                logs["skill_entropy"].append(float(ent_l_mean.detach()))
                logs["clip_fraction"].append(float(clipped.mean()) if len(lm) else 0.0)
        metrics = {k: float(np.mean(v)) for k, v in logs.items()}
        metrics["average_period"] = float(average_period)
        return metrics

    # -- HRLAdapter -----------------------------------------------------------------------

    def train_iteration(self) -> dict[str, float]:
        """Sample ``low_level_steps_per_iteration`` primitive steps and do one PPO update.

        Returns ``avg_discounted_return`` (per finished episode, ``sum_k gamma^k R_k`` over
        manager decisions), ``avg_return``, ``avg_episode_length`` (decisions), ``n_episodes``,
        ``low_level_steps`` (this iteration), ``n_skills`` and loss diagnostics. Averages are NaN
        when no episode finished in this iteration.
        """
        self.env.seed(_derived_seed(self.seed, self.iteration))
        self._episode_stats = []
        self._finished_trajectories = []
        n_skills = self.n_skills
        with torch_threads(self.params.torch_threads):
            buf = self._rollout()
            update = self._update(buf)
        open_parts = [t for t in self.open_trajectories if len(t)]
        self._last_batch = Batch(self._finished_trajectories + open_parts, n_skills, self.iteration)
        self.open_trajectories = [Trajectory() for _ in range(self.num_envs)]
        self.total_low_level_steps += self.low_level_steps_per_iteration
        self.iteration += 1
        stats = self._episode_stats

        def avg(key: str) -> float:
            return float(np.mean([s[key] for s in stats])) if stats else float("nan")

        metrics = {
            "avg_discounted_return": avg("discounted_return"),
            "avg_return": avg("return"),
            "avg_episode_length": avg("length"),
            "avg_episode_low_level_steps": avg("low_level_steps"),
            "n_episodes": float(len(stats)),
            "low_level_steps": float(self.low_level_steps_per_iteration),
            "high_level_steps": float(buf["decision"].sum()),
            "total_low_level_steps": float(self.total_low_level_steps),
            "n_skills": float(self.n_skills),
        }
        metrics.update(update)
        return metrics

    def pop_episode_stats(self) -> list[dict[str, float]]:
        """Finished episodes of the last iteration (same keys as the hierarchical vec env)."""
        return list(getattr(self, "_episode_stats", []))

    def collect_batch(self) -> Batch:
        """The manager decisions of the iteration just trained, one HighLevelStep per decision.

        Finished episodes plus the open part of each running episode (which continues in a new
        segment next iteration); every step carries ``start_state``/``end_state``.
        """
        return self._last_batch

    def add_skill(
        self, trained: TrainedSkill, integrator: Integrator, candidate: Candidate | None
    ) -> None:
        """Add ``trained.skill`` as latent index ``n_skills`` (see the module docstring)."""
        from asa_plugin.integrators import grow_linear_head, grow_optimizer_state

        skill = trained.skill
        if candidate is None:
            candidate = getattr(trained, "candidate", None)
        start_features = None
        if candidate is not None and len(candidate.start_observations):
            with torch.no_grad():
                start_features = self.manager.features(
                    torch.as_tensor(self.scaler(np.asarray(candidate.start_observations)))
                )
        generator = torch.Generator().manual_seed(_derived_seed(self.seed, 1000 + self.n_skills))
        context = IntegrationContext(
            candidate=candidate, start_features=start_features, generator=generator
        )
        self.manager.head = grow_linear_head(
            self.manager.head, integrator, context, optimizer=self.optimizer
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

    def save(self, directory: Path) -> None:
        """Write the whole hierarchy and sampler state to ``directory/hippo_adapter.pt`` atomically."""
        directory = Path(directory)
        directory.mkdir(parents=True, exist_ok=True)
        named = self._named_parameters()
        names = {id(v): k for k, v in named.items()}
        order = [names[id(q)] for g in self.optimizer.param_groups for q in g["params"]]
        carry = {
            "obs": self.obs, "z": self.z, "period": self.period, "count": self.count,
            "need_decision": self.need_decision, "decisions": self.decisions,
            "episode_return": self.episode_return, "episode_discounted": self.episode_discounted,
            "episode_low_steps": self.episode_low_steps, "decision_reward": self.decision_reward,
            "decision_start_obs": self.decision_start_obs,
            "decision_start_state": self.decision_start_state,
            "env_states": [self.env.get_state(i) for i in range(self.num_envs)],
        }
        payload = {
            "params": self.params.model_dump(),
            "seed": self.seed,
            "steps_per_iteration": self.steps_per_iteration,
            "n_skills": self.n_skills,
            "iteration": self.iteration,
            "total_low_level_steps": self.total_low_level_steps,
            "parameters": {k: v.detach().clone() for k, v in named.items()},
            "optimizer": self.optimizer.state_dict(),
            "optimizer_order": order,
            "added_skills": self.added_skills,
            "rng": self.rng.bit_generator.state,
            "generator": self.generator.get_state(),
            "carry": carry,
            "last_batch": self._last_batch,
        }
        fd, tmp = tempfile.mkstemp(dir=directory, prefix=".hippo_adapter.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as f:
                torch.save(payload, f)
            os.replace(tmp, directory / CHECKPOINT_FILE)
        except BaseException:
            if os.path.exists(tmp):
                os.unlink(tmp)
            raise

    def load(self, directory: Path) -> None:
        """Restore what :meth:`save` wrote (the adapter must be built with the same params)."""
        path = Path(directory) / CHECKPOINT_FILE
        if not path.exists():
            raise FileNotFoundError(
                f"{path}: no hippo checkpoint; pass the directory given to HippoAdapter.save"
            )
        payload = torch.load(path, weights_only=False)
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
            [named[k] for k in payload["optimizer_order"]], lr=self.params.learning_rate
        )
        self.optimizer.load_state_dict(payload["optimizer"])
        self.added_skills = list(payload["added_skills"])
        self.iteration = int(payload["iteration"])
        self.total_low_level_steps = int(payload["total_low_level_steps"])
        self.rng.bit_generator.state = payload["rng"]
        self.generator.set_state(payload["generator"])
        carry = payload["carry"]
        for i, state in enumerate(carry.pop("env_states")):
            self.env.set_state(i, state)
        for k, v in carry.items():
            setattr(self, k, v)
        self.open_trajectories = [Trajectory() for _ in range(self.num_envs)]
        self._last_batch = payload["last_batch"]


def _standardise(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Standardise ``x`` by the mean/std of its masked entries (unmasked entries unused)."""
    if int(mask.sum()) < 2:
        return x
    sel = x[mask]
    return (x - sel.mean()) / (sel.std() + 1e-8)


def _derived_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])
