"""Grids of conditions x seeds behind ``asa experiment``.

An experiment file names run specs (conditions) and seeds. Every (condition, seed) pair is one
``asa run`` in ``OUTPUT/runs/CONDITION/seedS``; finished runs are skipped, interrupted ones are
resumed. Runs execute in parallel worker processes. At the end the experiment writes
``aggregate.csv`` (every metric row of every run), ``summary.csv`` (final scores per condition),
``summary.json`` (with the skill quality ``(asa - bad) / (ideal - bad)`` when the experiment
names those conditions) and one plot per metric: the mean over seeds with a 25-75 percentile
band per condition.

A reference-skill condition can add its skill "at the iteration ASA chose": write
``reference_skill: {name: bad, at_iteration: asa}`` and it runs after condition ``asa`` of the
same seed, reading the iteration from that run's ``events.jsonl``.
"""

from __future__ import annotations

import csv
import difflib
import json
import multiprocessing as mp
import signal
import time
from pathlib import Path
from typing import Any, Literal

import numpy as np
import yaml
from pydantic import BaseModel, ConfigDict, Field

from asa_plugin.errors import AsaError
from asa_plugin.files import atomic_write_text
from asa_plugin.plotting import plot_conditions, read_metrics, skill_added_iterations
from asa_plugin.spec import ReferenceSkill


class ReferenceSkillChoice(ReferenceSkill):
    """A run spec's ``reference_skill``, whose iteration may also name a condition."""

    at_iteration: int | str = Field(
        description="iteration to add it at, or the name of a condition whose same-seed run's "
        "first added skill gives the iteration"
    )


