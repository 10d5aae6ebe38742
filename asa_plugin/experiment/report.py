"""An experiment's summary written for people (``summary.md``): the comparisons first, one row each, the gains table, the hypotheses' answers, the skills added, a warning when the references' gap is too small to measure skill quality."""

from __future__ import annotations

from typing import Any

import numpy as np

from asa_plugin.experiment.statistics import (
    gap_is_tiny,
)
from asa_plugin.run.adoption import DIP_HORIZON, FINAL_WINDOW


def _gains_markdown(gains: list[dict[str, Any]], metric: str) -> list[str]:
    """One line per gain, on ``metric`` (summary.json has every metric)."""
    lines = []
    for g in gains:
        if not g["seeds"]:
            lines += ["", f"Gain of {g['condition']} over {g['over']}: no seed has finished both."]
            continue
        x, n = g[metric], len(g["seeds"])
        per_seed = " / ".join(f"{d:+.3f}" for d in x["per_seed"])
        if x["larger_than_spread"] is None:
            verdict = "one seed, no spread to compare with"
        else:
            verdict = (f"{'larger' if x['larger_than_spread'] else 'not larger'} than the seed "
                       f"spread {x['seed_spread']:.3f} of the scores, "
                       f"{'larger' if x['larger_than_paired_spread'] else 'not larger'} than the "
                       f"spread {x['paired_spread']:.3f} of the differences; paired sign-flip "
                       f"test p = {x['sign_flip_p']:.3f}")
        line = (f"Gain of {g['condition']} over {g['over']}, seed by seed (seeds "
                f"{', '.join(map(str, g['seeds']))}): {metric} {x['gain']:+.3f} (per seed "
                f"{per_seed}; higher on {x['higher']}, lower on {x['lower']} of {n}; {verdict})")
        if g.get("same_code") is False:
            sides = g.get("commits", {})
            line += (" **The two sides did not all run on one clean commit** ("
                     f"{g['condition']}: {', '.join(sides.get('condition', [])) or '?'}; "
                     f"{g['over']}: {', '.join(sides.get('over', [])) or '?'}).")
        lines += ["", line]
    return lines


