"""asa-plugin: Adaptive Skill Acquisition for hierarchical reinforcement learning agents.

ASA watches the high-level agent of an HRL system while it trains, detects a skill sequence
that recurs more often than chance (a missing skill worked around), trains a new skill that
performs the same state transition directly, and integrates it into the agent.

The records (``Batch``, ``Candidate``, ``HighLevelStep``, ``Trajectory``) are imported from
:mod:`asa_plugin.contracts.records` on first access, so ``import asa_plugin`` (which every ``asa`` command
does) needs no numpy.
"""

from __future__ import annotations

from typing import Any

__version__ = "0.1.0"

__all__ = ["Batch", "Candidate", "HighLevelStep", "Trajectory", "__version__"]

_RECORDS = ("Batch", "Candidate", "HighLevelStep", "Trajectory")


def __getattr__(name: str) -> Any:
    if name in _RECORDS:
        from asa_plugin.contracts import records

        return getattr(records, name)
    raise AttributeError(f"module 'asa_plugin' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted({*globals(), *_RECORDS})