class Condition(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(description="condition name (folder name and plot label)")
    spec: str = Field(description="run spec YAML, relative to the experiment file")
    reference_skill: ReferenceSkillChoice | None = Field(default=None)
    overrides: dict[str, Any] = Field(default_factory=dict, description="nested spec overrides")
    seeds: list[int] | None = Field(
        default=None, description="this condition's seeds (default: the experiment's seeds)"
    )


def condition_seeds(exp: Any, c: Condition) -> list[int]:
    """The seeds condition ``c`` runs with."""
    return list(exp.seeds if c.seeds is None else c.seeds)


def condition_seeds_by_name(exp: Any, name: str) -> list[int]:
    for c in exp.conditions:
        if c.name == name:
            return condition_seeds(exp, c)
    return list(exp.seeds)


class QualityChoice(BaseModel):
    model_config = ConfigDict(extra="forbid")
    asa: str = "asa"
    ideal: str = "ideal"
    bad: str = "bad"
    also: list[str] = Field(
        default_factory=list,
        description="further conditions scored against the same ideal and bad runs (e.g. an "
        "ASA variant whose decision iteration is the same as asa's)",
    )


class Figure(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = Field(description="file stem: the figure is written as <name>_<metric>.png")
    conditions: list[str] = Field(min_length=1, description="conditions drawn, in this order")


class ExperimentSpec(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str
    output_dir: str = Field(description="where runs/ and the aggregate files go (relative to cwd)")
    seeds: list[int] = Field(default_factory=lambda: [0, 1, 2])
    workers: int = Field(default=2, ge=1)
    metrics: list[str] = Field(default_factory=lambda: ["avg_return", "avg_discounted_return"])
    final_window: int = Field(default=10, ge=1, description="last iterations averaged for finals")
    overrides: dict[str, Any] = Field(default_factory=dict, description="applied to every condition")
    conditions: list[Condition]
    quality: QualityChoice | list[QualityChoice] | None = Field(
        default=None,
        description="skill quality (asa - bad) / (ideal - bad) of one trio of conditions, or of "
        "several (e.g. one per task variant)",
    )
    order: Literal["condition", "seed"] = Field(
        default="condition",
        description="the order runs start in: every seed of a condition before the next "
        "condition, or every condition of a seed before the next seed (complete comparisons "
        "land early, and a grid stopped half-way has whole seeds)",
    )
    band: tuple[float, float] = Field(
        default=(25.0, 75.0),
        description="percentile band drawn around the mean in the plots (the paper: 25-75 for "
        "Coin-gatherer, 5-95 for Maze-bot)",
    )
    figures: list[Figure] = Field(
        default_factory=list,
        description="extra plots of a subset of the conditions (the all-conditions plot "
        "<metric>.png is always written)",
    )


def load_experiment(path: Path) -> ExperimentSpec:
    """Read and validate an experiment file; problems raise ``file:LINE field: message``."""
    from pydantic import ValidationError

    from asa_plugin.spec import node_at

    try:
        text = Path(path).read_text()
        root = yaml.compose(text)
        exp = ExperimentSpec.model_validate(yaml.safe_load(text))
    except yaml.YAMLError as exc:
        raise ExperimentError(f"{path}: invalid YAML: {exc}") from None
    except ValidationError as exc:
        lines = []
        for e in exc.errors():
            line, _ = node_at(root, list(e["loc"]))
            lines.append(f"{path}:{line} {'.'.join(str(p) for p in e['loc'])}: {e['msg']}")
        raise ExperimentError("\n".join(lines)) from None
    names = [c.name for c in exp.conditions]
    problems = []
    for i, name in enumerate(names):
        if name in names[:i]:
            line, _ = node_at(root, ["conditions", i, "name"])
            problems.append(f"{path}:{line} conditions.{i}.name: {name!r} is used twice; "
                            "condition names must be unique (they name the run folders)")
    # every place that refers to a condition by name
    used = [(["conditions", i, "reference_skill", "at_iteration"], c.reference_skill.at_iteration)
            for i, c in enumerate(exp.conditions)
            if c.reference_skill is not None and isinstance(c.reference_skill.at_iteration, str)]
    used += [(["figures", i, "conditions", j], n)
             for i, f in enumerate(exp.figures) for j, n in enumerate(f.conditions)]
    for j, q in enumerate(quality_trios(exp)):
        where = ["quality"] if not isinstance(exp.quality, list) else ["quality", j]
        used += [([*where, k], getattr(q, k)) for k in ("asa", "ideal", "bad")]
        used += [([*where, "also", i], n) for i, n in enumerate(q.also)]
    for where, name in used:
        if name not in names:
            close = difflib.get_close_matches(name, names, n=1)
            hint = f"did you mean {close[0]!r}?" if close else f"the conditions are {names}"
            what = "an iteration nor a condition" if where[-1] == "at_iteration" else "a condition"
            line, _ = node_at(root, where)
            problems.append(f"{path}:{line} {'.'.join(map(str, where))}: {name!r} is not "
                            f"{what}; {hint}")
    if problems:
        raise ExperimentError("\n".join(problems))
    return exp


class ExperimentError(AsaError, RuntimeError):
    pass


def quality_trios(exp: ExperimentSpec) -> list[QualityChoice]:
    """The experiment's (asa, ideal, bad) trios, in order."""
    if exp.quality is None:
        return []
    return list(exp.quality) if isinstance(exp.quality, list) else [exp.quality]


def _run_dir(exp: ExperimentSpec, condition: str, seed: int) -> Path:
    return Path(exp.output_dir) / "runs" / condition / f"seed{seed}"


def _is_finished(run_dir: Path) -> bool:
    return (run_dir / "DONE").exists()


def _first_skill_iteration(run_dir: Path) -> int | None:
    added = skill_added_iterations(run_dir / "events.jsonl")
    return added[0][0] if added else None


def _job(args: tuple) -> tuple[str, int, str]:
    """Worker: run (or resume) one condition x seed. Returns (condition, seed, status)."""
    spec_path, overrides, run_dir, condition, seed = args
    import torch

    torch.set_num_threads(1)
    from asa_plugin.runner import CHECKPOINT, prepare_run

    run_dir = Path(run_dir)
    try:
        if (run_dir / CHECKPOINT).exists():
            prepare_run(None, resume=str(run_dir), show_progress=False).run(resume=True)
        else:
            if run_dir.exists():  # a run that died before its first checkpoint: start over
                for child in run_dir.iterdir():
                    if child.is_file():
                        child.unlink()
            prepare_run(spec_path, out=str(run_dir), overrides=overrides,
                        show_progress=False).run()
        (run_dir / "DONE").write_text("finished\n")
        return condition, seed, "done"
    except Exception as exc:  # noqa: BLE001  (reported; the other runs go on)
        return condition, seed, f"failed: {type(exc).__name__}: {exc}"


def run_experiment(
    path: Path, workers: int | None = None, aggregate_only: bool = False
) -> dict[str, Any]:
    """Run every missing (condition, seed), then aggregate. Returns the summary dict.

    ``aggregate_only``: start no run, only aggregate the runs that are already finished.
    """
    path = Path(path)
    exp = load_experiment(path)
    base_dir = path.parent
    for c in exp.conditions:
        if not (base_dir / c.spec).exists():
            raise ExperimentError(f"{path}: conditions.{c.name}.spec: file {base_dir / c.spec} not found")

    if aggregate_only:
        statuses = [(c.name, seed, "finished" if _is_finished(_run_dir(exp, c.name, seed))
                     else "not run") for c in exp.conditions for seed in condition_seeds(exp, c)]
    else:
        statuses = _schedule(exp, base_dir, workers or exp.workers)
    summary = aggregate(exp)
    summary["statuses"] = [list(s) for s in statuses]
    return summary


def _depends(c: Condition) -> str | None:
    """The condition whose same-seed run ``c`` waits for, if any."""
    ref = c.reference_skill
    return ref.at_iteration if ref is not None and isinstance(ref.at_iteration, str) else None


def _job_args(exp: ExperimentSpec, base_dir: Path, c: Condition, seed: int) -> tuple | str:
    """Arguments of :func:`_job` for one run, or the reason it cannot run."""
    overrides = [exp.overrides, c.overrides, {"seed": seed}]  # layers, applied in order
    if c.reference_skill is not None:
        at = c.reference_skill.at_iteration
        if isinstance(at, str):
            at = _first_skill_iteration(_run_dir(exp, at, seed))
            if at is None:
                return f"not run: {c.reference_skill.at_iteration} added no skill"
        overrides.append(
            {"reference_skill": {"name": c.reference_skill.name, "at_iteration": int(at)},
             "decision_rule": {"kind": "never"}},
        )
    return (str(base_dir / c.spec), overrides, str(_run_dir(exp, c.name, seed)), c.name, seed)


def _schedule(exp: ExperimentSpec, base_dir: Path, n_workers: int) -> list[tuple[str, int, str]]:
    """Run every unfinished (condition, seed); a run that depends on another condition's
    same-seed run starts as soon as that run has finished (not after a whole phase).

    Runs are handed to the pool only when a worker is free, in the file's order, so a run whose
    dependency just finished is not queued behind every independent run listed after it."""
    statuses: list[tuple[str, int, str]] = []
    pending: list[tuple[Condition, int]] = []
    for c in exp.conditions:
        for seed in condition_seeds(exp, c):
            if _is_finished(_run_dir(exp, c.name, seed)):
                statuses.append((c.name, seed, "skipped (finished)"))
            else:
                pending.append((c, seed))
    if exp.order == "seed":  # stable: conditions keep the file's order within a seed
        seed_rank = {seed: i for i, seed in enumerate(dict.fromkeys(
            s for c in exp.conditions for s in condition_seeds(exp, c)))}
        pending.sort(key=lambda item: seed_rank[item[1]])

    def ready(c: Condition, seed: int) -> bool | None:
        """True: can start; False: wait; None: its dependency failed."""
        dep = _depends(c)
        if dep is None or _is_finished(_run_dir(exp, dep, seed)):
            return True
        waiting = any(p.name == dep and s == seed for p, s in pending) or (dep, seed) in running
        return False if waiting else None

    def report(status: tuple[str, int, str]) -> None:
        print(f"[experiment] {status[0]} seed {status[1]}: {status[2]}", flush=True)
        statuses.append(status)

    running: dict[tuple[str, int], Any] = {}
    pool = mp.get_context("spawn").Pool(n_workers) if n_workers > 1 else None
    previous = _exit_on_sigterm()
    try:
        while pending or running:
            for c, seed in list(pending):
                if pool is not None and len(running) >= n_workers:
                    break
                state = ready(c, seed)
                if state is False:
                    continue
                pending.remove((c, seed))
                args = _job_args(exp, base_dir, c, seed) if state else (
                    f"not run: {_depends(c)} seed {seed} did not finish")
                if isinstance(args, str):
                    report((c.name, seed, args))
                elif pool is None:
                    report(_job(args))
                else:
                    running[(c.name, seed)] = pool.apply_async(_job, (args,))
            for key, result in list(running.items()):
                if result.ready():
                    del running[key]
                    report(result.get())
            if running:
                time.sleep(0.5)
    except BaseException:  # Ctrl-C or SIGTERM: stop the workers too (runs resume from checkpoints)
        if pool is not None:
            pool.terminate()
        raise
    finally:
        if pool is not None:
            pool.close()
            pool.join()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return statuses


def _exit_on_sigterm() -> Any:
    """Turn SIGTERM into SystemExit (so the pool's workers are terminated, not orphaned).

    Returns the previous handler, or None where no handler can be set (not the main thread).
    """
    def handler(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:
        return None


def aggregate(exp: ExperimentSpec) -> dict[str, Any]:
    """Write aggregate.csv, summary.csv, summary.json and the plots from finished runs."""
    out = Path(exp.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    rows: list[dict[str, Any]] = []
    curves: dict[str, dict[str, list[np.ndarray]]] = {m: {} for m in exp.metrics}
    finals: dict[str, dict[str, list[float]]] = {m: {} for m in exp.metrics}
    wall: dict[str, list[float]] = {}
    seeds_of: dict[str, list[int]] = {}  # the seeds of each condition's finished runs, in order
    for c in exp.conditions:
        for seed in condition_seeds(exp, c):
            run_dir = _run_dir(exp, c.name, seed)
            if not _is_finished(run_dir):
                continue
            metrics = read_metrics(run_dir / "metrics.csv")
            n = len(metrics["iteration"])
            for i in range(n):
                rows.append({"condition": c.name, "seed": seed, **{k: metrics[k][i] for k in metrics}})
            wall.setdefault(c.name, []).append(float(metrics["wall_time"][-1]))
            seeds_of.setdefault(c.name, []).append(seed)
            for m in exp.metrics:
                curves[m].setdefault(c.name, []).append(metrics[m])
                finals[m].setdefault(c.name, []).append(float(np.nanmean(metrics[m][-exp.final_window:])))
    if rows:
        with open(out / "aggregate.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(rows[0].keys()))
            writer.writeheader()
            writer.writerows(rows)
    summary: dict[str, Any] = {"experiment": exp.name, "final_window": exp.final_window, "conditions": {}}
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(["condition", "metric", "n_seeds", "final_mean", "final_p25", "final_p75", "per_seed", "wall_time_s_median"])
        for m in exp.metrics:
            for name, values in finals[m].items():
                v = np.asarray(values)
                writer.writerow([name, m, len(v), f"{v.mean():.4f}", f"{np.percentile(v, 25):.4f}",
                                 f"{np.percentile(v, 75):.4f}", " ".join(f"{x:.4f}" for x in v),
                                 f"{np.median(wall[name]):.1f}"])
                summary["conditions"].setdefault(name, {})[m] = {
                    "mean": float(v.mean()), "per_seed": [float(x) for x in v],
                    "seeds": list(seeds_of[name]),
                }
    for name, w in wall.items():
        summary["conditions"].setdefault(name, {})["wall_time_s_median"] = float(np.median(w))
    by_condition: dict[str, dict[str, Any]] = {}
    for q in quality_trios(exp):
        for name in [q.asa, *q.also]:
            by_condition[name] = {}
            # only seeds all three have (an ideal/bad run is missing where ASA added no skill)
            trio = (name, q.ideal, q.bad)
            common = [s for s in condition_seeds_by_name(exp, name)
                      if all(s in seeds_of.get(k, []) for k in trio)]
            if not common:
                continue
            by_condition[name]["seeds"] = common
            by_condition[name]["ideal"], by_condition[name]["bad"] = q.ideal, q.bad
            for m in exp.metrics:
                a, i, b = (float(np.mean([finals[m][k][seeds_of[k].index(s)] for s in common]))
                           for k in trio)
                by_condition[name][m] = (a - b) / (i - b) if i != b else None
                # the denominator, and how it compares with the spread between seeds
                spread = float(np.mean([np.std([finals[m][k][seeds_of[k].index(s)]
                                                for s in common]) for k in trio]))
                by_condition[name][f"{m}_gap"] = {"ideal_minus_bad": i - b, "seed_spread": spread}
    if by_condition:
        first = quality_trios(exp)[0].asa
        summary["skill_quality"] = by_condition.get(first, {})
        if len(by_condition) > 1:
            summary["skill_quality_by_condition"] = by_condition
    for m in exp.metrics:
        stacked = {}
        for name, runs in curves[m].items():
            length = min(len(r) for r in runs)
            stacked[name] = np.stack([r[:length] for r in runs])
        if stacked:
            plot_conditions(stacked, out / f"{m}.png", ylabel=m.replace("_", " "), title=exp.name,
                            band=tuple(exp.band))
        for fig in exp.figures:
            subset = {name: stacked[name] for name in fig.conditions if name in stacked}
            if subset:
                plot_conditions(subset, out / f"{fig.name}_{m}.png", ylabel=m.replace("_", " "),
                                title=f"{exp.name}: {', '.join(subset)}", band=tuple(exp.band))
    atomic_write_text(out / "summary.json", json.dumps(summary, indent=2))
    atomic_write_text(out / "summary.md", summary_markdown(summary, exp.metrics))
    return summary


def summary_markdown(summary: dict[str, Any], metrics: list[str]) -> str:
    """A markdown table of the final scores (mean and per seed) and the skill quality."""
    window = summary["final_window"]
    lines = [
        (f"Final scores of `{summary['experiment']}`: mean over the last {window} iterations "
         "of each run, then over seeds."),
        "",
        "| condition | " + " | ".join(metrics) + f" | per seed ({metrics[0]}) | wall time (s, median) |",
        "| --- | " + " | ".join("---" for _ in metrics) + " | --- | --- |",
    ]
    for name, scores in summary["conditions"].items():
        cells = [f"{scores[m]['mean']:.3f}" if m in scores else "" for m in metrics]
        per_seed = " / ".join(f"{x:.3f}" for x in scores.get(metrics[0], {}).get("per_seed", []))
        wall = scores.get("wall_time_s_median")
        lines.append(f"| {name} | " + " | ".join(cells) + f" | {per_seed} | "
                     + (f"{wall:.0f}" if wall is not None else "") + " |")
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
                            + ("; the gap is below the seed spread, so this quality is not "
                               "meaningful" if abs(gap["ideal_minus_bad"]) < gap["seed_spread"]
                               else "") + ")")
                parts.append(f"{m} {100 * q:.1f}%{note}")
            lines += ["", f"Skill quality ({name} - {bad}) / ({ideal} - {bad}), seeds {seeds}: "
                      + ", ".join(parts)]
    return "\n".join(lines) + "\n"
