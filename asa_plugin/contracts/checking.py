"""The checks the host makes of a plugin's objects while it runs (members a contract requires, an iteration's metrics and batch: :func:`check_members`, :func:`check_iteration`), and what every checker reports with (:class:`ContractError`, :class:`Checks`, :class:`CheckWarning`)."""

from __future__ import annotations

import math
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from typing import Any

import numpy as np

from asa_plugin.contracts.protocols import REQUIRED_METRICS
from asa_plugin.contracts.records import Batch, HighLevelStep, Trajectory
from asa_plugin.errors import AsaError


class ContractError(AsaError, TypeError):
    """An object breaks a contract of :mod:`asa_plugin.contracts.protocols`; the message says how."""


class CheckWarning(UserWarning):
    """A check that could not be made; the message says which, and why."""


PASSED, FAILED, NOT_APPLICABLE, NOT_RUN = "passed", "failed", "not applicable", "not run"


#: ``record(check, status, detail)``: told how each check of a component went
Record = Callable[[str, str, str], None]


class Checks:
    """The named checks of one component, run in order; each outcome goes to ``record``.

    ``with checks.check(name): ...`` passes unless the block raises: a :class:`ContractError`
    fails the check and every later one is ``not run``; any other exception of the component
    fails it too, as a :class:`ContractError` naming the check. :meth:`skip` records
    ``not applicable`` with the reason and warns (:class:`CheckWarning`) unless told not to.
    """

    def __init__(self, record: Record | None, names: Sequence[str], who: str):
        self.record = record
        self.pending = list(names)
        self.who = who

    def _tell(self, name: str, status: str, detail: str = "") -> None:
        if name in self.pending:
            self.pending.remove(name)
        if self.record is not None:
            self.record(name, status, detail)

    @contextmanager
    def check(self, name: str) -> Iterator[None]:
        try:
            yield
        except ContractError as exc:
            self._fail(name, str(exc))
            raise
        except Exception as exc:
            message = (f"{self.who}: raised {type(exc).__name__} while checking {name!r}: "
                       f"{exc}")
            self._fail(name, message)
            raise ContractError(message) from exc
        self._tell(name, PASSED)

    def _fail(self, name: str, message: str) -> None:
        self._tell(name, FAILED, message)
        for later in list(self.pending):
            self._tell(later, NOT_RUN, f"not run: the check {name!r} failed")

    def skip(self, name: str, why: str, warn: bool = True) -> None:
        """Record ``name`` as not applicable; ``warn=False`` for a check of an optional member
        the component does not have (nothing the author should hear about)."""
        if warn:
            warnings.warn(f"{self.who}: {name!r} not checked: {why}", CheckWarning, stacklevel=3)
        self._tell(name, NOT_APPLICABLE, why)


def type_name(obj: Any) -> str:
    return type(obj).__name__


def require_callable(obj: Any, contract: str, members: tuple[str, ...]) -> None:
    for member in members:
        if not callable(getattr(obj, member, None)):
            raise ContractError(
                f"{contract}.{member}: {type_name(obj)} has no method {member}(); you must "
                f"implement it (see asa_plugin.contracts.protocols.{contract})"
            )


def calling(member: str, function: Callable[..., Any], *args: Any, **kwargs: Any) -> Any:
    """``function(*args, **kwargs)``; an exception it raises becomes a :class:`ContractError`
    naming ``member`` (e.g. ``HRLAdapter.load``), with the component's own error after it."""
    try:
        return function(*args, **kwargs)
    except ContractError:
        raise
    except Exception as exc:
        raise ContractError(f"{member} raised {type(exc).__name__}: {exc}") from exc


