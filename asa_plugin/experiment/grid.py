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
import multiprocessing as mp
import os
import signal
import time
from collections.abc import Callable, Iterator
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


def _job(args: tuple) -> tuple[str, int, str]:
    """Worker: run (or resume) one condition x seed. Returns (condition, seed, status).

    A run with a checkpoint is resumed; one without is started, or started over when it was
    stopped before its first checkpoint (``prepare_run`` removes only the files a run writes).
    """
    spec_path, overrides, run_dir, condition, seed = args
    problem = run_dir_problem(run_dir)
    if problem is not None:  # before the lock, which would create folders through the link
        return condition, seed, f"failed: {problem}"
    import torch

    torch.set_num_threads(1)
    from asa_plugin.run.checkpoints import checkpoint_candidates
    from asa_plugin.run.prepare import prepare_run
    from asa_plugin.storage.files import RunLockedError, lock_run_dir, unlock_run_dir

    run_dir = Path(run_dir)
    try:
        lock_run_dir(run_dir)  # before touching its files: one writer per run directory
    except RunLockedError as exc:
        return condition, seed, f"failed: {exc}"
    try:
        if checkpoint_candidates(run_dir):
            prepare_run(None, resume=str(run_dir), show_progress=False).run(resume=True)
        else:
            prepare_run(spec_path, out=str(run_dir), overrides=overrides,
                        show_progress=False).run()
        (run_dir / "DONE").write_text("finished\n")
        return condition, seed, "done"
    except Exception as exc:  # noqa: BLE001  (reported; the other runs go on)
        return condition, seed, f"failed: {type(exc).__name__}: {exc}"
    finally:
        unlock_run_dir(run_dir)


def run_experiment(
    path: Path, workers: int | None = None, aggregate_only: bool = False,
    out: str | None = None, backend: str | None = None, address: str | None = None,
) -> dict[str, Any]:
    """Run every missing (condition, seed), then aggregate. Returns the summary dict.

    ``aggregate_only``: start no run, only aggregate the runs that are already finished.
    ``out``: the output directory instead of the file's ``output_dir``.
    ``backend``: ``local`` or ``ray`` instead of the file's ``backend``; ``address``: the Ray
    cluster to join (default ``RAY_ADDRESS``, else a new local Ray instance). On Ray,
    ``workers`` caps the runs at a time (default: as many as the cluster's CPUs hold).
    """
    path = Path(path)
    exp = check_experiment(path)  # every condition's spec valid and buildable, before any run
    exp.output_dir = out or exp.output_dir.format(name=exp.name)  # {name} only: checked
    backend = backend or exp.backend
    if address is not None and backend != "ray":
        raise ExperimentError(f"--address {address} is the Ray cluster to join; it needs "
                              "--backend ray (or backend: ray in the experiment file)")
    base_dir = path.parent

    if aggregate_only:
        statuses = [(c.name, seed, "finished" if is_finished(run_dir_of(exp, c.name, seed))
                     else "not run") for c in exp.conditions for seed in condition_seeds(exp, c)]
    elif backend == "ray":
        from asa_plugin.experiment.ray_backend import schedule_on_ray

        statuses = schedule_on_ray(exp, base_dir, address=address, max_running=workers)
    else:
        statuses = _schedule(exp, base_dir, workers or exp.workers)
    from asa_plugin.experiment.aggregate import aggregate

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
            at = _first_skill_iteration(run_dir_of(exp, at, seed))
            if at is None:
                return f"not run: {c.reference_skill.at_iteration} added no skill"
        overrides.append(
            {"reference_skill": {"name": c.reference_skill.name, "at_iteration": int(at)},
             "decision_rule": {"kind": "never"}},
        )
    return (str(base_dir / c.spec), overrides, str(run_dir_of(exp, c.name, seed)), c.name, seed)


