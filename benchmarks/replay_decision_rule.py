"""When would a decision rule have added a skill? Replayed on a finished base run's log.

A base run (``decision_rule: {kind: never}``) still runs the detector and logs every iteration's
top candidates in ``events.jsonl``; with the same seed it is the same run as its ASA twin up to
the ASA run's decision, so the first decision of any rule replayed on that log is exactly the
one the rule would have made. After that the runs part (the ASA run has a new skill), so only
the first decision is reported.

    python benchmarks/replay_decision_rule.py RUN_DIR [RUN_DIR ...] [--window 1 3] [--deadline 75]
        [--min-return 0.5] [--max-entropy 0.6 0.7]

``--max-entropy`` replays the rule's own guard ``decision_rule.max_policy_entropy`` on the
run's logged ``policy_entropy`` column (runs made since the column exists). ``--min-return`` replays a hypothetical guard that is not part of the library's rules: no
decision before the run's average discounted return has once reached that value. Sequences
are printed with the suite's skill names where the run's spec can build its env.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from asa_plugin.contracts.records import Candidate
from asa_plugin.detection.decision import FScoreJumpRule
from asa_plugin.experiment.aggregate import SuiteSkillNames
from asa_plugin.run.plotting import read_metrics


def logged_tops(run_dir: Path) -> dict[int, dict | None]:
    """Each iteration's top candidate summary (None where the detector had no candidate)."""
    tops: dict[int, dict | None] = {}
    with open(run_dir / "events.jsonl", encoding="utf-8") as f:
        for line in f:
            event = json.loads(line)
            if event.get("event") == "candidates":
                tops[int(event["iteration"])] = event["top"][0] if event["top"] else None
    return tops


def first_decision(tops: dict[int, dict | None], returns: list[float], *, factor: float,
                   window: int, deadline: float | None, min_return: float | None,
                   entropies: list[float] | None = None,
                   max_entropy: float | None = None) -> int | None:
    """The first iteration at which FScoreJumpRule (with its entropy guard ``max_entropy``
    on the logged ``entropies``, and the optional return guard) adds a skill."""
    rule = FScoreJumpRule(factor=factor, window=window, deadline=deadline,
                          max_policy_entropy=max_entropy)
    rule.set_run_length(len(returns))
    empty = np.zeros((0, 1))
    for iteration in range(len(returns)):
        top = tops.get(iteration)
        candidates = [] if top is None else [Candidate(tuple(top["skills"]), int(top["count"]),
                                                       float(top["null_count"]), float(top["f_score"]),
                                                       empty, empty)]
        if max_entropy is not None:
            rule.observe({"policy_entropy": entropies[iteration]})
        if min_return is not None and max(returns[: iteration + 1]) < min_return:
            rule.decide(iteration, candidates, n_added=1)  # records the f-score, cannot add
            continue
        if rule.decide(iteration, candidates, n_added=0) is not None:
            return iteration
    return None


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dirs", nargs="+", type=Path)
    parser.add_argument("--factor", type=float, default=1.5)
    parser.add_argument("--window", type=int, nargs="+", default=[1])
    parser.add_argument("--deadline", type=float, default=None,
                        help="as decision_rule.deadline (a share < 1 or an iteration)")
    parser.add_argument("--min-return", type=float, nargs="+", default=[None])
    parser.add_argument("--max-entropy", type=float, nargs="+", default=[None],
                        help="as decision_rule.max_policy_entropy (needs a policy_entropy column)")
    args = parser.parse_args()
    suite_names = SuiteSkillNames()
    for run_dir in args.run_dirs:
        tops = logged_tops(run_dir)
        metrics = read_metrics(run_dir / "metrics.csv")
        returns = list(metrics["avg_discounted_return"])
        entropies = list(metrics["policy_entropy"]) if "policy_entropy" in metrics else None
        names = suite_names(run_dir)
        print(f"{run_dir} ({len(returns)} iterations, final return {np.mean(returns[-10:]):.3f})")
        for window in args.window:
            for min_return, max_entropy in [(r, e) for r in args.min_return for e in args.max_entropy]:
                if max_entropy is not None and entropies is None:
                    raise SystemExit(f"{run_dir}/metrics.csv has no policy_entropy column "
                                     "(an older run); leave out --max-entropy for it")
                it = first_decision(tops, returns, factor=args.factor, window=window,
                                    deadline=args.deadline, min_return=min_return,
                                    entropies=entropies, max_entropy=max_entropy)
                label = (f"window {window}" + ("" if min_return is None else f", min return {min_return:g}")
                         + ("" if max_entropy is None else f", max entropy {max_entropy:g}"))
                if it is None:
                    print(f"  {label:28s} no decision")
                    continue
                top = tops[it]
                seq = [names[i] if names and i < len(names) else str(i) for i in top["skills"]]
                then = "" if entropies is None else f"  entropy {entropies[it]:.3f}"
                print(f"  {label:28s} iteration {it:3d}  return then {returns[it]:6.3f}{then}  "
                      f"f-score {top['f_score']:6.2f}  [{', '.join(seq)}]")


if __name__ == "__main__":
    main()
