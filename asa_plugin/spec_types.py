"""Field types that strategy parameters share (so their bounds are written once)."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field

#: hidden-layer sizes of an MLP: at least one layer, each of 1..4096 units
LayerSizes = Annotated[list[Annotated[int, Field(ge=1, le=4096)]], Field(min_length=1)]