class RunPlan:
    """The runs of an experiment left to do and which of them may start now: the scheduling
    rules every backend shares.

    Finished runs are skipped; the others start in the file's ``order``; a run that depends on
    another condition's same-seed run (:func:`_depends`) starts as soon as that run has
    finished, and is not run when that run did not finish or added no skill. A backend takes
    the runs :meth:`startable` gives, runs each with :func:`_job` and hands its status to
    :meth:`report`.
    """

    def __init__(self, exp: ExperimentSpec, base_dir: Path):
        self.exp, self.base_dir = exp, base_dir
        self.statuses: list[tuple[str, int, str]] = []  # every run decided, in that order
        self.pending: list[tuple[Condition, int]] = []  # not started yet, in start order
        self.running: set[tuple[str, int]] = set()  # started, not reported yet
        for c in exp.conditions:
            for seed in condition_seeds(exp, c):
                if is_finished(run_dir_of(exp, c.name, seed)):
                    self.statuses.append((c.name, seed, "skipped (finished)"))
                else:
                    self.pending.append((c, seed))
        self.total = len(self.statuses) + len(self.pending)
        if exp.order == "seed":  # stable: conditions keep the file's order within a seed
            seed_rank = {seed: i for i, seed in enumerate(dict.fromkeys(
                s for c in exp.conditions for s in condition_seeds(exp, c)))}
            self.pending.sort(key=lambda item: seed_rank[item[1]])
        self.started_at = time.perf_counter()

    @property
    def unfinished(self) -> bool:
        return bool(self.pending or self.running)

    def announce(self, how: str) -> None:
        """Print the plan line: how many runs, how many finished, how the rest run."""
        print(f"[experiment] {self.exp.name}: {self.total} runs, {len(self.statuses)} finished, "
              f"{len(self.pending)} to run {how}; writing to {self.exp.output_dir}", flush=True)

    def _ready(self, c: Condition, seed: int) -> bool | None:
        """True: can start; False: wait; None: its dependency failed."""
        dep = _depends(c)
        if dep is None or is_finished(run_dir_of(self.exp, dep, seed)):
            return True
        waiting = (any(p.name == dep and s == seed for p, s in self.pending)
                   or (dep, seed) in self.running)
        return False if waiting else None

    def startable(self, has_room: Callable[[], bool] = lambda: True) -> Iterator[tuple]:
        """The arguments of :func:`_job` for each run that can start now, in order, while
        ``has_room()``. A run given is counted as running until its status is reported; a run
        that cannot run (its dependency did not finish or added no skill) is reported here."""
        for c, seed in list(self.pending):
            if not has_room():
                return
            state = self._ready(c, seed)
            if state is False:
                continue
            self.pending.remove((c, seed))
            args = _job_args(self.exp, self.base_dir, c, seed) if state else (
                f"not run: {_depends(c)} seed {seed} did not finish")
            if isinstance(args, str):
                self.report((c.name, seed, args))
            else:
                self.running.add((c.name, seed))
                yield args

    def report(self, status: tuple[str, int, str]) -> None:
        """Record a run's status and print the numbered progress line."""
        self.running.discard((status[0], status[1]))
        self.statuses.append(status)
        minutes = (time.perf_counter() - self.started_at) / 60
        print(f"[experiment] {len(self.statuses)}/{self.total} {status[0]} seed {status[1]}: "
              f"{status[2]} ({minutes:.1f} min)", flush=True)


#: times the local backend starts a run again after its worker process died (Ray's backend
#: retries as often: ``experiment_ray.RETRIES``); the run resumes from its last checkpoint
WORKER_RETRIES = 3
#: seconds between two looks at the workers when none reports (a result or a death wakes the
#: scheduler at once)
POLL = 0.5


def _schedule(exp: ExperimentSpec, base_dir: Path, n_workers: int) -> list[tuple[str, int, str]]:
    """Run every unfinished (condition, seed) by the rules of :class:`RunPlan` in at most
    ``n_workers`` worker processes (in this process if 1), each running one run at a time and
    kept from one run to the next.

    Runs start only when a worker is free, in the file's order, so a run whose dependency just
    finished is not queued behind every independent run listed after it.

    A worker that dies (kill -9, the kernel's out-of-memory killer, a crash in native code)
    sends no result. Each worker has a pipe of its own to this process (:class:`_Worker`), so
    its death is seen at once (the pipe closes with no result) and leaves nothing locked for
    the others (a ``multiprocessing.Pool``'s shared task queue can be left locked by a killed
    worker, and the pool then waits forever). Its run is started again on a new worker,
    resuming from its last checkpoint, up to :data:`WORKER_RETRIES` times; then it fails, with
    a message naming it.
    """
    plan = RunPlan(exp, base_dir)
    plan.announce(f"with {n_workers} worker(s)")
    if n_workers <= 1:
        while plan.unfinished:
            for args in plan.startable():
                plan.report(_job(args))
        return plan.statuses
    context = mp.get_context("spawn")
    idle: list[_Worker] = []
    busy: dict[tuple[str, int], _Worker] = {}
    deaths: dict[tuple[str, int], int] = {}
    again: list[tuple] = []  # jobs of runs whose worker died, started before new runs

    def start(args: tuple) -> None:
        worker = idle.pop() if idle else _Worker(context)
        if not worker.give(args):  # it died while idle: a new one takes the run
            worker.close()
            worker = _Worker(context)
            worker.give(args)
        busy[(args[3], args[4])] = worker

    previous = _exit_on_sigterm()
    try:
        while plan.unfinished:
            while again and len(busy) < n_workers:
                start(again.pop(0))
            for args in plan.startable(lambda: len(busy) + len(again) < n_workers):
                start(args)
            if not busy:
                continue
            _wait_any([worker.conn for worker in busy.values()], POLL)
            for key, worker in list(busy.items()):
                status = worker.result()
                if status is None:
                    continue
                del busy[key]
                if status is not _DIED:
                    idle.append(worker)
                    plan.report(status)
                    continue
                worker.close()
                deaths[key] = deaths.get(key, 0) + 1
                how = _how_it_died(worker.process.exitcode)
                if deaths[key] > WORKER_RETRIES:
                    why = (f"failed: its worker process died {deaths[key]} times (the last, pid "
                           f"{worker.process.pid}, {how}); run the experiment again to resume it "
                           "from its last checkpoint")
                    plan.report((*key, why))
                    continue
                print(f"[experiment] {key[0]} seed {key[1]}: its worker process (pid "
                      f"{worker.process.pid}) {how}; starting it again from its last "
                      f"checkpoint (retry {deaths[key]} of {WORKER_RETRIES})", flush=True)
                again.append(worker.job)
    except BaseException:  # Ctrl-C or SIGTERM: stop the workers too (runs resume from checkpoints)
        for worker in busy.values():
            worker.process.terminate()
        raise
    finally:
        for worker in idle:
            worker.give(None)  # no more runs: it ends
        for worker in [*idle, *busy.values()]:
            worker.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return plan.statuses


