"""Low-level steps per second of a learned 64x64 skill on Coin-gatherer: ticked vs compiled.

The skill is what ASA adds to Coin-gatherer with ``examples/coin_gatherer.yaml``: an SB3 MLP
policy 64x64 (tanh) at its initialisation moved by noise (the numbers of a trained one do not
change the cost), the time feature (horizon 800), ``skill_goal: {dims: changed}`` (phi ignores
the seven flags), an ``end_region`` stop (eps 0.1, ``t_max`` 150 = the skill cap) whose end
observations lie on the skill's own paths (step 20 of every third execution), so executions end
in the end region or at ``t_max``. Two settings, each side by side in one run, the median of
interleaved repeats:

1. ``skill only``: every copy of a ``CoinGathererVectorEnv`` (100) starts the skill from a
   random free tile (random flags), ``SkillRunner.begin`` and run until all have stopped, for
   10 sets of start states;
   ``compiled=False`` ticks it (one numpy forward, one masked ``env.step``, one
   ``EndRegion.should_stop`` per tick), ``compiled=True`` runs it in one
   ``CoinGathererVectorEnv.run_mlp_skill`` call;
2. ``hierarchy``: ``HierarchySampler.collect`` of 5,000 high-level steps (100 copies, horizon
   50) over the 17 original skills plus the learned one, a random high level that picks the
   learned skill half the time (the table skills run compiled on both sides).

Run: ``python benchmarks/bench_learned_skill.py [--repeats 3]`` (about a minute); :func:`measure` returns the
figures.
"""

from __future__ import annotations

import argparse
import os
import statistics
import time
from typing import Any

import numpy as np
import torch
from gymnasium import spaces
from stable_baselines3.common.policies import ActorCriticPolicy

from asa_plugin.envs.coin_gatherer import N_COINS, STATE_SIZE, CoinGathererVectorEnv, load_map
from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite
from asa_plugin.sampling.sampler import HierarchySampler
from asa_plugin.sampling.skill_runner import SkillRunner
from asa_plugin.training.normalization import RunningNormalizer
from asa_plugin.training.sb3 import LearnedSkill
from asa_plugin.training.skill_env import normalized_space, time_feature_space
from asa_plugin.training.stop_functions import EndRegion, FixedDuration

SKILL_CAP = 150
TIME_HORIZON = 800
NUM_ENVS = 100
HIGH_LEVEL_HORIZON = 50
STEPS_PER_ITERATION = 5000
BATCHES = 10  # 'skill only': executions from this many sets of num_envs start states


