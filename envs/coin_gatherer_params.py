"""Parameters of the ``asa/CoinGatherer-v0`` env suite :mod:`asa_plugin.envs.coin_gatherer_suite`
(with numba and gymnasium), which re-exports both names defined here; this module imports
only pydantic (:class:`~asa_plugin.spec.types.ParamsBase` says why)."""

from __future__ import annotations

from typing import Literal

from pydantic import Field

from asa_plugin.spec.types import ParamsBase

#: tiles a step skill moves by default
STEP_LENGTH = 7


class CoinGathererSuiteParams(ParamsBase):
    """Parameters of the ``asa/CoinGatherer-v0`` env suite."""

    skill_cap: int = Field(
        150, ge=1, description="maximum primitive steps of one skill execution in the hierarchy"
    )
    step_length: int = Field(
        STEP_LENGTH,
        ge=1,
        description="tiles a step skill moves (7 by default; 1 makes them the atomic actions, "
        "as the paper's text describes its four step skills)",
    )
    skills: Literal["original", "shortest_path"] = Field(
        "original",
        description="region skills: 'original', the original experiment's crude walkers (stop "
        "on the target or when blocked), or 'shortest_path', breadth-first shortest-path walkers",
    )
