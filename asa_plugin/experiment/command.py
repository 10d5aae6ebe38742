"""``asa experiment FILE``: the experiment file checked, every missing run scheduled on the local or the Ray backend, then the results aggregated."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from asa_plugin.experiment.grid import (
    ExperimentError,
    check_experiment,
    condition_seeds,
    is_finished,
    run_dir_of,
)
from asa_plugin.experiment.local_backend import _schedule


def run_experiment(
    path: Path, workers: int | None = None, aggregate_only: bool = False,
    out: str | None = None, backend: str | None = None, address: str | None = None,
) -> dict[str, Any]:
    """Run every missing (condition, seed), then aggregate. Returns the summary dict.

    ``aggregate_only``: start no run, only aggregate the runs that are already finished.
    ``out``: the output directory instead of the file's ``output_dir``.
    ``backend``: ``local`` or ``ray`` instead of the file's ``backend``; ``address``: the Ray
    cluster to join (default ``RAY_ADDRESS``, else a new local Ray instance). On Ray,
    ``workers`` caps the runs at a time (default: as many as the cluster's CPUs hold).
    """
    path = Path(path)
    exp = check_experiment(path)  # every condition's spec valid and buildable, before any run
    exp.output_dir = out or exp.output_dir.format(name=exp.name)  # {name} only: checked
    backend = backend or exp.backend
    if address is not None and backend != "ray":
        raise ExperimentError(f"--address {address} is the Ray cluster to join; it needs "
                              "--backend ray (or backend: ray in the experiment file)")
    base_dir = path.parent

    if aggregate_only:
        statuses = [(c.name, seed, "finished" if is_finished(run_dir_of(exp, c.name, seed))
                     else "not run") for c in exp.conditions for seed in condition_seeds(exp, c)]
    elif backend == "ray":
        from asa_plugin.experiment.ray_backend import schedule_on_ray

        statuses = schedule_on_ray(exp, base_dir, address=address, max_running=workers)
    else:
        statuses = _schedule(exp, base_dir, workers or exp.workers)
    from asa_plugin.experiment.aggregate import aggregate

    summary = aggregate(exp)
    summary["statuses"] = [list(s) for s in statuses]
    return summary
