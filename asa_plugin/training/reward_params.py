"""Parameters of the skill-training rewards of :mod:`asa_plugin.training.rewards` (with numpy),
which re-exports every name defined here; this module imports no numpy
(:class:`~asa_plugin.spec.types.ParamsBase` says why)."""

from __future__ import annotations

from pydantic import Field

from asa_plugin.spec.types import ParamsBase


class HypercubeParams(ParamsBase):
    """Parameters of the ``hypercube`` reward."""

    eps: float = Field(
        0.1, gt=0, description="half side of the end-region hypercube in normalised units"
    )


class L2ThresholdParams(ParamsBase):
    """Parameters of the ``l2_threshold`` reward."""

    eps: float = Field(
        1.0, gt=0, description="radius of the end-region ball in raw (unnormalised) state units"
    )


class ShapedParams(ParamsBase):
    """Parameters of the ``shaped`` reward."""

    eps: float = Field(0.1, gt=0, description="half side of the success hypercube (normalised)")
    gamma: float = Field(
        0.99,
        gt=0,
        le=1,
        description="discount of the shaping term; set it to the skill learner's gamma",
    )
    scale: float = Field(
        1.0, gt=0, description="potential = -clipped hypercube distance / scale"
    )
    clip: float = Field(
        10.0,
        gt=0,
        description="per-dimension distance cap (normalised units) so constant dimensions' "
        "infinite mismatch and outliers keep the potential bounded",
    )
