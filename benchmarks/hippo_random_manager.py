"""How much does a trained HiPPO manager add over a random one? Scored side by side.

Loads finished ``hippo`` runs (their ``checkpoint/``) and samples, with the run's own env
settings and without any update:

* ``trained``: the trained manager and skill network (what the run's final iterations report);
* ``random_manager``: the same trained skill network, latents picked uniformly at random;
* ``untrained``: freshly initialised manager and skill network (a run's iteration 0).

Each score is the mean discounted return per finished episode (``avg_discounted_return``, the
experiments' metric) and the mean undiscounted return, over ``--iterations`` sampling
iterations of the run's budget. The env copies are re-seeded the same way for the three
policies, so they face the same start states.

    python benchmarks/hippo_random_manager.py results/maze_bot_block1/runs/hippo/seed0 [...] [--iterations 3]

(``results/maze_bot_block1`` is superseded: ``git checkout f5dd1da -- results/maze_bot_block1``
brings it back.)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from asa_plugin.run.loop import Run
from asa_plugin.spec.models import load_spec


def score(run_dir: Path, mode: str, iterations: int) -> tuple[float, float, int]:
    """(mean discounted return, mean return, episodes) of ``mode`` in the run's env."""
    spec, _ = load_spec(run_dir / "spec.yaml")
    run = Run(spec, run_dir, show_progress=False)
    adapter = run.adapter
    if type(adapter).__name__ != "HippoAdapter":
        raise SystemExit(f"{run_dir}: adapter is {spec.adapter.kind!r}; this script needs hippo runs")
    if mode != "untrained":
        adapter.load(run_dir / "checkpoint" / "adapter")
    if mode == "random_manager":
        # a zero head gives equal logits over all skills: latents uniformly at random (the
        # sampler copies the manager's weights at the start of every rollout)
        with torch.no_grad():
            adapter.manager.head.weight.zero_()
            adapter.manager.head.bias.zero_()
    adapter._init_carry()  # fresh episodes, identical for every mode
    discounted, returns = [], []
    for i in range(iterations):
        adapter.env.seed(10_000 + i)
        adapter._episode_stats = []
        with torch.no_grad():
            adapter._rollout()
        discounted += [s["discounted_return"] for s in adapter._episode_stats]
        returns += [s["return"] for s in adapter._episode_stats]
    return float(np.mean(discounted)), float(np.mean(returns)), len(returns)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+", type=Path, help="finished hippo run directories")
    parser.add_argument("--iterations", type=int, default=3, help="sampling iterations per score")
    args = parser.parse_args()
    modes = ("trained", "random_manager", "untrained")
    print(f"{'run':50s} " + " ".join(f"{m:>22s}" for m in modes))
    table = {m: [] for m in modes}
    for run_dir in args.runs:
        if not (run_dir / "checkpoint" / "adapter").exists():
            raise SystemExit(f"{run_dir}: no checkpoint/adapter; pass a finished hippo run directory")
        cells = []
        for mode in modes:
            t0 = time.perf_counter()
            disc, ret, n = score(run_dir, mode, args.iterations)
            table[mode].append(disc)
            cells.append(f"{disc:8.3f} ({ret:6.3f}, n={n:4d})")
            print(f"  {run_dir} {mode}: {time.perf_counter() - t0:.0f} s", flush=True)
        print(f"{run_dir!s:50s} " + " ".join(f"{c:>22s}" for c in cells), flush=True)
    print("\nmean discounted return over runs (undiscounted in brackets above):")
    for mode in modes:
        print(f"  {mode:15s} {np.mean(table[mode]):8.3f}  (median {np.median(table[mode]):.3f})")


if __name__ == "__main__":
    main()