def random_states(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` valid states on random free tiles with random coin flags."""
    game_map = load_map()
    cells = rng.choice(game_map.free_cells(), size=n, replace=n > game_map.free_cells().size)
    states = np.zeros((n, STATE_SIZE), dtype=np.int64)
    states[:, 0], states[:, 1] = np.divmod(cells, game_map.cols)
    picked = rng.random((n, N_COINS)) < 0.5
    states[:, 3:-1] = picked
    states[:, 2] = ((rng.random(n) < 0.5) & picked.any(axis=1)) | picked.all(axis=1)
    states[:, -1] = states[:, 3:-1].sum(axis=1) - states[:, 2]
    return states


def env_at(states: np.ndarray, seed: int = 0) -> CoinGathererVectorEnv:
    env = CoinGathererVectorEnv(len(states), seed=seed)
    for i, state in enumerate(states):
        env.set_state(i, state)
    return env


def run_once(skill: LearnedSkill, batches: list[np.ndarray], compiled: bool) -> tuple[float, int]:
    """Seconds and low-level steps of executing ``skill`` once from every state of every batch
    (one env per batch, set up outside the timing)."""
    seconds, total = 0.0, 0
    for states in batches:
        env = env_at(states)
        slots = np.arange(len(states))
        runner = SkillRunner(env, [skill], SKILL_CAP, seed=0, compiled=compiled)
        runner.set_observations(slots, env.observations())
        started = time.perf_counter()
        runner.begin(slots, np.zeros(len(slots), dtype=np.int64))
        runner.run_until_stopped()
        _, steps, _, _ = runner.pop_finished()
        seconds += time.perf_counter() - started
        total += int(steps.sum())
    return seconds, total


def make_skill(seed: int = 0) -> LearnedSkill:
    """The learned skill of the module docstring."""
    env = CoinGathererVectorEnv(64, seed=seed)
    rng = np.random.default_rng(seed)
    seen = [env.observations()] + [env.step(rng.integers(4, size=64))[0] for _ in range(100)]
    flags = np.arange(env.observation_space.shape[0]) >= 2
    normalizer = RunningNormalizer.fit(np.concatenate(seen)).ignoring(flags)
    torch.manual_seed(seed)
    policy = ActorCriticPolicy(time_feature_space(normalized_space(env.observation_space)),
                               spaces.Discrete(4), lambda _: 3e-4, net_arch=[64, 64])
    with torch.no_grad():
        for parameter in policy.parameters():
            parameter.add_(0.3 * torch.randn_like(parameter))
    walker = LearnedSkill(policy, normalizer, FixedDuration(20), time_horizon=TIME_HORIZON)
    states = random_states(300, rng)
    ends_env = env_at(states)
    runner = SkillRunner(ends_env, [walker], SKILL_CAP, seed=0)
    runner.set_observations(np.arange(len(states)), ends_env.observations())
    runner.begin(np.arange(len(states)), np.zeros(len(states), dtype=np.int64))
    runner.run_until_stopped()
    stop = EndRegion(ends_env.observations()[::3], normalizer, eps=0.1, t_max=SKILL_CAP)
    return LearnedSkill(policy, normalizer, stop, time_horizon=TIME_HORIZON)


def collect_once(sampler: HierarchySampler,
                 rng: np.random.Generator) -> tuple[float, int, int]:
    """Seconds, low-level steps and the learned skill's low-level steps of one collect of
    5,000 high-level steps."""
    learned = sampler.n_skills - 1

    def decide(observations, copies):
        pick = rng.random(len(copies)) < 0.5
        return np.where(pick, learned, rng.integers(learned, size=len(copies))), {}

    started = time.perf_counter()
    rollout = sampler.collect(STEPS_PER_ITERATION // sampler.num_envs, decide)
    seconds = time.perf_counter() - started
    sampler.pop_trajectories()
    sampler.pop_episode_stats()
    learned_steps = int(rollout.low_level_steps[rollout.actions == learned].sum())
    return seconds, int(rollout.low_level_steps.sum()), learned_steps


def measure(repeats: int = 3, num_envs: int = NUM_ENVS, seed: int = 0) -> dict[str, Any]:
    """Low-level steps per second, ticked and compiled, for both settings, and the ratio
    compiled / ticked (the median of the repeats' ratios); medians of ``repeats`` interleaved
    repeats after one warm-up each."""
    skill = make_skill(seed)
    state_rng = np.random.default_rng(seed + 1)
    batches = [random_states(num_envs, state_rng) for _ in range(BATCHES)]
    suite = CoinGathererSuite()
    samplers = {}
    for compiled in (False, True):
        sampler = HierarchySampler(suite.make_vector_env(NUM_ENVS, seed), suite.skills(),
                                   HIGH_LEVEL_HORIZON, suite.skill_cap, seed=seed,
                                   compiled=compiled)
        sampler.add_skill(skill)
        samplers[compiled] = sampler
    rng = np.random.default_rng(seed)
    jobs = {
        ("skill only", False): lambda: run_once(skill, batches, False),
        ("skill only", True): lambda: run_once(skill, batches, True),
        ("hierarchy", False): lambda: collect_once(samplers[False], rng),
        ("hierarchy", True): lambda: collect_once(samplers[True], rng),
    }
    for job in jobs.values():  # warm-up: numba compilation or cache load, first calls
        job()
    results: dict[tuple[str, bool], list] = {key: [] for key in jobs}
    for _ in range(repeats):  # interleaved: a load change hits both sides alike
        for key, job in jobs.items():
            results[key].append(job())
    figures: dict[str, Any] = {"repeats": repeats, "num_envs": num_envs,
                               "load": os.getloadavg()[0]}
    for setting in ("skill only", "hierarchy"):
        for compiled in (False, True):
            rows = results[(setting, compiled)]
            rate = statistics.median(r[1] / r[0] for r in rows)
            figures[f"{setting}, {'compiled' if compiled else 'ticked'}"] = {
                "seconds": statistics.median(r[0] for r in rows),
                "low_level_steps": statistics.median(r[1] for r in rows),
                "low_level_steps_per_s": rate,
            }
        figures[f"{setting}, ratio"] = statistics.median(
            (c[1] / c[0]) / (t[1] / t[0])
            for t, c in zip(results[(setting, False)], results[(setting, True)]))
    hierarchy = results[("hierarchy", False)]
    figures["hierarchy, learned share of low-level steps"] = statistics.median(
        r[2] / r[1] for r in hierarchy)
    return figures


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=3, help="interleaved repeats per side")
    parser.add_argument("--num-envs", type=int, default=NUM_ENVS,
                        help="copies of the 'skill only' setting")
    args = parser.parse_args()
    figures = measure(args.repeats, args.num_envs)
    print(f"learned 64x64 skill on Coin-gatherer, median of {args.repeats} interleaved "
          f"repeats; load {figures['load']:.2f} (2 cores)")
    print(f"{'setting':34s} {'low-level/s':>13s} {'seconds':>9s} {'steps':>9s}")
    for setting in ("skill only", "hierarchy"):
        for side in ("ticked", "compiled"):
            row = figures[f"{setting}, {side}"]
            print(f"{setting + ', ' + side:34s} {row['low_level_steps_per_s']:13,.0f} "
                  f"{row['seconds']:9.3f} {row['low_level_steps']:9,.0f}")
        print(f"{setting + ', compiled / ticked':34s} {figures[setting + ', ratio']:13.2f}x")
    print(f"(hierarchy: the learned skill takes "
          f"{figures['hierarchy, learned share of low-level steps']:.0%} of the low-level steps)")


if __name__ == "__main__":
    main()
