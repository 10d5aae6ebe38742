"""``asa compare DIR CONDITION OVER``: the paired gain of one condition over another, read from
an aggregated experiment's ``summary.json``, for a comparison its experiment file does not
declare.

An experiment file that a pre-registration froze cannot gain a ``gains:`` entry after its runs;
this command answers "and X against Y?" from the final scores the aggregate already wrote, with
the same statistics (:func:`asa_plugin.experiment.statistics.paired_gain`), and says that the
answer is exploratory. It reads JSON only and writes nothing.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from asa_plugin.errors import AsaError
from asa_plugin.experiment.statistics import finals_on, paired_gain, same_code
from asa_plugin.plugins.registration import did_you_mean

SUMMARY = "summary.json"


class CompareError(AsaError):
    """An ``asa compare`` input problem: no summary, an unknown condition, metric or seed."""


def load_summary(directory: Path) -> dict[str, Any]:
    """The ``summary.json`` that ``asa experiment`` wrote into ``directory``."""
    path = Path(directory) / SUMMARY
    if not path.is_file():
        raise CompareError(
            f"{path} does not exist: {directory} is not an aggregated experiment folder. Write "
            f"its summary first with `asa experiment EXPERIMENT.yaml --out {directory} "
            "--aggregate-only`")
    try:
        summary = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as e:
        raise CompareError(f"{path}:{e.lineno}: not valid JSON ({e.msg}); re-write it with "
                           f"`asa experiment EXPERIMENT.yaml --out {directory} --aggregate-only`"
                           ) from None
    if not isinstance(summary, dict) or not isinstance(summary.get("conditions"), dict):
        raise CompareError(f"{path}: no `conditions` mapping; it was not written by "
                           "`asa experiment`")
    return summary


def _check_condition(summary: dict[str, Any], path: Path, name: str) -> None:
    conditions = summary["conditions"]
    if name not in conditions:
        raise CompareError(f"{path}: no condition {name!r}{did_you_mean(name, list(conditions))} "
                           f"(the conditions are {sorted(conditions)})")


def _metrics_of(summary: dict[str, Any], name: str) -> list[str]:
    """The metrics with final scores per seed that ``name`` has, in the summary's order."""
    return [m for m, v in summary["conditions"][name].items()
            if isinstance(v, dict) and "per_seed" in v and "seeds" in v]


def _finals(summary: dict[str, Any], path: Path, name: str, metric: str
            ) -> tuple[list[float], list[int]]:
    """``name``'s final scores on ``metric`` and their seeds (``name`` is a condition)."""
    entry = summary["conditions"][name].get(metric)
    if not isinstance(entry, dict) or "per_seed" not in entry or "seeds" not in entry:
        logged = _metrics_of(summary, name)
        raise CompareError(f"{path}: condition {name!r} has no metric {metric!r}"
                           f"{did_you_mean(metric, logged)} (it has {logged})")
    return [float(x) for x in entry["per_seed"]], [int(s) for s in entry["seeds"]]


def compare(directory: Path, condition: str, over: str, metrics: list[str] | None = None,
            seeds: list[int] | None = None) -> dict[str, Any]:
    """The paired gain of ``condition`` over ``over`` per metric (default: every metric of the
    experiment the two conditions both have), on ``seeds`` (default: every seed both finished),
    as :func:`paired_gain` returns it, with ``same_code`` and ``exploratory: True``."""
    path = Path(directory) / SUMMARY
    summary = load_summary(directory)
    for name in (condition, over):
        _check_condition(summary, path, name)
    if metrics is None:
        metrics = [m for m in _metrics_of(summary, condition) if m in _metrics_of(summary, over)]
    finals: dict[str, dict[str, list[float]]] = {}
    seeds_of: dict[str, list[int]] = {}
    for m in metrics:
        finals[m] = {}
        for name in (condition, over):
            values, run_seeds = _finals(summary, path, name, m)
            if seeds is not None:
                missing = [s for s in seeds if s not in run_seeds]
                if missing:
                    raise CompareError(
                        f"{path}: condition {name!r} has no finished run of seed(s) {missing} "
                        f"(it has {run_seeds}); leave them out of --seeds, or finish them and "
                        "aggregate again")
                values = [values[run_seeds.index(s)] for s in seeds]
                run_seeds = list(seeds)
            finals[m][name] = values
            seeds_of[name] = run_seeds
    gain = paired_gain(condition, over, metrics, finals, seeds_of)
    for m in metrics:  # the two means beside the gain, on the same seeds
        if m in gain:
            gain[m]["condition_mean"], gain[m]["over_mean"] = (
                float(finals_on(finals[m], seeds_of, k, gain["seeds"]).mean())
                for k in (condition, over))
    commits = [summary["conditions"].get(k, {}).get("commits", []) for k in (condition, over)]
    gain["same_code"] = same_code(*commits)
    gain["commits"] = {"condition": commits[0], "over": commits[1]}
    gain["exploratory"] = True
    return gain


def format_comparison(gain: dict[str, Any]) -> str:
    """A markdown table of :func:`compare`'s result, one row per metric it compared."""
    c, o = gain["condition"], gain["over"]
    seeds = gain["seeds"]
    title = (f"{c} over {o}, seeds {', '.join(map(str, seeds)) or 'none in common'} "
             "(exploratory: not a comparison of the experiment file):")
    lines = [title, "",
             f"| metric | {c} | {o} | gain | higher / lower | paired sign-flip p |",
             "| --- | --- | --- | --- | --- | --- |"]
    for m, g in gain.items():
        if not (isinstance(g, dict) and "gain" in g):  # seeds, commits, ...: not a metric
            continue
        lines.append(f"| {m} | {g['condition_mean']:.3f} | {g['over_mean']:.3f} | "
                     f"{g['gain']:+.3f} | {g['higher']} / {g['lower']} | "
                     f"{g['sign_flip_p']:.3f} |")
    if not gain["same_code"]:
        sides = {k: ", ".join(v) or "none" for k, v in gain["commits"].items()}
        lines += ["", (f"The two sides did not all run on one recorded commit ({c}: "
                       f"{sides['condition']}; {o}: {sides['over']}): the gain mixes code "
                       "changes with the method's.")]
    return "\n".join(lines)
