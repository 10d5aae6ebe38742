"""Sampling speed of the hierarchy, side by side in one run, and where a whole run's time goes.

Coin-gatherer, the paper's batch (5,000 high-level steps per iteration, 100 env copies, horizon
50), the original skill set, a uniformly random high level (so every sampler sees the same
policy); median of interleaved repeats:

1. ``no-wait``: the core ``HierarchySampler.collect`` with compiled skill executions (every
   bundled Coin-gatherer skill runs to its end in one numba call; a copy is decided again as
   soon as its skill stops);
2. ``no-wait, ticked``: the same without the compiled runs (one ``act`` per skill and one masked
   ``env.step`` per low-level tick, no waiting);
3. ``lockstep, ticked``: the previous sampler: every copy waits for the slowest skill of each
   high-level step, one ``act`` per running skill per tick (``HierarchySampler.step`` with
   ``compiled=False``, the algorithm of the old ``HierarchicalVecEnv``);
4. ``naive``: SB3 ``DummyVecEnv`` over a gymnasium env that runs the chosen skill on one
   ``CoinGathererEnv`` step by step in Python;
5. ``raw``: ``CoinGathererVectorEnv.step`` with random primitive actions (low-level steps/s only).

Slot use: the share of (copy, tick-or-round) pairs in which the copy's skill advanced. Then one
options-adapter TRPO iteration at the paper's budget (its split into sampling and update) and,
with ``--whole-runs``, whole ``asa run`` s at the paper's budget with their time split.

Run: ``python benchmarks/bench_sampling.py [--repeats 5] [--whole-runs]``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite
from asa_plugin.hierarchy import HierarchySampler

NUM_ENVS = 100
HORIZON = 50
STEPS_PER_ITERATION = 5000
N_STEPS = STEPS_PER_ITERATION // NUM_ENVS
ROOT = Path(__file__).resolve().parent.parent


class NaiveSkillEnv(gym.Env):
    """One Coin-gatherer whose actions are skills, executed one primitive step at a time."""

    def __init__(self, suite: CoinGathererSuite, seed: int):
        self.env = suite.make_env()
        self.skills = suite.skills()
        rng = np.random.default_rng(seed)
        for skill in self.skills:
            skill.reset(1, rng)
        self.skill_cap = suite.skill_cap
        self.observation_space = self.env.observation_space
        self.action_space = gym.spaces.Discrete(len(self.skills))
        self._seed = seed
        self._t = 0
        self._obs = None

    def reset(self, *, seed=None, options=None):
        self._obs, info = self.env.reset(seed=self._seed if self._obs is None else seed)
        self._t = 0
        return self._obs, info

    def step(self, action):
        skill = self.skills[int(action)]
        slot = np.zeros(1, dtype=np.int64)
        obs = self._obs
        skill.begin(slot, obs[None])
        total, steps, terminated = 0.0, 0, False
        while True:
            a = skill.act(obs[None], np.array([steps]), slot)
            obs, r, terminated, _, _ = self.env.step(int(a[0]))
            total += r
            steps += 1
            if terminated or steps >= self.skill_cap:
                break
            if skill.stop_function.should_stop(obs[None], np.array([steps]), slot)[0]:
                break
        self._obs = obs
        self._t += 1
        return obs, total, terminated, self._t >= HORIZON, {"low_level_steps": steps}


def make_sampler(suite: CoinGathererSuite, compiled: bool) -> HierarchySampler:
    return HierarchySampler(suite.make_vector_env(NUM_ENVS, 0), suite.skills(), HORIZON,
                            suite.skill_cap, seed=0, compiled=compiled)


def random_decide(rng: np.random.Generator, n_skills: int):
    def decide(observations, copies):
        return rng.integers(n_skills, size=len(copies)), {}
    return decide


def run_no_wait(sampler: HierarchySampler, rng) -> tuple[float, int, int, float]:
    """Seconds, high-level steps, low-level steps and slot use of one collect of 5,000 steps."""
    started = time.perf_counter()
    rollout = sampler.collect(N_STEPS, random_decide(rng, sampler.n_skills))
    seconds = time.perf_counter() - started
    sampler.pop_trajectories()
    sampler.pop_episode_stats()
    return seconds, rollout.actions.size, int(rollout.low_level_steps.sum()), rollout.slot_use


def run_lockstep(sampler: HierarchySampler, rng) -> tuple[float, int, int, float]:
    runner = sampler.runner
    ticks, busy = runner.ticks, runner.busy_slot_ticks
    low = 0
    started = time.perf_counter()
    for _ in range(N_STEPS):
        _, _, _, infos = sampler.step(rng.integers(sampler.n_skills, size=NUM_ENVS))
        low += sum(info["low_level_steps"] for info in infos)
    seconds = time.perf_counter() - started
    sampler.pop_trajectories()
    sampler.pop_episode_stats()
    use = (runner.busy_slot_ticks - busy) / max(1, (runner.ticks - ticks) * NUM_ENVS)
    return seconds, N_STEPS * NUM_ENVS, low, use


def run_naive(env: DummyVecEnv, rng, n_vec_steps: int) -> tuple[float, int, int, float]:
    low = 0
    started = time.perf_counter()
    for _ in range(n_vec_steps):
        _, _, _, infos = env.step(rng.integers(env.action_space.n, size=env.num_envs))
        low += sum(info["low_level_steps"] for info in infos)
    return time.perf_counter() - started, n_vec_steps * env.num_envs, low, 1.0


def run_raw(batch, rng, n_ticks: int) -> tuple[float, int, int, float]:
    actions = rng.integers(4, size=(n_ticks, batch.num_envs))
    started = time.perf_counter()
    for t in range(n_ticks):
        _, _, terminated = batch.step(actions[t])
        if terminated.any():
            batch.reset_at(np.flatnonzero(terminated))
    return time.perf_counter() - started, 0, n_ticks * batch.num_envs, 1.0


def whole_runs(out: Path) -> None:
    """``asa run`` at the paper's budget, one at a time; print wall time and the time split."""
    runs = [
        ("Coin-gatherer base", "coin_gatherer_base.yaml", []),
        ("Coin-gatherer ASA", "coin_gatherer.yaml", []),
        ("Maze-bot ASA", "maze_bot.yaml", []),
        ("Coin-gatherer HiPPO", "coin_gatherer_hippo.yaml", []),
    ]
    for label, spec, extra in runs:
        run_dir = out / spec.replace(".yaml", "")
        started = time.perf_counter()
        subprocess.run([sys.executable, "-m", "asa_plugin.cli", "run", str(ROOT / "examples" / spec),
                        "--out", str(run_dir), "--quiet", *extra], check=True)
        wall = time.perf_counter() - started
        timings = json.loads((run_dir / "timings.json").read_text())
        split = ", ".join(f"{k} {v:.0f} s" for k, v in timings.items())
        print(f"{label:22s} {wall:7.0f} s wall ({split})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--naive-steps", type=int, default=5,
                        help="vec steps of the naive loop per repeat (it is slow)")
    parser.add_argument("--iterations", type=int, default=3, help="TRPO iterations to time")
    parser.add_argument("--whole-runs", action="store_true",
                        help="also time whole asa runs at the paper budget (about 15 minutes)")
    args = parser.parse_args()
    suite = CoinGathererSuite()
    rng = np.random.default_rng(0)
    samplers = {
        "no-wait (compiled skills)": (make_sampler(suite, True), run_no_wait),
        "no-wait, ticked skills": (make_sampler(suite, False), run_no_wait),
        "lockstep, ticked (previous sampler)": (make_sampler(suite, False), run_lockstep),
    }
    naive = DummyVecEnv([lambda i=i: NaiveSkillEnv(suite, i) for i in range(NUM_ENVS)])
    naive.reset()
    batch = suite.make_vector_env(NUM_ENVS, 0)
    jobs = {name: (lambda s=s, f=f: f(s, rng)) for name, (s, f) in samplers.items()}
    jobs["naive DummyVecEnv, one env at a time"] = lambda: run_naive(naive, rng, args.naive_steps)
    jobs["raw CoinGathererVectorEnv, random actions"] = lambda: run_raw(batch, rng, 1000)
    for job in jobs.values():  # warm-up (numba compilation, first torch calls)
        job()
    results: dict[str, list] = {name: [] for name in jobs}
    for _ in range(args.repeats):  # interleaved: a load change hits every sampler alike
        for name, job in jobs.items():
            results[name].append(job())

    def rate(name: str, k: int) -> float:
        return statistics.median(r[k] / r[0] for r in results[name])

    print(f"Coin-gatherer (original skills), {NUM_ENVS} envs, horizon {HORIZON}, "
          f"{STEPS_PER_ITERATION} high-level steps per sample, random high level; median of "
          f"{args.repeats} interleaved repeats; load {os.getloadavg()[0]:.2f}")
    print(f"{'sampler':40s} {'high-level/s':>13s} {'low-level/s':>13s} {'slot use':>9s}")
    for name in jobs:
        hl = rate(name, 1)
        use = statistics.median(r[3] for r in results[name])
        print(f"{name:40s} {hl:13,.0f} {rate(name, 2):13,.0f} {use:9.0%}" if hl else
              f"{name:40s} {'-':>13s} {rate(name, 2):13,.0f} {'':>9s}")
    new = rate("no-wait (compiled skills)", 1)
    print(f"no-wait / naive (high-level steps/s):    {new / rate('naive DummyVecEnv, one env at a time', 1):6.1f}x"
          "  (target >= 20x)")
    print(f"no-wait / lockstep (high-level steps/s): {new / rate('lockstep, ticked (previous sampler)', 1):6.1f}x"
          "  (target >= 5x)")
    print(f"one sample of {STEPS_PER_ITERATION} high-level steps: {STEPS_PER_ITERATION / new:.3f} s "
          f"(no-wait) vs {STEPS_PER_ITERATION / rate('lockstep, ticked (previous sampler)', 1):.3f} s "
          "(lockstep)")

    from asa_plugin.adapters.options import OptionsAdapter

    adapter = OptionsAdapter(suite=suite, seed=0, steps_per_iteration=STEPS_PER_ITERATION,
                             num_envs=NUM_ENVS, horizon=HORIZON, gae_lambda=1.0)
    adapter.train_iteration()  # warm-up
    rows = [adapter.train_iteration() for _ in range(args.iterations)]
    sampling = statistics.median(r["time_sampling"] for r in rows)
    update = statistics.median(r["time_update"] for r in rows)
    print(f"options adapter, TRPO, one iteration: sampling {sampling:.3f} s + update {update:.3f} s "
          f"(median of {args.iterations}); 300 iterations ~ {300 * (sampling + update):.0f} s")
    if args.whole_runs:
        with tempfile.TemporaryDirectory() as tmp:
            whole_runs(Path(tmp))


if __name__ == "__main__":
    main()
