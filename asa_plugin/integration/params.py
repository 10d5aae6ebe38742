"""Parameters of the integrators, in a module that imports only pydantic.

The plugin registry imports this module to validate specs and list strategies; the integrators
themselves (:mod:`asa_plugin.integration.integrators`, with torch) are imported only when a run builds one.
``asa_plugin.integration.integrators`` re-exports every name defined here.

The models defer building their validators to first use (``defer_build``): a spec is
validated by the spec models :mod:`asa_plugin.spec.models` derives from them, so importing this
module for ``asa validate`` or ``asa plugins`` builds none of their own.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field


class RandomParams(BaseModel):
    """Parameters of the ``random`` integrator."""

    model_config = ConfigDict(extra="forbid", defer_build=True)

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


class SubpathSmoothAvgParams(BaseModel):
    """Parameters of the ``subpath_smooth_avg`` integrator."""

    model_config = ConfigDict(extra="forbid", defer_build=True)

    decay: float = Field(
        0.5,
        gt=0,
        le=1,
        description="position j of the sequence gets weight decay**j (first skill heaviest); "
        "1 equals subpath_avg",
    )


class SubpathFirstParams(BaseModel):
    """Parameters of the ``subpath_first`` integrator."""

    model_config = ConfigDict(extra="forbid", defer_build=True)

    noise: float = Field(
        0.0, ge=0, description="std of Gaussian noise added to the copied row and bias"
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
