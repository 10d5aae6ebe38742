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
options-adapter TRPO iteration at the paper's budget (its split into sampling and update), with
today's update and sb3-contrib's side by side. With ``--whole-runs``: the CLI's start-up against
the commit before its imports were made lazy, Maze-bot's physics per agent step for both robots,
and the four whole ``asa run`` s at the paper's budget with their time split and the learner's
time per update, each with today's defaults and then with the code paths before the second speed
round (:data:`WHOLE_RUNS`: every one is still a spec field).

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
from asa_plugin.sampling.sampler import HierarchySampler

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


#: the learner and skill code paths the whole runs had before the second speed round (issue 27):
#: sb3-contrib's TRPO update (high level and skill factory), learned skills ticked one numpy
#: forward per low-level step, the wheeled Maze-bot robot; every one is still a spec field, so "today" and "before" run side by side
BEFORE_LEARNER = ["adapter.fisher=autograd", "adapter.fvp_sub_sampling=1",
                  "adapter.critic_fit=minibatch"]
BEFORE_SKILLS = ["skill_training.compiled_run=false", "skill_training.fisher=autograd",
                 "skill_training.fvp_sub_sampling=1", "skill_training.critic_fit=minibatch"]
WHOLE_RUNS = [  # label, spec, the --set of the code paths before, the target (s) of today's
    ("Coin-gatherer base", "coin_gatherer_base.yaml", BEFORE_LEARNER, 45),
    ("Coin-gatherer ASA", "coin_gatherer.yaml", BEFORE_LEARNER + BEFORE_SKILLS, 120),
    ("Maze-bot ASA", "maze_bot.yaml", BEFORE_LEARNER + BEFORE_SKILLS + ["env.robot=wheels"], 300),
    ("Coin-gatherer HiPPO", "coin_gatherer_hippo.yaml", [], 240),
]


def whole_run(spec: str, run_dir: Path, settings: list[str]) -> tuple[float, dict[str, float]]:
    """One ``asa run`` at the paper's budget in a fresh process: (wall seconds, time split)."""
    sets = [a for s in settings for a in ("--set", s)]
    started = time.perf_counter()
    subprocess.run([sys.executable, "-m", "asa_plugin.cli", "run", str(ROOT / "examples" / spec),
                    "--out", str(run_dir), "--quiet", *sets], check=True)
    wall = time.perf_counter() - started
    return wall, json.loads((run_dir / "timings.json").read_text())


def whole_runs(out: Path, before: bool = True, only: str | None = None) -> None:
    """``asa run`` at the paper's budget, one at a time: the four runs with today's defaults,
    then (if ``before``) those with code paths of this round again with the paths before it
    (the slowest last, so an interrupted benchmark still has every run of today): wall time,
    time split and the high-level learner's time per update (``learner_update`` / iterations)."""
    print(f"# whole runs at the paper budget, one at a time; load {os.getloadavg()[0]:.2f}")
    chosen = [run for run in WHOLE_RUNS
              if only is None or any(w.strip().lower() in run[0].lower() for w in only.split(","))]
    jobs = [(label, spec, "today", [], target) for label, spec, _, target in chosen]
    jobs += [(label, spec, "before", settings, target)
             for label, spec, settings, target in chosen if before and settings]
    for label, spec, which, extra, target in jobs:
        run_dir = out / f"{spec.replace('.yaml', '')}_{which}"
        wall, timings = whole_run(spec, run_dir, extra)
        iterations = len((run_dir / "metrics.csv").read_text().splitlines()) - 1
        split = ", ".join(f"{k} {v:.0f} s" for k, v in timings.items())
        per_update = timings.get("learner_update", 0.0) / max(iterations, 1)
        verdict = ((f"target <= {target} s: " + ("met" if wall <= target else "missed"))
                   if which == "today" else ", ".join(extra))
        print(f"{label:20s} {which:6s} {wall:6.0f} s wall, {per_update * 1e3:4.0f} ms per "
              f"update ({split}; load {os.getloadavg()[0]:.2f}; {verdict})", flush=True)
    for label, _, settings, _ in chosen:
        if not settings:
            print(f"{label:20s} no code path of this round applies (its defaults are the "
                  "earlier ones), so it runs once")


