"""The numbers an experiment's summary rests on: final scores over the last iterations, skill quality between the ideal and the bad reference, paired gains over common seeds with a sign-flip p-value."""

from __future__ import annotations

from typing import Any

import numpy as np


def same_code(a: list[str], b: list[str]) -> bool:
    """Whether two conditions' runs all ran on one and the same clean, recorded commit."""
    return (len(a) == 1 and a == b and "dirty" not in a[0] and a[0] not in ("unknown",
                                                                             "unrecorded"))


def seeds_in_common(seeds_of: dict[str, list[int]], conditions: Any) -> list[int]:
    """The seeds every one of ``conditions`` finished, in the first condition's order."""
    first, *rest = conditions
    return [s for s in seeds_of.get(first, []) if all(s in seeds_of.get(c, []) for c in rest)]


def skill_quality(asa: float, ideal: float, bad: float) -> float | None:
    """``(asa - bad) / (ideal - bad)``, or None where ideal and bad score the same."""
    if ideal == bad:
        return None
    return float((asa - bad) / (ideal - bad)) + 0.0  # + 0.0: no -0.0 in the summaries


def final_score(values: list[float] | np.ndarray, window: int) -> float:
    """The mean of the last ``window`` values that are not NaN (an iteration where no episode
    ended has none); NaN where none is, e.g. a metric this run's adapter does not log."""
    last = np.asarray(values[-window:], dtype=float)
    finite = last[~np.isnan(last)]
    return float(finite.mean()) if len(finite) else float("nan")


def gap_is_tiny(ideal: float, bad: float) -> bool:
    """Whether ideal and bad score within 1% of each other: a quality is then a ratio over ~0."""
    return bool(abs(ideal - bad) <= 0.01 * max(abs(ideal), abs(bad)))


def finals_on(finals: dict[str, Any], seeds_of: dict[str, list[int]], condition: str,
              seeds: list[int]) -> np.ndarray:
    """The per-seed entries of ``condition`` (final scores, or curves as rows) on ``seeds``, in
    that order."""
    return np.array([finals[condition][seeds_of[condition].index(s)] for s in seeds])


def sign_flip_p(differences: np.ndarray, exact_up_to: int = 16, samples: int = 100_000) -> float:
    """Two-sided p-value of the paired sign-flip (permutation) test of a zero mean difference:
    the share of the ``2**n`` ways to flip the signs of the per-seed ``differences`` whose mean
    is at least as far from 0 as the observed one. Exact up to ``exact_up_to`` seeds, beyond
    that estimated from ``samples`` sign patterns drawn with a fixed seed (same input, same p)."""
    d = np.asarray(differences, dtype=np.float64).reshape(-1)
    n = d.size
    if n == 0:
        return float("nan")
    if n <= exact_up_to:
        patterns = ((np.arange(2 ** n)[:, None] >> np.arange(n)) & 1) * 2 - 1
    else:
        patterns = np.random.default_rng(0).choice([-1, 1], size=(samples, n))
    flipped = np.abs(patterns @ d)
    observed = abs(d.sum())
    return float(np.mean(flipped >= observed - 1e-12 * max(1.0, observed)))


def paired_gain(condition: str, over: str, metrics: list[str],
                finals: dict[str, dict[str, list[float]]],
                seeds_of: dict[str, list[int]]) -> dict[str, Any]:
    """The gain of ``condition`` over ``over`` on the seeds both finished, per metric: the mean
    of the per-seed differences, the differences, on how many seeds ``condition`` scores higher
    and lower, and the seed spread (the mean of the two conditions' standard deviations over
    those seeds, as for the skill quality), with ``larger_than_spread`` = |gain| > spread;
    and the paired spread (the standard deviation of the per-seed differences: a seed that is
    hard for both conditions widens the first spread, not this one), with
    ``larger_than_paired_spread``. Both verdicts are None on one seed. ``sign_flip_p``: the
    two-sided p-value of the paired sign-flip test (:func:`sign_flip_p`; 1.0 on one seed)."""
    seeds = seeds_in_common(seeds_of, (condition, over))
    gain: dict[str, Any] = {"condition": condition, "over": over, "seeds": seeds}
    if not seeds:
        return gain
    for m in metrics:
        a, b = (finals_on(finals[m], seeds_of, k, seeds) for k in (condition, over))
        diff = a - b
        if np.isnan(diff).any():  # m is not logged by a run of either condition
            continue
        spread = float((np.std(a) + np.std(b)) / 2)
        paired = float(np.std(diff))
        several = len(seeds) > 1
        gain[m] = {"gain": float(diff.mean()), "per_seed": [float(x) for x in diff],
                   "higher": int((diff > 0).sum()), "lower": int((diff < 0).sum()),
                   "seed_spread": spread,
                   "larger_than_spread": bool(abs(diff.mean()) > spread) if several else None,
                   "paired_spread": paired,
                   "larger_than_paired_spread": bool(abs(diff.mean()) > paired) if several else None,
                   "sign_flip_p": sign_flip_p(diff)}
    return gain
