"""HiPPO on Coin-gatherer at the original experiment's settings: where the time goes, old vs new.

Settings are read from ``examples/coin_gatherer_hippo.yaml`` (latent dimension 18, period
uniform in 2..23, horizon 50 decisions, 5,000 high-level steps per iteration = 62,500
low-level steps at the mean period 12.5, 300 iterations, gamma 0.99). "Old" is
``adapters/hippo.py`` at commit :data:`OLD_COMMIT` (torch forwards per tick), loaded from git
next to the current adapter; both run in this process, side by side, on the same env.

Printed (medians over ``--rounds`` alternating rounds, and new/old ratios):

1. where one rollout's time goes, old and new: manager / skill-network / value forwards,
   env step, decision bookkeeping, per low-level tick;
2. the sampler alone: the torch reference path (``sampler: torch``) vs the numpy one;
3. the PPO update alone, old vs new, on the same rollout; and whether both give bit-identical
   weights from the same state (they should: the update's maths and operation order are
   unchanged);
4. one whole ``train_iteration``, old vs new, with the new timing split, and the projected
   time of 300 iterations; ``--maze-rounds`` Maze-bot iterations, old vs new;
5. ``--run``: ``asa run examples/coin_gatherer_hippo.yaml --budget iterations=5`` timed (the
   runner included) and its projection to 300 iterations; ``--full-run``: the whole run timed;
6. ``--learning N``: N iterations of the HiPPO specs ``--learning-spec`` (Coin-gatherer and
   Maze-bot) with the old and the new code on seed 0, plus the new code on ``--noise-seeds``
   for the seed-to-seed spread; and (7.) old vs new on 20 seeds of a toy corridor that HiPPO
   learns within a few iterations.

Every section prints the load average (``os.getloadavg``): the machine has 2 cores shared
with other work, so only ratios measured side by side are meaningful.

    python benchmarks/bench_hippo.py --rounds 7 --run --full-run --learning 20 \
        > benchmarks/bench_hippo.txt
"""

from __future__ import annotations

import argparse
import copy
import csv
import json
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch
from hippo_common import REPO, SPEC, hippo_at, load, make, spec_settings

from asa_plugin.adapters import hippo as new_hippo
from asa_plugin.training.threads import torch_threads

#: adapters/hippo.py before the numpy sampler and the cheaper update
OLD_COMMIT = "ae286e174a197f15a88aec70de18a12a70fd5af5"


def old_module() -> Any:
    """``adapters/hippo.py`` at :data:`OLD_COMMIT` as a module."""
    return hippo_at(OLD_COMMIT, "hippo_old")


def median(xs: list[float]) -> float:
    return statistics.median(xs)


# --------------------------------------------------------------------------------------------
# 1. where the time goes
# --------------------------------------------------------------------------------------------


class Timers:
    """Wraps callables on objects (instance attributes) and sums their wall time."""

    def __init__(self) -> None:
        self.total: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._undo: list[tuple[Any, str, bool, Any]] = []

    def wrap(self, obj: Any, name: str, key: str) -> None:
        inner = getattr(obj, name)
        had = name in vars(obj)
        clock = time.perf_counter

        def timed(*args: Any, **kwargs: Any) -> Any:
            started = clock()
            try:
                return inner(*args, **kwargs)
            finally:
                self.total[key] = self.total.get(key, 0.0) + clock() - started
                self.calls[key] = self.calls.get(key, 0) + 1

        setattr(obj, name, timed)
        self._undo.append((obj, name, had, vars(obj).get(name) if had else None))

    def undo(self) -> None:
        for obj, name, had, value in reversed(self._undo):
            if had:
                setattr(obj, name, value)
            else:
                delattr(obj, name)
        self._undo = []

    def get(self, key: str) -> float:
        return self.total.get(key, 0.0)


def breakdown_old(adapter: Any) -> tuple[dict[str, float], float]:
    t = Timers()
    t.wrap(adapter.manager, "forward", "manager_forward")
    t.wrap(adapter, "_decide", "decide")
    t.wrap(adapter.skill_net, "forward", "skill_forward")
    t.wrap(adapter, "_act", "act")
    t.wrap(adapter.value_net, "forward", "value_forward")
    t.wrap(adapter.env, "step", "env_step")
    t.wrap(adapter, "_finish_decisions", "finish")
    t.wrap(adapter, "_reset_episodes", "reset")
    with torch_threads(1):
        started = time.perf_counter()
        adapter._rollout()
        total = time.perf_counter() - started
    t.undo()
    parts = {
        "manager forward (torch)": t.get("manager_forward"),
        "manager draw + decision start (states)": t.get("decide") - t.get("manager_forward"),
        "skill-network forward (torch)": t.get("skill_forward"),
        "skill draw (torch.distributions)": t.get("act") - t.get("skill_forward"),
        "value forwards (torch, every tick)": t.get("value_forward"),
        "env.step": t.get("env_step"),
        "decision ends (high-level steps, states)": t.get("finish"),
        "episode resets": t.get("reset"),
    }
    parts["loop bookkeeping (the rest)"] = total - sum(parts.values())
    return parts, total


