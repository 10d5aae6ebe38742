"""What parameter models share: their base (:class:`ParamsBase`), field types (so their bounds
are written once), and the step limits the host fills in (``skill_cap``) or the spec resolves
(``t_max``)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field


class ParamsBase(BaseModel):
    """Base of the bundled parameter models (strategies, adapters, env suites): an unknown
    field is an error, and a model builds its validators on first use (``defer_build``).

    The plugin registry imports the parameter modules (which import only pydantic) to validate
    specs and list strategies; the code they parametrise is imported only when a run builds
    it. A spec is validated by the spec models :mod:`asa_plugin.spec.models` derives from the
    parameter models, so importing them for ``asa validate`` or ``asa plugins`` builds none of
    their own validators."""

    model_config = ConfigDict(extra="forbid", defer_build=True)


#: hidden-layer sizes of an MLP: at least one layer, each of 1..4096 units
LayerSizes = Annotated[list[Annotated[int, Field(ge=1, le=4096)]], Field(min_length=1)]

#: the SB3 on-policy algorithms a spec can name (classes in :mod:`asa_plugin.training.algorithms`)
AlgorithmName = Literal["trpo", "ppo"]


class StepLimitMark:
    """Metadata of a step-limit field (:data:`StepLimit`): a number of primitive steps, or
    ``skill_cap``, which the host fills in with the run's skill cap when it builds the
    strategy (:func:`fill_skill_cap`). A stop function's step limit is what another section's
    :data:`StopFunctionStepLimit` field refers to as ``t_max``."""

    def __repr__(self) -> str:
        return "StepLimitMark()"


class TMaxReferenceMark:
    """Metadata of a field that may say ``t_max``: the stop function's step limit, filled in
    when the spec validates (:func:`asa_plugin.spec.models.resolve_t_max_references`)."""

    def __repr__(self) -> str:
        return "TMaxReferenceMark()"


STEP_LIMIT = StepLimitMark()
T_MAX_REFERENCE = TMaxReferenceMark()

#: the hierarchy's cap of one skill execution, as a step limit's value
SKILL_CAP = "skill_cap"

#: primitive steps, or ``skill_cap`` (the run's skill cap, filled in by the host)
StepLimit = Annotated[int | Literal["skill_cap"], STEP_LIMIT]

#: an optional step limit that may also say ``t_max`` (the stop function's; resolved when the
#: spec validates)
StopFunctionStepLimit = Annotated[int | Literal["t_max", "skill_cap"] | None, STEP_LIMIT,
                                  T_MAX_REFERENCE]


def marked_fields(section: BaseModel, mark: object) -> list[str]:
    """The fields of a validated section whose type carries ``mark``."""
    return [name for name, info in type(section).model_fields.items() if mark in info.metadata]


def fill_skill_cap(section: BaseModel, skill_cap: int | None, where: str) -> BaseModel:
    """``section`` with every step-limit field that says ``skill_cap`` set to ``skill_cap``
    (a ``ValueError`` naming ``where`` when the run's skill cap is unknown)."""
    update = {}
    for name in marked_fields(section, STEP_LIMIT):
        if getattr(section, name) == SKILL_CAP:
            if skill_cap is None:
                raise ValueError(
                    f"{where}.{name} is 'skill_cap' but the hierarchy's skill cap is unknown; "
                    f"you must give {name} as a number of primitive steps for this adapter")
            update[name] = int(skill_cap)
    return section.model_copy(update=update) if update else section
