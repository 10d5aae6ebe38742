"""Shared test set-up: one torch thread (tiny networks run much faster that way on 2 cores),
and a non-interactive matplotlib backend."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import pytest
import torch

torch.set_num_threads(1)


def untimed(metrics):
    """``metrics`` (a dict, or a list of them) without the wall-clock entries (``time_*``),
    which no seed can fix."""
    if isinstance(metrics, list):
        return [untimed(m) for m in metrics]
    return {k: v for k, v in metrics.items() if not k.startswith("time_")}


def assert_same_metrics(a, b):
    """Two lists of per-iteration metric dicts are equal up to float rounding (NaN equals NaN).
    Compared dict by dict: ``pytest.approx`` does not take a list of dicts."""
    assert len(a) == len(b)
    for i, (ma, mb) in enumerate(zip(a, b)):
        assert ma == pytest.approx(mb, nan_ok=True), f"iteration {i}"
