"""Parameters of the ``asa/MiniGridDoorKey-v0`` env suite :mod:`asa_plugin.envs.minigrid_suite`
(with the ``minigrid`` package behind it), which re-exports the names defined here; this
module imports only pydantic (:class:`~asa_plugin.spec.types.ParamsBase` says why)."""

from __future__ import annotations

from pydantic import Field

from asa_plugin.spec.types import ParamsBase

#: the sizes MiniGrid registers DoorKey with are 5, 6, 8 and 16; every size from 5 works
MIN_SIZE = 5


class MiniGridDoorKeySuiteParams(ParamsBase):
    """Parameters of the ``asa/MiniGridDoorKey-v0`` env suite."""

    size: int = Field(
        8, ge=MIN_SIZE, le=32,
        description="side of MiniGrid's DoorKey grid in tiles, walls included (MiniGrid "
        "registers 5, 6, 8 and 16; 8 is MiniGrid-DoorKey-8x8-v0)",
    )
    skill_cap: int = Field(
        12, ge=1,
        description="maximum primitive steps of one skill execution in the hierarchy (an "
        "unlock that needs more is cut and chosen again)",
    )
    max_steps: int | None = Field(
        None, ge=1,
        description="MiniGrid's max_steps, which scales its reward 1 - 0.9 * steps / max_steps "
        "(null: MiniGrid's default, 10 * size**2); the env never truncates, the adapter's "
        "horizon ends episodes",
    )
    decision_cost: float = Field(
        0.0, ge=0.0,
        description="reward -cost added to every high-level decision that does not end the "
        "episode (0: only MiniGrid's own reward)",
    )
