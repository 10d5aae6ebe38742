"""Field types that strategy parameters share (so their bounds are written once)."""

from __future__ import annotations

from typing import Annotated, Literal

from pydantic import Field

#: hidden-layer sizes of an MLP: at least one layer, each of 1..4096 units
LayerSizes = Annotated[list[Annotated[int, Field(ge=1, le=4096)]], Field(min_length=1)]

#: the SB3 on-policy algorithms a spec can name (classes in :mod:`asa_plugin.training.algorithms`)
AlgorithmName = Literal["trpo", "ppo"]
