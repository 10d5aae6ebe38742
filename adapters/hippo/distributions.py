"""HiPPO's action and latent distributions: draws that take their randomness as an argument.

Latents and discrete actions are drawn by inverting the categorical CDF at a uniform, Gaussian
actions by adding ``std`` times a standard normal, so the numpy sampler and the torch reference
sampler turn the same random numbers into the same samples. The update's log-probabilities and
entropies are ``torch.distributions``' own values, without their per-call validation.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import torch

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
