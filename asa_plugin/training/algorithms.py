"""The SB3 on-policy algorithms a spec can name: ``trpo`` (sb3-contrib's TRPO, the paper's) and
``ppo`` (SB3's PPO). One place maps the names to the classes.

``trpo`` with ``own_trpo=True`` is :class:`asa_plugin.training.trpo.TRPO`: sb3-contrib's class with this
package's update (analytic Fisher products, whole-batch critic fits), selected by a learner's
parameters when they ask for any of its options."""

from __future__ import annotations

from typing import Any

from stable_baselines3 import PPO
from stable_baselines3.common.on_policy_algorithm import OnPolicyAlgorithm

# the names live with the other spec field types, so parameter models need no SB3 import
from asa_plugin.spec.types import AlgorithmName

__all__ = ["AlgorithmName", "algorithm_class", "trpo_update_options"]


def algorithm_class(name: str, own_trpo: bool = False) -> type[OnPolicyAlgorithm]:
    """The SB3 class of ``name`` (``trpo`` or ``ppo``); ``own_trpo``: ``trpo`` is
    :class:`asa_plugin.training.trpo.TRPO` instead of sb3-contrib's (``ppo`` ignores it)."""
    if name == "trpo":
        if own_trpo:
            from asa_plugin.training.trpo import TRPO
        else:
            from sb3_contrib import TRPO

        return TRPO
    if name == "ppo":
        return PPO
    raise ValueError(f"unknown algorithm {name!r}; use 'trpo' (sb3-contrib) or 'ppo' (SB3)")


def trpo_update_options(fisher: str, fvp_sub_sampling: int, critic_fit: str, critic_steps: int,
                        critic_batch_size: int | None = None) -> dict[str, Any]:
    """The keyword arguments of :class:`asa_plugin.training.trpo.TRPO`'s update that a learner's
    parameters ask for, or ``{}`` when they keep sb3-contrib's update (``autograd``, 1,
    ``minibatch``): then sb3-contrib's class itself is used, bit for bit."""
    if (fisher, fvp_sub_sampling, critic_fit) == ("autograd", 1, "minibatch"):
        return {}
    return {"fisher": fisher, "fvp_sub_sampling": fvp_sub_sampling, "critic_fit": critic_fit,
            "critic_steps": critic_steps, "critic_batch_size": critic_batch_size}
