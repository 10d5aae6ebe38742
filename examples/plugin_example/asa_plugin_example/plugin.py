"""The ``longest_frequent`` detector, registered through the ``asa_plugin`` entry point.

The built-in ``trie`` detector ranks candidates by f-score. This one keeps the same filter
(count >= ``min_count``, f-score >= ``min_f_score``) but prefers the *longest* sequence: a
longer frequent sequence replaces more high-level decisions with one skill. Ties are broken by
f-score, then count.
"""

from __future__ import annotations

from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, model_validator

from asa_plugin.contracts.records import Batch, Candidate
from asa_plugin.detection.candidates import detect
from asa_plugin.plugins import hookimpl


class LongestFrequentParams(BaseModel):
    """Parameters of the ``longest_frequent`` detector."""

    model_config = ConfigDict(extra="forbid")

    min_length: int = Field(2, ge=2, description="shortest skill sequence counted")
    max_length: int = Field(5, ge=2, description="longest skill sequence counted")
    min_count: int = Field(10, ge=1, description="a candidate must occur at least this often")
    min_f_score: float = Field(2.0, ge=0.0, description="a candidate's f-score must reach this")
    null_model: Literal["empirical", "uniform"] = Field(
        "empirical", description="skill probabilities of the null policy"
    )

    @model_validator(mode="after")
    def _lengths(self) -> LongestFrequentParams:
        if self.min_length > self.max_length:
            raise ValueError(f"min_length ({self.min_length}) must be <= max_length "
                             f"({self.max_length})")
        return self


class LongestFrequentDetector:
    """Frequent skill sequences, longest first (then f-score, then count)."""

    def __init__(self, **params):
        self.params = LongestFrequentParams(**params)

    def detect(self, batch: Batch) -> list[Candidate]:
        """Candidates of ``batch`` passing the count and f-score filters, longest first."""
        candidates = detect(batch, **self.params.model_dump())
        return sorted(candidates, key=lambda c: (-c.length, -c.f_score, -c.count, c.skills))


@hookimpl
def asa_register_detectors(register):
    register(
        "longest_frequent",
        LongestFrequentDetector,
        params=LongestFrequentParams,
        description="frequent skill sequences ranked by length, then f-score",
    )
