"""The progress bar of a run and of a skill's training (tqdm when shown, a silent stand-in when not)."""

from __future__ import annotations

from typing import Any


class _NoBar:
    """What ``_progress_bar`` gives when progress is off: iterates, ignores the rest."""

    def __init__(self, iterable: Any):
        self.iterable = iterable

    def __iter__(self):
        return iter(self.iterable)

    def update(self, n: int = 1) -> None:
        pass

    def set_postfix(self, **kwargs: Any) -> None:
        pass

    def close(self) -> None:
        pass


def _progress_bar(iterable, total: int | None, initial: int, enabled: bool, desc: str = "asa run",
                  unit: str = "it", leave: bool = True):
    if not enabled:
        return _NoBar(iterable if iterable is not None else ())
    from tqdm.auto import tqdm

    return tqdm(iterable, total=total, initial=initial, desc=desc, unit=unit,
                dynamic_ncols=True, leave=leave)
