"""Parameters of the ``trie`` detector :mod:`asa_plugin.detection.trie` (with numpy); this
module imports no numpy (:class:`~asa_plugin.spec.types.ParamsBase` says why). A run or
``asa detect`` imports the detector; ``asa_plugin.detection.trie`` re-exports
:class:`TrieDetectorParams`, importing this module on first access, so ``asa detect`` needs no
pydantic."""

from __future__ import annotations

from pydantic import Field, field_validator, model_validator

from asa_plugin.detection.param_checks import NullModel, _check_lengths
from asa_plugin.spec.types import ParamsBase, StopFunctionStepLimit


class TrieDetectorParams(ParamsBase):
    """Parameters of the ``trie`` detector."""

    min_length: int = Field(2, description="Shortest skill sequence counted (>= 2).")
    max_length: int = Field(5, description="Longest skill sequence counted (>= min_length).")
    min_count: int = Field(
        10, ge=1, description="A candidate must occur at least this often in the batch."
    )
    min_f_score: float = Field(
        2.0, ge=0.0, description="A candidate's f-score C / C_H must be at least this."
    )
    null_model: NullModel = Field(
        "empirical",
        description="Skill probabilities of the null policy: 'empirical' (batch frequencies, "
        "as in the paper) or 'uniform' (1 / n_skills).",
    )
    max_duration: StopFunctionStepLimit = Field(
        None,
        description="Drop candidates whose occurrences took more primitive steps than this "
        "(median over occurrences); 't_max': the new skill's step limit (the stop function's "
        "t_max), so every candidate can be done within it; 'skill_cap': the hierarchy's cap "
        "of one skill execution. None keeps every candidate.",
    )
    drop_last_step: bool = Field(
        False,
        description="Count sequences without each trajectory's last high-level step, as the "
        "original code's trie does (it kept no observation after the last skill); the null "
        "count still uses the whole lengths. False counts every window.",
    )

    @field_validator("max_duration")
    @classmethod
    def _positive_duration(cls, value: int | str | None) -> int | str | None:
        if isinstance(value, int) and value < 1:
            raise ValueError(f"max_duration must be >= 1 primitive steps, 't_max', 'skill_cap' "
                             f"or null, not {value}")
        return value

    @model_validator(mode="after")
    def _lengths(self) -> TrieDetectorParams:
        _check_lengths(self.min_length, self.max_length)
        return self
