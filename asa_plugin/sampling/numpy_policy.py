"""SB3 MLP policies evaluated in numpy, for samplers that call them once per tick or round.

A torch forward of a small SB3 ``ActorCriticPolicy`` costs 0.1-0.8 ms of framework overhead
(module calls, a ``Categorical`` built per call); the same float32 arithmetic in numpy costs
tens of microseconds. Only the standard layout is converted: flattened observations, ``Linear``
layers with ``Tanh``/``ReLU`` between them, a linear ``action_net``/``value_net``. Anything else
returns ``None`` and callers keep the torch path.

* :func:`numpy_actor` / :func:`numpy_critic`: the layers of the actor (``policy_net`` +
  ``action_net``) or the critic (``value_net`` + ``value_net`` head) as numpy arrays;
* :func:`numpy_forward`: run such layers;
* :func:`pack_layers`: such layers in the flat arrays a compiled (numba) kernel reads
  (:class:`PackedLayers`), e.g. an env that runs a learned skill to its end in one call;
* :class:`NumpyCategoricalPolicy`: what ``policy(obs)`` returns for a discrete action space
  (sampled actions, values, log-probabilities), drawing the samples with ``torch.multinomial``
  on torch's global generator exactly as SB3's ``Categorical.sample`` does: the same draws
  from the same generator state (a run still parts from the torch path's after a few updates,
  since values and log-probabilities differ in float32 rounding).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

Layers = list[tuple[np.ndarray, np.ndarray, str]]


def _layers(modules: list[torch.nn.Module]) -> Layers | None:
    layers: Layers = []
    for module in modules:
        if isinstance(module, torch.nn.Linear):
            weight = module.weight.detach().cpu().numpy().astype(np.float32).T.copy()
            bias = module.bias.detach().cpu().numpy().astype(np.float32).copy()
            layers.append((weight, bias, "linear"))
        elif isinstance(module, (torch.nn.Tanh, torch.nn.ReLU)) and layers:
            weight, bias, _ = layers[-1]
            layers[-1] = (weight, bias, "tanh" if isinstance(module, torch.nn.Tanh) else "relu")
        else:
            return None
    return layers


def _flat_input(policy: ActorCriticPolicy) -> bool:
    from stable_baselines3.common.torch_layers import FlattenExtractor

    extractors = [policy.features_extractor, getattr(policy, "pi_features_extractor", None),
                  getattr(policy, "vf_features_extractor", None)]
    return (isinstance(policy.observation_space, spaces.Box)
            and all(e is None or isinstance(e, FlattenExtractor) for e in extractors))


def numpy_actor(policy: ActorCriticPolicy) -> Layers | None:
    """The actor (``mlp_extractor.policy_net`` then ``action_net``) as numpy layers, or None."""
    if not _flat_input(policy):
        return None
    modules = list(getattr(policy.mlp_extractor, "policy_net", torch.nn.Sequential()))
    return _layers([*modules, policy.action_net])


def numpy_critic(policy: ActorCriticPolicy) -> Layers | None:
    """The critic (``mlp_extractor.value_net`` then ``value_net``) as numpy layers, or None."""
    if not _flat_input(policy):
        return None
    modules = list(getattr(policy.mlp_extractor, "value_net", torch.nn.Sequential()))
    return _layers([*modules, policy.value_net])


def numpy_forward(layers: Layers, x: np.ndarray) -> np.ndarray:
    """``layers`` applied to a float32 batch ``x`` of shape ``(k, d)``."""
    for weight, bias, activation in layers:
        x = x @ weight + bias
        if activation == "tanh":
            np.tanh(x, out=x)
        elif activation == "relu":
            np.maximum(x, 0.0, out=x)
    return x


#: activation codes of :class:`PackedLayers`
ACTIVATION_CODES = {"linear": 0, "tanh": 1, "relu": 2}


class PackedLayers(NamedTuple):
    """:data:`Layers` in flat arrays, the layout a compiled kernel reads.

    ``weights`` holds each layer's ``(n_in, n_out)`` matrix row-major, layer after layer;
    ``biases`` the biases in the same order; ``sizes`` (int64, ``n_layers + 1``) the input
    size then each layer's output size; ``activations`` (int64, ``n_layers``) each layer's
    :data:`ACTIVATION_CODES`. Unpacks as ``weights, biases, sizes, activations``.
    """

    weights: np.ndarray
    biases: np.ndarray
    sizes: np.ndarray
    activations: np.ndarray


def pack_layers(layers: Layers, dtype: type = np.float32) -> PackedLayers:
    """``layers`` (from :func:`numpy_actor` / :func:`numpy_critic`) as :class:`PackedLayers`
    in ``dtype`` (float32: the numbers :func:`numpy_forward` multiplies; float64: the same
    numbers widened, exactly)."""
    if not layers:
        raise ValueError("pack_layers: give at least one layer")
    sizes = [int(layers[0][0].shape[0])]
    for index, (weight, bias, activation) in enumerate(layers):
        if weight.ndim != 2 or weight.shape[0] != sizes[-1] or bias.shape != weight.shape[1:]:
            raise ValueError(
                f"pack_layers: layer {index} has weight {weight.shape} and bias {bias.shape}, "
                f"but its input must be {sizes[-1]} wide and the bias one entry per output"
            )
        if activation not in ACTIVATION_CODES:
            raise ValueError(
                f"pack_layers: layer {index} has activation {activation!r}; use one of "
                f"{sorted(ACTIVATION_CODES)}"
            )
        sizes.append(int(weight.shape[1]))
    return PackedLayers(
        weights=np.concatenate([w.reshape(-1) for w, _, _ in layers]).astype(dtype),
        biases=np.concatenate([b.reshape(-1) for _, b, _ in layers]).astype(dtype),
        sizes=np.asarray(sizes, dtype=np.int64),
        activations=np.asarray([ACTIVATION_CODES[a] for _, _, a in layers], dtype=np.int64),
    )


class NumpyCategoricalPolicy:
    """``policy(observations)`` of an SB3 policy with a ``Discrete`` action space, in numpy.

    Built from the policy's current weights (rebuild it after every update). ``__call__``
    returns ``(actions int64 (k,), values float32 (k,), log_probs float32 (k,))`` like
    ``policy(torch.as_tensor(observations))`` in SB3's ``collect_rollouts``: the actions are
    drawn by ``torch.multinomial`` from the same generator (the same draws for the same
    generator state); values and log-probabilities agree to float32 rounding.
    """

    def __init__(self, actor: Layers, critic: Layers):
        self.actor = actor
        self.critic = critic

    @classmethod
    def of(cls, policy: ActorCriticPolicy) -> NumpyCategoricalPolicy | None:
        """The numpy version of ``policy``, or ``None`` where the layout is not the standard one."""
        if not isinstance(policy.action_space, spaces.Discrete):
            return None
        actor, critic = numpy_actor(policy), numpy_critic(policy)
        if actor is None or critic is None:
            return None
        return cls(actor, critic)

    def __call__(self, observations: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.asarray(observations, dtype=np.float32).reshape(len(observations), -1)
        logits = numpy_forward(self.actor, x)
        logits = logits - logits.max(axis=1, keepdims=True)
        log_norm = logits - np.log(np.exp(logits).sum(axis=1, keepdims=True))
        probs = np.exp(log_norm)
        actions = torch.multinomial(torch.from_numpy(probs), 1, True).numpy().reshape(-1)
        values = numpy_forward(self.critic, x).reshape(-1)
        log_probs = np.take_along_axis(log_norm, actions[:, None], axis=1).reshape(-1)
        return actions.astype(np.int64), values, log_probs
