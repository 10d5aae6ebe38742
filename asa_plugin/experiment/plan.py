"""The run plan both backends share (``RunPlan``): the runs of an experiment left to do, skipped when finished, started in the file's order, a run that depends on another condition's same-seed run started once that run has finished (and not run when it added no skill)."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from pathlib import Path

from asa_plugin.experiment.grid import (
    Condition,
    ExperimentSpec,
    _first_skill_iteration,
    condition_seeds,
    is_finished,
    run_dir_of,
)


def _depends(c: Condition) -> str | None:
    """The condition whose same-seed run ``c`` waits for, if any."""
    ref = c.reference_skill
    return ref.at_iteration if ref is not None and isinstance(ref.at_iteration, str) else None


def _job_args(exp: ExperimentSpec, base_dir: Path, c: Condition, seed: int) -> tuple | str:
    """Arguments of :func:`run_job` for one run, or the reason it cannot run."""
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
    the runs :meth:`startable` gives, runs each with :func:`run_job` and hands its status to
    :meth:`report`.
    """

    def __init__(self, exp: ExperimentSpec, base_dir: Path):
        self.exp, self.base_dir = exp, base_dir
        self.statuses: list[tuple[str, int, str]] = []  # every run decided, in that order
        self.pending: list[tuple[Condition, int]] = []  # not started yet, in start order
        self.running: dict[tuple[str, int], float] = {}  # started, not reported: start time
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
        """The arguments of :func:`run_job` for each run that can start now, in order, while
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
                self.running[(c.name, seed)] = time.perf_counter()
                yield args

    def report(self, status: tuple[str, int, str]) -> None:
        """Record a run's status and print the numbered progress line: the run's own wall
        time (when it was started here) and the time since the plan started."""
        now = time.perf_counter()
        started = self.running.pop((status[0], status[1]), None)
        self.statuses.append(status)
        took = "" if started is None else f"{(now - started) / 60:.1f} min, "
        print(f"[experiment] {len(self.statuses)}/{self.total} {status[0]} seed {status[1]}: "
              f"{status[2]} ({took}{(now - self.started_at) / 60:.1f} min elapsed)", flush=True)
