"""Grids of conditions x seeds behind ``asa experiment``.

An experiment file names run specs (conditions) and seeds. Every (condition, seed) pair is one
``asa run`` in ``OUTPUT/runs/CONDITION/seedS``; finished runs are skipped, interrupted ones are
resumed. Runs execute in parallel worker processes on this machine, or as Ray tasks with
``backend: ray`` (:mod:`asa_plugin.experiment.ray_backend`); both follow one plan (:class:`RunPlan`).
At the end the experiment writes ``aggregate.csv`` (every metric row of every run),
``summary.csv`` (final scores per condition), ``summary.json`` (with the skill quality
``(asa - bad) / (ideal - bad)`` when the experiment names those conditions) and one plot per
metric: the mean over seeds with a percentile band per condition (:mod:`asa_plugin.experiment.aggregate`).

A reference-skill condition can add its skill "at the iteration ASA chose": write
``reference_skill: {name: bad, at_iteration: asa}`` and it runs after condition ``asa`` of the
same seed, reading the iteration from that run's ``events.jsonl``.
"""

from __future__ import annotations

import difflib
from pathlib import Path
from typing import Annotated, Any, Literal

import yaml
from pydantic import AfterValidator, BaseModel, ConfigDict, Field, field_validator

from asa_plugin.errors import AsaError
from asa_plugin.spec.models import ReferenceSkill
from asa_plugin.storage.names import (
    PathEscapeError,
    check_name,
    check_template,
    checked_name,
    no_links_below,
)

#: a name that becomes a file or folder name (a condition's run folder, a figure's file, a
#: metric's plot): letters, digits, ``_``, ``.`` and ``-`` only, so nothing is written outside
#: the experiment's output folder (:mod:`asa_plugin.storage.names`)
FileName = Annotated[str, AfterValidator(check_name)]


class ReferenceSkillChoice(ReferenceSkill):
    """A run spec's ``reference_skill``, whose iteration may also name a condition."""

    at_iteration: int | str = Field(
        description="iteration to add it at, or the name of a condition whose same-seed run's "
        "first added skill gives the iteration"
    )


_STRICT = ConfigDict(extra="forbid", strict=True, allow_inf_nan=False)


