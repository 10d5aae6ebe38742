"""Parameters of the built-in stop functions of :mod:`asa_plugin.training.stop_functions` (with
numpy), which re-exports every name defined here; this module imports no numpy
(:class:`~asa_plugin.spec.types.ParamsBase` says why)."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, Field, field_validator, model_validator

from asa_plugin.spec.types import ParamsBase, StepLimit


class FixedDurationParams(ParamsBase):
    """Parameters of the ``fixed_duration`` stop function."""

    n: int = Field(10, ge=1, description="number of primitive steps per execution")


class EndRegionParams(ParamsBase):
    """Parameters of the ``end_region`` stop function."""

    eps: float = Field(0.1, gt=0, description="half side of the end-region hypercube (phi units)")
    t_max: StepLimit = Field(
        150,
        description="stop after this many primitive steps at the latest; 'skill_cap': the "
        "hierarchy's cap of one skill execution (the env suite's skill_cap), so one setting "
        "serves environments with different caps",
    )

    @field_validator("t_max")
    @classmethod
    def _positive(cls, value: int | str) -> int | str:
        if isinstance(value, int) and value < 1:
            raise ValueError(f"t_max must be >= 1 primitive steps or 'skill_cap', not {value}")
        return value


class RandomDurationParams(ParamsBase):
    """Parameters of the ``random_duration`` stop function."""

    min: int = Field(5, ge=1, description="shortest execution, primitive steps (inclusive)")
    max: int = Field(15, ge=1, description="longest execution, primitive steps (inclusive)")

    @model_validator(mode="after")
    def _ordered(self) -> RandomDurationParams:
        if self.max < self.min:
            raise ValueError(f"random_duration: max ({self.max}) must be >= min ({self.min})")
        return self


class PredicateParams(ParamsBase):
    """Parameters of the ``predicate`` stop function."""

    name: str = Field(description="name of a function in StopFunctionContext.predicates")


class CompositeParams(ParamsBase):
    """Parameters of the ``any_of`` / ``all_of`` stop functions."""

    items: list[dict[str, Any]] = Field(
        min_length=1, description="stop-function specs, each {kind: ..., ...}"
    )


#: kind -> params model of the built-in stop functions (their factories: ``make_<kind>`` in
#: :mod:`asa_plugin.training.stop_functions`, registered by builtins.py)
STOP_FUNCTION_PARAMS: dict[str, type[BaseModel]] = {
    "fixed_duration": FixedDurationParams,
    "end_region": EndRegionParams,
    "random_duration": RandomDurationParams,
    "predicate": PredicateParams,
    "any_of": CompositeParams,
    "all_of": CompositeParams,
}
