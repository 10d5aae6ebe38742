"""Adoption of an added skill by the high level, and retiring a skill it stopped using.

After ASA integrates a skill, the high level has to discover the new output unit: how soon it
does, and what the return does meanwhile, is what these numbers say.

* **share** ``s_t``: the fraction of the high level's decisions in iteration ``t``'s batch that
  chose the added skill (one share per added skill, logged as ``skill_usage`` events; their
  sum is the ``added_skill_share`` column of ``metrics.csv``, 0 before any addition).
* **final share** ``s_final``: the mean share over the last ``window`` iterations of the run.
* **adoption lag**: the iterations from the decision ``d`` until the share first reaches half of
  its final level, ``min{t - d : t > d, s_t >= s_final / 2}``; none when ``s_final`` is 0 (never
  adopted).
* **dip**: the largest drop of the return below its value at the decision within the next
  ``horizon`` iterations, ``max(0, R_d - min_{d < t <= d + horizon} R_t)``.

Retiring (``retire_unused`` in the spec, off by default): an added skill whose share stayed
below ``below_share`` for ``iterations`` consecutive iterations is masked in the high level's
output (the adapter's ``retire_skill``; the unit stays, so checkpoints keep their shape).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from statistics import fmean
from typing import Any

#: iterations averaged for the final share (as the run summary's "return at the end")
FINAL_WINDOW = 10

#: iterations after the decision in which the dip is looked for
DIP_HORIZON = 20


def decision_shares(batch: Any, indices: Sequence[int]) -> dict[int, float]:
    """The share of the batch's high-level decisions that chose each skill of ``indices``
    (0.0 for each when the batch has no decision)."""
    import numpy as np  # only here: the summaries read logs without numpy

    chosen = [t.skills for t in batch.trajectories if len(t)]
    skills = np.concatenate(chosen) if chosen else np.zeros(0, dtype=np.int64)
    if skills.size == 0:
        return {int(i): 0.0 for i in indices}
    counts = np.bincount(skills, minlength=max(indices, default=-1) + 1)
    return {int(i): float(counts[i]) / skills.size for i in indices}


def adoption(decision: int, iterations: Sequence[int], shares: Sequence[float],
             returns: Sequence[float], window: int = FINAL_WINDOW,
             horizon: int = DIP_HORIZON) -> dict[str, Any]:
    """Final share, adoption lag and dip of a skill added after iteration ``decision``.

    ``iterations``, ``shares`` and ``returns`` are aligned per iteration of the run (the share
    of the added skill, the return of the iteration's batch). Returns ``final_share``
    (``None`` without iterations after the decision), ``adoption_lag`` (``None`` if never
    adopted) and ``dip`` (``None`` if the return at the decision is unknown)."""
    after = [(t, s, r) for t, s, r in zip(iterations, shares, returns) if t > decision]
    at_decision = [r for t, r in zip(iterations, returns) if t == decision]
    result: dict[str, Any] = {"final_share": None, "adoption_lag": None, "dip": None}
    if not after:
        return result
    tail = [s for _, s, _ in after[-window:] if not math.isnan(s)]
    final = fmean(tail) if tail else float("nan")
    result["final_share"] = final
    if final > 0:
        result["adoption_lag"] = next(
            (t - decision for t, s, _ in after if s >= final / 2), None)
    if at_decision and not math.isnan(at_decision[0]):
        soon = [r for t, _, r in after if t <= decision + horizon and not math.isnan(r)]
        if soon:
            result["dip"] = max(0.0, float(at_decision[0]) - min(soon))
    return result


def skills_adoption(events: Sequence[dict[str, Any]],
                    rows: Sequence[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per added skill of a run (by name), from its ``events.jsonl`` records and its
    ``metrics.csv`` rows: the decision iteration, :func:`adoption`'s numbers on the
    ``skill_usage`` shares and ``avg_discounted_return``, and ``retired_at`` (None if never)."""
    returns = {int(r["iteration"]): float(r.get("avg_discounted_return", math.nan))
               for r in rows if isinstance(r.get("iteration"), (int, float))
               and math.isfinite(r["iteration"])}
    usage: dict[str, dict[int, float]] = {}
    retired: dict[str, int] = {}
    for e in events:
        if e.get("event") == "skill_usage" and isinstance(e.get("shares"), dict):
            for name, share in e["shares"].items():
                usage.setdefault(str(name), {})[int(e["iteration"])] = float(share)
        elif e.get("event") == "skill_retired":
            retired[str(e.get("name"))] = int(e["iteration"])
    result: dict[str, dict[str, Any]] = {}
    for e in events:
        if e.get("event") != "skill_added" or not isinstance(e.get("iteration"), int):
            continue
        name, decision = str(e.get("name")), int(e["iteration"])
        shares = usage.get(name, {})
        iterations = sorted(t for t in returns if t >= decision)
        numbers = adoption(decision, iterations, [shares.get(t, math.nan) for t in iterations],
                           [returns[t] for t in iterations])
        if not shares:  # a run written before skill_usage was logged: no shares to speak of
            numbers.update(final_share=None, adoption_lag=None)
        result[name] = {"iteration": decision, **numbers, "retired_at": retired.get(name)}
    return result