def _hypotheses_markdown(hypotheses: list[dict[str, Any]]) -> list[str]:
    """The pre-registered hypotheses with their answers."""
    if not hypotheses:
        return []
    intro = ("Pre-registered hypotheses (X beats Y: mean paired difference > 0 and two-sided "
             "sign-flip p < alpha, over all the listed seeds):")
    lines = ["", intro, "",
             "| hypothesis | comparison | metric | seeds | gain | higher / lower | p | answer |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for h in hypotheses:
        seeds = ", ".join(map(str, h["seeds"]))
        if h["held"] is None:
            verdict = (f"not yet: seeds {', '.join(map(str, h['missing_seeds']))} unfinished"
                       if h["missing_seeds"] else "no data")
            cells = ["", "", ""]
        else:
            verdict = "**held**" if h["held"] else "**not held**"
            cells = [f"{h['gain']:+.3f}", f"{h['higher']} / {h['lower']}", f"{h['p']:.4f}"]
        if h.get("same_code") is False:
            verdict += " (sides not on one clean commit)"
        lines.append(f"| {h['name']} | {h['condition']} over {h['over']} | {h['metric']} | "
                     f"{seeds} | " + " | ".join(cells) + f" | {verdict} |")
    return lines


def seed_ranges(seeds: list[int]) -> str:
    """``[0, 1, 2, 5, 7, 8]`` as ``"0-2, 5, 7-8"``."""
    parts: list[str] = []
    start = previous = None
    for s in sorted(seeds):
        if previous is not None and s == previous + 1:
            previous = s
            continue
        if start is not None:
            parts.append(f"{start}" if start == previous else f"{start}-{previous}")
        start = previous = s
    if start is not None:
        parts.append(f"{start}" if start == previous else f"{start}-{previous}")
    return ", ".join(parts)


def _common_means(g: dict[str, Any], conditions: dict[str, Any], metric: str) -> list[float]:
    """Both sides' means of ``metric`` on the seeds the gain ``g`` was taken on."""
    means = []
    for k in (g["condition"], g["over"]):
        entry = conditions.get(k, {}).get(metric, {})
        values = dict(zip(entry.get("seeds", []), entry.get("per_seed", [])))
        means.append(float(np.mean([values[s] for s in g["seeds"]])))
    return means


def _comparisons_table(gains: list[dict[str, Any]], conditions: dict[str, Any],
                       metrics: list[str]) -> list[str]:
    """The file's comparisons, one row each, every metric side by side: condition vs over on
    the seeds both finished, the gain, seeds higher / lower, the sign-flip p."""
    rows = []
    for g in gains:
        if not g["seeds"]:
            continue
        cells = []
        for m in metrics:
            x = g.get(m)
            if x is None:
                cells.append("")
                continue
            a, b = _common_means(g, conditions, m)
            cells.append(f"{a:.3f} vs {b:.3f}: {x['gain']:+.3f}, {x['higher']} / {x['lower']}, "
                         f"p {x['sign_flip_p']:.3f}")
        rows.append(f"| {g['condition']} over {g['over']} | {seed_ranges(g['seeds'])} | "
                    + " | ".join(cells) + " |")
    if not rows:
        return []
    intro = ("Each comparison in one row (mean of the condition vs the other on the seeds both "
             "finished: gain, seeds higher / lower, paired sign-flip p):")
    return [intro, "",
            "| comparison | seeds | " + " | ".join(metrics) + " |",
            "| --- | --- | " + " | ".join("---" for _ in metrics) + " |", *rows, ""]


def _gains_table(gains: list[dict[str, Any]], conditions: dict[str, Any],
                 metrics: list[str]) -> list[str]:
    """Every gain on every metric: both sides' means on the common seeds, the gain, seeds
    higher / lower, the sign-flip p."""
    rows = []
    for g in gains:
        for m in metrics:
            x = g.get(m)
            if not g["seeds"] or x is None:
                continue
            n = len(g["seeds"])
            means = _common_means(g, conditions, m)
            rows.append(f"| {g['condition']} over {g['over']} | {m} | {n} | {means[0]:.3f} | "
                        f"{means[1]:.3f} | {x['gain']:+.3f} | {x['higher']} / {x['lower']} | "
                        f"{x['sign_flip_p']:.3f} |")
    if not rows:
        return []
    return ["", "Paired gains on every metric (means on the seeds both finished):", "",
            "| comparison | metric | seeds | condition | over | gain | higher / lower | p |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |", *rows]


def _skills_added_markdown(added: list[dict[str, Any]]) -> list[str]:
    if not added:
        return []
    intro = ("Skills added (sequence: skill names as the run logged them or as its env suite "
             "names them, else indices; "
             "success: the kept skill's training success rate, i.e. keep_best's restored "
             "iteration or else the last one / its replay; adoption: share of decisions at the "
             "end, lag and dip as in the adoption table below):")
    lines = ["", intro, "",
             ("| condition | seed | iteration | skill | sequence | count | f-score | success | "
              "adoption |"),
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for a in added:
        sequence = a["skill_names"] or a["skills"]
        success = " / ".join(f"{100 * x:.1f}%" for x in (a["training_success_rate"],
                                                         a["replay_success_rate"]) if x is not None)
        f_score = f"{a['f_score']:.2f}" if a["f_score"] is not None else ""
        lines.append(f"| {a['condition']} | {a['seed']} | {a['iteration']} | {a['name']} | "
                     f"{', '.join(map(str, sequence)) if sequence else a['source']} | "
                     f"{a['count'] if a['count'] is not None else ''} | {f_score} | {success} | "
                     f"{_adoption_cell(a)} |")
    return lines


def _gap_warning(gap: dict[str, float], conditions: dict[str, Any], ideal: str, bad: str,
                 metric: str) -> str:
    """Why a skill quality is not meaningful, if it is not: the ideal-bad gap is below the seed
    spread, or within 1% of the scores themselves (a ratio over ~0)."""
    if abs(gap["ideal_minus_bad"]) < gap["seed_spread"]:
        return "; the gap is below the seed spread, so this quality is not meaningful"
    means = [conditions.get(k, {}).get(metric, {}).get("mean", 0.0) for k in (ideal, bad)]
    if gap_is_tiny(*means):
        return "; ideal and bad score within 1% of each other, so this quality is not meaningful"
    return ""


def summary_markdown(summary: dict[str, Any], metrics: list[str]) -> str:
    """A markdown table of the final scores (mean and per seed) and the skill quality."""
    window = summary["final_window"]
    lo, hi = summary.get("band", [25.0, 75.0])
    band_name = f"{lo:g}-{hi:g} percentile over seeds"
    lines = _comparisons_table(summary.get("gains", []), summary["conditions"], metrics)
    lines += [
        (f"Final scores of `{summary['experiment']}`: mean over the last {window} iterations "
         "of each run, then over seeds."),
        "",
        "| condition | " + " | ".join(metrics) + f" | {band_name} ({metrics[0]}) | "
        f"per seed ({metrics[0]}) | wall time (s, median) |",
        "| --- | " + " | ".join("---" for _ in metrics) + " | --- | --- | --- |",
    ]
    code_lines: list[str] = []
    for name, scores in summary["conditions"].items():
        if commits := scores.get("commits"):
            code_lines.append(f"{name}: {', '.join(commits)}")
        cells = [f"{scores[m]['mean']:.3f}" if m in scores else "" for m in metrics]
        first = scores.get(metrics[0], {})
        band = " to ".join(f"{x:.3f}" for x in first.get("band", []))
        per_seed = " / ".join(f"{x:.3f}" for x in first.get("per_seed", []))
        wall = scores.get("wall_time_s_median")
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {band} | {per_seed} | "
                     + (f"{wall:.0f}" if wall is not None else "") + " |")
    if code_lines:
        lines += ["", "Code each condition ran on (the git commits its runs recorded; "
                  "`unrecorded`: runs from before commits were recorded): " + "; ".join(code_lines) + "."]
    by_condition = summary.get("skill_quality_by_condition") or (
        {"asa": summary["skill_quality"]} if summary.get("skill_quality") else {}
    )
    for name, quality in by_condition.items():
        if quality:
            # every metric the trio has scores in, in the experiment's order; None where ideal
            # and bad scored the same, so the ratio is undefined: said, not left out
            scores = {m: quality[m] for m in metrics if m in quality}
            seeds = ", ".join(str(s) for s in quality.get("seeds", []))
            ideal, bad = quality.get("ideal", "ideal"), quality.get("bad", "bad")
            parts = []
            for m, q in scores.items():
                if q is None:
                    parts.append(f"{m} n/m ({ideal} and {bad} scored the same)")
                    continue
                gap = quality.get(f"{m}_gap", {})
                note = ""
                if gap:
                    note = (f" (ideal - bad = {gap['ideal_minus_bad']:.3f}, seed spread "
                            f"{gap['seed_spread']:.3f}"
                            + _gap_warning(gap, summary["conditions"], ideal, bad, m) + ")")
                parts.append(f"{m} {100 * q:.1f}%{note}")
            per_seed = quality.get(f"{metrics[0]}_per_seed")
            seed_note = ""
            if per_seed:
                tiny = quality.get(f"{metrics[0]}_per_seed_tiny_gap") or [False] * len(per_seed)
                cells = ["-" if x is None else "n/m" if t else f"{100 * x:.0f}%"
                         for x, t in zip(per_seed, tiny)]
                seed_note = f"; per seed ({metrics[0]}) " + " / ".join(cells)
                if any(c == "n/m" for c in cells):
                    seed_note += " (n/m: ideal and bad within 1% of each other on that seed)"
            lines += ["", f"Skill quality ({name} - {bad}) / ({ideal} - {bad}), seeds {seeds}: "
                      + ", ".join(parts) + seed_note]
    lines += _hypotheses_markdown(summary.get("hypotheses", []))
    lines += _gains_table(summary.get("gains", []), summary["conditions"], metrics)
    lines += _gains_markdown(summary.get("gains", []), metrics[0])
    lines += _skills_added_markdown(summary.get("skills_added", []))
    lines += _adoption_markdown(summary.get("adoption", {}))
    return "\n".join(lines) + "\n"


def _adoption_cell(a: dict[str, Any]) -> str:
    if a.get("final_share") is None:
        return ""
    parts = [f"{100 * a['final_share']:.1f}%",
             "lag -" if a.get("adoption_lag") is None else f"lag {a['adoption_lag']}"]
    if a.get("dip") is not None:
        parts.append(f"dip {a['dip']:.3f}")
    if a.get("retired_at") is not None:
        parts.append(f"retired at {a['retired_at']}")
    return ", ".join(parts)


def _adoption_markdown(adoption: dict[str, dict[str, Any]]) -> list[str]:
    if not adoption:
        return []
    intro = ("Adoption of the first added skill per run (share: of the high level's decisions "
             f"over the last {FINAL_WINDOW} iterations; lag: iterations after the decision until "
             "the share first reached half of that, median over the runs that adopted it; dip: "
             "the largest drop of avg_discounted_return below its value at the decision within "
             f"{DIP_HORIZON} iterations, mean; asa_plugin.run.adoption):")
    header = ("| condition | runs | share (mean) | lag (median) | never adopted | dip (mean) | "
              "retired |")
    lines = ["", intro, "", header, "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, a in adoption.items():
        lag = "" if a["adoption_lag_median"] is None else f"{a['adoption_lag_median']:g}"
        dip = "" if a["dip_mean"] is None else f"{a['dip_mean']:.3f}"
        lines.append(f"| {name} | {a['n_runs']} | {100 * a['final_share_mean']:.1f}% | {lag} | "
                     f"{a['never_adopted']} | {dip} | {a['retired']} |")
    return lines
