"""The spec's fixed sections (``budget``, ``skill_goal``, ``retire_unused``, ``reference_skill``)
and the strictness every spec model shares; :mod:`asa_plugin.spec.models` builds the spec from
them and the registry's strategies. Plain pydantic."""

from __future__ import annotations

from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

#: the largest int any field of a spec may hold: larger ones are typos (1e30 iterations) that
#: would run forever or allocate beyond any machine
MAX_INT = 10**9


class _Strict(BaseModel):
    """Every spec model: unknown fields refused, no coercion (``true`` is not 1, ``"5"`` is not
    5, ``5.0`` is not an int), no inf/nan, no int beyond :data:`MAX_INT`."""

    model_config = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)

    @model_validator(mode="after")
    def _plausible_ints(self) -> _Strict:
        for name in type(self).model_fields:
            for value in _ints(getattr(self, name, None)):
                if abs(value) > MAX_INT:
                    raise ValueError(
                        f"{name} = {value} is implausibly large (at most {MAX_INT:.0e}); check "
                        "the value (a typo such as 1e30?)"
                    )
        return self


def _ints(value: Any) -> list[int]:
    if isinstance(value, bool):
        return []
    if isinstance(value, int):
        return [value]
    if isinstance(value, (list, tuple)):
        return [i for item in value for i in _ints(item)]
    return []


class Budget(_Strict):
    """How long the high level trains."""

    iterations: int = Field(ge=1, le=10**6, description="high-level training iterations")
    steps_per_iteration: int = Field(
        5000, ge=1, le=10**7,
        description="high-level steps sampled per iteration (the paper: 5000)",
    )


class ReferenceSkill(_Strict):
    """Add one of the env suite's hand-made skills instead of ASA's (skill-quality experiment)."""

    name: str = Field(description="reference skill of the env suite, e.g. 'ideal' or 'bad'")
    at_iteration: int = Field(ge=0, description="iteration after which the skill is added")


class SkillGoal(_Strict):
    """Which state dimensions define a new skill's end region and its policy input."""

    dims: Literal["all", "changed"] = Field(
        "all",
        description="all: every dimension of the batch-normalised state (the paper); changed: "
        "only dimensions the candidate sequence changed in at least one occurrence, the others "
        "(e.g. coin flags during a walk) are left out of phi, so they neither have to match the "
        "end state nor reach the skill's policy (a sequence that changed nothing keeps all)",
    )
    max_change_rate: float = Field(
        0.25,
        ge=0.0,
        le=1.0,
        description="dims=changed leaves a dimension out only if it changes in at most this "
        "fraction of the batch's high-level steps: event flags yes, positions no",
    )


class RetireUnused(_Strict):
    """When an added skill the high level no longer uses is retired (masked in its output)."""

    iterations: int = Field(
        ge=1,
        le=10**6,
        description="retire an added skill whose share of the high level's decisions stayed "
        "below below_share for this many consecutive iterations (counted from its addition, "
        "so choose it above the adoption lag the run shows)",
    )
    below_share: float = Field(
        0.01,
        gt=0.0,
        lt=1.0,
        description="the share of decisions under which an iteration counts as unused",
    )

    @model_validator(mode="before")
    @classmethod
    def _a_number_is_iterations(cls, value: Any) -> Any:
        """``retire_unused: 30`` is ``retire_unused: {iterations: 30}``."""
        if isinstance(value, int) and not isinstance(value, bool):
            return {"iterations": value}
        return value
