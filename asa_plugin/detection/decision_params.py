"""Parameters of the decision rules of :mod:`asa_plugin.detection.decision` (with numpy), which
re-exports every name defined here; this module imports no numpy
(:class:`~asa_plugin.spec.types.ParamsBase` says why)."""

from __future__ import annotations

from pydantic import Field, field_validator

from asa_plugin.spec.types import ParamsBase


class FScoreJumpParams(ParamsBase):
    """Parameters of the ``f_score_jump`` rule."""

    factor: float = Field(
        1.5, gt=0.0, description="Add when the top f-score exceeds factor x the previous one."
    )
    max_skills: int = Field(1, ge=0, description="Add at most this many skills in a run.")
    min_iteration: int = Field(1, ge=0, description="Never add before this iteration.")
    window: int = Field(
        1,
        ge=1,
        description="Compare with the largest top f-score of this many previous iterations "
        "(1 = the previous iteration only, the paper's rule).",
    )
    deadline: float | None = Field(
        None,
        gt=0.0,
        description="If no jump has come by then, add the top candidate at this iteration "
        "(>= 1) or at this share of the run's iterations (< 1, e.g. 0.25); None: wait for a "
        "jump (the paper's rule)",
    )
    max_policy_entropy: float | None = Field(
        None,
        gt=0.0,
        le=1.0,
        description="Add nothing while the high level's policy_entropy (mean normalised "
        "entropy of its skill choice on the batch; 1 = uniform) is above this; None: no guard "
        "(the paper's rule)",
    )


class ThresholdParams(ParamsBase):
    """Parameters of the ``threshold`` rule."""

    min_f_score: float = Field(5.0, ge=0.0, description="Add when the top f-score is >= this.")
    max_skills: int = Field(1, ge=0, description="Add at most this many skills in a run.")
    min_iteration: int = Field(1, ge=0, description="Never add before this iteration.")


class ManualParams(ParamsBase):
    """Parameters of the ``manual`` rule."""

    iterations: list[int] = Field(
        default_factory=list,
        description="Iterations after which the top candidate is added, e.g. [10, 40].",
    )
    skills: list[int] | None = Field(
        None,
        min_length=1,
        description="Add the candidate with exactly this skill sequence (high-level action "
        "indices, e.g. [0, 1, 1, 1, 0]) instead of the top one, if the detector lists it at a "
        "listed iteration (a reference skill trained by ASA for a chosen sequence); None: the "
        "top candidate.",
    )

    @field_validator("iterations")
    @classmethod
    def _non_negative(cls, value: list[int]) -> list[int]:
        bad = [i for i in value if i < 0]
        if bad:
            raise ValueError(f"iterations must be >= 0, got {bad}; list iteration indices.")
        return sorted(set(value))
