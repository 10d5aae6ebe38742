"""HiPPO's PPO update at the paper budget: today's path and the cheaper ones, side by side.

One Coin-gatherer rollout at the settings of ``examples/coin_gatherer_hippo.yaml`` (62,500
low-level steps, 10 epochs x 4 minibatches of 15,625 rows), then the update on that rollout
timed for every configuration below, interleaved round by round (a change of the machine's
load hits all of them alike); printed: the median per update, its ratio to today's path and
the projected learner time of a 300-iteration run.

* ``today``: ``adapters/hippo.py`` at :data:`BASE_COMMIT` (the code of the committed results),
  loaded from git next to the current adapter;
* ``default``: the current adapter with default params (tanh in place on each layer's output
  instead of a new buffer, the networks' layer lists built once per update): the same
  arithmetic, checked here (one update from the same state, and ``--check-iterations`` whole
  iterations of both codes from the same seed: bit-identical weights and metrics);
* ``--set`` overrides that change the arithmetic (params fields, defaults unchanged):
  ``update_tanh=sigmoid`` (tanh as ``2 sigmoid(2x) - 1``), ``value_inputs=distinct`` (V once
  per distinct observation), both, both with 5 ``epochs`` instead of 10 (with 4 minibatches:
  half the Adam steps; with 8: as many steps as today, of half the rows), and with
  ``--threads`` ``torch_threads=2``. Their weights after one update are compared with the
  exact path's (largest difference).

The projected whole run replaces the learner time of the measured idle-machine run
(:data:`RUN_WALL`, :data:`RUN_UPDATE`) by its share under each configuration:
``RUN_WALL - RUN_UPDATE * (1 - ratio)``.

Where one update's time goes (``--profile``: the torch profiler's top operators of one
``default`` update). The machine has 2 cores shared with other work: quote the medians and
ratios together with the load average printed with them.

    python benchmarks/bench_hippo_update.py --rounds 7 --profile > benchmarks/bench_hippo_update.txt

:func:`measure` returns the figures (``benchmarks/bench_sampling.py`` can call it).
"""

from __future__ import annotations

import argparse
import copy
import os
import statistics
import sys
import time
from typing import Any

import numpy as np
import torch
from hippo_common import REPO, SPEC, hippo_at, load, make, spec_settings

from asa_plugin.adapters import hippo as new_hippo
from asa_plugin.training.threads import torch_threads

#: adapters/hippo.py before the cheaper update (the committed results' code)
BASE_COMMIT = "852d817fd2e2b194f0191a69bf745726fe94930c"
#: name -> (code: "today" or "new", params overrides)
CONFIGS: dict[str, tuple[str, dict[str, Any]]] = {
    "today": ("today", {}),
    "default": ("new", {}),
    "update_tanh=sigmoid": ("new", {"update_tanh": "sigmoid"}),
    "value_inputs=distinct": ("new", {"value_inputs": "distinct"}),
    "sigmoid + distinct": ("new", {"update_tanh": "sigmoid", "value_inputs": "distinct"}),
    "sigmoid + distinct, epochs=5": (
        "new", {"update_tanh": "sigmoid", "value_inputs": "distinct", "epochs": 5}
    ),
    "sigmoid + distinct, epochs=5, mb=8": (
        "new", {"update_tanh": "sigmoid", "value_inputs": "distinct", "epochs": 5,
                "minibatches": 8}
    ),
}
#: with --threads: two torch threads (slower than one when the other core is busy)
THREADS = {"torch_threads=2": ("new", {"torch_threads": 2})}
#: the whole Coin-gatherer HiPPO run on an otherwise idle machine (benchmarks/bench_sampling.txt,
#: commit 95a76ce): wall time and its learner_update part, seconds
RUN_WALL, RUN_UPDATE = 491.0, 382.0


def today_module() -> Any:
    """``adapters/hippo.py`` at :data:`BASE_COMMIT` as a module."""
    return hippo_at(BASE_COMMIT, "hippo_today")


def weights(adapter: Any) -> list[torch.Tensor]:
    return [q.detach().clone() for q in adapter._parameters()]


def same_weights(a: list[torch.Tensor], b: list[torch.Tensor]) -> bool:
    return len(a) == len(b) and all(torch.equal(x, y) for x, y in zip(a, b))


