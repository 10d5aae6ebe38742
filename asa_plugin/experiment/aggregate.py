"""The results of an experiment, from its finished runs: what ``asa experiment`` writes.

:func:`aggregate` reads every finished run of an experiment (``OUTPUT/runs/CONDITION/seedS``)
and writes ``aggregate.csv`` (every metric row of every run), ``summary.csv`` / ``summary.json``
/ ``summary.md`` (final scores: the mean over the last ``final_window`` iterations of each run,
then over seeds; the skill quality ``(asa - bad) / (ideal - bad)`` of each quality trio, on the
mean and seed by seed, with its denominator against the seed spread (a seed whose ideal and bad
score within 1% of each other is marked); the paired gains of ``gains:``, seed by seed, against
the seed spread) and the plots (mean over seeds with a percentile band, one per metric and per
``figures:`` subset). Each condition's code commit(s) come from its runs' ``provenance.json``;
a gain whose two sides ran on different code says so.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from asa_plugin.contracts.protocols import skill_names
from asa_plugin.experiment.grid import (
    ExperimentSpec,
    condition_seeds,
    condition_seeds_by_name,
    is_finished,
    quality_trios,
    run_dir_of,
)
from asa_plugin.run.plotting import plot_conditions, read_metrics, skill_added_events
from asa_plugin.run.provenance import run_commits
from asa_plugin.storage.files import atomic_write_text
from asa_plugin.storage.names import name_in


def aggregate(exp: ExperimentSpec) -> dict[str, Any]:
    """Write aggregate.csv, summary.csv, summary.json and the plots from finished runs."""
    out = Path(exp.output_dir)
    # the plots' files, checked to lie in the output folder before anything is written
    pngs: dict[Any, Path] = {m: name_in(out, m, f"metric {m!r}", ".png") for m in exp.metrics}
    pngs.update({(fig.name, m): name_in(out, f"{fig.name}_{m}", f"figure {fig.name!r}", ".png")
                 for fig in exp.figures for m in exp.metrics})
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    curves: dict[str, dict[str, list[np.ndarray]]] = {m: {} for m in exp.metrics}
    finals: dict[str, dict[str, list[float]]] = {m: {} for m in exp.metrics}
    wall: dict[str, list[float]] = {}
    seeds_of: dict[str, list[int]] = {}  # the seeds of each condition's finished runs, in order
    added: list[dict[str, Any]] = []  # every skill a finished run added
    commits_of: dict[str, list[str]] = {}  # the code commits of each condition's finished runs
    decisions_of: dict[str, dict[int, list[int]]] = {}  # condition -> seed -> skill iterations
    suite_names = SuiteSkillNames()
    for c in exp.conditions:
        for seed in condition_seeds(exp, c):
            run_dir = run_dir_of(exp, c.name, seed)
            if not is_finished(run_dir):
                continue
            metrics = read_metrics(run_dir / "metrics.csv")
            n = len(metrics["iteration"])
            for i in range(n):
                rows.append({"condition": c.name, "seed": seed, **{k: metrics[k][i] for k in metrics}})
            wall.setdefault(c.name, []).append(float(metrics["wall_time"][-1]))
            seeds_of.setdefault(c.name, []).append(seed)
            commits = commits_of.setdefault(c.name, [])
            commits += [x for x in (run_commits(run_dir) or ["unrecorded"]) if x not in commits]
            events = skill_added_events(run_dir / "events.jsonl")
            decisions_of.setdefault(c.name, {})[seed] = [int(e["iteration"]) for e in events]
            base = (suite_names(run_dir) if any(e.get("skill_names") is None for e in events)
                    else None)
            # the suite's names fit only where the high level's actions are the suite's skills
            # (the first added skill takes the next index); not, e.g., HiPPO's latent skills
            if base is not None and min(int(e.get("skill_index", -1)) for e in events) != len(base):
                base = None
            added += [added_skill(c.name, seed, record, base) for record in events]
            for m in exp.metrics:
                curves[m].setdefault(c.name, []).append(metrics[m])
                finals[m].setdefault(c.name, []).append(final_score(metrics[m], exp.final_window))
    if rows:
        with open(out / "aggregate.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
            writer.writeheader()
            writer.writerows(rows)
    summary: dict[str, Any] = {"experiment": exp.name, "final_window": exp.final_window,
                               "band": list(exp.band), "conditions": {}}
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.writer(f)
        lo, hi = exp.band  # the plots' percentile band, also of the final scores over seeds
        writer.writerow(["condition", "metric", "n_seeds", "final_mean", f"final_p{lo:g}",
                         f"final_p{hi:g}", "per_seed", "wall_time_s_median"])
        for m in exp.metrics:
            for name, values in finals[m].items():
                v = np.asarray(values)
                if np.isnan(v).any():  # a run that does not log m (e.g. an older adapter's)
                    continue
                band = [float(np.percentile(v, lo)), float(np.percentile(v, hi))]
                writer.writerow([name, m, len(v), f"{v.mean():.4f}", f"{band[0]:.4f}",
                                 f"{band[1]:.4f}", " ".join(f"{x:.4f}" for x in v),
                                 f"{np.median(wall[name]):.1f}"])
                summary["conditions"].setdefault(name, {})[m] = {
                    "mean": float(v.mean()), "band": band, "per_seed": [float(x) for x in v],
                    "seeds": list(seeds_of[name]),
                }
    for name, w in wall.items():
        summary["conditions"].setdefault(name, {})["wall_time_s_median"] = float(np.median(w))
        summary["conditions"][name]["commits"] = commits_of[name]
    summary["skills_added"] = added
    by_condition: dict[str, dict[str, Any]] = {}
    for q in quality_trios(exp):
        for name in [q.asa, *q.also]:
            by_condition[name] = {}
            # only seeds all three have (an ideal/bad run is missing where ASA added no skill)
            trio = (name, q.ideal, q.bad)
            common = seeds_in_common(seeds_of, trio)
            if not common:
                continue
            by_condition[name]["seeds"] = common
            by_condition[name]["ideal"], by_condition[name]["bad"] = q.ideal, q.bad
            for m in exp.metrics:
                scores = [finals_on(finals[m], seeds_of, k, common) for k in trio]
                if any(np.isnan(x).any() for x in scores):
                    continue
                a, i, b = (float(x.mean()) for x in scores)
                by_condition[name][m] = skill_quality(a, i, b)
                # seed by seed as well: a mean quality can hide seeds far above or below it
                by_condition[name][f"{m}_per_seed"] = [skill_quality(*s) for s in zip(*scores)]
                by_condition[name][f"{m}_per_seed_tiny_gap"] = [
                    gap_is_tiny(i_s, b_s) for i_s, b_s in zip(scores[1], scores[2])]
                # the denominator, and how it compares with the spread between seeds
                spread = float(np.mean([np.std(x) for x in scores]))
                by_condition[name][f"{m}_gap"] = {"ideal_minus_bad": i - b, "seed_spread": spread}
    gains = [paired_gain(g.condition, g.over, exp.metrics, finals, seeds_of) for g in exp.gains]
    for g in gains:
        sides = [commits_of.get(g["condition"], []), commits_of.get(g["over"], [])]
        g["same_code"] = same_code(*sides)
        g["commits"] = {"condition": sides[0], "over": sides[1]}
    if gains:
        summary["gains"] = gains
    if exp.hypotheses:
        summary["hypotheses"] = [answer(h, exp, finals, seeds_of, commits_of)
                                 for h in exp.hypotheses]
    if by_condition:
        first = quality_trios(exp)[0].asa
        summary["skill_quality"] = by_condition.get(first, {})
        if len(by_condition) > 1:
            summary["skill_quality_by_condition"] = by_condition
    for m in exp.metrics:
        stacked = {}
        for name, runs in curves[m].items():
            length = min(len(r) for r in runs)
            rows_m = np.stack([r[:length] for r in runs]).astype(float)
            if not np.isnan(rows_m).all():  # else m is not logged by these runs: no line
                stacked[name] = rows_m
        def marks(names: Any, seeds: list[int] | None = None) -> dict[str, list[int]]:
            return {n: [k for s, ks in decisions_of.get(n, {}).items()
                        if seeds is None or s in seeds for k in ks] for n in names}

        if stacked:
            plot_conditions(stacked, pngs[m], ylabel=m.replace("_", " "), title=exp.name,
                            band=tuple(exp.band), decisions=marks(stacked))
        for fig in exp.figures:
            subset = {name: stacked[name] for name in fig.conditions if name in stacked}
            common = None
            if fig.common_seeds:
                common = seeds_in_common(seeds_of, fig.conditions)
                subset = {name: finals_on(stacked, seeds_of, name, common)
                          for name in subset} if common else {}
            if subset:
                plot_conditions(subset, pngs[fig.name, m], ylabel=m.replace("_", " "),
                                title=f"{exp.name}: {', '.join(subset)}", band=tuple(exp.band),
                                decisions=marks(subset, common))
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    atomic_write_text(out / "summary.md", summary_markdown(summary, exp.metrics))
    return summary


def answer(h: Any, exp: ExperimentSpec, finals: dict[str, dict[str, list[float]]],
           seeds_of: dict[str, list[int]], commits_of: dict[str, list[str]]) -> dict[str, Any]:
    """A pre-registered hypothesis answered from the finished runs: ``held`` True / False, or
    None while a seed of the test has not finished on both sides (no partial verdicts)."""
    metric = h.metric or exp.metrics[0]
    wanted = list(h.seeds) if h.seeds is not None else seeds_in_common(
        {k: condition_seeds_by_name(exp, k) for k in (h.condition, h.over)},
        (h.condition, h.over))
    done = seeds_in_common(seeds_of, (h.condition, h.over))
    out: dict[str, Any] = {"name": h.name, "condition": h.condition, "over": h.over,
                           "metric": metric, "seeds": wanted, "alpha": h.alpha,
                           "missing_seeds": [s for s in wanted if s not in done]}
    out["same_code"] = same_code(commits_of.get(h.condition, []), commits_of.get(h.over, []))
    if out["missing_seeds"] or not wanted:
        out["held"] = None
        return out
    if metric not in finals:
        out["held"] = None
        return out
    a, b = (finals_on(finals[metric], seeds_of, k, wanted) for k in (h.condition, h.over))
    diff = a - b
    if np.isnan(diff).any():  # the metric is not logged by a run of either side
        out["held"] = None
        return out
    p = sign_flip_p(diff)
    out.update(gain=float(diff.mean()), per_seed=[float(d) for d in diff],
               higher=int((diff > 0).sum()), lower=int((diff < 0).sum()), p=p,
               held=bool(diff.mean() > 0 and p < h.alpha))
    return out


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
            means = []
            for k in (g["condition"], g["over"]):
                entry = conditions.get(k, {}).get(m, {})
                values = dict(zip(entry.get("seeds", []), entry.get("per_seed", [])))
                means.append(float(np.mean([values[s] for s in g["seeds"]])))
            rows.append(f"| {g['condition']} over {g['over']} | {m} | {n} | {means[0]:.3f} | "
                        f"{means[1]:.3f} | {x['gain']:+.3f} | {x['higher']} / {x['lower']} | "
                        f"{x['sign_flip_p']:.3f} |")
    if not rows:
        return []
    return ["", "Paired gains on every metric (means on the seeds both finished):", "",
            "| comparison | metric | seeds | condition | over | gain | higher / lower | p |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |", *rows]


class SuiteSkillNames:
    """Names of a run's suite skills, read from its ``spec.yaml`` (for ``skill_added`` events
    written before runs logged ``skill_names``). Suites are built once per env section."""

    def __init__(self) -> None:
        self._names: dict[str, list[str] | None] = {}

    def __call__(self, run_dir: Path) -> list[str] | None:
        """The suite's skill names in high-level action order, or None where the spec cannot
        be read or the suite not built (the table then shows indices)."""
        import yaml

        from asa_plugin.plugins.registry import get_registry

        try:
            env = yaml.safe_load((Path(run_dir) / "spec.yaml").read_text(encoding="utf-8"))["env"]
            key = json.dumps(env, sort_keys=True, default=str)
        except (OSError, yaml.YAMLError, KeyError, TypeError):
            return None
        if key not in self._names:
            try:
                skills = list(get_registry().build("env", env).skills())
                self._names[key] = skill_names(skills, range(len(skills)))
            except Exception:  # noqa: BLE001 - any failure to build only costs the names
                self._names[key] = None
        return self._names[key]


def added_skill(condition: str, seed: int, record: dict[str, Any],
                suite_skill_names: list[str] | None = None) -> dict[str, Any]:
    """One row of the skills-added table from a ``skill_added`` event: when, what (the
    sequence, by name where the run logged names, else by ``suite_skill_names`` where every
    index is a suite skill), how clear (count, f-score) and how well the new skill learned
    (the kept iteration's training success rate; replayed success where measured)."""
    curve = record.get("curve") or []
    info = record.get("training_info") or {}
    names = record.get("skill_names")
    skills = record.get("skills")
    if (names is None and skills and suite_skill_names is not None
            and all(0 <= int(i) < len(suite_skill_names) for i in skills)):
        names = [suite_skill_names[int(i)] for i in skills]
    return {
        "condition": condition, "seed": seed, "iteration": int(record["iteration"]),
        "name": record.get("name"), "source": record.get("source"),
        "skills": skills, "skill_names": names,
        "count": record.get("count"), "f_score": record.get("f_score"),
        # the skill the run kept: keep_best's restored iteration, else the last one
        "training_success_rate": info.get("restored_success_rate",
                                          curve[-1].get("success_rate") if curve else None),
        "replay_success_rate": info.get("replay_success_rate"),
    }


def _skills_added_markdown(added: list[dict[str, Any]]) -> list[str]:
    if not added:
        return []
    intro = ("Skills added (sequence: skill names as the run logged them or as its env suite "
             "names them, else indices; "
             "success: the kept skill's training success rate, i.e. keep_best's restored "
             "iteration or else the last one / its replay):")
    lines = ["", intro, "",
             "| condition | seed | iteration | skill | sequence | count | f-score | success |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for a in added:
        sequence = a["skill_names"] or a["skills"]
        success = " / ".join(f"{100 * x:.1f}%" for x in (a["training_success_rate"],
                                                         a["replay_success_rate"]) if x is not None)
        f_score = f"{a['f_score']:.2f}" if a["f_score"] is not None else ""
        lines.append(f"| {a['condition']} | {a['seed']} | {a['iteration']} | {a['name']} | "
                     f"{', '.join(map(str, sequence)) if sequence else a['source']} | "
                     f"{a['count'] if a['count'] is not None else ''} | {f_score} | {success} |")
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
    lines = [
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
            scores = {m: q for m, q in quality.items() if m in metrics and q is not None}
            seeds = ", ".join(str(s) for s in quality.get("seeds", []))
            ideal, bad = quality.get("ideal", "ideal"), quality.get("bad", "bad")
            parts = []
            for m, q in scores.items():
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
    return "\n".join(lines) + "\n"
