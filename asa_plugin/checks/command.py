"""``asa check SPEC.yaml``: every checker that applies to a spec's components, as a table.

The spec is loaded with tiny budgets (:data:`TINY`: a few env copies, short episodes, one
skill-training iteration; only fields the component's parameter model has, and only ever
lowered), its components are built as ``asa run`` builds them (a section that cannot be built
is reported as ``asa validate`` reports it), and each role's checker runs on them:
:func:`~asa_plugin.checks.suite.check_suite` (env), :func:`~asa_plugin.checks.adapter.check_adapter`
(adapter, with the suite to take the added skill from), and the six of
:mod:`asa_plugin.checks.training`. The stop function, the reward and the skill factory get a
candidate from a small random batch of the suite itself (:func:`~asa_plugin.checks.training.
sample_batch`), with phi fitted as the runner fits it (``skill_goal``). Each row of the table
is ``role | component | check | passed / failed / not applicable / not run``; the messages of
the failed checks and the reasons of the others follow it.
"""

from __future__ import annotations

import tempfile
import warnings
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from asa_plugin.contracts.checking import (
    FAILED,
    NOT_APPLICABLE,
    NOT_RUN,
    PASSED,
    CheckWarning,
    ContractError,
)
from asa_plugin.contracts.optional import Closable
from asa_plugin.plugins.roles import strategy_fields

#: spec section -> field -> the value ``asa check`` lowers it to (when the section's parameter
#: model has the field and its value is a larger integer)
TINY: dict[str, dict[str, int]] = {
    "adapter": {"num_envs": 4, "horizon": 5, "n_steps": 5, "n_epochs": 1, "epochs": 1,
                "n_critic_updates": 1, "minibatches": 1, "cg_max_steps": 3, "critic_steps": 2,
                "low_level_steps_per_iteration": 80},
    "skill_training": {"iterations": 1, "steps_per_iteration": 64, "num_envs": 2, "horizon": 16,
                       "warm_start_epochs": 2, "n_minibatches": 1},
}
#: high-level steps per env copy in one of the adapter's iterations (``budget``)
TINY_STEPS_PER_COPY = 5

#: spec section -> role in the registry (from the role table)
SECTION_ROLES = strategy_fields()


@dataclass
class CheckRow:
    """One check of one component: what ``asa check`` prints a line of."""

    role: str
    component: str
    check: str
    status: str
    detail: str = ""


def tiny_overrides(spec: Any) -> dict[str, Any]:
    """The overrides that give ``spec`` the tiny budgets of :data:`TINY`."""
    overrides: dict[str, Any] = {}
    sections = spec.model_dump()  # each section's validated parameters, as data
    for section, fields in TINY.items():
        config = sections[section]
        lowered = {}
        for field, value in fields.items():
            current = config.get(field)
            if isinstance(current, int) and not isinstance(current, bool) and current > value:
                lowered[field] = value
        if section == "adapter" and isinstance(config.get("batch_size"), int):
            lowered["batch_size"] = None  # the default: a divisor of the tiny rollout
        if lowered:
            overrides[section] = lowered
    copies = overrides.get("adapter", {}).get("num_envs", sections["adapter"].get("num_envs", 1))
    steps = max(1, int(copies or 1)) * TINY_STEPS_PER_COPY
    if spec.budget.steps_per_iteration > steps:
        overrides["budget"] = {"steps_per_iteration": steps}
    return overrides


class _Table:
    """Collects the rows; ``recorder(role, component)`` is a checker's ``record``."""

    def __init__(self) -> None:
        self.rows: list[CheckRow] = []
        self.notes: list[str] = []  # warnings of checks only partly made

    def recorder(self, role: str, component: str) -> Callable[[str, str, str], None]:
        def record(check: str, status: str, detail: str) -> None:
            self.rows.append(CheckRow(role, component, check, status, detail))
        return record

    def run(self, role: str, component: str, checks: Callable[[Any], None]) -> None:
        """``checks(record)``: builds the component's inputs and runs its checker. A failed
        check is in the rows already; anything raised before the first check (the component
        or its inputs could not be made) becomes a failed row of its own."""
        before = len(self.rows)
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always", CheckWarning)
            try:
                checks(self.recorder(role, component))
            except Exception as exc:  # noqa: BLE001 - reported in the table
                if len(self.rows) == before or not isinstance(exc, ContractError):
                    self.rows.append(CheckRow(role, component, "inputs for the checks", FAILED,
                                              f"{type(exc).__name__}: {exc}"))
        for warning in caught:
            text = str(warning.message)
            if not issubclass(warning.category, CheckWarning):
                warnings.warn_explicit(warning.message, warning.category, warning.filename,
                                       warning.lineno)
            elif "' not checked: " not in text:  # a skipped check is a row already
                self.notes.append(f"{role} {component}: {text}")


