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

Sampling runs ``num_envs`` copies of a :class:`~asa_plugin.contracts.protocols.VectorEnv` in lockstep:
per low-level tick one manager forward for the copies whose period ended, one skill-network
forward for every copy executing a latent and one ``env.step``. The forwards run in numpy on
float32 copies of the weights taken at the start of every rollout (``sampler: numpy``; the
torch modules themselves with ``sampler: torch``, the reference path); latents and actions are
drawn from the adapter's seeded numpy generator by inverting the categorical CDF at a uniform
(or adding ``std`` times a standard normal), so both paths turn the same random numbers into
the same samples. The value network is not needed to act: its values of the rollout's steps
are computed after it, in one batched forward of the same weights. Start and end states of the
decisions come from ``env.get_states(indices)`` when the env offers it (else ``get_state`` per
copy). ``train_iteration`` reports its wall-clock split (``time_sampling``, ``time_env_step``,
``time_update``, ``time_other``).

The PPO update computes what is constant over its epochs once (the flat tensors, the networks'
input ``[obs, tau, one_hot(z)]``, the advantages), permutes all of it once per epoch and
slices contiguous minibatches; its losses, minibatches, order of operations and so its
results are those of indexing minibatch by minibatch (bit-identical weights for the same
rollout; ``benchmarks/bench_hippo.py`` checks it against the earlier code). The networks run
through :func:`mlp_forward`, which applies tanh in place on each layer's output (the modules'
arithmetic, bit for bit). Most of an update is the tanh MLPs' arithmetic on every row in
every epoch; two params fields make it cheaper at the cost of float rounding, both off by
default so committed results stay reproducible: ``update_tanh: sigmoid`` (tanh as
``2 sigmoid(2x) - 1``, cheaper than this CPU build's ``torch.tanh``) and ``value_inputs:
distinct`` (``V`` evaluated once per distinct value input of the batch and gathered per row,
which pays when observations repeat, as Coin-gatherer's grid positions do).
``benchmarks/bench_hippo_update.py`` times them against the committed code.

ASA on HiPPO: :meth:`HippoAdapter.add_skill` appends a new latent index executed by the trained
skill (its stop function ends the execution instead of the period, capped at ``skill_cap``
low-level steps). The manager head grows by one row through
:func:`asa_plugin.integration.integrators.grow_linear_head`, and the skill network's (and a latent-dependent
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
import time
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn

from asa_plugin.adapters.hippo_params import HippoParams
from asa_plugin.contracts.protocols import (
    IntegrationContext,
    Integrator,
    TrainedSkill,
    decision_reward,
)
from asa_plugin.contracts.records import Batch, Candidate, HighLevelStep, Trajectory
from asa_plugin.storage.files import read_back
from asa_plugin.storage.plain_state import read_state, read_weights, write_state, write_weights
from asa_plugin.training.threads import torch_threads

WEIGHTS_FILE = "weights.pt"  # the parameters and the optimizer's state dict (weights only)
STATE_FILE = "state.npz"  # skills, generators, carried sampler state (asa_plugin.storage.plain_state)
CHECKPOINT_FILES = (STATE_FILE, WEIGHTS_FILE)
PICKLED_FILE = "hippo_adapter.pt"  # checkpoints written before these: read by load_pickled only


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


def _linears(*modules: nn.Module) -> list[nn.Linear]:
    """The ``nn.Linear`` layers of ``modules`` in call order (the nets are tanh MLPs)."""
    return [m for module in modules for m in module.modules() if isinstance(m, nn.Linear)]


class _SigmoidTanh(torch.autograd.Function):
    """``tanh(h)`` evaluated as ``2 sigmoid(2h) - 1`` in place on ``h``; tanh's own backward.

    The same function as ``torch.tanh`` up to float32 rounding (the two differ by at most a few
    1e-7, the rounding of ``2 s - 1``), at a lower cost where the CPU build's tanh is slow: on
    the benchmark machine (torch 2.13 CPU build, one thread) ``torch.tanh_`` takes about 3.5 ms
    of CPU per million float32 values and the four passes here about 1.7 ms
    (``benchmarks/bench_hippo_update.py`` prints both). The backward is ``grad * (1 - y^2)`` from the saved
    output ``y``, the formula autograd uses for ``torch.tanh``.
    """

    @staticmethod
    def forward(ctx: Any, h: torch.Tensor) -> torch.Tensor:
        ctx.mark_dirty(h)
        y = h.mul_(2.0).sigmoid_().mul_(2.0).sub_(1.0)
        ctx.save_for_backward(y)
        return y

    @staticmethod
    def backward(ctx: Any, grad: torch.Tensor) -> torch.Tensor:
        (y,) = ctx.saved_tensors
        return torch.ops.aten.tanh_backward(grad, y)


def mlp_forward(linears: list[nn.Linear], x: torch.Tensor, tanh: str = "exact") -> torch.Tensor:
    """The tanh MLP made of ``linears`` (tanh between layers, none after the last) on ``x``.

    The PPO update calls this instead of the modules' forwards. The tanh runs in place on each
    layer's output, which autograd does not keep (a linear layer saves its input, tanh its
    result), so a hidden layer allocates one buffer instead of two. ``tanh="exact"`` is
    ``torch.tanh``, the modules' arithmetic: outputs and gradients are bit-identical to calling
    the modules. ``tanh="sigmoid"`` uses :class:`_SigmoidTanh` (same function, other rounding).
    """
    last = len(linears) - 1
    for i, layer in enumerate(linears):
        x = nn.functional.linear(x, layer.weight, layer.bias)
        if i < last:
            x = x.tanh_() if tanh == "exact" else _SigmoidTanh.apply(x)
    return x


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

    def linears(self) -> list[nn.Linear]:
        return _linears(self.body, self.head)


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

    def inputs(self, obs: torch.Tensor, tau: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """The network input ``[obs, tau, one_hot(z)]`` (built once per update, see _update)."""
        one_hot = nn.functional.one_hot(z, self.n_latents).to(obs.dtype)
        return torch.cat([obs, tau.unsqueeze(-1), one_hot], dim=-1)

    def forward_inputs(self, x: torch.Tensor) -> torch.Tensor:
        return self.out(self.trunk(self.input_layer(x)))

    def forward(self, obs: torch.Tensor, tau: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.forward_inputs(self.inputs(obs, tau, z))

    def linears(self) -> list[nn.Linear]:
        return _linears(self.input_layer, self.trunk, self.out)


class StateValue(nn.Module):
    """``V(s)``: the latent-independent baseline."""

    latent_inputs = False

    def __init__(self, obs_dim: int, hidden: list[int]):
        super().__init__()
        self.body, h = _trunk(obs_dim, hidden)
        self.out = _linear(h, 1, 1.0)

    def forward_inputs(self, obs: torch.Tensor) -> torch.Tensor:
        return self.out(self.body(obs)).squeeze(-1)

    def forward(self, obs: torch.Tensor, tau: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.forward_inputs(obs)

    def linears(self) -> list[nn.Linear]:
        return _linears(self.body, self.out)


class LatentValue(nn.Module):
    """``V(s, z, tau)``: HiPPO's latent-dependent baseline."""

    latent_inputs = True

    def __init__(self, obs_dim: int, n_latents: int, hidden: list[int]):
        super().__init__()
        self.net = LatentConditioned(obs_dim, n_latents, hidden, 1, 1.0)

    def forward_inputs(self, x: torch.Tensor) -> torch.Tensor:
        return self.net.forward_inputs(x).squeeze(-1)

    def forward(self, obs: torch.Tensor, tau: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        return self.net(obs, tau, z).squeeze(-1)

    def linears(self) -> list[nn.Linear]:
        return self.net.linears()


class NumpyMLP:
    """A float32 numpy copy of a tanh MLP's weights, for sampling without torch per tick.

    ``layers`` are the MLP's ``nn.Linear`` layers in call order (tanh between them, none after
    the last). With ``obs_dim`` set the first layer's input is ``[obs, tau, one_hot(z)]`` (a
    :class:`LatentConditioned` net): its weight is split into the ``obs`` block, the ``tau``
    column and one row per latent, so ``one_hot(z) @ W`` becomes a row lookup ``W_z[z]`` (the
    same sum, without building the one-hot matrix). Copies, so later updates of the torch
    weights do not show until the copy is rebuilt.
    """

    def __init__(self, layers: list[nn.Linear], obs_dim: int | None = None):
        weights = [  # copies (never views of the torch storage), (in, out), C order
            np.array(layer.weight.detach().cpu().numpy().T, dtype=np.float32, order="C")
            for layer in layers
        ]
        biases = [np.array(layer.bias.detach().cpu().numpy(), dtype=np.float32) for layer in layers]
        first = weights[0]
        self.latent = obs_dim is not None
        if self.latent:
            self.w_obs = np.ascontiguousarray(first[:obs_dim])
            self.w_tau = first[obs_dim].copy()
            self.w_z = np.ascontiguousarray(first[obs_dim + 1:])
        else:
            self.w_obs = first
        self.b0 = biases[0]
        self.rest = list(zip(weights[1:], biases[1:]))

    def __call__(
        self, obs: np.ndarray, tau: np.ndarray | None = None, z: np.ndarray | None = None
    ) -> np.ndarray:
        h = obs @ self.w_obs
        if self.latent:
            h += tau[:, None] * self.w_tau
            h += self.w_z[z]
        h += self.b0
        for w, b in self.rest:
            np.tanh(h, out=h)
            h = h @ w
            h += b
        return h


_HALF_LOG_2PI = math.log(math.sqrt(2 * math.pi))


def categorical_sample(logits: np.ndarray, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Draw one index per row of ``softmax(logits)`` by inverting its CDF at ``u`` in [0, 1).

    Returns ``(index, log_prob)``. An exact draw from the categorical distribution for uniform
    ``u`` (one uniform per row); :func:`categorical_sample_torch` is the same computation in
    torch, so both give the same index for the same ``u`` except when ``u`` falls within
    rounding (~1e-7) of a CDF step.
    """
    shifted = logits - logits.max(axis=-1, keepdims=True)
    cdf = np.cumsum(np.exp(shifted), axis=-1)
    total = cdf[:, -1]
    index = (cdf[:, :-1] < (u * total)[:, None]).sum(axis=-1)
    logp = shifted[np.arange(len(index)), index] - np.log(total)
    return index, logp.astype(np.float32, copy=False)


def categorical_sample_torch(logits: torch.Tensor, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`categorical_sample` on torch logits (the reference sampler)."""
    shifted = logits - logits.max(dim=-1, keepdim=True).values
    cdf = shifted.exp().cumsum(dim=-1)
    total = cdf[:, -1]
    threshold = torch.as_tensor(u, dtype=torch.float64) * total.double()
    index = (cdf[:, :-1].double() < threshold[:, None]).sum(dim=-1)
    logp = shifted.gather(-1, index[:, None]).squeeze(-1) - total.log()
    return index.numpy().astype(np.int64), logp.numpy().astype(np.float32)


def categorical_log_prob_entropy(
    logits: torch.Tensor, actions: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(log pi(a), entropy)`` per row of a categorical; the operations of
    ``torch.distributions.Categorical`` (same values), without its per-call validation."""
    norm = logits - logits.logsumexp(dim=-1, keepdim=True)
    logp = norm.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)
    # clamp before softmax: Categorical's order, so autograd sums the gradients of ``norm`` in
    # the same order (bit-identical updates)
    clamped = norm.clamp(min=torch.finfo(norm.dtype).min)
    entropy = -(clamped * torch.softmax(norm, dim=-1)).sum(-1)
    return logp, entropy


class ActionDistribution:
    """Categorical, multi-categorical or diagonal-Gaussian actions from a network output.

    Sampling takes its randomness as an argument (:meth:`noise`: one uniform per categorical,
    one standard normal per continuous dimension), so the numpy and the torch sampler turn the
    same random numbers into the same actions.
    """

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

    @property
    def action_shape(self) -> tuple[int, ...]:
        """Shape of one (raw) action."""
        if self.kind == "discrete":
            return ()
        if self.kind == "multidiscrete":
            return (len(self.nvec),)
        return (self.out_dim,)

    @property
    def action_dtype(self) -> type:
        return np.float32 if self.kind == "continuous" else np.int64

    def noise(self, rng: np.random.Generator, n: int) -> np.ndarray:
        """The random numbers of ``n`` action draws."""
        if self.kind == "discrete":
            return rng.random(n)
        if self.kind == "multidiscrete":
            return rng.random((n, len(self.nvec)))
        return rng.standard_normal((n, self.out_dim), dtype=np.float32)

    def sample_numpy(
        self, out: np.ndarray, log_std: np.ndarray, noise: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """``(actions, log_prob)`` from a numpy network output and :meth:`noise`."""
        if self.kind == "discrete":
            return categorical_sample(out, noise)
        if self.kind == "multidiscrete":
            parts, logp, start = [], 0.0, 0
            for i, k in enumerate(self.nvec):
                a, lp = categorical_sample(out[:, start:start + k], noise[:, i])
                parts.append(a)
                logp = logp + lp
                start += k
            return np.stack(parts, axis=-1), np.asarray(logp, dtype=np.float32)
        std = np.exp(log_std)
        actions = out + std * noise
        logp = (
            -((actions - out) ** 2) / (2 * std**2) - np.log(std) - np.float32(_HALF_LOG_2PI)
        ).sum(-1)
        return actions.astype(np.float32), logp.astype(np.float32)

    def sample_torch(
        self, out: torch.Tensor, log_std: torch.Tensor, noise: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`sample_numpy` through torch (the reference sampler)."""
        if self.kind == "discrete":
            return categorical_sample_torch(out, noise)
        if self.kind == "multidiscrete":
            draws = [
                categorical_sample_torch(o, noise[:, i])
                for i, o in enumerate(out.split(self.nvec, dim=-1))
            ]
            return (
                np.stack([a for a, _ in draws], axis=-1),
                np.asarray(sum(lp for _, lp in draws), dtype=np.float32),
            )
        actions = out + log_std.exp() * torch.as_tensor(noise)
        logp, _ = self.log_prob_entropy(out, log_std, actions)
        return actions.numpy().astype(np.float32), logp.numpy().astype(np.float32)

    def log_prob_entropy(
        self, out: torch.Tensor, log_std: torch.Tensor, actions: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``(log pi(a), entropy)`` per row."""
        if self.kind == "continuous":
            dist = torch.distributions.Normal(out, log_std.exp().expand_as(out))
            return dist.log_prob(actions).sum(-1), dist.entropy().sum(-1)
        if self.kind == "discrete":
            return categorical_log_prob_entropy(out, actions)
        pairs = [
            categorical_log_prob_entropy(o, actions[..., i])
            for i, o in enumerate(out.split(self.nvec, dim=-1))
        ]
        return sum(lp for lp, _ in pairs), sum(e for _, e in pairs)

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
    next_values = np.concatenate([values[1:], np.asarray(last_values, values.dtype)[None]])
    next_values = np.where(episode_end, end_values, next_values)
    deltas = rewards + gamma * next_values - values
    carry = gamma * lam * ~episode_end  # float64, as the running sum below
    advantages = np.zeros_like(rewards, dtype=np.float32)
    running = np.zeros(rewards.shape[1], dtype=np.float32)
    for t in range(rewards.shape[0] - 1, -1, -1):
        running = deltas[t] + carry[t] * running
        advantages[t] = running
    return advantages


# --------------------------------------------------------------------------------------------
# Sampling inference
# --------------------------------------------------------------------------------------------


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


# --------------------------------------------------------------------------------------------
# The adapter
# --------------------------------------------------------------------------------------------


class HippoAdapter:
    """HiPPO as an :class:`~asa_plugin.contracts.protocols.HRLAdapter` (see the module docstring).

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
        self.added_skills: list[Any] = []
        self.iteration = 0
        self.total_low_level_steps = 0
        self._last_batch = Batch([], self.n_skills, 0)
        self._episode_stats: list[dict[str, float]] = []
        self._finished_trajectories: list[Trajectory] = []
        self._env_time = 0.0
        #: rows V was evaluated on per minibatch in the last update (None: the minibatch's own)
        self.value_rows: int | None = None
        self._init_carry()

    # -- set-up ---------------------------------------------------------------------------

    def _resolve(self, suite: Any) -> None:
        p = self.params
        self.period_min, self.period_max = p.period_min, p.period_max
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
        self.decision_start_obs = np.zeros_like(self.obs)
        self.decision_start_state: list[Any] = [None] * n
        self.open_trajectories = [Trajectory() for _ in range(n)]

    # -- evaluation helpers ---------------------------------------------------------------

    def _tau(self) -> np.ndarray:
        tau = time_remaining(self.period, self.count, self.period_max)
        if self.added_skills:
            tau = np.where(self.z < self.latent_dim, tau, np.float32(0.0)).astype(np.float32)
        return tau

    def action_probabilities(self, observations: np.ndarray) -> np.ndarray:
        """The manager's skill (latent) probabilities at raw ``observations``, shape ``(k, n)``."""
        obs_n = torch.as_tensor(self.scaler(np.asarray(observations, dtype=np.float32)))
        with torch.no_grad():
            return torch.softmax(self.manager(obs_n), dim=-1).numpy().astype(np.float64)

    def _state_value(self, obs_n: torch.Tensor) -> torch.Tensor:
        """Value of a state where the manager is about to decide.

        ``V(s)``, or for the latent-dependent baseline ``sum_z pi(z|s) V(s, z, tau)`` with the
        mean period's ``tau`` for the latents (0 for added skills).
        """
        if not self.params.latent_dependent_baseline:
            return self.value_net.forward_inputs(obs_n)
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

    def _sampler(self) -> _NumpySampler | _TorchSampler:
        """The inference used while sampling, built from the current weights."""
        if self.params.sampler == "torch":
            return _TorchSampler(self)
        return _NumpySampler(self)

    def _get_states(self, idx: np.ndarray) -> list[Any]:
        """``env.get_state`` of the copies ``idx``; one call if the env offers ``get_states``."""
        batched = getattr(self.env, "get_states", None)
        if batched is not None:
            return list(batched(idx))
        get = self.env.get_state
        return [get(i) for i in idx.tolist()]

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
        for i, state in zip(idx.tolist(), self._get_states(idx)):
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

    def _rollout(self) -> dict[str, np.ndarray]:
        """Sample ``rollout_length`` low-level ticks of all copies with the current policies.

        Per tick: one manager forward (copies whose period ended), one skill-network forward,
        one ``env.step`` and array bookkeeping. The value network is not needed to act, so its
        values (per step, at truncations and for the bootstrap) are computed after the rollout
        in one batched forward of the same weights.
        """
        t_len, n = self.rollout_length, self.num_envs
        dist = self.action_dist
        sampler = self._sampler()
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
            tau = self._tau()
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
        self._env_time = env_time
        obs_last = self.scaler(self.obs)
        with torch.no_grad():
            buf["values"] = self._values(buf["obs"], buf["tau"], buf["z"])
            if truncated_at:
                values = self._state_value(
                    torch.as_tensor(np.concatenate([o for _, _, o in truncated_at]))
                ).numpy()
                start = 0
                for t, tr, _ in truncated_at:
                    buf["end_values"][t, tr] = values[start:start + len(tr)]
                    start += len(tr)
            last = self._values(obs_last[None], self._tau()[None], self.z[None])[0]
            if self.need_decision.any():
                state_values = self._state_value(torch.as_tensor(obs_last)).numpy()
                last = np.where(self.need_decision, state_values, last)
        buf["last_values"] = last
        return buf

    def _values(self, obs: np.ndarray, tau: np.ndarray, z: np.ndarray) -> np.ndarray:
        """``V`` of ``(..., obs_dim)`` observations with their ``tau`` and ``z`` (one forward)."""
        shape = tau.shape
        v = self.value_net(
            torch.as_tensor(obs.reshape(-1, self.obs_dim)),
            torch.as_tensor(tau.reshape(-1)),
            torch.as_tensor(z.reshape(-1)),
        )
        return v.numpy().reshape(shape).astype(np.float32)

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
        end_states = self._get_states(idx)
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
            self._episode_stats.append(
                {
                    "return": float(self.episode_return[i]),
                    "discounted_return": float(self.episode_discounted[i]),
                    "length": int(self.decisions[i]),
                    "low_level_steps": int(self.episode_low_steps[i]),
                    "terminated": bool(terminated[i]),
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
        """PPO epochs over the rollout (HiPPO's joint clipped loss; see the module docstring).

        What is constant over the epochs is computed once: the flat tensors, the skill
        network's (and a latent value network's) input ``[obs, tau, one_hot(z)]``, the
        advantages, the networks' layer lists; every epoch gathers all of them once in its
        permuted order and slices contiguous minibatches from that. The minibatches, their rows'
        order and the losses are those of indexing the unpermuted tensors minibatch by
        minibatch.

        With ``value_inputs: distinct`` the value network's distinct inputs are found once
        (:func:`distinct_rows`); when there are at most half a minibatch of them, every
        minibatch evaluates ``V`` on all of them and gathers its rows' values (the same loss;
        the gradients of repeated rows are summed in another order). ``self.value_rows`` is
        the number of rows ``V`` was evaluated on per minibatch in the last update (``None``:
        the minibatch's own rows).
        """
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
        all_latent = bool(latent_step.all())
        with torch.no_grad():
            latent_inputs = self.skill_net.inputs(obs, tau, z)
        columns = {
            "obs": obs,
            "x": latent_inputs,
            "z": z,
            "actions": torch.as_tensor(flat["actions"]),
            "decision": decision,
            "latent_step": latent_step,
            "returns": returns_t,
            "skill_adv": skill_adv,
            "manager_adv": manager_adv,
            "old_skill_logp": torch.as_tensor(flat["skill_logp"]),
            "old_manager_logp": torch.as_tensor(flat["manager_logp"]),
        }
        value_key = "x" if getattr(self.value_net, "latent_inputs", False) else "obs"

        mb_size = max(1, n_total // p.minibatches)
        value_rows = None
        if p.value_inputs == "distinct":
            distinct, row_index = distinct_rows(columns[value_key])
            if 2 * len(distinct) <= mb_size:
                value_rows = distinct
                columns["value_row"] = row_index
        self.value_rows = None if value_rows is None else len(value_rows)
        nets = {
            "manager": self.manager.linears(),
            "skill": self.skill_net.linears(),
            "value": self.value_net.linears(),
        }
        parameters = self._parameters()
        keys = ("loss", "manager_term", "skill_term", "value_loss", "manager_entropy",
                "skill_entropy", "clip_fraction")
        logs: dict[str, list[float]] = {k: [] for k in keys}
        for _ in range(p.epochs):
            order = torch.as_tensor(self.rng.permutation(n_total))
            permuted = {k: v.index_select(0, order) for k, v in columns.items()}
            for start in range(0, n_total, mb_size):
                mb = {k: v[start:start + mb_size] for k, v in permuted.items()}
                terms = self._minibatch_loss(
                    mb, average_period, all_latent, value_key, nets, value_rows
                )
                self.optimizer.zero_grad()
                terms["loss"].backward()
                nn.utils.clip_grad_norm_(parameters, p.max_grad_norm)
                self.optimizer.step()
                for k in keys:
                    logs[k].append(float(terms[k].detach()))
        metrics = {k: float(np.mean(v)) for k, v in logs.items()}
        metrics["average_period"] = float(average_period)
        return metrics

    def _minibatch_loss(
        self,
        mb: dict[str, torch.Tensor],
        average_period: float,
        all_latent: bool,
        value_key: str,
        nets: dict[str, list[nn.Linear]],
        value_rows: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """The loss of one minibatch ``mb`` (rows of the update's columns) and its terms.

        ``nets`` are the layers of the manager, skill and value network (:func:`mlp_forward`
        with ``update_tanh``); ``value_rows``, when given, the distinct value inputs, with
        ``mb["value_row"]`` each row's index among them.
        """
        p = self.params
        tanh = p.update_tanh
        dm = mb["decision"]
        logits = mlp_forward(nets["manager"], mb["obs"][dm], tanh)
        logp_h, ent_h_rows = categorical_log_prob_entropy(logits, mb["z"][dm])
        if all_latent:
            x_l, actions_l = mb["x"], mb["actions"]
            old_l, adv_l = mb["old_skill_logp"], mb["skill_adv"]
        else:
            lm = mb["latent_step"]
            x_l, actions_l = mb["x"][lm], mb["actions"][lm]
            old_l, adv_l = mb["old_skill_logp"][lm], mb["skill_adv"][lm]
        out = mlp_forward(nets["skill"], x_l, tanh)
        logp_l, ent_l = self.action_dist.log_prob_entropy(out, self.log_std, actions_l)
        terms = hippo_policy_loss(
            logp_h, mb["old_manager_logp"][dm], mb["manager_adv"][dm],
            logp_l, old_l, adv_l,
            average_period, p.clip_range,
        )
        if value_rows is None:
            v = mlp_forward(nets["value"], mb[value_key], tanh).squeeze(-1)
        else:
            v = mlp_forward(nets["value"], value_rows, tanh).squeeze(-1)
            v = v.index_select(0, mb["value_row"])
        value_loss = 0.5 * ((mb["returns"] - v) ** 2).mean()
        ent_h = ent_h_rows.mean() if len(logp_h) else logits.new_zeros(())
        ent_l_mean = ent_l.mean() if len(logp_l) else out.new_zeros(())
        loss = (
            terms["loss"]
            - p.ent_coef_manager * ent_h
            - p.ent_coef_skill * ent_l_mean
            + p.vf_coef * value_loss
        )
        with torch.no_grad():
            clipped = ((torch.exp(logp_l - old_l) - 1).abs() > p.clip_range).float()
        return {
            "loss": loss,
            "manager_term": terms["manager_term"],
            "skill_term": terms["skill_term"],
            "value_loss": value_loss,
            "manager_entropy": ent_h,
            "skill_entropy": ent_l_mean,
            "clip_fraction": clipped.mean() if len(logp_l) else torch.zeros(()),
        }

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
        self._episode_stats = []
        self._finished_trajectories = []
        n_skills = self.n_skills
        with torch_threads(self.params.torch_threads):
            sampling_started = clock()
            buf = self._rollout()
            update_started = clock()
            update = self._update(buf)
            update_ended = clock()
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
            "termination_rate": avg("terminated"),  # episodes that reached a terminal state
            "n_episodes": float(len(stats)),
            "low_level_steps": float(self.low_level_steps_per_iteration),
            "high_level_steps": float(buf["decision"].sum()),
            "total_low_level_steps": float(self.total_low_level_steps),
            "n_skills": float(self.n_skills),
        }
        metrics.update(update)
        sampling, updating = update_started - sampling_started, update_ended - update_started
        metrics["time_sampling"] = sampling
        metrics["time_env_step"] = self._env_time
        metrics["time_update"] = updating
        metrics["time_other"] = clock() - started - sampling - updating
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
        from asa_plugin.integration.integrators import grow_linear_head, grow_optimizer_state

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
        """Write the whole hierarchy and sampler state to ``directory`` without pickle: the
        parameters and optimizer state dict in ``weights.pt``, the rest (added skills,
        generators, carried decisions, the last batch) in ``state.npz``; each file is written
        to a temporary name and renamed into place."""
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
            "env_states": self._get_states(np.arange(self.num_envs)),
        }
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
            "carry": carry,
            "last_batch": self._last_batch,
        }
        write_state(directory / STATE_FILE, state, f"{type(self).__name__}.save: state")
        write_weights(directory / WEIGHTS_FILE, {
            "parameters": {k: v.detach().clone() for k, v in named.items()},
            "optimizer": self.optimizer.state_dict()})

    def load(self, directory: Path) -> None:
        """Restore what :meth:`save` wrote (the adapter must be built with the same params)."""
        directory = Path(directory)
        if not (directory / STATE_FILE).exists() and (directory / PICKLED_FILE).exists():
            raise FileNotFoundError(
                f"{directory / STATE_FILE} is missing, and {directory / PICKLED_FILE} is the "
                "pickled checkpoint of an earlier version, which is not loaded (it can run "
                "code): convert the run with `asa convert-checkpoint --trust RUN_DIR`")
        if not all((directory / name).exists() for name in CHECKPOINT_FILES):
            raise FileNotFoundError(
                f"{directory}: no hippo checkpoint; pass the directory given to HippoAdapter.save"
            )
        state = read_back(directory / STATE_FILE, read_state)
        weights = read_back(directory / WEIGHTS_FILE, read_weights)
        if not (isinstance(state, dict) and state.get("format") == 2
                and isinstance(weights, dict) and {"parameters", "optimizer"} <= set(weights)):
            raise ValueError(f"{directory}: not a checkpoint written by HippoAdapter.save()")
        self._restore(directory / STATE_FILE, {**state, **weights})

    def load_pickled(self, directory: Path) -> None:
        """Restore a checkpoint of an earlier version (``hippo_adapter.pt``, loaded with
        ``weights_only=False``, which runs any code it holds). Only ``asa convert-checkpoint
        --trust`` calls it, to write it again with :meth:`save`."""
        path = Path(directory) / PICKLED_FILE
        self._restore(path, torch.load(path, weights_only=False))  # the user trusts the folder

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
        self.added_skills = list(payload["added_skills"])
        self.iteration = int(payload["iteration"])
        self.total_low_level_steps = int(payload["total_low_level_steps"])
        self.rng.bit_generator.state = payload["rng"]
        self.sample_rng.bit_generator.state = payload["sample_rng"]
        carry = dict(payload["carry"])
        for i, state in enumerate(carry.pop("env_states")):
            self.env.set_state(i, state)
        for k, v in carry.items():
            setattr(self, k, v)
        self.open_trajectories = [Trajectory() for _ in range(self.num_envs)]
        self._last_batch = payload["last_batch"]


def distinct_rows(x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The distinct rows of a 2-D tensor and each row's index among them (``rows[index] == x``).

    For float32 rows each row's 32-bit words are hashed into one 64-bit key (a fixed odd
    multiplier per column, products summed with wrap-around) and only the keys are sorted; the
    result is checked word by word (so 0.0 and -0.0 count as two rows, which costs one
    duplicate at most) and, should two different rows ever share a key, replaced by the exact
    ``np.unique(axis=0)``, as for other dtypes. On 62,500 Coin-gatherer observations (9
    columns) that took 27 ms against 181 ms for ``np.unique(axis=0)``. The rows come in the
    order of their keys, the same for the same input.
    """
    a = np.ascontiguousarray(x.detach().cpu().numpy())
    if a.ndim != 2:
        raise ValueError(f"distinct_rows takes a 2-D tensor, got shape {tuple(a.shape)}")
    if a.dtype == np.float32 and len(a):
        words = a.view(np.uint32)
        _, first, index = np.unique(_row_keys(words), return_index=True, return_inverse=True)
        index = index.reshape(-1)
        if np.array_equal(words[first][index], words):
            return torch.from_numpy(a[first]), torch.from_numpy(index.astype(np.int64))
    rows, index = np.unique(a, axis=0, return_inverse=True)
    return torch.from_numpy(rows), torch.from_numpy(index.reshape(-1).astype(np.int64))


def _row_keys(words: np.ndarray) -> np.ndarray:
    """One 64-bit key per row of 32-bit ``words``: sum of word times a fixed odd multiplier."""
    multipliers = np.random.default_rng(0).integers(
        0, 2**63, size=words.shape[1], dtype=np.uint64
    ) * np.uint64(2) + np.uint64(1)
    return (words.astype(np.uint64) * multipliers).sum(axis=1, dtype=np.uint64)


def _standardise(x: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Standardise ``x`` by the mean/std of its masked entries (unmasked entries unused)."""
    if int(mask.sum()) < 2:
        return x
    sel = x[mask]
    return (x - sel.mean()) / (sel.std() + 1e-8)


def _derived_seed(seed: int, index: int) -> int:
    return int(np.random.SeedSequence([int(seed), int(index)]).generate_state(1)[0])
