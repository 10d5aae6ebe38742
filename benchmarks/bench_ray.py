"""The same tiny grid on the local backend and on a local Ray instance, side by side.

The grid: 2 conditions (Coin-gatherer without ASA, two horizons) x 2 seeds = 4 runs of a few
iterations each, so that what is measured is mostly the backends' own cost; 2 runs at a time
on both backends. Two comparisons, each repeated ``--repeats`` times in alternation, every grid
into a fresh folder (the aggregation included):

1. the command a user types, as a subprocess: ``asa experiment FILE`` (a spawn pool of 2
   workers) vs ``asa experiment FILE --backend ray`` (which starts a local Ray instance with
   this machine's 2 cores, runs the grid and shuts Ray down);
2. in this process, with ``run_experiment``: the local backend (its pool is started per grid)
   vs one Ray instance with 2 CPUs started once, whose worker processes stay up between grids,
   as a cluster's do through a long grid (Ray reuses a job's workers from run to run). The
   first grid on it starts the workers; the later ones find them with torch imported and
   their first iterations' one-off costs paid, which shows in their trained time too.

Printed per grid: the wall time, the time the runs trained (the sum of each run's own
``wall_time``, from its metrics.csv), the overhead per run ``(wall x 2 slots - trained) / 4``
(the time a slot spends on anything but training: starting processes, imports, building the
run, checkpoints, plots, scheduling), then medians over the repeats and the Ray/local ratios.
The machine has 2 cores shared with other jobs (load average printed): compare the backends
only side by side.

    python benchmarks/bench_ray.py --repeats 3 > benchmarks/bench_ray.txt
"""

from __future__ import annotations

import argparse
import contextlib
import io
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from asa_plugin.experiment.command import run_experiment
from asa_plugin.run.plotting import read_metrics

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
SLOTS = 2


def write_grid(folder: Path, iterations: int) -> Path:
    path = folder / "experiment.yaml"
    path.write_text(yaml.safe_dump({
        "name": "bench_ray", "output_dir": str(folder / "out"), "seeds": [0, 1],
        "workers": SLOTS, "final_window": 1,
        "overrides": {"budget": {"iterations": iterations, "steps_per_iteration": 40},
                      "adapter": {"num_envs": 4}, "checkpoint_every": 3},
        "conditions": [
            {"name": "h25", "spec": str(EXAMPLES / "coin_gatherer_base.yaml")},
            {"name": "h20", "spec": str(EXAMPLES / "coin_gatherer_base.yaml"),
             "overrides": {"adapter": {"horizon": 20}}}]}))
    return path


def run_grid(backend: str, iterations: int, command: bool) -> dict[str, float]:
    """One grid in a fresh folder, through ``asa experiment`` in a subprocess (``command``) or
    ``run_experiment`` in this process: wall time, trained time, overhead per run (seconds)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = write_grid(Path(tmp), iterations)
        started = time.perf_counter()
        if command:
            subprocess.run([sys.executable, "-m", "asa_plugin.cli", "experiment", str(path),
                            "--backend", backend], check=True, capture_output=True)
        else:
            with contextlib.redirect_stdout(io.StringIO()):
                run_experiment(path, backend=backend)
        wall = time.perf_counter() - started
        runs = sorted((Path(tmp) / "out" / "runs").glob("*/seed*"))
        assert len(runs) == 4 and all((r / "DONE").exists() for r in runs), runs
        trained = sum(float(read_metrics(r / "metrics.csv")["wall_time"][-1]) for r in runs)
    return {"wall": wall, "trained": trained, "overhead": (wall * SLOTS - trained) / len(runs)}


def show(label: str, r: dict[str, float]) -> None:
    print(f"  {label:<34} wall {r['wall']:6.2f} s   trained {r['trained']:6.2f} s   "
          f"overhead per run {r['overhead']:5.2f} s", flush=True)


def compare(title: str, labels: dict[str, str], repeats: int, iterations: int,
            command: bool) -> None:
    """``repeats`` alternating grids on each backend, then the medians and the ratios."""
    print(f"## {title}")
    results: dict[str, list[dict[str, float]]] = {b: [] for b in labels}
    for i in range(repeats):
        print(f"repeat {i + 1} (load average {os.getloadavg()[0]:.2f})")
        for backend, label in labels.items():
            results[backend].append(run_grid(backend, iterations, command))
            show(label, results[backend][-1])
    print(f"medians over {repeats} repeats")
    medians = {b: {k: statistics.median(r[k] for r in rs) for k in rs[0]}
               for b, rs in results.items()}
    for backend, m in medians.items():
        show(labels[backend], m)
    local, on_ray = medians["local"], medians["ray"]
    print(f"  Ray / local: wall x{on_ray['wall'] / local['wall']:.2f}, overhead per run "
          f"x{on_ray['overhead'] / local['overhead']:.2f} "
          f"({on_ray['overhead'] - local['overhead']:+.2f} s per run)\n", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--iterations", type=int, default=6, help="iterations per run")
    args = parser.parse_args()
    import ray
    import torch

    print("# asa experiment: local backend vs a local Ray instance, the same tiny grid")
    print("# python benchmarks/bench_ray.py --repeats 3 > benchmarks/bench_ray.txt")
    print(f"# python {sys.version.split()[0]}, ray {ray.__version__}, torch {torch.__version__}; "
          f"{os.cpu_count()} cores, shared with two long experiment processes: the machine is "
          "loaded, compare side by side only")
    print(f"grid: 2 conditions x 2 seeds = 4 runs of {args.iterations} iterations (Coin-gatherer, "
          f"40 high-level steps each), {SLOTS} runs at a time on both backends")
    print(f"load average at start: {' '.join(f'{x:.2f}' for x in os.getloadavg())}\n")

    compare("1. the command: asa experiment FILE [--backend ray], one process per grid",
            {"local": "asa experiment FILE",
             "ray": "... --backend ray (starts Ray)"},
            args.repeats, args.iterations, command=True)
    started = time.perf_counter()
    ray.init(num_cpus=SLOTS, include_dashboard=False, logging_level="WARNING")
    print(f"ray.init (2 CPUs) in this process: {time.perf_counter() - started:.2f} s\n")
    compare("2. in one process: run_experiment, Ray started once (its workers stay up from "
            "its first grid on)",
            {"local": "local (2 spawn workers)", "ray": "ray (one instance)"},
            args.repeats, args.iterations, command=False)
    ray.shutdown()


if __name__ == "__main__":
    main()
