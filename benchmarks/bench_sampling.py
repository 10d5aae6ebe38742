"""Sampling speed of the hierarchy on Coin-gatherer, and the projected time of a paper-size run.

Measured in one run (median of repeats) and printed with ratios:

1. ``HierarchicalVecEnv`` (lockstep skills over ``CoinGathererBatch``), random high-level
   policy: high-level and low-level steps per second (with and without state recording);
2. the raw ``CoinGathererBatch`` with random primitive actions: low-level steps per second;
3. the naive way: SB3 ``DummyVecEnv`` over a gymnasium wrapper that runs the chosen skill on
   one ``CoinGathererEnv`` step by step in Python;
4. a few ``options``-adapter TRPO iterations at the paper's budget (5,000 high-level steps per
   iteration), and the projected time of 300 of them.

Run: ``python benchmarks/bench_sampling.py [--repeats 5] [--iterations 3]``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
from stable_baselines3.common.vec_env import DummyVecEnv

from asa_plugin.vec_env import HierarchicalVecEnv
from asa_plugin.adapters.options import OptionsAdapter
from asa_plugin.envs.coin_gatherer_skills import CoinGathererSuite

NUM_ENVS = 50
HORIZON = 50
STEPS_PER_ITERATION = 5000
PAPER_ITERATIONS = 300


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
            if skill.stop_function.batch(obs[None], np.array([steps]), slot)[0]:
                break
        self._obs = obs
        self._t += 1
        return obs, total, terminated, self._t >= HORIZON, {"low_level_steps": steps}


def sample_hierarchical(vec_env, n_vec_steps: int, rng) -> tuple[float, int, int]:
    """Seconds, high-level steps and low-level steps of ``n_vec_steps`` random steps."""
    n_skills = vec_env.action_space.n
    low = 0
    started = time.perf_counter()
    for _ in range(n_vec_steps):
        _, _, _, infos = vec_env.step(rng.integers(n_skills, size=vec_env.num_envs))
        low += sum(info["low_level_steps"] for info in infos)
    seconds = time.perf_counter() - started
    vec_env.pop_trajectories()
    vec_env.pop_episode_stats()
    return seconds, n_vec_steps * vec_env.num_envs, low


def sample_raw(batch, n_ticks: int, rng) -> tuple[float, int]:
    actions = rng.integers(4, size=(n_ticks, batch.num_envs))
    started = time.perf_counter()
    for t in range(n_ticks):
        _, _, terminated = batch.step(actions[t])
        if terminated.any():
            batch.reset_at(np.flatnonzero(terminated))
    return time.perf_counter() - started, n_ticks * batch.num_envs


def median_rates(runs: list[tuple]) -> tuple[float, ...]:
    """Median over repeats of (count / seconds) for every count of a run."""
    return tuple(statistics.median(r[k] / r[0] for r in runs) for k in range(1, len(runs[0])))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--iterations", type=int, default=3, help="TRPO iterations to time")
    parser.add_argument("--naive-steps", type=int, default=20, help="vec steps of the naive loop")
    args = parser.parse_args()
    suite = CoinGathererSuite()
    rng = np.random.default_rng(0)
    n_vec_steps = STEPS_PER_ITERATION // NUM_ENVS

    hier = {}
    for record in (True, False):
        env = HierarchicalVecEnv(
            suite.make_batched(NUM_ENVS, 0), suite.skills(), HORIZON, suite.skill_cap, seed=0,
            record_states=record,
        )
        env.reset()
        hier[record] = env
    batch = suite.make_batched(NUM_ENVS, 0)
    naive_env = DummyVecEnv([lambda i=i: NaiveSkillEnv(suite, i) for i in range(NUM_ENVS)])
    naive_env.reset()
    sample_naive = _naive_sampler(naive_env, rng)
    samplers = {
        "hier_states": lambda n: sample_hierarchical(hier[True], n, rng),
        "hier_no_states": lambda n: sample_hierarchical(hier[False], n, rng),
        "raw": lambda n: sample_raw(batch, 20 * n, rng),
        "naive": lambda n: sample_naive(max(1, n * args.naive_steps // n_vec_steps)),
    }
    for sample in samplers.values():  # warm-up
        sample(2)
    # interleaved repeats: a load change on a shared machine hits every sampler alike
    runs: dict[str, list] = {name: [] for name in samplers}
    for _ in range(args.repeats):
        for name, sample in samplers.items():
            runs[name].append(sample(n_vec_steps))
    rates = {name: median_rates(r) for name, r in runs.items()}

    print(f"Coin-gatherer, {NUM_ENVS} envs, {len(suite.skills())} skills, skill_cap "
          f"{suite.skill_cap}, random high-level policy, median of {args.repeats} interleaved "
          "repeats")
    hier_hl, hier_ll = rates["hier_states"]
    naive_hl, naive_ll = rates["naive"]
    raw = rates["raw"][0]
    print(f"{'sampler':46s} {'high-level/s':>13s} {'low-level/s':>13s}")
    print(f"{'HierarchicalVecEnv (record_states=True)':46s} {hier_hl:13,.0f} {hier_ll:13,.0f}")
    print(f"{'HierarchicalVecEnv (record_states=False)':46s} {rates['hier_no_states'][0]:13,.0f} "
          f"{rates['hier_no_states'][1]:13,.0f}")
    print(f"{'CoinGathererBatch, random primitive actions':46s} {'-':>13s} {raw:13,.0f}")
    print(f"{'naive DummyVecEnv, one env at a time':46s} {naive_hl:13,.0f} {naive_ll:13,.0f}")
    print(f"ratio hierarchical / naive (high-level steps/s): {hier_hl / naive_hl:.2f}x")
    print(f"ratio hierarchical / raw batch (low-level steps/s): {hier_ll / raw:.3f}")
    print(f"one iteration of {STEPS_PER_ITERATION} high-level steps samples in "
          f"{STEPS_PER_ITERATION / hier_hl:.2f} s (hierarchical) vs "
          f"{STEPS_PER_ITERATION / naive_hl:.2f} s (naive)")

    print("lockstep scaling (record_states=True): the per-tick cost is mostly per running skill,")
    print("so more env copies share it (num_envs is an adapter parameter)")
    for num_envs in (25, 50, 100, 200):
        env = HierarchicalVecEnv(
            suite.make_batched(num_envs, 0), suite.skills(), HORIZON, suite.skill_cap, seed=0
        )
        env.reset()
        n_steps = max(STEPS_PER_ITERATION // num_envs // 2, 5)
        ticks = _count_ticks(env.batched_env)
        runs = [sample_hierarchical(env, n_steps, rng) for _ in range(args.repeats)]
        hl, ll = median_rates(runs)
        per_step = ticks[0] / (args.repeats * n_steps)
        print(f"  num_envs {num_envs:4d}: {hl:9,.0f} high-level/s {ll:11,.0f} low-level/s, "
              f"{per_step:5.1f} ticks per high-level step, lockstep use "
              f"{ll / hl / per_step:.0%}")

    adapter = OptionsAdapter(suite=suite, seed=0, steps_per_iteration=STEPS_PER_ITERATION)
    adapter.train_iteration()  # warm-up (first torch calls)
    times, cpu_times = [], []
    for _ in range(args.iterations):
        started, cpu_started = time.perf_counter(), time.process_time()
        metrics = adapter.train_iteration()
        times.append(time.perf_counter() - started)
        cpu_times.append(time.process_time() - cpu_started)
    per_iteration = statistics.median(times)
    per_iteration_cpu = statistics.median(cpu_times)
    print(f"options adapter (TRPO, {NUM_ENVS} envs, {STEPS_PER_ITERATION} high-level steps): "
          f"{per_iteration:.2f} s wall / {per_iteration_cpu:.2f} s CPU per iteration (median of "
          f"{args.iterations}), {metrics['low_level_steps']:.0f} low-level steps, avg_return "
          f"{metrics['avg_return']:.2f}")
    for label, seconds in (("wall", per_iteration), ("CPU", per_iteration_cpu)):
        projected = seconds * PAPER_ITERATIONS
        print(f"projected high-level training of {PAPER_ITERATIONS} iterations ({label}): "
              f"{projected:.0f} s = {projected / 60:.1f} min "
              f"(target for the whole run incl. skill training: 10 min)")


def _count_ticks(batch) -> list[int]:
    """Wrap ``batch.step`` to count ticks (batched env steps); returns the live counter."""
    counter = [0]
    step = batch.step

    def counting_step(actions, mask=None):
        counter[0] += 1
        return step(actions, mask)

    batch.step = counting_step
    return counter


def _naive_sampler(vec_env, rng):
    def sample(n_vec_steps: int) -> tuple[float, int, int]:
        low = 0
        started = time.perf_counter()
        for _ in range(n_vec_steps):
            actions = rng.integers(vec_env.action_space.n, size=vec_env.num_envs)
            _, _, _, infos = vec_env.step(actions)
            low += sum(info["low_level_steps"] for info in infos)
        return time.perf_counter() - started, n_vec_steps * vec_env.num_envs, low

    return sample


if __name__ == "__main__":
    main()