def check_components(path: str | Path,
                     seed: int | None = None) -> tuple[list[CheckRow], list[str]]:
    """Build the components of the spec at ``path`` with tiny budgets and run every checker
    that applies; the rows of the table, in role order, and the warnings of the checks that
    could be made only in part (:class:`~asa_plugin.contracts.checking.CheckWarning`)."""
    from asa_plugin.checks.adapter import check_adapter
    from asa_plugin.checks.detection import check_decision_rule, check_detector, planted_batch
    from asa_plugin.checks.integration import check_integrator
    from asa_plugin.checks.suite import check_suite
    from asa_plugin.checks.training import (
        candidate_of,
        check_reward,
        check_skill_factory,
        check_stop_function,
        sample_batch,
    )
    from asa_plugin.contracts.protocols import StopFunctionContext, optional_member
    from asa_plugin.run.prepare import _build_run
    from asa_plugin.spec.models import load_spec
    from asa_plugin.spec.types import STEP_LIMIT, fill_skill_cap, marked_fields
    from asa_plugin.training.normalization import goal_normalizer

    layers = [{"seed": seed}] if seed is not None else []
    spec, _ = load_spec(path, overrides=layers or None)
    spec, _ = load_spec(path, overrides=[*layers, tiny_overrides(spec)])
    with tempfile.TemporaryDirectory() as tmp:
        run = _build_run(spec, Path(tmp) / "run", path, show_progress=False)
    registry, suite = run.registry, run.suite
    kind = {section: getattr(spec, section).kind for section in SECTION_ROLES}
    table = _Table()

    table.run("env", kind["env"], lambda record: check_suite(suite, record=record))
    table.run("detector", kind["detector"], lambda record: check_detector(
        run.detector, planted_batch(n_skills=max(4, int(run.adapter.n_skills))), record=record))
    table.run("decision_rule", kind["decision_rule"], lambda record: check_decision_rule(
        lambda: registry.build("decision_rule", spec.decision_rule), record=record))

    skill_cap = run.skill_cap
    made: dict[str, Any] = {}  # the sample batch, its candidate and phi (None: not made)

    def inputs() -> tuple[Any, Any, Any]:
        """The suite's sample batch, a candidate of it and phi, made once."""
        if not made:
            made["batch"] = batch = sample_batch(suite, skill_cap, seed=spec.seed)
            made["candidate"] = candidate = candidate_of(batch)
            if candidate is None:
                raise ContractError("the suite's sample batch (random skills in 4 copies) has "
                                    "no two consecutive steps to make a candidate of")
            goal = spec.skill_goal
            made["normalizer"] = goal_normalizer(batch, candidate, goal.dims,
                                                 goal.max_change_rate)
        if made["candidate"] is None:
            raise ContractError("no candidate in the suite's sample batch")
        return made["batch"], made["candidate"], made["normalizer"]

    def stop_function() -> Any:
        _, candidate, normalizer = inputs()
        context = StopFunctionContext(
            end_observations=candidate.end_observations, normalizer=normalizer,
            predicates=optional_member(suite, "predicates", "EnvSuite"), skill_cap=skill_cap)
        return registry.build("stop_function", spec.stop_function, context=context)

    def reward_checks(record: Any) -> None:
        batch, _, normalizer = inputs()
        check_reward(registry.build("reward", spec.reward), batch.all_observations(),
                     normalizer, record=record)

    def stop_checks(record: Any) -> None:
        stop_spec = fill_skill_cap(spec.stop_function, skill_cap, "stop_function")
        limits = [getattr(stop_spec, name) for name in marked_fields(stop_spec, STEP_LIMIT)]
        check_stop_function(stop_function(), inputs()[0].all_observations(),
                            limits[0] if limits else None, record=record)

    def skill_factory_checks(record: Any) -> None:
        _, candidate, normalizer = inputs()
        check_skill_factory(run.skill_factory, suite, candidate,
                            registry.build("reward", spec.reward), normalizer, stop_function(),
                            skill_cap=skill_cap, seed=spec.seed, record=record)

    table.run("reward", kind["reward"], reward_checks)
    table.run("stop_function", kind["stop_function"], stop_checks)
    table.run("integrator", kind["integrator"],
              lambda record: check_integrator(run.integrator, record=record))
    table.run("adapter", kind["adapter"], lambda record: check_adapter(
        lambda: registry.build("adapter", spec.adapter, suite=suite, seed=spec.seed,
                               steps_per_iteration=spec.budget.steps_per_iteration),
        suite=suite, record=record))
    table.run("skill_factory", kind["skill_training"], skill_factory_checks)
    if isinstance(run.adapter, Closable):
        run.adapter.close()
    return table.rows, table.notes


def format_rows(rows: list[CheckRow], notes: list[str] = ()) -> str:
    """The table ``asa check`` prints, then the failures' messages, the reasons of the
    checks not applicable, the ``notes`` (what a passed check could not tell), and a count."""
    header = CheckRow("ROLE", "COMPONENT", "CHECK", "RESULT")
    cells = [(r.role, r.component, r.check, r.status) for r in [header, *rows]]
    widths = [max(len(c[i]) for c in cells) for i in range(3)]
    lines = ["  ".join(c[i].ljust(widths[i]) for i in range(3)) + "  " + c[3] for c in cells]
    for status, title in ((FAILED, "failed"), (NOT_APPLICABLE, "not applicable")):
        chosen = [r for r in rows if r.status == status]
        if chosen:
            lines += ["", f"{title}:"]
            lines += [f"  {r.role} {r.component}, {r.check}: {r.detail}" for r in chosen]
    if notes:
        lines += ["", "warnings:"] + [f"  {note}" for note in notes]
    counts = {s: sum(r.status == s for r in rows) for s in (PASSED, FAILED, NOT_APPLICABLE,
                                                             NOT_RUN)}
    lines += ["", ", ".join(f"{n} {s}" for s, n in counts.items() if n or s in (PASSED,
                                                                                  FAILED))]
    return "\n".join(lines)