def same_value(a: Any, b: Any) -> bool:
    """Equal plain data (numbers, strings, arrays, lists, tuples, dicts; NaN equals NaN)."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        if a.shape != b.shape or a.dtype.kind != b.dtype.kind:
            return False
        if a.dtype.kind in "fc":
            return bool(np.array_equal(a, b, equal_nan=True))
        return bool(np.array_equal(a, b))
    if isinstance(a, dict) and isinstance(b, dict):
        return a.keys() == b.keys() and all(same_value(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        return len(a) == len(b) and all(same_value(x, y) for x, y in zip(a, b))
    if isinstance(a, (float, np.floating)) and isinstance(b, (float, np.floating)):
        return (math.isnan(a) and math.isnan(b)) or a == b
    try:
        return bool(a == b)
    except Exception:  # noqa: BLE001 - incomparable: not the same
        return False


def check_suite_members(suite: Any) -> None:
    """``env_id`` (str) and the four methods of :class:`~asa_plugin.contracts.protocols.EnvSuite`."""
    if not isinstance(getattr(suite, "env_id", None), str):
        raise ContractError(
            f"EnvSuite.env_id: {type_name(suite)} must have a string env_id (its gymnasium id, "
            f"e.g. 'me/MyEnv-v0'), not {getattr(suite, 'env_id', None)!r}"
        )
    require_callable(suite, "EnvSuite", ("make_env", "make_vector_env", "skills",
                                          "reference_skills"))
    cap = getattr(suite, "skill_cap", None)
    if cap is not None and (not isinstance(cap, (int, np.integer)) or cap < 1):
        raise ContractError(f"EnvSuite.skill_cap: must be an int >= 1 (primitive steps of one "
                            f"skill execution) or absent, not {cap!r}")


def check_adapter_members(adapter: Any) -> None:
    """``n_skills`` (int >= 1) and the methods of :class:`~asa_plugin.contracts.protocols.HRLAdapter`."""
    n = getattr(adapter, "n_skills", None)
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise ContractError(f"HRLAdapter.n_skills: {type_name(adapter)} must have n_skills, the "
                            f"number of skills it chooses from (an int >= 1), not {n!r}")
    require_callable(adapter, "HRLAdapter", ("train_iteration", "collect_batch", "add_skill",
                                              "save", "load"))
    skills = getattr(adapter, "skills", None)
    if skills is not None and len(list(skills)) != n:
        raise ContractError(f"HRLAdapter.skills: lists {len(list(skills))} skills but n_skills "
                            f"is {n}; it must list the executable skills in action order")


def check_metrics(metrics: Any, adapter: Any = None) -> None:
    """What ``train_iteration()`` returned: a dict with :data:`REQUIRED_METRICS` as numbers."""
    who = f"{type_name(adapter)}." if adapter is not None else ""
    if not isinstance(metrics, dict):
        raise ContractError(f"HRLAdapter.train_iteration(): {who}train_iteration() must return "
                            f"a dict of metrics, not {type(metrics).__name__}")
    missing = [k for k in REQUIRED_METRICS if k not in metrics]
    if missing:
        raise ContractError(f"HRLAdapter.train_iteration(): the metrics lack {missing}; it must "
                            f"return at least {list(REQUIRED_METRICS)} (NaN averages when no "
                            "episode ended)")
    for key in REQUIRED_METRICS:
        try:
            value = float(metrics[key])
        except (TypeError, ValueError):
            raise ContractError(f"HRLAdapter.train_iteration(): metric {key!r} must be a "
                                f"number, not {metrics[key]!r}") from None
        if key in ("low_level_steps", "n_episodes") and not (math.isfinite(value) and value >= 0):
            raise ContractError(f"HRLAdapter.train_iteration(): metric {key!r} must be a "
                                f"count >= 0, not {value}")


def check_batch(batch: Any, n_skills: int, require_states: bool = True) -> None:
    """What ``collect_batch()`` returned, for an agent that chose from ``n_skills`` skills."""
    if not isinstance(batch, Batch):
        raise ContractError(f"HRLAdapter.collect_batch(): must return an asa_plugin.contracts.records."
                            f"Batch, not {type(batch).__name__}")
    if batch.n_skills != n_skills:
        raise ContractError(f"HRLAdapter.collect_batch(): Batch.n_skills is {batch.n_skills} but "
                            f"the agent chose from {n_skills} skills; set n_skills to the size "
                            "of the skill set the batch was sampled with (the null count uses it)")
    for t, traj in enumerate(batch.trajectories):
        if not isinstance(traj, Trajectory):
            raise ContractError(f"HRLAdapter.collect_batch(): trajectories[{t}] must be a "
                                f"Trajectory, not {type(traj).__name__}")
        for s, step in enumerate(traj.steps):
            if not isinstance(step, HighLevelStep):
                raise ContractError(f"trajectories[{t}].steps[{s}] must be a HighLevelStep")
            if not 0 <= step.skill < n_skills:
                raise ContractError(f"trajectories[{t}].steps[{s}].skill is {step.skill}, not a "
                                    f"skill index in 0..{n_skills - 1}")
            if require_states and (step.start_state is None or step.end_state is None):
                raise ContractError(
                    f"trajectories[{t}].steps[{s}]: start_state and end_state are required "
                    "(VectorEnv.get_state); ASA trains new skills from the restored start states"
                )


def check_contiguous(batch: Batch) -> None:
    """Each trajectory holds consecutive skill executions of one env copy, in order: every
    step starts where the previous one ended (observation and, when recorded, state)."""
    for t, traj in enumerate(batch.trajectories):
        for s in range(1, len(traj.steps)):
            before, step = traj.steps[s - 1], traj.steps[s]
            same_obs = same_value(np.asarray(before.end_obs), np.asarray(step.start_obs))
            states = before.end_state is not None and step.start_state is not None
            if same_obs and (not states or same_value(before.end_state, step.start_state)):
                continue
            what = "start_obs" if not same_obs else "start_state"
            raise ContractError(
                f"HRLAdapter.collect_batch(): trajectories[{t}] is not contiguous: steps[{s}]."
                f"{what} is not steps[{s - 1}].{what.replace('start', 'end')}; a trajectory must "
                "hold the consecutive skill executions of one env copy in the order they ran "
                "(each starts where the previous one ended): do not reorder, shuffle or mix "
                "the steps of different copies (the detector counts sequences along them)")


def check_members(suite: Any, adapter: Any) -> None:
    """The cheap checks ``asa run`` makes when it has built the suite and the adapter."""
    check_suite_members(suite)
    check_adapter_members(adapter)


def check_iteration(adapter: Any, metrics: Any, batch: Any, n_skills: int,
                    require_states: bool = True) -> None:
    """The checks ``asa run`` makes after the first iteration (metrics and batch)."""
    check_metrics(metrics, adapter)
    check_batch(batch, n_skills, require_states)


def is_real_number(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)
