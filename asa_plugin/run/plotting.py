"""Plots of runs and experiments (matplotlib, Agg backend, PNG files)."""

from __future__ import annotations

import csv
import json
import warnings
from pathlib import Path
from typing import Any

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def read_metrics(path: Path) -> dict[str, np.ndarray]:
    """Columns of a ``metrics.csv`` as float arrays (empty cells become NaN)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    out: dict[str, np.ndarray] = {}
    for key in rows[0]:
        out[key] = np.array([float(r[key]) if r[key] not in ("", None) else np.nan for r in rows])
    return out


def read_events(events: Path | None) -> list[dict[str, Any]]:
    """Every record of a run's ``events.jsonl``, in order ([] without the file)."""
    if events is None or not Path(events).exists():
        return []
    return [json.loads(line) for line in Path(events).read_text().splitlines() if line.strip()]


def skill_added_events(events: Path | None) -> list[dict[str, Any]]:
    """The ``skill_added`` records of a run's ``events.jsonl``, in order ([] without the file)."""
    return [r for r in read_events(events) if r.get("event") == "skill_added"]


def skill_added_iterations(events: Path | None) -> list[tuple[int, str]]:
    """(iteration, name) of every skill a run added."""
    return [(int(r["iteration"]), str(r.get("name", "skill"))) for r in skill_added_events(events)]


def plot_run_curve(metrics_csv: Path, out_png: Path, events: Path | None = None) -> Path | None:
    """Average return and discounted return per iteration, with skill additions marked."""
    metrics = read_metrics(Path(metrics_csv))
    if not metrics:
        return None
    plt = _pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.6))
    it = metrics["iteration"]
    for ax, key, label in (
        (axes[0], "avg_return", "average return"),
        (axes[1], "avg_discounted_return", "average discounted return"),
    ):
        if key in metrics:
            ax.plot(it, metrics[key], lw=1.2)
        for k, name in skill_added_iterations(events):
            ax.axvline(k, color="tab:red", ls="--", lw=0.8)
            ax.text(k, ax.get_ylim()[1], f" {name}", color="tab:red", fontsize=7, va="top")
        ax.set_xlabel("iteration")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out_png, dpi=110)
    plt.close(fig)
    return Path(out_png)


def plot_conditions(
    curves: dict[str, np.ndarray],
    out_png: Path,
    *,
    ylabel: str,
    title: str | None = None,
    band: tuple[float, float] = (25.0, 75.0),
    decisions: dict[str, list[int]] | None = None,
) -> Path:
    """One line per condition: the mean over seeds, with a percentile band.

    ``curves[condition]`` is an array of shape ``(n_seeds, n_iterations)``. The legend names
    each curve's number of seeds and the band; ``decisions[condition]`` (the iterations after
    which that condition's runs added a skill, one per run that added one) are marked on its
    curve as triangles. A long title is wrapped, not cut off.
    """
    import textwrap

    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    sizes = set()
    for name, values in curves.items():
        values = np.asarray(values, dtype=float)
        sizes.add(values.shape[0])
        x = np.arange(values.shape[1])
        with warnings.catch_warnings():  # an iteration no seed finished an episode in: a gap
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(values, axis=0)
            lo, hi = np.nanpercentile(values, band, axis=0)
        (line,) = ax.plot(x, mean, label=f"{name} (n={values.shape[0]})", lw=1.4)
        ax.fill_between(x, lo, hi, alpha=0.2, color=line.get_color())
        marks = [k for k in (decisions or {}).get(name, []) if 0 <= k < len(x)]
        if marks:
            ax.plot(marks, mean[marks], ls="none", marker="v", ms=5, color=line.get_color(),
                    markeredgecolor="black", markeredgewidth=0.5)
    ax.fill_between([], [], [], color="grey", alpha=0.2,
                    label=f"band: {band[0]:g}-{band[1]:g} percentile over seeds")
    if decisions and any(decisions.get(name) for name in curves):
        ax.plot([], [], ls="none", marker="v", color="grey", markeredgecolor="black",
                markeredgewidth=0.5, label="a run added a skill")
    ax.set_xlabel("iteration")
    ax.set_ylabel(ylabel)
    note = ("n: seeds per curve (they differ between curves)" if len(sizes) > 1
            else f"n = {next(iter(sizes))} seeds per curve" if sizes else "")
    heading = "\n".join(textwrap.wrap(title, 60)) if title else ""
    ax.set_title("\n".join(x for x in (heading, note) if x), fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return Path(out_png)