def one_update(module: Any, buf: dict[str, np.ndarray], rng_state: Any, **overrides: Any) -> Any:
    """A fresh adapter (seed 0) updated once on ``buf`` from minibatch-order state ``rng_state``."""
    adapter = make(module, **overrides)
    adapter.rng.bit_generator.state = rng_state
    with torch_threads(adapter.params.torch_threads):
        metrics = adapter._update(copy.deepcopy(buf))
    return adapter, metrics


def check_iterations(today: Any, n: int) -> bool:
    """``n`` whole iterations of today's and the current code from seed 0: same metrics?"""
    runs = []
    for module in (today, new_hippo):
        adapter = make(module)
        rows = [adapter.train_iteration() for _ in range(n)]
        runs.append(([{k: v for k, v in m.items() if not k.startswith("time_")} for m in rows],
                     weights(adapter)))
    return runs[0][0] == runs[1][0] and same_weights(runs[0][1], runs[1][1])


def measure(
    rounds: int = 5, configs: dict[str, tuple[str, dict[str, Any]]] | None = None,
    check_iterations_n: int = 0,
) -> dict[str, Any]:
    """Time one update per configuration, interleaved over ``rounds``; return the figures.

    Returns ``{"rows", "updates": {name: {"median_s", "all_s", "ratio", "cpu_median_s",
    "cpu_ratio", "threads", "weights_max_diff", "value_rows"}}, "bit_identical_update",
    "bit_identical_iterations" (None unless check_iterations_n), "load_before",
    "load_after"}``. ``median_s`` is wall time, ``cpu_median_s`` this process's CPU time
    (``time.process_time``: with one torch thread the cost of the update itself, less
    sensitive than wall time to other work on the machine; with two threads their sum);
    ``ratio`` and ``cpu_ratio`` are over today's medians; ``weights_max_diff`` is the largest
    weight difference to today's path after one update from the same state (0.0:
    bit-identical).
    """
    configs = CONFIGS if configs is None else configs
    today = today_module()
    modules = {"today": today, "new": new_hippo}
    sampler = make(new_hippo)
    with torch_threads(1):
        buf = sampler._rollout()
    rng_state = copy.deepcopy(sampler.rng.bit_generator.state)
    reference, ref_metrics = one_update(today, buf, rng_state)
    ref_weights = weights(reference)
    diffs, identical, value_rows = {}, True, {}
    for name, (code, overrides) in configs.items():
        adapter, metrics = one_update(modules[code], buf, rng_state, **overrides)
        w = weights(adapter)
        diffs[name] = max(float((x - y).abs().max()) for x, y in zip(w, ref_weights))
        value_rows[name] = getattr(adapter, "value_rows", None)
        if code == "new" and not overrides:
            identical = same_weights(w, ref_weights) and metrics == ref_metrics
    adapters = {name: make(modules[code], **overrides)
                for name, (code, overrides) in configs.items()}
    times: dict[str, list[float]] = {name: [] for name in configs}
    cpu: dict[str, list[float]] = {name: [] for name in configs}
    load_before = os.getloadavg()
    for adapter in adapters.values():  # warm-up
        with torch_threads(adapter.params.torch_threads):
            adapter._update(buf)
    for _ in range(rounds):
        for name, adapter in adapters.items():
            with torch_threads(adapter.params.torch_threads):
                started, cpu_started = time.perf_counter(), time.process_time()
                adapter._update(buf)
                times[name].append(time.perf_counter() - started)
                cpu[name].append(time.process_time() - cpu_started)
    load_after = os.getloadavg()
    base = statistics.median(times["today"]) if "today" in times else None
    cpu_base = statistics.median(cpu["today"]) if "today" in cpu else None
    updates = {}
    for name, ts in times.items():
        med, cpu_med = statistics.median(ts), statistics.median(cpu[name])
        updates[name] = {
            "median_s": med, "all_s": ts, "ratio": med / base if base else None,
            "cpu_median_s": cpu_med, "cpu_ratio": cpu_med / cpu_base if cpu_base else None,
            "threads": adapters[name].params.torch_threads or torch.get_num_threads(),
            "weights_max_diff": diffs[name], "value_rows": value_rows[name],
        }
    return {
        "rows": int(buf["obs"].shape[0] * buf["obs"].shape[1]),
        "updates": updates,
        "bit_identical_update": identical,
        "bit_identical_iterations": (
            check_iterations(today, check_iterations_n) if check_iterations_n else None
        ),
        "load_before": load_before,
        "load_after": load_after,
    }