def maze_robot_costs() -> None:
    """Maze-bot's physics per agent step, both robots side by side (benchmarks/bench_maze_robot)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_maze_robot import cost_part

    cost = cost_part({"wheels": None, "planar": None}, num_envs=16, rounds=5)
    print("Maze-bot, CPU microseconds per copy and agent step (median of 5 interleaved rounds, "
          "16 copies; run_commands: a bundled skill's whole execution)")
    for robot in ("wheels", "planar"):
        sub = cost["substep"][robot]
        row = [cost["us"][(robot, how, label)] for how in ("step", "run_commands")
               for label in ("turn", "forward")]
        print(f"  {robot:7s} {sub['frame_skip']:2d} x {sub['timestep']:.3f} s substeps, mj_step "
              f"{sub['us']:5.1f} us; step turn {row[0]:6.1f}, forward {row[1]:6.1f}; "
              f"run_commands turn {row[2]:6.1f}, forward {row[3]:6.1f}")
    ratio = (cost["us"][("wheels", "step", "forward")] / cost["us"][("planar", "step", "forward")])
    print(f"  wheels / planar per agent step (forward): {ratio:.2f}x")


def cli_startup(repeats: int) -> None:
    """The CLI's start-up, today against the commit before this round (benchmarks/bench_cli)."""
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from bench_cli import bench_cli

    bench_cli(repeats=repeats, baseline=CLI_BASELINE)


#: the last commit before the CLI imported its heavy modules lazily
CLI_BASELINE = "798d3d0"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--naive-steps", type=int, default=5,
                        help="vec steps of the naive loop per repeat (it is slow)")
    parser.add_argument("--iterations", type=int, default=3, help="TRPO iterations to time")
    parser.add_argument("--whole-runs", action="store_true",
                        help="also time the four whole asa runs at the paper budget, today's "
                        "code paths and the earlier ones side by side (about 45 minutes), "
                        "Maze-bot's physics per step for both robots and the CLI start-up")
    parser.add_argument("--no-before", action="store_true",
                        help="with --whole-runs: only today's code paths")
    parser.add_argument("--only", default=None, metavar="LABELS",
                        help="with --whole-runs: only the runs whose label contains one of these "
                        "comma-separated words, e.g. 'base,Coin-gatherer ASA'")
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

    learners = {"today's defaults": {},
                "sb3-contrib's update (before)": {"fisher": "autograd", "fvp_sub_sampling": 1,
                                                  "critic_fit": "minibatch"}}
    adapters = {name: OptionsAdapter(suite=suite, seed=0, steps_per_iteration=STEPS_PER_ITERATION,
                                     num_envs=NUM_ENVS, horizon=HORIZON, gae_lambda=1.0, **options)
                for name, options in learners.items()}
    for adapter in adapters.values():
        adapter.train_iteration()  # warm-up
    rows: dict[str, list] = {name: [] for name in adapters}
    for _ in range(args.iterations):  # interleaved
        for name, adapter in adapters.items():
            rows[name].append(adapter.train_iteration())
    updates = {}
    for name in adapters:
        sampling = statistics.median(r["time_sampling"] for r in rows[name])
        updates[name] = statistics.median(r["time_update"] for r in rows[name])
        print(f"options adapter, TRPO, {name}, one iteration: sampling {sampling:.3f} s + update "
              f"{updates[name]:.3f} s (median of {args.iterations}); 300 iterations ~ "
              f"{300 * (sampling + updates[name]):.0f} s")
    before, today = updates["sb3-contrib's update (before)"], updates["today's defaults"]
    print(f"TRPO update, before / today: {before / today:.1f}x (target: today's <= 0.080 s)")
    if args.whole_runs:
        if args.only is None:  # --only: the chosen whole runs alone
            cli_startup(args.repeats)
            maze_robot_costs()
        with tempfile.TemporaryDirectory() as tmp:
            whole_runs(Path(tmp), before=not args.no_before, only=args.only)


if __name__ == "__main__":
    main()