_DIED = ("", 0, "died")  # what _Worker.result gives for a worker that ended without a result


class _Worker:
    """A worker process of the local backend with a duplex pipe of its own: it runs the jobs
    sent to it (:func:`_job`), one at a time, and sends back each run's status."""

    def __init__(self, context: Any):
        self.conn, theirs = context.Pipe()
        self.process = context.Process(target=_worker_loop, args=(theirs, os.getpid()),
                                       name="asa-experiment-worker", daemon=True)
        self.process.start()  # from this thread: see _die_with_parent
        theirs.close()  # the worker holds the only other end: its death closes the pipe
        self.job: tuple | None = None

    def give(self, job: tuple | None) -> bool:
        """Send ``job`` (None: end); False if the worker is gone."""
        self.job = job
        try:
            self.conn.send(job)
        except OSError:  # BrokenPipeError, ConnectionResetError: it died
            return False
        return True

    def result(self) -> tuple[str, int, str] | None:
        """The status the worker sent, :data:`_DIED` if it ended without sending one, or None
        while it runs."""
        if not self.conn.poll():  # true on a status, and on the closed pipe of a dead worker
            return None
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            return _DIED

    def close(self, timeout: float = 30.0) -> None:
        """Wait for the process to end (killing it after ``timeout`` s), then close the pipe."""
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.conn.close()


def _worker_loop(conn: Any, parent: int) -> None:
    """A worker process: run each job it is sent and send back its status, until it is sent
    None or the experiment process is gone. Ctrl-C is left to the experiment process, which
    stops its workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent)
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        conn.send(_job(job))


def _wait_any(conns: list[Any], timeout: float) -> None:
    """Until a worker sends a status or dies (its pipe then closes), or ``timeout`` s."""
    from multiprocessing.connection import wait

    wait(conns, timeout)


def _how_it_died(exitcode: int | None) -> str:
    """``was killed by SIGKILL (kill -9, or out of memory?)``, ``ended with exit status 1``."""
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"was killed by {name}" + (" (kill -9, or out of memory?)" if name == "SIGKILL"
                                          else "")
    return f"ended with exit status {exitcode} before it sent the run's status"


def _die_with_parent(parent: int) -> None:
    """In a worker, first: end it when the experiment process ends, however it ends.

    A worker of a killed experiment (kill -9 leaves no chance to stop the workers) would go
    on training and write a run that a rerun writes too. On Linux the kernel sends SIGKILL on
    the parent's death (``PR_SET_PDEATHSIG``: strictly, when the thread that started the worker
    ends, which is why each worker is started by the scheduling thread itself, never by a
    helper thread); everywhere a watchdog thread exits once the worker has been re-parented.
    """
    import ctypes
    import threading

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()


def _exit_on_sigterm() -> Any:
    """Turn SIGTERM into SystemExit (so the workers are terminated, not orphaned).

    Returns the previous handler, or None where no handler can be set (not the main thread).
    """
    def handler(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:
        return None