def tanh_costs(repeats: int = 40) -> dict[str, float]:
    """CPU ms per million float32 values: ``torch.tanh_`` and ``2 sigmoid(2x) - 1`` in place."""
    torch.manual_seed(0)
    x = torch.randn(15625, 64)
    buffers = {"torch.tanh_": x.clone(), "2 sigmoid(2x) - 1": x.clone()}
    ops = {"torch.tanh_": lambda b: b.tanh_(),
           "2 sigmoid(2x) - 1": lambda b: b.mul_(2.0).sigmoid_().mul_(2.0).sub_(1.0)}
    times: dict[str, list[float]] = {k: [] for k in ops}
    with torch_threads(1):
        for _ in range(repeats):
            for name, op in ops.items():
                buffers[name].copy_(x)
                started = time.process_time()
                op(buffers[name])
                times[name].append(time.process_time() - started)
    return {k: statistics.median(v) * 1e3 * 1e6 / x.numel() for k, v in times.items()}


def profile_default(top: int = 12) -> str:
    """The torch profiler's top operators (self CPU time) of one default update."""
    adapter = make(new_hippo)
    with torch_threads(1):
        buf = adapter._rollout()
        adapter._update(buf)
        with torch.profiler.profile(activities=[torch.profiler.ProfilerActivity.CPU]) as prof:
            adapter._update(buf)
    return prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=top)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="interleaved rounds")
    parser.add_argument("--check-iterations", type=int, default=2, metavar="N",
                        help="whole iterations of today's and the current code compared (0: skip)")
    parser.add_argument("--profile", action="store_true",
                        help="also print the torch profiler's top operators of one update")
    parser.add_argument("--threads", action="store_true", help="also time torch_threads=2")
    args = parser.parse_args()
    torch.set_num_threads(1)
    _, params, budget = spec_settings()
    iterations = int(budget["iterations"])
    print(f"# HiPPO PPO update ({SPEC.relative_to(REPO)}; today = adapters/hippo.py at "
          f"{BASE_COMMIT[:7]})")
    print(f"settings: {params}")
    print(f"python {sys.version.split()[0]}, torch {torch.__version__}, numpy {np.__version__}")
    print(f"started: {load()}")
    configs = {**CONFIGS, **(THREADS if args.threads else {})}
    result = measure(args.rounds, configs, check_iterations_n=args.check_iterations)
    print(f"{result['rows']} rows per update; median of {args.rounds} interleaved rounds "
          f"(load average before {' '.join(f'{x:.2f}' for x in result['load_before'])}, "
          f"after {' '.join(f'{x:.2f}' for x in result['load_after'])})")
    print(f"{'configuration':36s} {'wall s':>7s} {'ratio':>6s} {'cpu s':>7s} {'ratio':>6s} "
          f"{'run':>6s} {'max |dw|':>9s} {'V rows':>6s}  wall of each round (s)")
    for name, u in result["updates"].items():
        rows = "all" if u["value_rows"] is None else str(u["value_rows"])
        ratio = u["cpu_ratio"] if u["threads"] == 1 else u["ratio"]
        run = RUN_WALL - RUN_UPDATE * (1.0 - ratio)
        print(f"{name:36s} {u['median_s']:7.3f} {u['ratio']:6.3f} {u['cpu_median_s']:7.3f} "
              f"{u['cpu_ratio']:6.3f} {run:4.0f} s {u['weights_max_diff']:9.2e} {rows:>6s}  "
              f"{[round(x, 2) for x in u['all_s']]}")
    print(f"(wall and CPU time medians and their ratios to today's; max |dw|: largest weight "
          f"difference to today's after one update from the same state; run: projected "
          f"{iterations}-iteration wall time on an idle machine, {RUN_WALL:.0f} s - "
          f"{RUN_UPDATE:.0f} s x (1 - ratio), the CPU ratio for one thread, else the wall "
          f"ratio; target <= 240 s)")
    print(f"default vs today, one update from the same state: bit-identical weights and "
          f"metrics: {result['bit_identical_update']}")
    if result["bit_identical_iterations"] is not None:
        print(f"default vs today, {args.check_iterations} whole iterations from seed 0: "
              f"bit-identical metrics and weights: {result['bit_identical_iterations']}")
    costs = tanh_costs()
    print("tanh alone, CPU ms per million float32 values (one thread): "
          + ", ".join(f"{k} {v:.2f}" for k, v in costs.items()))
    if args.profile:
        print()
        print(f"## torch profiler, one default update ({load()})")
        print(profile_default())
    print(f"finished: {load()}")


if __name__ == "__main__":
    main()
