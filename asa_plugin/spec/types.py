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

# The fast TRPO update of asa_plugin.training.trpo, offered to every TRPO learner (the high level
# of the options adapter and the sb3 skill factory) as the same four fields; with autograd,
# fvp_sub_sampling 1 and critic_fit minibatch, sb3-contrib's own class runs, bit for bit as before
# (asa_plugin.training.algorithms.trpo_update_options).

#: TRPO: how the conjugate gradient's Fisher-vector products are computed
FisherProduct = Annotated[Literal["autograd", "analytic"], Field(
    description="TRPO: Fisher-vector products of the conjugate gradient. analytic: the exact "
    "product J^T F J v of asa_plugin.training.trpo (one Jacobian-vector and one vector-Jacobian "
    "product of the policy's outputs; categorical, multi-categorical and diagonal-Gaussian "
    "policies; the same step to float rounding, 2-4x faster per product at the paper's batch); "
    "autograd: sb3-contrib's double backward through the KL. With autograd, fvp_sub_sampling 1 "
    "and critic_fit minibatch, sb3-contrib's own class runs, bit for bit as before")]

#: TRPO: the Fisher-vector products' subsample of the batch
FvpSubSampling = Annotated[int, Field(
    ge=1, description="TRPO: the Fisher-vector products use every k-th sample of the batch (the "
    "gradient and the line search keep all of it); 1: every sample, as sb3-contrib. With 5, the "
    "policy step kept a cosine above 0.98 to sb3-contrib's on Coin-gatherer "
    "(benchmarks/bench_trpo_update.py)")]

#: TRPO: how the value function is fitted per update
CriticFit = Annotated[Literal["minibatch", "adam", "lbfgs"], Field(
    description="TRPO: how the value function is fitted per update. lbfgs: one L-BFGS fit of at "
    "most critic_steps iterations on the whole batch, as the original experiments fitted their "
    "baseline; minibatch: sb3-contrib's epochs of minibatch Adam steps; adam: critic_steps Adam "
    "steps on the whole batch. The defaults (analytic, 5, lbfgs, 10) were adopted by rules "
    "committed before their checks ran: the high level in results/trpo_check/ (the Coin-gatherer "
    "base, 8 seeds: 6 of 8 deliver either way, mean +0.19, p 0.63, about a quarter of the time "
    "per run), the skill factory in results/learned_skill_check*/ (Coin-gatherer and Maze-bot, "
    "warm-started skills, 3 seeds each)")]

#: TRPO, critic_fit adam / lbfgs: the fit's length
CriticSteps = Annotated[int, Field(
    ge=1, description="TRPO, critic_fit adam / lbfgs: Adam steps or L-BFGS iterations")]


class TrpoUpdateParams(ParamsBase):
    """The four fields of the fast TRPO update, with their defaults, for a parameter model
    whose learner is TRPO (the options adapter's high level, the sb3 skill factory): subclass
    it, and hand the four to :func:`asa_plugin.training.algorithms.trpo_update_options`. They
    come first in the subclass's fields (pydantic lists a base's fields first)."""

    fisher: FisherProduct = "analytic"
    fvp_sub_sampling: FvpSubSampling = 5
    critic_fit: CriticFit = "lbfgs"
    critic_steps: CriticSteps = 10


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
