"""Throughput of skill training: SkillLearningVecEnv + TRPO vs DummyVecEnv over SkillLearningEnv.

Both sides run the same skill-learning MDP and the same TRPO (MLP 64x64, the factory's
hyperparameters); only the vector env differs. Measured: low-level steps per second of

* ``env``: the vector env alone under uniformly random actions (the sampling overhead);
* ``train``: ``iterations`` full TRPO iterations (rollout + update), as the skill factory runs.

and the ratio batched / DummyVecEnv, on the grid walker of tests/test_skill_env.py and on the
Coin-gatherer (when envs/coin_gatherer.py is present). The last line per env extrapolates the
paper's budget (300 iterations x 20,000 steps).

    python benchmarks/bench_skill_training.py [--iterations 3] [--steps 20000] [--num-envs 16]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import torch
from stable_baselines3.common.vec_env import DummyVecEnv

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from asa_plugin.training.normalization import RunningNormalizer
from asa_plugin.training.rewards import HypercubeReward
from asa_plugin.training.sb3 import SB3SkillFactory
from asa_plugin.training.skill_env import SkillLearningEnv, SkillLearningVecEnv

PAPER_STEPS = 300 * 20000


def grid_task(num_envs: int, seed: int):
    """Grid walker (tests/test_skill_env.py) on a 20x20 grid: random start -> 6 steps later."""
    from test_skill_env import GridWalkerBatch, GridWalkerEnv

    size = 20

    def make_batch(n):
        return GridWalkerBatch(n, seed=seed, size=size, slip=0.1)

    def make_single():
        return GridWalkerEnv(size=size, slip=0.1)

    return make_batch, make_single, *_random_walk_pairs(make_batch(64), 4, 6, seed)


def coin_task(num_envs: int, seed: int):
    """Coin-gatherer: start tiles -> 20 random steps later."""
    from asa_plugin.envs.coin_gatherer import CoinGathererEnv, CoinGathererVectorEnv

    def make_batch(n):
        return CoinGathererVectorEnv(n, seed=seed)

    return make_batch, CoinGathererEnv, *_random_walk_pairs(make_batch(64), 4, 20, seed)


def _random_walk_pairs(batch, n_actions: int, length: int, seed: int):
    """(start_states, end_observations, normalizer) from random walks in ``batch``."""
    rng = np.random.default_rng(seed)
    batch.reset_at(np.arange(batch.num_envs))
    starts = [batch.get_state(i) for i in range(batch.num_envs)]
    seen = [batch.observations()]
    for _ in range(length):
        obs, _, _ = batch.step(rng.integers(n_actions, size=batch.num_envs))
        seen.append(obs)
    ends = np.asarray(seen[-1], dtype=np.float64)
    return starts, ends, RunningNormalizer.fit(np.concatenate(seen))


def env_rate(venv, steps: int, seed: int) -> float:
    """Low-level steps/s of ``venv`` under random actions."""
    venv.seed(seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    n = venv.num_envs
    ticks = max(1, steps // n)
    actions = rng.integers(venv.action_space.n, size=(ticks, n))
    t0 = time.perf_counter()
    for a in actions:
        venv.step(a)
    return ticks * n / (time.perf_counter() - t0)


def train_rate(factory: SB3SkillFactory, venv, seed: int) -> float:
    """Low-level steps/s of ``iterations`` TRPO iterations on ``venv``."""
    p = factory.params
    model = factory.build_model(venv, seed)
    total = p.iterations * model.n_steps * venv.num_envs
    t0 = time.perf_counter()
    model.learn(total_timesteps=total, log_interval=None)
    return total / (time.perf_counter() - t0)


def run(name: str, task, args) -> None:
    make_batch, make_single, starts, ends, normalizer = task(args.num_envs, args.seed)
    reward = HypercubeReward(0.1)
    factory = SB3SkillFactory(iterations=args.iterations, steps_per_iteration=args.steps,
                              num_envs=args.num_envs, horizon=args.horizon)

    def batched():
        return SkillLearningVecEnv(make_batch(args.num_envs), starts, ends, reward, normalizer,
                                   args.horizon, seed=args.seed)

    def dummy():
        return DummyVecEnv([
            lambda: SkillLearningEnv(make_single(), starts, ends, reward, normalizer,
                                     args.horizon)
            for _ in range(args.num_envs)
        ])

    print(f"\n== {name}: {len(starts)} start/end pairs, num_envs={args.num_envs}, "
          f"horizon={args.horizon}")
    rates = {}
    for kind, build in (("SkillLearningVecEnv", batched), ("DummyVecEnv", dummy)):
        rates[kind, "env"] = env_rate(build(), args.steps, args.seed)
        rates[kind, "train"] = train_rate(factory, build(), args.seed)
        print(f"{kind:>20}: env {rates[kind, 'env']:>10,.0f} steps/s   "
              f"env+TRPO {rates[kind, 'train']:>8,.0f} steps/s")
    for what in ("env", "train"):
        ratio = rates["SkillLearningVecEnv", what] / rates["DummyVecEnv", what]
        print(f"{'ratio batched/dummy':>20}: {what:<5} x{ratio:.2f}")
    hours = PAPER_STEPS / rates["SkillLearningVecEnv", "train"] / 3600
    print(f"{'paper budget':>20}: 300 x 20,000 steps with SkillLearningVecEnv+TRPO "
          f"~ {hours:.2f} h")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=3)
    parser.add_argument("--steps", type=int, default=20000, help="steps per iteration")
    parser.add_argument("--num-envs", type=int, default=16)
    parser.add_argument("--horizon", type=int, default=800)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--env", choices=["grid", "coin", "all"], default="all")
    args = parser.parse_args()
    torch.set_num_threads(1)  # what the factory does while training (torch_threads=1)
    print(f"torch {torch.__version__}, 1 intra-op thread; {args.iterations} iterations x "
          f"{args.steps} steps")
    if args.env in ("grid", "all"):
        run("grid walker 20x20", grid_task, args)
    if args.env in ("coin", "all"):
        try:
            import asa_plugin.envs.coin_gatherer  # noqa: F401
        except ImportError as exc:
            print(f"\n== coin gatherer skipped: {exc}")
        else:
            run("Coin-gatherer", coin_task, args)


if __name__ == "__main__":
    main()
