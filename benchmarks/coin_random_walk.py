"""How often do uniformly random primitive actions deliver a Coin-gatherer coin?

The exploration barrier a skill set learned from scratch (HiPPO) faces at the start: with
near-uniform skills, episodes are random walks. Prints, per episode length, the share of
episodes that deliver at least one coin and that pick at least one up.

    python benchmarks/coin_random_walk.py [--episodes 2000] [--lengths 500,1000,2000] [--seed 0]
"""

from __future__ import annotations

import argparse

import numpy as np

from asa_plugin.envs.coin_gatherer import N_ACTIONS, CoinGathererVectorEnv

HOLDING = 2  # observation index of the holding flag: [row, col, holding, picked_0..5]


def random_walks(episodes: int, length: int, seed: int) -> tuple[float, float]:
    """(share delivering >= 1 coin, share picking >= 1 coin) over ``episodes`` random walks."""
    batch = CoinGathererVectorEnv(episodes, seed=seed)
    batch.reset_at(np.arange(episodes))
    rng = np.random.default_rng(seed)
    delivered = np.zeros(episodes)
    picked = np.zeros(episodes, dtype=bool)
    for _ in range(length):
        obs, rewards, _ = batch.step(rng.integers(0, N_ACTIONS, episodes))
        delivered += rewards
        picked |= obs[:, HOLDING] > 0
    return float((delivered > 0).mean()), float(picked.mean())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--episodes", type=int, default=2000)
    parser.add_argument("--lengths", default="500,1000,2000", help="comma-separated step counts")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    print(f"{'steps':>6s} {'delivered >= 1':>15s} {'picked >= 1':>12s}  ({args.episodes} episodes)")
    for length in (int(x) for x in args.lengths.split(",")):
        delivered, picked = random_walks(args.episodes, length, args.seed)
        print(f"{length:6d} {delivered:15.2%} {picked:12.2%}", flush=True)


if __name__ == "__main__":
    main()
