"""Parameters of the integrators of :mod:`asa_plugin.integration.integrators` (with torch),
which re-exports every name defined here; this module imports only pydantic
(:class:`~asa_plugin.spec.types.ParamsBase` says why)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, Field

from asa_plugin.spec.types import ParamsBase


class RandomParams(ParamsBase):
    """Parameters of the ``random`` integrator."""

    init: Literal["default", "match"] = Field(
        "default",
        description="'default': U(-1/sqrt(h), 1/sqrt(h)) like torch.nn.Linear; 'match': normal "
        "with the mean and std of the old rows (suits heads initialised with a small gain)",
    )


class RandomBiasedParams(RandomParams):
    """Parameters of the ``random_biased`` integrator."""

    bonus: float = Field(
        1.0,
        ge=0,
        description="new bias = max(old biases) + bonus: at equal weight terms the new skill is "
        "exp(bonus) times as likely as the most preferred old skill, so it gets explored",
    )


class SubpathSmoothAvgParams(ParamsBase):
    """Parameters of the ``subpath_smooth_avg`` integrator."""

    decay: float = Field(
        0.5,
        gt=0,
        le=1,
        description="position j of the sequence gets weight decay**j (first skill heaviest); "
        "1 equals subpath_avg",
    )


class SubpathFirstParams(ParamsBase):
    """Parameters of the ``subpath_first`` integrator."""

    noise: float = Field(
        0.0, ge=0, description="std of Gaussian noise added to the copied row and bias"
    )


#: the warm starts ``pseudo_rehearsal`` can start its fit from (every kind above)
WarmStart = Literal["random", "random_biased", "start_obs_avg", "subpath_avg",
                    "subpath_smooth_avg", "subpath_first"]


class PseudoRehearsalParams(ParamsBase):
    """Parameters of the ``pseudo_rehearsal`` integrator (its maths:
    :mod:`asa_plugin.integration.pseudo_rehearsal`)."""

    init: WarmStart = Field(
        "start_obs_avg",
        description="the warm start the fit begins from (with that integrator's default "
        "parameters)",
    )
    prior_share: float = Field(
        0.5,
        gt=0,
        lt=1,
        description="the new unit's target probability at the candidate's start states; 0.5 is "
        "the smallest share that makes the new skill the most likely choice there whatever the "
        "old policy did (1/(n+1) would only make it as likely as the average old skill)",
    )
    far_share: float = Field(
        0.001,
        ge=0,
        lt=1,
        description="the new unit's target probability at the pseudo-items (states of the "
        "batch, or draws of the pseudo-input distribution): small, so the old skills keep "
        "1 - far_share of their probability there on average; 0 asks for none at all (the "
        "new skill is then hardly ever tried away from the start states)",
    )
    rehearsal_weight: float = Field(
        1.0,
        gt=0,
        description="weight of the pseudo-items' mean loss; the start items' mean loss has "
        "weight 1",
    )
    pseudo_items: int = Field(
        1024,
        ge=1,
        le=1_000_000,
        description="pseudo-items drawn (without replacement from the batch's states, or from "
        "the Gaussian); fewer states than this: all of them",
    )
    pseudo_inputs: Literal["batch", "gaussian"] = Field(
        "batch",
        description="'batch': the head's features at states of the batch; 'gaussian': features "
        "drawn from a normal with the batch features' mean and covariance",
    )
    optimizer: Literal["lbfgs", "adam"] = Field(
        "lbfgs",
        description="'lbfgs': full-batch L-BFGS with a strong-Wolfe line search (the loss is "
        "convex in the new row and bias); 'adam': full-batch Adam steps at learning_rate",
    )
    epochs: int = Field(
        100,
        ge=1,
        le=100_000,
        description="full-batch iterations of the optimizer over all the items",
    )
    learning_rate: float = Field(
        0.05,
        gt=0,
        description="Adam's step size (L-BFGS takes steps of 1 scaled by its line search)",
    )
    max_row_norm: Literal["old"] | Annotated[float, Field(gt=0)] | None = Field(
        "old",
        description="bound on the norm of the new unit's row: 'old', the largest norm of the "
        "old rows (no steeper than the steepest old unit), a number, or null for none (rows of "
        "norm 260-14,000 on Coin-gatherer's heads, and a high level that stopped learning: "
        "results/beyond/README.md)",
    )


#: kind -> params model (``None``: no parameters), for the registry in builtins.py
INTEGRATOR_PARAMS: dict[str, type[BaseModel] | None] = {
    "random": RandomParams,
    "random_biased": RandomBiasedParams,
    "start_obs_avg": None,
    "subpath_avg": None,
    "subpath_smooth_avg": SubpathSmoothAvgParams,
    "subpath_first": SubpathFirstParams,
}
