"""The checks the ``trie`` detector's parameters share with ``asa detect``, in plain Python.

Imported by :mod:`asa_plugin.detection.params` (the pydantic model the registry reads) and by
:mod:`asa_plugin.detection.trie` (``asa detect`` checks its flags with them), so neither the
registry needs numpy nor ``asa detect`` pydantic. ``asa_plugin.detection.trie`` re-exports every
name defined here.
"""

from __future__ import annotations

import numbers
from typing import Any, Literal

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