def breakdown_new(adapter: Any) -> tuple[dict[str, float], float]:
    t = Timers()
    sampler_cls = new_hippo._NumpySampler if adapter.params.sampler == "numpy" else (
        new_hippo._TorchSampler
    )
    saved = {name: vars(sampler_cls)[name] for name in ("decide", "act")}
    for name, key in (("decide", "manager"), ("act", "skill")):
        # wrap on the class: the adapter builds a fresh sampler per rollout
        inner = saved[name]

        def timed(self: Any, *args: Any, _inner: Any = inner, _key: str = key) -> Any:
            started = time.perf_counter()
            try:
                return _inner(self, *args)
            finally:
                t.total[_key] = t.total.get(_key, 0.0) + time.perf_counter() - started

        setattr(sampler_cls, name, timed)
    t.wrap(adapter, "_decide", "decide")
    t.wrap(adapter, "_act", "act")
    t.wrap(adapter, "_values", "values")
    t.wrap(adapter, "_state_value", "state_value")
    t.wrap(adapter.env, "step", "env_step")
    t.wrap(adapter, "_finish_decisions", "finish")
    t.wrap(adapter, "_reset_episodes", "reset")
    try:
        with torch_threads(1):
            started = time.perf_counter()
            adapter._rollout()
            total = time.perf_counter() - started
    finally:
        t.undo()
        for name, value in saved.items():
            setattr(sampler_cls, name, value)
    kind = adapter.params.sampler
    parts = {
        f"manager forward + draw ({kind})": t.get("manager"),
        "decision start (periods, states)": t.get("decide") - t.get("manager"),
        f"skill-network forward + draw ({kind})": t.get("skill"),
        "action assembly": t.get("act") - t.get("skill"),
        "value forwards (torch, once after the rollout)": t.get("values") + t.get("state_value"),
        "env.step": t.get("env_step"),
        "decision ends (high-level steps, states)": t.get("finish"),
        "episode resets": t.get("reset"),
    }
    parts["loop bookkeeping (the rest)"] = total - sum(parts.values())
    return parts, total


def print_old_new(what: str, times: dict[str, list[float]]) -> None:
    """The timings of ``what`` per variant (median, min, all) and the new/old ratios of the
    medians and of the minima."""
    for name, ts in times.items():
        print(f"  {name} {what}: median {median(ts):.3f} s, min {min(ts):.3f} s, "
              f"all {[round(x, 3) for x in ts]}")
    r = median(times["new"]) / median(times["old"])
    r_min = min(times["new"]) / min(times["old"])
    print(f"  ratio new/old of the medians {r:.3f} (speed-up {1 / r:.2f}x), of the minima "
          f"{r_min:.3f} (speed-up {1 / r_min:.2f}x)  ({load()})")


def print_breakdown(title: str, parts: dict[str, float], total: float, ticks: int) -> None:
    print(f"  {title}: {total:.3f} s per rollout, {total / ticks * 1e6:.0f} us per tick")
    for name, seconds in parts.items():
        print(f"    {name:48s} {seconds:7.3f} s  {seconds / ticks * 1e6:7.1f} us/tick"
              f"  {100 * seconds / total:5.1f}%")


# --------------------------------------------------------------------------------------------
# main
# --------------------------------------------------------------------------------------------


def asa_run_command(folder: str, *options: str) -> tuple[list[str], Path]:
    """``asa run`` of SPEC with ``options``, writing to ``folder`` in the temporary directory
    (emptied first); the command and that output folder."""
    out = Path(tempfile.gettempdir()) / folder
    shutil.rmtree(out, ignore_errors=True)
    return ["asa", "run", str(SPEC.relative_to(REPO)), *options, "--out", str(out)], out


