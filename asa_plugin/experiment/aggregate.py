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
from asa_plugin.experiment.report import summary_markdown
from asa_plugin.experiment.statistics import (
    final_score,
    finals_on,
    gap_is_tiny,
    paired_gain,
    same_code,
    seeds_in_common,
    sign_flip_p,
    skill_quality,
)
from asa_plugin.run.adoption import skills_adoption
from asa_plugin.run.plotting import plot_conditions, read_events, read_metrics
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
            records = read_events(run_dir / "events.jsonl")
            events = [r for r in records if r.get("event") == "skill_added"]
            adopted = skills_adoption(records, [
                {"iteration": float(metrics["iteration"][i]),
                 "avg_discounted_return": float(metrics["avg_discounted_return"][i])}
                for i in range(n)] if "avg_discounted_return" in metrics else [])
            decisions_of.setdefault(c.name, {})[seed] = [int(e["iteration"]) for e in events]
            base = (suite_names(run_dir) if any(e.get("skill_names") is None for e in events)
                    else None)
            # the suite's names fit only where the high level's actions are the suite's skills
            # (the first added skill takes the next index); not, e.g., HiPPO's latent skills
            if base is not None and min(int(e.get("skill_index", -1)) for e in events) != len(base):
                base = None
            added += [added_skill(c.name, seed, record, base,
                                  adopted.get(str(record.get("name")))) for record in events]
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
    adoption_of = adoption_by_condition(added)
    if adoption_of:
        summary["adoption"] = adoption_of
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
                suite_skill_names: list[str] | None = None,
                adopted: dict[str, Any] | None = None) -> dict[str, Any]:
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
        # how the high level took it up (asa_plugin.run.adoption; None where not logged)
        **{k: (adopted or {}).get(k) for k in ADOPTION_KEYS},
    }


#: the adoption numbers each skills-added row carries
ADOPTION_KEYS = ("final_share", "adoption_lag", "dip", "retired_at")


def adoption_by_condition(added: list[dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """Per condition, over its runs' first added skill (the one every condition with ASA has):
    how many logged shares, the mean final share, the median adoption lag (of those adopted),
    how many were never adopted, the mean dip and how many skills (any) were retired."""
    out: dict[str, dict[str, Any]] = {}
    firsts: dict[tuple[str, int], dict[str, Any]] = {}
    for a in added:
        firsts.setdefault((a["condition"], a["seed"]), a)
    for name in dict.fromkeys(a["condition"] for a in added):
        runs = [a for (c, _), a in firsts.items() if c == name and a.get("final_share") is not None]
        if not runs:
            continue
        lags = [a["adoption_lag"] for a in runs if a["adoption_lag"] is not None]
        dips = [a["dip"] for a in runs if a["dip"] is not None]
        out[name] = {
            "n_runs": len(runs),
            "final_share_mean": float(np.mean([a["final_share"] for a in runs])),
            "adoption_lag_median": float(np.median(lags)) if lags else None,
            "never_adopted": len(runs) - len(lags),
            "dip_mean": float(np.mean(dips)) if dips else None,
            "retired": sum(1 for a in added if a["condition"] == name
                           and a.get("retired_at") is not None),
        }
    return out


