"""Benchmark: primitive steps per second of the single Coin-gatherer env vs the numpy batch.

Both run uniformly random actions (drawn up front, seeded) with auto-reset on termination
(rare for random play). The batch counts copy-steps (``num_envs`` per ``step`` call). A third
line times whole skill executions in the batch: the 17 skills in lockstep, as the
hierarchical sampler runs them (act, step, stop function per tick).

``python benchmarks/bench_coin_gatherer.py [--steps 200000] [--num-envs 64] [--repeats 3]``
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from asa_plugin.envs.coin_gatherer import CoinGathererEnv, CoinGathererVectorEnv
from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite


def single_env_rate(steps: int, seed: int) -> float:
    """Primitive steps per second of one ``CoinGathererEnv``."""
    env = CoinGathererEnv()
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).integers(4, size=steps).tolist()
    start = time.perf_counter()
    for a in actions:
        _, _, terminated, _, _ = env.step(a)
        if terminated:
            env.reset()
    return steps / (time.perf_counter() - start)


def batch_rate(steps: int, num_envs: int, seed: int) -> float:
    """Copy-steps per second of a ``CoinGathererVectorEnv`` of ``num_envs`` copies."""
    batch = CoinGathererVectorEnv(num_envs, seed=seed)
    ticks = max(1, steps // num_envs)
    actions = np.random.default_rng(seed).integers(4, size=(ticks, num_envs))
    start = time.perf_counter()
    for t in range(ticks):
        _, _, terminated = batch.step(actions[t])
        if terminated.any():
            batch.reset_at(np.flatnonzero(terminated))
    return ticks * num_envs / (time.perf_counter() - start)


def skill_execution_rate(steps: int, num_envs: int, seed: int, cap: int = 150) -> float:
    """Primitive copy-steps per second while every copy executes a random one of the 17 skills."""
    suite = CoinGathererSuite()
    skills = suite.skills()
    batch = suite.make_vector_env(num_envs, seed=seed)
    rng = np.random.default_rng(seed)
    for k, skill in enumerate(skills):
        skill.reset(num_envs, np.random.default_rng([seed, k]))
    slots = np.arange(num_envs)
    low_actions = np.zeros(num_envs, dtype=np.int64)
    done = 0
    start = time.perf_counter()
    while done < steps:
        chosen = rng.integers(len(skills), size=num_envs)
        obs = batch.observations()
        groups = [(k, slots[chosen == k]) for k in np.unique(chosen)]
        for k, group in groups:
            skills[k].begin(group, obs[group])
        running = np.ones(num_envs, dtype=bool)
        count = np.zeros(num_envs, dtype=np.int64)
        ended = np.zeros(num_envs, dtype=bool)
        while running.any():
            for k, group in groups:
                live = group[running[group]]
                if live.size:
                    low_actions[live] = skills[k].act(obs[live], count[live], live)
            obs, _, terminated = batch.step(low_actions, running)
            count += running
            ended |= terminated
            stop = terminated | (count >= cap)
            for k, group in groups:
                ask = group[running[group] & ~stop[group]]
                if ask.size:
                    stop[ask] |= skills[k].stop_function.should_stop(obs[ask], count[ask], ask)
            running &= ~stop
        done += int(count.sum())
        if ended.any():
            batch.reset_at(np.flatnonzero(ended))
    return done / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=200_000, help="primitive steps per run")
    parser.add_argument("--num-envs", type=int, default=64, help="copies in the batch")
    parser.add_argument("--repeats", type=int, default=3, help="runs per measurement (median)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()

    def median(fn, *a) -> float:
        return statistics.median(fn(*a, args.seed + r) for r in range(args.repeats))

    single = median(single_env_rate, args.steps)
    batched = median(batch_rate, args.steps, args.num_envs)
    skills = median(skill_execution_rate, args.steps, args.num_envs)
    print(f"single CoinGathererEnv:          {single:12,.0f} steps/s")
    print(f"CoinGathererVectorEnv (N={args.num_envs:>3}):      {batched:12,.0f} copy-steps/s")
    print(f"17 skills in lockstep (N={args.num_envs:>3}):  {skills:12,.0f} copy-steps/s")
    print(f"ratio batch / single:            {batched / single:12.1f}x")
    print(f"ratio skills-in-batch / single:  {skills / single:12.1f}x")


if __name__ == "__main__":
    main()
