"""Benchmark: ``detect`` (numpy-backed trie) against a plain-dict counting baseline.

One batch of 5,000 high-level steps over 20 skills (100 trajectories of 50 steps, a random
policy with a planted sequence). Both analyses do the whole job (counting, null counts,
f-scores, filters, ranking, start/end observations and states of every candidate), are
checked to give the same candidates, and are timed side by side in one run; the script prints
median times over ``--repeats`` runs and their ratio.

``python benchmarks/bench_detection.py [--repeats 9] [--seed 0]``
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections import defaultdict

import numpy as np

from asa_plugin.contracts.records import Batch, Candidate, Trajectory
from asa_plugin.detection.candidates import detect
from asa_plugin.detection.trie import null_count, skill_probabilities

N_SKILLS = 20
N_TRAJECTORIES = 100
STEPS_PER_TRAJECTORY = 50
PLANTED = (3, 14, 7)


def make_batch(seed: int) -> Batch:
    """5,000 random high-level steps over 20 skills with a planted sequence, states as ints."""
    rng = np.random.default_rng(seed)
    trajectories = []
    for j in range(N_TRAJECTORIES):
        skills: list[int] = []
        while len(skills) < STEPS_PER_TRAJECTORY:
            if STEPS_PER_TRAJECTORY - len(skills) >= len(PLANTED) and rng.random() < 0.05:
                skills.extend(PLANTED)
            else:
                skills.append(int(rng.integers(N_SKILLS)))
        observations = rng.normal(size=(len(skills) + 1, 4))
        states = [(j, t) for t in range(len(skills) + 1)]
        trajectories.append(Trajectory.from_arrays(skills, observations, states))
    return Batch(trajectories=trajectories, n_skills=N_SKILLS)


def detect_dict_baseline(
    batch: Batch,
    min_length: int = 2,
    max_length: int = 5,
    min_count: int = 10,
    min_f_score: float = 2.0,
) -> list[Candidate]:
    """The same analysis with a dict of tuples -> occurrence lists (no trie, no numpy)."""
    occurrences: dict[tuple[int, ...], list[tuple[int, int]]] = defaultdict(list)
    skill_lists = [t.skills.tolist() for t in batch.trajectories]
    for j, skills in enumerate(skill_lists):
        for m in range(min_length, max_length + 1):
            for t in range(len(skills) - m + 1):
                occurrences[tuple(skills[t : t + m])].append((j, t))
    p = skill_probabilities(batch, batch.n_skills).tolist()
    lengths = [len(s) for s in skill_lists]
    scored = []
    for seq, occ in occurrences.items():
        if len(occ) < min_count:
            continue
        null = null_count(len(seq), lengths, [p[k] for k in seq])
        f_score = len(occ) / null
        if f_score >= min_f_score:
            scored.append((-f_score, -len(occ), -len(seq), seq, null))
    scored.sort()
    observations = [t.observations for t in batch.trajectories]
    states = [t.states for t in batch.trajectories]
    candidates = []
    for neg_f, neg_count, _, seq, null in scored:
        occ = sorted(occurrences[seq])
        m = len(seq)
        candidates.append(
            Candidate(
                skills=seq,
                count=-neg_count,
                null_count=null,
                f_score=-neg_f,
                start_observations=np.array([observations[j][t] for j, t in occ]),
                end_observations=np.array([observations[j][t + m] for j, t in occ]),
                start_states=[states[j][t] for j, t in occ],
                end_states=[states[j][t + m] for j, t in occ],
            )
        )
    return candidates


def same_candidates(a: list[Candidate], b: list[Candidate]) -> bool:
    """Same sequences in the same order with the same counts, scores, observations, states."""
    return len(a) == len(b) and all(
        x.skills == y.skills
        and x.count == y.count
        and math.isclose(x.f_score, y.f_score, rel_tol=1e-12)
        and np.array_equal(x.start_observations, y.start_observations)
        and np.array_equal(x.end_observations, y.end_observations)
        and x.start_states == y.start_states
        and x.end_states == y.end_states
        for x, y in zip(a, b)
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=9, help="timed runs per method (>= 7)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    if args.repeats < 7:
        parser.error(f"--repeats {args.repeats} is too few for a stable median; use >= 7")

    batch = make_batch(args.seed)
    trie_result, dict_result = detect(batch), detect_dict_baseline(batch)
    if not same_candidates(trie_result, dict_result):
        raise SystemExit("trie and dict baseline disagree: detection has a bug")
    times: dict[str, list[float]] = {"trie": [], "dict": []}
    for _ in range(args.repeats):  # interleaved so both see the same machine state
        for name, fn in (("trie", detect), ("dict", detect_dict_baseline)):
            start = time.perf_counter()
            fn(batch)
            times[name].append(time.perf_counter() - start)
    trie_ms = 1e3 * statistics.median(times["trie"])
    dict_ms = 1e3 * statistics.median(times["dict"])
    print(
        f"batch: {batch.n_steps} high-level steps, {batch.n_skills} skills, "
        f"{len(batch.trajectories)} trajectories; {len(trie_result)} candidates, "
        f"top {list(trie_result[0].skills)} (f={trie_result[0].f_score:.1f})"
    )
    print(f"detect (trie)       median {trie_ms:8.2f} ms over {args.repeats} runs")
    print(f"dict-of-tuples      median {dict_ms:8.2f} ms over {args.repeats} runs")
    print(f"ratio dict / trie   {dict_ms / trie_ms:8.2f}x")


if __name__ == "__main__":
    main()