def run_timed(cmd: list[str], out: Path) -> tuple[float, list[dict[str, str]]]:
    """Run ``cmd`` in the repository with its output silenced; its wall time in seconds and
    the rows of the ``metrics.csv`` it wrote in ``out``."""
    started = time.perf_counter()
    subprocess.run(cmd, cwd=REPO, check=True, stdout=subprocess.DEVNULL,
                   stderr=subprocess.DEVNULL)
    wall = time.perf_counter() - started
    with open(out / "metrics.csv") as f:
        return wall, list(csv.DictReader(f))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5, help="alternating rounds per comparison")
    parser.add_argument("--run", action="store_true", help="also time `asa run` for 5 iterations")
    parser.add_argument("--full-run", action="store_true",
                        help="also time the whole asa run at the paper budget (minutes)")
    parser.add_argument("--learning", type=int, default=0, metavar="N",
                        help="also train N iterations with the old and the new code")
    parser.add_argument("--learning-spec", type=Path, nargs="+",
                        default=[SPEC, REPO / "examples" / "maze_bot_hippo.yaml"])
    parser.add_argument("--noise-seeds", type=int, nargs="*", default=[1, 2])
    parser.add_argument("--maze-rounds", type=int, default=3,
                        help="alternating Maze-bot iterations, old vs new (0: skip)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    old = old_module()
    _, params, budget = spec_settings(SPEC)
    iterations = int(budget["iterations"])
    probe = make(new_hippo)
    ticks = probe.rollout_length
    print(f"# HiPPO Coin-gatherer benchmark ({SPEC.relative_to(REPO)})")
    print(f"settings: {params}")
    print(f"budget: {budget}; low-level steps per iteration {probe.low_level_steps_per_iteration}"
          f" = {probe.num_envs} copies x {ticks} ticks; old code: {OLD_COMMIT[:7]}")
    print(f"python {sys.version.split()[0]}, torch {torch.__version__}, numpy {np.__version__}, "
          f"torch threads 1")
    print()

    # 1 -------------------------------------------------------------------------------------
    print(f"## 1. where one rollout's time goes (second rollout of each adapter; {load()})")
    a_old, a_new = make(old), make(new_hippo)
    with torch_threads(1):
        a_old._rollout()
        a_new._rollout()
    parts, total_old = breakdown_old(a_old)
    print_breakdown("old (torch per tick)", parts, total_old, ticks)
    parts, total_new = breakdown_new(a_new)
    print_breakdown("new (numpy per tick)", parts, total_new, ticks)
    print(f"  (instrumented; ratio new/old {total_new / total_old:.3f})")
    print()

    # 2 -------------------------------------------------------------------------------------
    print(f"## 2. sampler alone, {args.rounds} alternating rounds ({load()})")
    samplers = {"torch": make(new_hippo, sampler="torch"), "numpy": make(new_hippo)}
    times: dict[str, list[float]] = {k: [] for k in samplers}
    with torch_threads(1):
        for adapter in samplers.values():
            adapter._rollout()  # warm-up
        for _ in range(args.rounds):
            for name, adapter in samplers.items():
                started = time.perf_counter()
                adapter._rollout()
                times[name].append(time.perf_counter() - started)
    for name, ts in times.items():
        print(f"  {name:6s} sampler: median {median(ts):.3f} s per rollout "
              f"({median(ts) / ticks * 1e6:.0f} us per tick), all {[round(x, 3) for x in ts]}")
    print(f"  ratio numpy/torch {median(times['numpy']) / median(times['torch']):.3f} "
          f"(speed-up {median(times['torch']) / median(times['numpy']):.2f}x)  ({load()})")
    print()

    # 3 -------------------------------------------------------------------------------------
    print(f"## 3. PPO update alone on the same rollout, {args.rounds} alternating rounds ({load()})")
    variants = {"old": make(old), "new": make(new_hippo)}
    with torch_threads(1):
        buf = variants["new"]._rollout()
        # from the same weights and rng state (minibatch order): the same weights after it?
        c_old, c_new = make(old), make(new_hippo)
        c_old.rng.bit_generator.state = c_new.rng.bit_generator.state
        m_old = c_old._update(copy.deepcopy(buf))
        m_new = c_new._update(copy.deepcopy(buf))
        p_old, p_new = c_old._named_parameters(), c_new._named_parameters()
        identical = all(torch.equal(p_old[k], p_new[k]) for k in p_new) and m_old == m_new
        print(f"  one update (10 epochs x 4 minibatches) from the same state with the old and the "
              f"new code: bit-identical weights and loss metrics: {identical}")
        update_times: dict[str, list[float]] = {k: [] for k in variants}
        for _ in range(args.rounds):
            for name, adapter in variants.items():
                data = copy.deepcopy(buf)
                started = time.perf_counter()
                adapter._update(data)
                update_times[name].append(time.perf_counter() - started)
    print_old_new("update", update_times)
    print()

    # 4 -------------------------------------------------------------------------------------
    print(f"## 4. one whole train_iteration, {args.rounds} alternating rounds ({load()})")
    it_old, it_new = make(old), make(new_hippo)
    it_times: dict[str, list[float]] = {"old": [], "new": []}
    splits: list[dict[str, float]] = []
    it_old.train_iteration()  # warm-up
    it_new.train_iteration()
    for _ in range(args.rounds):
        for name, adapter in (("old", it_old), ("new", it_new)):
            started = time.perf_counter()
            m = adapter.train_iteration()
            it_times[name].append(time.perf_counter() - started)
            if name == "new":
                splits.append({k: v for k, v in m.items() if k.startswith("time_")})
    print_old_new("iteration", it_times)
    split = {k: median([s[k] for s in splits]) for k in splits[0]}
    print("  new timing split (medians, s): " + ", ".join(f"{k} {v:.3f}" for k, v in split.items()))
    for name, ts in it_times.items():
        print(f"  projected {iterations} iterations, {name}: {median(ts) * iterations / 60:.1f} min "
              "(adapter only)")
    if args.maze_rounds:
        maze = REPO / "examples" / "maze_bot_hippo.yaml"
        mz_old, mz_new = make(old, maze), make(new_hippo, maze)
        mz_times: dict[str, list[float]] = {"old": [], "new": []}
        for _ in range(args.maze_rounds):
            for name, adapter in (("old", mz_old), ("new", mz_new)):
                started = time.perf_counter()
                m = adapter.train_iteration()
                mz_times[name].append(time.perf_counter() - started)
        r = median(mz_times["new"]) / median(mz_times["old"])
        print(f"  Maze-bot ({maze.relative_to(REPO)}, MuJoCo env.step dominates), "
              f"{args.maze_rounds} alternating iterations: old median {median(mz_times['old']):.2f} s,"
              f" new {median(mz_times['new']):.2f} s (of which env.step {m['time_env_step']:.2f} s"
              f" in the last), ratio new/old {r:.3f}  ({load()})")
    print()

    # 5 -------------------------------------------------------------------------------------
    if args.run:
        cmd, out = asa_run_command("hippo_bench", "--budget", "iterations=5")
        print(f"## 5. {' '.join(cmd)} ({load()})")
        wall, rows = run_timed(cmd, out)
        cumulative = [float(r["wall_time"]) for r in rows]
        per_iteration = np.diff([0.0, *cumulative])
        startup = wall - cumulative[-1]
        print(f"  wall time {wall:.1f} s for {len(rows)} iterations: start-up and finish "
              f"{startup:.1f} s, iterations {[round(float(x), 2) for x in per_iteration]} s")
        projected = startup + float(np.median(per_iteration)) * iterations
        print(f"  projected {iterations} iterations: {projected / 60:.1f} min (median iteration "
              f"x {iterations} + start-up; checkpoints every iteration's share included)  "
              f"({load()})")
        print()

    if args.full_run:
        cmd, out = asa_run_command("hippo_full")
        print(f"## 5b. {' '.join(cmd)}: the whole {iterations}-iteration run ({load()})")
        wall, rows = run_timed(cmd, out)
        per_iteration = np.diff([0.0, *[float(r["wall_time"]) for r in rows]])
        split = ""
        if (out / "timings.json").exists():
            timings = json.loads((out / "timings.json").read_text())
            split = " (" + ", ".join(f"{k} {v:.0f} s" for k, v in timings.items()) + ")"
        print(f"  measured: {wall / 60:.1f} min wall for {len(rows)} iterations{split}; "
              f"iteration median {np.median(per_iteration):.2f} s, min {per_iteration.min():.2f}"
              f" s, max {per_iteration.max():.2f} s  ({load()})")
        print()

    # 6 -------------------------------------------------------------------------------------
    if args.learning:
        n = args.learning
        for spec_path in args.learning_spec:
            learning(old, spec_path, n, args.noise_seeds)
        toy_learning(old, seeds=range(20), iterations=9)


def learning(old: Any, spec_path: Path, n: int, noise_seeds: list[int]) -> None:
    """``n`` iterations of a spec: old and new code on seed 0, new code on ``noise_seeds``."""
    print(f"## 6. learning: {n} iterations of {spec_path.relative_to(REPO)} ({load()})")
    runs: list[tuple[str, int, Any]] = [("old", 0, old), ("new", 0, new_hippo)]
    runs += [("new", s, new_hippo) for s in noise_seeds]
    for name, seed, module in runs:
        adapter = make(module, spec_path, seed=seed)
        started = time.perf_counter()
        curve = [adapter.train_iteration() for _ in range(n)]
        wall = time.perf_counter() - started

        def mean(key: str, last: list[dict[str, float]] = curve[-5:]) -> float:
            vals = [m[key] for m in last if np.isfinite(m[key])]
            return float(np.mean(vals)) if vals else float("nan")

        end = curve[-1]
        print(f"  {name} code, seed {seed}: last iteration avg_discounted_return "
              f"{end['avg_discounted_return']:.4f}, avg_return {end['avg_return']:.3f}; mean of "
              f"the last 5: {mean('avg_discounted_return'):.4f} / {mean('avg_return'):.3f}; "
              f"manager entropy {end['manager_entropy']:.3f}, value loss {end['value_loss']:.4f}"
              f" ({wall:.0f} s)")
        print("    avg_discounted_return per iteration: "
              + " ".join(f"{m['avg_discounted_return']:.3f}" for m in curve))
    print(f"  ({load()})")
    print()


class Corridor:
    """A toy ``VectorEnv`` that HiPPO learns in a few iterations (as in tests/test_hippo.py).

    Positions 0..8, start on 0 or 1, actions left/right, reward 1 and episode end at 8.
    """

    def __init__(self, num_envs: int, seed: int | None = None, length: int = 8):
        import gymnasium as gym

        self.num_envs, self.length = num_envs, length
        self.observation_space = gym.spaces.Box(0.0, float(length), (2,), np.float32)
        self.action_space = gym.spaces.Discrete(2)
        self.pos = np.zeros(num_envs)
        self.seed(seed)

    def seed(self, seed: int | None) -> None:
        self.rng = np.random.default_rng(seed)

    def _obs(self, idx: Any = slice(None)) -> np.ndarray:
        pos = self.pos[idx]
        return np.stack([pos, np.ones_like(pos)], axis=-1).astype(np.float32)

    def reset_at(self, indices: np.ndarray) -> np.ndarray:
        idx = np.asarray(indices, dtype=np.int64)
        self.pos[idx] = self.rng.integers(0, 2, size=len(idx))
        return self._obs(idx)

    def observations(self) -> np.ndarray:
        return self._obs()

    def step(self, actions: np.ndarray, mask: np.ndarray | None = None) -> tuple:
        move = np.where(np.asarray(actions).reshape(-1) > 0.5, 1.0, -1.0)
        self.pos = np.clip(self.pos + move, 0, self.length)
        goal = self.pos >= self.length
        return self._obs(), goal.astype(np.float32), goal

    def get_state(self, index: int) -> float:
        return float(self.pos[index])

    def set_state(self, index: int, state: float) -> np.ndarray:
        self.pos[index] = float(state)
        return self._obs(np.array([index]))[0]


class CorridorSuite:
    skill_cap = 20

    def make_vector_env(self, num_envs: int, seed: int | None = None) -> Corridor:
        return Corridor(num_envs, seed)

    def skills(self) -> list[Any]:
        return [object(), object()]


def toy_learning(old: Any, seeds: Any, iterations: int) -> None:
    """Old vs new code on the toy corridor over several seeds: the same learning curve?"""
    params = {"num_envs": 8, "period_min": 2, "period_max": 4, "horizon": 8, "latent_dim": 2,
              "low_level_steps_per_iteration": 512, "epochs": 4, "minibatches": 2,
              "learning_rate": 3e-3}
    print(f"## 7. learning on a toy corridor that HiPPO learns quickly ({iterations} iterations "
          f"of {params['low_level_steps_per_iteration']} steps, {len(seeds)} seeds; {load()})")
    curves: dict[str, list[list[float]]] = {"old": [], "new": []}
    for seed in seeds:
        for name, module in (("old", old), ("new", new_hippo)):
            adapter = module.HippoAdapter(CorridorSuite(), seed=seed, steps_per_iteration=100,
                                          **params)
            with torch_threads(1):
                curves[name].append([adapter.train_iteration()["avg_discounted_return"]
                                     for _ in range(iterations)])
    for name, runs in curves.items():
        c = np.array(runs)
        print(f"  {name} code, mean over seeds per iteration (sd): "
              + " ".join(f"{m:.3f}({s:.3f})" for m, s in zip(c.mean(0), c.std(0, ddof=1))))
    for it in (1, iterations // 2, iterations - 1):
        a, b = np.array(curves["new"])[:, it], np.array(curves["old"])[:, it]
        se = np.sqrt(a.var(ddof=1) / len(a) + b.var(ddof=1) / len(b))
        print(f"  iteration {it}: new - old {a.mean() - b.mean():+.3f} (standard error {se:.3f})")
    print()


if __name__ == "__main__":
    main()