class Condition(BaseModel):
    model_config = _STRICT
    name: FileName = Field(description="condition name (folder name and plot label; letters, "
                           "digits, '_', '.' and '-')")
    spec: str = Field(description="run spec YAML, relative to the experiment file")
    reference_skill: ReferenceSkillChoice | None = Field(default=None)
    overrides: dict[str, Any] = Field(default_factory=dict, description="nested spec overrides")
    seeds: list[Annotated[int, Field(ge=0, le=2**32 - 1)]] | None = Field(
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
    model_config = _STRICT
    asa: str = "asa"
    ideal: str = "ideal"
    bad: str = "bad"
    also: list[str] = Field(
        default_factory=list,
        description="further conditions scored against the same ideal and bad runs (e.g. an "
        "ASA variant whose decision iteration is the same as asa's)",
    )


class GainChoice(BaseModel):
    model_config = _STRICT
    condition: str = Field(description="the condition scored, e.g. asa")
    over: str = Field(description="the condition it is compared with seed by seed, e.g. base")


class Hypothesis(BaseModel):
    """A pre-registered comparison: ``condition`` beats ``over`` when the mean of the paired
    per-seed differences of ``metric`` on ``seeds`` is above 0 and the two-sided sign-flip test
    gives p < ``alpha``. The aggregate answers it (held / not held / not yet: seeds missing)."""

    model_config = _STRICT
    name: str = Field(description="e.g. H1")
    condition: str = Field(description="the condition claimed to be better, e.g. asa")
    over: str = Field(description="the condition it is compared with seed by seed, e.g. base")
    seeds: list[Annotated[int, Field(ge=0, le=2**32 - 1)]] | None = Field(
        default=None, description="the seeds of the test, all of them (default: every seed "
        "both conditions run with)")
    metric: str | None = Field(default=None, description="default: the first of `metrics`")
    alpha: float = Field(default=0.05, gt=0, lt=1, description="significance level")


class Figure(BaseModel):
    model_config = _STRICT
    name: FileName = Field(description="file stem: the figure is written as <name>_<metric>.png "
                           "(letters, digits, '_', '.' and '-')")
    conditions: list[str] = Field(min_length=1, description="conditions drawn, in this order")
    common_seeds: bool = Field(
        False,
        description="draw only the seeds every drawn condition has finished (a paired figure, "
        "e.g. ASA against the skills added at its iteration, which do not run where it added none)",
    )


class ExperimentSpec(BaseModel):
    model_config = _STRICT
    name: FileName = Field(description="experiment name ({name} in output_dir; letters, digits, "
                           "'_', '.' and '-')")
    output_dir: str = Field(
        "runs/experiments/{name}",
        description="where runs/ and the aggregate files go (relative to the working directory; "
        "{name} is the experiment's name). `asa experiment --out DIR` overrides it, e.g. "
        "--out results/NAME to add to the committed results",
    )
    seeds: list[Annotated[int, Field(ge=0, le=2**32 - 1)]] = Field(
        default_factory=lambda: [0, 1, 2], min_length=1)
    workers: int = Field(default=2, ge=1, le=256, description="parallel runs of the local backend")
    backend: Literal["local", "ray"] = Field(
        default="local",
        description="where the runs execute: `local` (a pool of `workers` processes on this "
        "machine) or `ray` (one Ray task per run, on a local Ray instance or a cluster; "
        'pip install "asa-plugin[ray]"; docs/ray.md). `asa experiment --backend` overrides it',
    )
    cpus_per_run: float = Field(
        default=1.0, gt=0, le=256,
        description="CPUs Ray reserves for each run (the ray backend; a run trains with one torch "
        "thread, so more only leaves room for what an adapter or env runs besides)",
    )
    metrics: list[FileName] = Field(
        default_factory=lambda: ["avg_return", "avg_discounted_return"],
        description="metrics.csv columns summarised and plotted (each plot is <metric>.png)")
    final_window: int = Field(default=10, ge=1, description="last iterations averaged for finals")
    overrides: dict[str, Any] = Field(default_factory=dict, description="applied to every condition")
    conditions: list[Condition]
    quality: QualityChoice | list[QualityChoice] | None = Field(
        default=None,
        description="skill quality (asa - bad) / (ideal - bad) of one trio of conditions, or of "
        "several (e.g. one per task variant)",
    )
    gains: list[GainChoice] = Field(
        default_factory=list,
        description="paired comparisons: the gain of `condition` over `over` on the seeds both "
        "finished (mean, per seed, seeds ahead), and whether it is larger than the seed spread",
    )
    hypotheses: list[Hypothesis] = Field(
        default_factory=list,
        description="pre-registered paired comparisons the aggregate answers (held or not), "
        "e.g. {name: H1, condition: asa, over: base, seeds: [8, ..., 15]}",
    )
    order: Literal["condition", "seed"] = Field(
        default="condition",
        description="the order runs start in: every seed of a condition before the next "
        "condition, or every condition of a seed before the next seed (complete comparisons "
        "land early, and a grid stopped half-way has whole seeds)",
    )
    band: list[float] = Field(
        default=[25.0, 75.0],
        min_length=2,
        max_length=2,
        description="percentile band drawn around the mean in the plots (the paper: 25-75 for "
        "Coin-gatherer, 5-95 for Maze-bot)",
    )
    figures: list[Figure] = Field(
        default_factory=list,
        description="extra plots of a subset of the conditions (the all-conditions plot "
        "<metric>.png is always written)",
    )

    @field_validator("output_dir")
    @classmethod
    def _placeholders(cls, value: str) -> str:
        return check_template(value, ("name",))


def load_experiment(path: Path) -> ExperimentSpec:
    """Read and validate an experiment file; problems raise ``file:LINE field: message``."""
    from pydantic import ValidationError

    from asa_plugin.spec.diagnostics import MAX_NODES, node_at, too_large

    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise ExperimentError(f"{path}: no such file; check the path") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ExperimentError(f"{path}: cannot read the experiment file: {exc}") from None
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        if too_large(root):
            raise ExperimentError(f"{path}:1: the YAML expands to more than {MAX_NODES} values "
                                  "(through anchors and aliases?)")
        raw = yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark else 1
        column = f" (column {mark.column + 1})" if mark else ""
        raise ExperimentError(f"{path}:{line}{column}: YAML syntax error: "
                              f"{exc.problem or exc.context or 'invalid YAML'}") from None
    except yaml.YAMLError as exc:
        raise ExperimentError(f"{path}:1: invalid YAML: {exc}") from None
    if not isinstance(raw, dict):
        raise ExperimentError(f"{path}:1 (top level): an experiment file is a mapping (name, "
                              "output_dir, seeds, conditions, ...)")
    try:
        exp = ExperimentSpec.model_validate(raw)
    except ValidationError as exc:
        lines = []
        for e in exc.errors():
            line, _ = node_at(root, list(e["loc"]))
            message = e["msg"].removeprefix("Value error, ")
            lines.append(f"{path}:{line} {'.'.join(str(p) for p in e['loc'])}: {message}")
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
    used += [(["gains", i, k], getattr(g, k)) for i, g in enumerate(exp.gains) for k in ("condition", "over")]
    used += [(["hypotheses", i, k], getattr(h, k))
             for i, h in enumerate(exp.hypotheses) for k in ("condition", "over")]
    for i, h in enumerate(exp.hypotheses):
        if h.metric is not None and h.metric not in exp.metrics:
            line, _ = node_at(root, ["hypotheses", i, "metric"])
            problems.append(f"{path}:{line} hypotheses.{i}.metric: {h.metric!r} is not one of "
                            f"the experiment's metrics {exp.metrics}; add it to `metrics`")
        for k in ("condition", "over"):
            c = next((c for c in exp.conditions if c.name == getattr(h, k)), None)
            missing = sorted(set(h.seeds or []) - set(condition_seeds(exp, c))) if c else []
            if missing:
                line, _ = node_at(root, ["hypotheses", i, "seeds"])
                problems.append(f"{path}:{line} hypotheses.{i}.seeds: {getattr(h, k)!r} does not "
                                f"run seeds {missing}; give the condition those seeds")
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
    """An experiment file is invalid or cannot run; ``problems`` holds one line each."""

    def __init__(self, message: str):
        super().__init__(message)
        self.problems = [line for line in str(message).splitlines() if line.strip()]


def check_experiment(path: Path) -> ExperimentSpec:
    """Validate an experiment file and every condition's run spec with the condition's
    overrides (each built as a run would be): what ``asa validate`` does for an experiment.
    Problems raise :class:`ExperimentError`, one ``file:LINE field: message`` line each."""
    from asa_plugin.run.prepare import check_run_spec
    from asa_plugin.spec.diagnostics import node_at
    from asa_plugin.spec.models import SpecError

    path = Path(path)
    exp = load_experiment(path)
    root = yaml.compose(path.read_text(encoding="utf-8"), Loader=yaml.SafeLoader)
    problems = []
    for i, c in enumerate(exp.conditions):
        spec_path = path.parent / c.spec
        where = f"conditions.{i}.spec"
        if not spec_path.exists():
            line, _ = node_at(root, ["conditions", i, "spec"])
            problems.append(f"{path}:{line} {where}: file {spec_path} not found (specs are "
                            "relative to the experiment file)")
            continue
        layers = [exp.overrides, c.overrides, {"seed": condition_seeds(exp, c)[0]}]
        if c.reference_skill is not None:
            at = c.reference_skill.at_iteration
            layers.append({"reference_skill": {"name": c.reference_skill.name,
                                               "at_iteration": at if isinstance(at, int) else 0},
                           "decision_rule": {"kind": "never"}})
        try:
            check_run_spec(spec_path, layers)
        except SpecError as exc:
            line, _ = node_at(root, ["conditions", i])
            problems += [f"{path}:{line} conditions.{i} ({c.name}): {p}" for p in exc.problems]
    if problems:
        raise ExperimentError("\n".join(problems))
    return exp


#: keys only an experiment file has (a run spec has none of them)
EXPERIMENT_KEYS = {"conditions", "seeds", "workers", "metrics", "final_window", "quality",
                   "figures", "order", "band", "backend", "cpus_per_run", "hypotheses"}


def _top_keys(path: Path) -> set[str] | None:
    try:
        raw = yaml.safe_load(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, yaml.YAMLError):
        return None
    return set(raw) if isinstance(raw, dict) else None


def is_experiment_file(path: Path) -> bool:
    """Whether a YAML file is an experiment file (it has keys only experiment files have, such
    as ``conditions`` or ``seeds``) rather than a run spec."""
    keys = _top_keys(path)
    return keys is not None and bool(EXPERIMENT_KEYS & keys)


def is_run_spec_file(path: Path) -> bool:
    """Whether a YAML file is clearly a run spec (``env`` / ``budget`` / ``adapter``, and no key
    of an experiment file)."""
    keys = _top_keys(path)
    return keys is not None and not (EXPERIMENT_KEYS & keys) and bool(
        {"env", "budget", "adapter"} & keys)


def quality_trios(exp: ExperimentSpec) -> list[QualityChoice]:
    """The experiment's (asa, ideal, bad) trios, in order."""
    if exp.quality is None:
        return []
    return list(exp.quality) if isinstance(exp.quality, list) else [exp.quality]


def run_dir_of(exp: ExperimentSpec, condition: str, seed: int) -> Path:
    """``OUTPUT/runs/CONDITION/seedS``, the condition's name checked (when the file is loaded
    too; this holds for a model built or changed in code), so the path lies in ``OUTPUT/runs``.
    A symbolic link planted on that path is refused when the run starts (:func:`run_dir_problem`).
    """
    return Path(exp.output_dir) / "runs" / checked_name(condition, f"condition {condition!r}") / \
        f"seed{seed}"


def is_finished(run_dir: Path) -> bool:
    return (run_dir / "DONE").exists()


def _first_skill_iteration(run_dir: Path) -> int | None:
    from asa_plugin.run.plotting import skill_added_iterations  # numpy: not for `asa validate`

    added = skill_added_iterations(run_dir / "events.jsonl")
    return added[0][0] if added else None


def run_dir_problem(run_dir: str | Path) -> str | None:
    """Why the package must not write the run folder ``OUTPUT/runs/CONDITION/seedS``: a
    symbolic link at ``runs``, ``CONDITION`` or ``seedS`` (the package makes those folders
    itself, so a link there was planted and would lead writes and a start-over elsewhere)."""
    run_dir = Path(run_dir)
    try:
        no_links_below(run_dir.parents[2], run_dir, "run folder")
    except PathEscapeError as exc:
        return str(exc)
    return None


