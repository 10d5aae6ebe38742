"""Skill-training rewards: how a new skill is told it reached its candidate's end state.

Every reward sees one transition per env slot: the previous observations, the current ones,
and each slot's target (the end observation paired with the start state the slot was spawned
in). It returns the reward and whether the slot *succeeded*; the skill-learning env ends an
episode on success.

* :class:`HypercubeReward` (``hypercube``), the paper's reward:
  ``R = [max_d |phi(s)_d - phi(s_e)_d| < eps]``, environment-agnostic thanks to phi.
* :class:`L2ThresholdReward` (``l2_threshold``), the original ASA reward on raw states:
  ``R = [||s - s_e||_2 < eps]``; eps must be tuned per environment.
* :class:`ShapedHypercubeReward` (``shaped``): the hypercube reward plus potential-based
  shaping towards the target, dense but with the same optimal policies (see its docstring).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel

from asa_plugin.contracts import protocols
from asa_plugin.training.normalization import (
    RunningNormalizer,
    _as_rows,
    _distance_terms,
    within_hypercube,
)

# the params models live in a module without numpy (the registry imports only that one)
from asa_plugin.training.reward_params import HypercubeParams, L2ThresholdParams, ShapedParams

SkillReward = protocols.SkillReward  # the contract every reward here implements


def _check_pairs(prev_observations, observations, targets) -> tuple[np.ndarray, ...]:
    prev = _as_rows(prev_observations, "prev_observations")
    obs = _as_rows(observations, "observations")
    tgt = _as_rows(targets, "targets")
    if not (prev.shape == obs.shape == tgt.shape):
        raise ValueError(
            "skill reward: prev_observations, observations and targets must all have shape "
            f"(k, d); got {prev.shape}, {obs.shape}, {tgt.shape}"
        )
    return prev, obs, tgt


def _positive(name: str, value: float) -> float:
    value = float(value)
    if not value > 0:
        raise ValueError(f"{name} must be > 0, not {value}")
    return value


# -- hypercube (paper) --------------------------------------------------------------------------


class HypercubeReward:
    """1 when ``max_d |phi(s)_d - phi(s_e)_d| < eps``, else 0; success is the same test.

    Constant dimensions of phi must match exactly (see :mod:`asa_plugin.training.normalization`).
    """

    def __init__(self, eps: float = 0.1):
        self.eps = _positive("HypercubeReward eps", eps)

    def __call__(self, prev_observations, observations, targets, normalizer):
        _, obs, tgt = _check_pairs(prev_observations, observations, targets)
        success = within_hypercube(normalizer, obs, tgt, self.eps)
        return success.astype(np.float32), success

    def __repr__(self) -> str:
        return f"HypercubeReward(eps={self.eps})"


# -- L2 threshold (original ASA) ----------------------------------------------------------------


class L2ThresholdReward:
    """1 when ``||s - s_e||_2 < eps`` on raw states (the normaliser is not used)."""

    def __init__(self, eps: float = 1.0):
        self.eps = _positive("L2ThresholdReward eps", eps)

    def __call__(self, prev_observations, observations, targets, normalizer=None):
        _, obs, tgt = _check_pairs(prev_observations, observations, targets)
        success = np.linalg.norm(obs - tgt, axis=1) < self.eps
        return success.astype(np.float32), success

    def __repr__(self) -> str:
        return f"L2ThresholdReward(eps={self.eps})"


# -- shaped hypercube ---------------------------------------------------------------------------


class ShapedHypercubeReward:
    """Sparse hypercube success plus potential-based shaping towards the target.

    ``r = [success] + F`` with ``F = gamma * Phi(s') - Phi(s)`` and the potential

    ``Phi(s) = -sum_d min(|phi(s)_d - phi(s_e)_d|, clip) / scale``

    (a mismatched constant dimension counts as ``clip``), and ``Phi(s') = 0`` when ``s'`` is a
    success, because the skill-learning env ends the episode there (absorbing terminal state).

    Why the optimum is kept: ``F`` is a potential-based shaping term (Ng, Harada and Russell,
    1999). Along any episode ``s_0 .. s_T`` the discounted shaping sum telescopes,
    ``sum_t gamma^t F_t = gamma^T Phi(s_T) - Phi(s_0)``, so every policy's shaped return equals
    its sparse return minus ``Phi(s_0)`` (fixed by the start state, not by the policy) plus the
    terminal term, which is 0 at success. For episodes cut by the time limit the learner
    bootstraps (SB3 ``TimeLimit.truncated``) and so optimises the infinite-horizon discounted
    return, for which the shift is exactly ``-Phi(s_0)``. Policies are therefore ranked the same
    as under the sparse reward, provided ``gamma`` equals the learner's discount. The clip keeps
    ``Phi`` bounded in ``[-d * clip / scale, 0]``, which the theorem needs.

    Why a sum and not the hypercube's max: the max is flat in every dimension but the worst
    one, so a dimension that can only change at the very end (a "holding a coin" flag that flips
    on delivery) would hide all progress in position; the sum moves with every dimension.
    """

    def __init__(self, eps: float = 0.1, gamma: float = 0.99, scale: float = 1.0,
                 clip: float = 10.0):
        self.eps = _positive("ShapedHypercubeReward eps", eps)
        self.gamma = float(gamma)
        if not 0 < self.gamma <= 1:
            raise ValueError(f"ShapedHypercubeReward gamma must be in (0, 1], not {gamma}")
        self.scale = _positive("ShapedHypercubeReward scale", scale)
        self.clip = _positive("ShapedHypercubeReward clip", clip)

    def potential(
        self, observations: np.ndarray, targets: np.ndarray, normalizer: RunningNormalizer
    ) -> np.ndarray:
        """``Phi(s)`` per row, float64 ``(k,)``, in ``[-d * clip / scale, 0]``."""
        obs = _as_rows(observations, "observations")
        tgt = _as_rows(targets, "targets")
        normalizer._check_fitted("ShapedHypercubeReward.potential")
        terms = _distance_terms(obs - tgt, normalizer.scale(), normalizer.exact)
        return -np.minimum(terms, self.clip).sum(axis=-1) / self.scale

    def __call__(self, prev_observations, observations, targets, normalizer):
        prev, obs, tgt = _check_pairs(prev_observations, observations, targets)
        success = within_hypercube(normalizer, obs, tgt, self.eps)
        phi_prev = self.potential(prev, tgt, normalizer)
        phi_next = np.where(success, 0.0, self.potential(obs, tgt, normalizer))
        shaping = self.gamma * phi_next - phi_prev
        rewards = success.astype(np.float64) + shaping
        return rewards.astype(np.float32), success

    def __repr__(self) -> str:
        return (
            f"ShapedHypercubeReward(eps={self.eps}, gamma={self.gamma}, scale={self.scale}, "
            f"clip={self.clip})"
        )


#: kind -> (reward class, params model), the built-in rewards (registered by builtins.py)
REWARDS: dict[str, tuple[type[SkillReward], type[BaseModel]]] = {
    "hypercube": (HypercubeReward, HypercubeParams),
    "l2_threshold": (L2ThresholdReward, L2ThresholdParams),
    "shaped": (ShapedHypercubeReward, ShapedParams),
}
