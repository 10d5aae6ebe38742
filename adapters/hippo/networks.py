"""HiPPO's networks: the manager ``pi(z | s)``, the latent-conditioned skill network
``pi(a | s, z, tau)``, the value baselines, and a float32 numpy copy of a tanh MLP for sampling.

Every network is a tanh MLP with orthogonal initialisation. The latent-conditioned nets take
``[obs, tau, one_hot(z)]`` with the latent columns last, so that ASA's added latent grows the
input by one column. :func:`mlp_forward` runs the layers the way the PPO update does (tanh in
place; ``tanh="sigmoid"``: ``2 sigmoid(2x) - 1``, the cheaper option of ``update_tanh``).
:class:`ObservationScaler` maps finite Box bounds onto [-1, 1] before any network sees them.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
import torch
from torch import nn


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

