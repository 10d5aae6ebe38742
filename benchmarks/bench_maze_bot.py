"""Maze-bot throughput: single env vs MazeBotVectorEnv strategies (loop, threads, rollout).

Prints agent steps/s, physics steps/s and the ratio of each batch strategy to the plain loop,
for one agent step per call (``step``, random wheel commands) and for whole skill-length
commands per call (``run_commands``, forward 5 / turn 3 agent steps).
Run: ``python benchmarks/bench_maze_bot.py [--num-envs 32] [--steps 100] [--repeats 3]``.
Numbers on a shared machine are noisy; the best of ``--repeats`` runs is reported.
"""

from __future__ import annotations

import argparse
import os
import time

import numpy as np

from asa_plugin.envs.maze_bot import DEFAULT_FRAME_SKIP, MazeBotEnv, MazeBotVectorEnv


def bench_single(steps: int, seed: int) -> float:
    env = MazeBotEnv()
    env.reset(seed=seed)
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, 2))
    start = time.perf_counter()
    for a in actions:
        if env.step(a)[2]:
            env.reset()
    return steps / (time.perf_counter() - start)


def bench_batch(strategy: str, num_envs: int, steps: int, seed: int, threads: int) -> float:
    batch = MazeBotVectorEnv(num_envs, seed=seed, strategy=strategy, num_threads=threads)
    actions = np.random.default_rng(seed).uniform(-1, 1, (steps, num_envs, 2))
    batch.step(actions[0])  # warm-up (thread pool / rollout pool creation)
    start = time.perf_counter()
    for a in actions:
        _, _, terminated = batch.step(a)
        if terminated.any():
            batch.reset_at(np.flatnonzero(terminated))
    rate = num_envs * steps / (time.perf_counter() - start)
    batch.close()
    return rate


def bench_commands(strategy: str, num_envs: int, calls: int, seed: int, threads: int) -> float:
    batch = MazeBotVectorEnv(num_envs, seed=seed, strategy=strategy, num_threads=threads)
    rng = np.random.default_rng(seed)
    slots = np.arange(num_envs)
    commands = np.array([[1.0, 1.0], [-1.0, 1.0], [1.0, -1.0], [-1.0, -1.0]])
    lengths = np.array([5, 3, 3, 5])
    picks = rng.integers(4, size=(calls, num_envs))
    batch.run_commands(slots, commands[picks[0]], lengths[picks[0]])  # warm-up
    start = time.perf_counter()
    done = 0
    for pick in picks:
        steps, _, terminated = batch.run_commands(slots, commands[pick], lengths[pick])
        done += int(steps.sum())
        if terminated.any():
            batch.reset_at(np.flatnonzero(terminated))
    rate = done / (time.perf_counter() - start)
    batch.close()
    return rate


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--num-envs", type=int, default=32)
    parser.add_argument("--steps", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=os.cpu_count() or 1)
    args = parser.parse_args()
    fs = DEFAULT_FRAME_SKIP
    print(f"frame_skip={fs}, num_envs={args.num_envs}, threads={args.threads}, "
          f"cpus={os.cpu_count()}")
    single = max(bench_single(args.steps * 4, r) for r in range(args.repeats))
    print(f"{'single env':>16}: {single:9.0f} agent steps/s  {single * fs:10.0f} physics steps/s")
    rates = {}
    for strategy in ("loop", "threads", "rollout"):
        rates[strategy] = max(
            bench_batch(strategy, args.num_envs, args.steps, r, args.threads)
            for r in range(args.repeats)
        )
        print(f"{'batch ' + strategy:>16}: {rates[strategy]:9.0f} agent steps/s  "
              f"{rates[strategy] * fs:10.0f} physics steps/s  "
              f"x{rates[strategy] / rates['loop']:.2f} vs loop, x{rates[strategy] / single:.2f} "
              "vs single")
    for strategy in ("loop", "threads", "rollout"):
        rate = max(
            bench_commands(strategy, args.num_envs, max(args.steps // 4, 1), r, args.threads)
            for r in range(args.repeats)
        )
        print(f"{'commands ' + strategy:>16}: {rate:9.0f} agent steps/s  {rate * fs:10.0f} "
              f"physics steps/s  x{rate / rates['loop']:.2f} vs batch loop")


if __name__ == "__main__":
    main()
