"""Shared test set-up: one torch thread (tiny networks run much faster that way on 2 cores),
and a non-interactive matplotlib backend."""

import os

os.environ.setdefault("MPLBACKEND", "Agg")

import torch

torch.set_num_threads(1)


def untimed(metrics):
    """``metrics`` (a dict, or a list of them) without the wall-clock entries (``time_*``),
    which no seed can fix."""
    if isinstance(metrics, list):
        return [untimed(m) for m in metrics]
    return {k: v for k, v in metrics.items() if not k.startswith("time_")}
