"""Exact search over the high-level choices of Coin-gatherer with a deterministic skill set.

The env and its table skills are deterministic, so the best a high level can do is a question
of graph search: a *high-level state* is ``(tile, holding, picked flags)`` and each skill is an
edge to the state where its execution ends (with the coins delivered on the way). Every edge is
computed by executing the skill in a :class:`~asa_plugin.envs.coin_gatherer.CoinGathererVectorEnv`
(its compiled ``run``), so the search uses exactly the dynamics the agent trains on.

* :func:`explore` builds the graph reachable from the start tiles within a number of decisions;
* :func:`fewest_decisions` answers "how many high-level steps at least, to deliver all 6 coins";
* :func:`optimal_discounted_return` is the best expected ``sum_t gamma^t R_t`` over the horizon
  from a uniformly random start tile (backward induction on the graph): the ceiling of the
  paper's metric for a skill set.

Run ``python -m asa_plugin.envs.coin_gatherer_search`` for both skill sets' figures.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from asa_plugin.envs.coin_gatherer import N_COINS, CoinGathererVectorEnv, load_map


def _encode(cell: np.ndarray, holding: np.ndarray, picked: np.ndarray) -> np.ndarray:
    bits = (picked.astype(np.int64) << np.arange(N_COINS)).sum(axis=1)
    return (cell.astype(np.int64) << (N_COINS + 1)) | (holding.astype(np.int64) << N_COINS) | bits


def _decode(codes: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    codes = np.asarray(codes, dtype=np.int64)
    cell = codes >> (N_COINS + 1)
    holding = (codes >> N_COINS) & 1
    picked = (codes[:, None] >> np.arange(N_COINS)) & 1
    return cell, holding.astype(bool), picked.astype(bool)


@dataclass
class SkillGraph:
    """High-level states (codes) and, per state and skill, the edge a skill execution takes.

    ``next_index[s, k]`` is the index of the resulting state (-1 where that state was not
    expanded), ``reward[s, k]`` the coins delivered on the way, ``terminated[s, k]`` whether the
    last coin was delivered; ``starts`` are the indices of the start states.
    """

    codes: np.ndarray
    next_index: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    starts: np.ndarray
    depth: np.ndarray  # fewest decisions from a start state to each state


def _execute(skills, codes: np.ndarray, skill_cap: int) -> tuple[np.ndarray, ...]:
    """Run every skill from every state ``codes``; returns (next codes, rewards, terminated),
    each ``(len(codes), n_skills)``."""
    m, k = len(codes), len(skills)
    batch = CoinGathererVectorEnv(m * k, seed=0)
    cell, holding, picked = _decode(codes)
    batch.cell[:] = np.tile(cell, k)
    batch.holding[:] = np.tile(holding, k)
    batch.picked[:] = np.tile(picked, (k, 1))
    batch.delivered[:] = batch.picked.sum(axis=1) - batch.holding
    obs = batch.observations()
    rewards = np.zeros((m, k))
    terminated = np.zeros((m, k), dtype=bool)
    for j, skill in enumerate(skills):
        slots = np.arange(j * m, (j + 1) * m)
        skill.reset(m * k, np.random.default_rng(0))
        skill.begin(slots, obs[slots])
        result = skill.run(batch, slots, skill_cap)
        if result is None:
            raise TypeError(
                f"skill {skill.name!r} cannot run to its end in one call; the exact search "
                "needs deterministic table skills (the Coin-gatherer suite's own)"
            )
        _, rewards[:, j], terminated[:, j] = result
    next_codes = _encode(batch.cell, batch.holding, batch.picked).reshape(k, m).T
    return next_codes, rewards, terminated


def explore(skills, max_depth: int, skill_cap: int = 150) -> SkillGraph:
    """The graph of states reachable from the start tiles in at most ``max_depth`` decisions."""
    game_map = load_map()
    n_start = len(game_map.start_cells)
    start_codes = _encode(game_map.start_cells, np.zeros(n_start, dtype=bool),
                          np.zeros((n_start, N_COINS), dtype=bool))
    layers_codes = [start_codes]  # states in order of discovery (first layer: the starts)
    layers_depth = [np.zeros(n_start, dtype=np.int64)]
    seen = np.sort(start_codes)
    expanded, nexts, rewards, terms = [], [], [], []
    frontier = start_codes
    for d in range(max_depth):
        if not frontier.size:
            break
        nxt, rew, term = _execute(skills, frontier, skill_cap)
        expanded.append(frontier)
        nexts.append(nxt)
        rewards.append(rew)
        terms.append(term)
        candidates = np.unique(nxt)
        new = candidates[~np.isin(candidates, seen, assume_unique=True)]
        layers_codes.append(new)
        layers_depth.append(np.full(new.size, d + 1, dtype=np.int64))
        seen = np.union1d(seen, new)
        # terminal states (all coins delivered) need no expansion
        terminal = np.unique(nxt[term])
        frontier = new[~np.isin(new, terminal)]
    codes = np.concatenate(layers_codes)
    order = np.argsort(codes)

    def index_of(values: np.ndarray) -> np.ndarray:
        return order[np.searchsorted(codes[order], values)]

    n, k = len(codes), len(skills)
    next_index = np.full((n, k), -1, dtype=np.int64)
    reward = np.zeros((n, k))
    terminated = np.zeros((n, k), dtype=bool)
    for frontier, nxt, rew, term in zip(expanded, nexts, rewards, terms):
        rows = index_of(frontier)
        next_index[rows] = index_of(nxt.reshape(-1)).reshape(nxt.shape)
        reward[rows], terminated[rows] = rew, term
    return SkillGraph(codes, next_index, reward, terminated, np.arange(n_start),
                      np.concatenate(layers_depth))


def fewest_decisions(graph: SkillGraph) -> np.ndarray:
    """Per start tile, the fewest high-level steps that deliver all 6 coins (-1: not within
    the explored depth)."""
    n = len(graph.codes)
    # steps[s]: fewest decisions from s to termination, by backward relaxation over the depth
    inf = np.iinfo(np.int64).max // 4
    steps = np.full(n, inf, dtype=np.int64)
    expanded = graph.next_index[:, 0] >= 0
    for _ in range(int(graph.depth.max()) + 1):
        via = np.where(graph.terminated, 1,
                       np.where(graph.next_index >= 0, 1 + steps[np.maximum(graph.next_index, 0)],
                                inf))
        best = np.where(expanded, via.min(axis=1), inf)
        if np.array_equal(best, steps):
            break
        steps = best
    out = steps[graph.starts]
    return np.where(out >= inf, -1, out)


def optimal_discounted_return(graph: SkillGraph, horizon: int, gamma: float) -> float:
    """Best expected discounted return over ``horizon`` decisions from a uniform start tile."""
    value = np.zeros(len(graph.codes))
    known = graph.next_index >= 0
    for _ in range(horizon):
        future = np.where(graph.terminated | ~known, 0.0, value[np.maximum(graph.next_index, 0)])
        q = np.where(known, graph.reward + gamma * future, -np.inf)
        value = np.where(known.any(axis=1), q.max(axis=1), 0.0)
    return float(value[graph.starts].mean())


def main() -> None:  # pragma: no cover - a report script
    from asa_plugin.envs.coin_gatherer_suite import CoinGathererSuite

    for kind in ("original", "shortest_path"):
        suite = CoinGathererSuite(skills=kind)
        for label, skills in (("suite", suite.skills()),
                              ("suite + ideal", suite.skills() + [suite.reference_skills()["ideal"]])):
            graph = explore(skills, max_depth=50, skill_cap=suite.skill_cap)
            fewest = fewest_decisions(graph)
            best = optimal_discounted_return(graph, horizon=50, gamma=0.99)
            print(f"{kind:13s} {label:14s} states {len(graph.codes):7d}  fewest decisions to "
                  f"deliver 6: min {fewest.min()} median {int(np.median(fewest))} max "
                  f"{fewest.max()}  optimal discounted return (horizon 50, gamma 0.99): {best:.3f}")


if __name__ == "__main__":  # pragma: no cover
    main()
