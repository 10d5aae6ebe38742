"""Torch intra-op threads for a block of code.

The networks of this package are small MLPs called once per tick of a vectorised sampler. With
several intra-op threads the synchronisation costs more than the arithmetic, and on a loaded
2-core machine an (8, 11) x (11, 64) product goes from ~80 us to ~3 ms, so adapters and the
skill factory run their sampling and updates with one thread and put the caller's setting back.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

import torch


@contextmanager
def torch_threads(n: int | None) -> Iterator[None]:
    """Run the block with ``n`` torch intra-op threads, then restore the previous count.

    ``None`` (or 0) leaves torch's setting alone.
    """
    if not n:
        yield
        return
    previous = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(previous)
