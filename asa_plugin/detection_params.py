"""Parameters of the ``trie`` detector and the checks they share with ``asa detect``, in a
module that imports no numpy.

The plugin registry imports this module to validate specs and list strategies; the detector
itself (:mod:`asa_plugin.detection`, with numpy) is imported only when a run or ``asa detect``
uses it. ``asa_plugin.detection`` re-exports every name defined here.
"""

from __future__ import annotations

import numbers
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

NullModel = Literal["empirical", "uniform"]

#: Longest skill sequence :func:`detect` and :class:`SubsequenceTrie` count. The trie keeps every
#: window of every length up to ``max_length``, so time and memory grow with its square; a new
#: skill stands for a short chain of skills (the paper counts up to 5).
MAX_SEQUENCE_LENGTH = 20


def _is_int(x: Any) -> bool:
    return isinstance(x, numbers.Integral) and not isinstance(x, bool)


_FLAGS = {"top_k": "--top"}  # asa detect flags other than --option-name-with-dashes


def _option(name: str, as_flags: bool) -> str:
    return _FLAGS.get(name, "--" + name.replace("_", "-")) if as_flags else name


def _shown(name: str, value: Any, as_flags: bool) -> str:
    return f"{_option(name, True)} {value}" if as_flags else f"{name}={value!r}"


def _check_lengths(min_length: int, max_length: int, as_flags: bool = False) -> None:
    lo, hi = _option("min_length", as_flags), _option("max_length", as_flags)
    for name, value in (("min_length", min_length), ("max_length", max_length)):
        if not _is_int(value):
            raise ValueError(
                f"{_shown(name, value, as_flags)} is not an integer. You must give "
                f"{_option(name, as_flags)} as a whole number of skills (e.g. 2 or 5)."
            )
    if min_length < 2:
        raise ValueError(
            f"{_shown('min_length', min_length, as_flags)} is too small: a skill sequence has "
            f"at least 2 skills. You must use {lo} >= 2."
        )
    if max_length < min_length:
        raise ValueError(
            f"{_shown('max_length', max_length, as_flags)} is smaller than "
            f"{_shown('min_length', min_length, as_flags)}. You must use {hi} >= {lo} "
            f"(e.g. {_shown('min_length', 2, as_flags)}, {_shown('max_length', 5, as_flags)})."
        )
    if max_length > MAX_SEQUENCE_LENGTH:
        raise ValueError(
            f"{_shown('max_length', max_length, as_flags)} is too large: the count keeps every "
            f"window of every length up to it, so time and memory grow with its square, and a "
            f"new skill stands for a short chain of skills. You must use {hi} <= "
            f"{MAX_SEQUENCE_LENGTH} (the paper uses 5)."
        )


class TrieDetectorParams(BaseModel):
    """Parameters of the ``trie`` detector."""

    model_config = ConfigDict(extra="forbid")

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
    max_duration: int | Literal["t_max"] | None = Field(
        None,
        description="Drop candidates whose occurrences took more primitive steps than this "
        "(median over occurrences); 't_max': the new skill's step limit (the stop function's "
        "t_max), so every candidate can be done within it. None keeps every candidate.",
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
            raise ValueError(f"max_duration must be >= 1 primitive steps, 't_max' or null, not {value}")
        return value

    @model_validator(mode="after")
    def _lengths(self) -> TrieDetectorParams:
        _check_lengths(self.min_length, self.max_length)
        return self
