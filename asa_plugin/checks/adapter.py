"""Check an env suite or an HRL adapter against the contracts of :mod:`asa_plugin.contracts.protocols`.

In the spirit of gymnasium's ``env_checker``: small ``check_*`` functions, each testing one
promise and raising :class:`ContractError` with a message that names the member and what was
expected. :func:`check_suite` and :func:`check_adapter` run them all; ``asa run`` runs the cheap
ones when it builds the components (:func:`check_members`) and after the first iteration
(:func:`check_iteration`), so a wrong adapter fails at once with a clear message instead of
later inside the run loop. The strategies (detector, decision rule, reward, stop function,
integrator, skill factory) have theirs in :mod:`asa_plugin.checks.roles`; ``asa check
SPEC.yaml`` runs every one that applies to a spec's components (:mod:`asa_plugin.checks.command`).

A check that cannot be made (an adapter without ``skills`` and no suite to take a skill from,
an optimizer without state yet) is never skipped silently: it warns with a
:class:`CheckWarning` saying what was not checked and why. Every ``check_*`` that runs several
checks takes ``record(check, status, detail)``, told how each went (``passed``, ``failed``,
``not applicable``, or ``not run`` after an earlier failure): that is how ``asa check`` builds
its table.

Typical use, while writing an adapter::

    from asa_plugin.checks.adapter import check_adapter, check_suite
    check_suite(MySuite())
    check_adapter(lambda: MyAdapter(suite=MySuite(), seed=0, steps_per_iteration=20),
                  suite=MySuite())
"""

from __future__ import annotations

import math
import random
import tempfile
import warnings
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import numpy as np

from asa_plugin.contracts.protocols import REQUIRED_METRICS, TrainedSkill
from asa_plugin.contracts.records import Batch, Candidate, HighLevelStep, Trajectory
from asa_plugin.errors import AsaError
from asa_plugin.storage.plain_state import checkpointable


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
    fails it too, as a :class:`ContractError` naming the check. :meth:`skip` warns
    (:class:`CheckWarning`) and records ``not applicable`` with the reason.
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

    def skip(self, name: str, why: str) -> None:
        warnings.warn(f"{self.who}: {name!r} not checked: {why}", CheckWarning, stacklevel=3)
        self._tell(name, NOT_APPLICABLE, why)


def _name(obj: Any) -> str:
    return type(obj).__name__


def _require_callable(obj: Any, contract: str, members: tuple[str, ...]) -> None:
    for member in members:
        if not callable(getattr(obj, member, None)):
            raise ContractError(
                f"{contract}.{member}: {_name(obj)} has no method {member}(); you must "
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


# ---- env suites -------------------------------------------------------------------------


def check_suite_members(suite: Any) -> None:
    """``env_id`` (str) and the four methods of :class:`~asa_plugin.contracts.protocols.EnvSuite`."""
    if not isinstance(getattr(suite, "env_id", None), str):
        raise ContractError(
            f"EnvSuite.env_id: {_name(suite)} must have a string env_id (its gymnasium id, "
            f"e.g. 'me/MyEnv-v0'), not {getattr(suite, 'env_id', None)!r}"
        )
    _require_callable(suite, "EnvSuite", ("make_env", "make_vector_env", "skills",
                                          "reference_skills"))
    cap = getattr(suite, "skill_cap", None)
    if cap is not None and (not isinstance(cap, (int, np.integer)) or cap < 1):
        raise ContractError(f"EnvSuite.skill_cap: must be an int >= 1 (primitive steps of one "
                            f"skill execution) or absent, not {cap!r}")


def check_vector_env(env: Any, num_envs: int) -> None:
    """A :class:`~asa_plugin.contracts.protocols.VectorEnv`: sizes, masked steps, state round trip."""
    where = f"VectorEnv ({_name(env)})"
    if getattr(env, "num_envs", None) != num_envs:
        raise ContractError(f"{where}.num_envs: make_vector_env({num_envs}, seed) must give "
                            f"num_envs == {num_envs}, not {getattr(env, 'num_envs', None)!r}")
    _require_callable(env, "VectorEnv", ("seed", "reset_at", "step", "observations",
                                         "get_state", "set_state"))
    obs = np.asarray(env.reset_at(np.arange(num_envs)))
    if obs.ndim < 1 or obs.shape[0] != num_envs:
        raise ContractError(f"{where}.reset_at(indices): must return one observation row per "
                            f"index, shape ({num_envs}, d), not {obs.shape}")
    if np.asarray(env.observations()).shape != obs.shape:
        raise ContractError(f"{where}.observations(): must return shape {obs.shape} (every "
                            f"copy's observation), not {np.asarray(env.observations()).shape}")
    actions = np.stack([env.action_space.sample() for _ in range(num_envs)])
    mask = np.zeros(num_envs, dtype=bool)
    mask[0] = True
    before = np.asarray(env.observations()).copy()
    result = env.step(actions, mask)
    if not (isinstance(result, tuple) and len(result) == 3):
        raise ContractError(f"{where}.step(actions, mask): must return (observations, rewards, "
                            f"terminated), not {type(result).__name__}")
    new_obs, rewards, terminated = (np.asarray(x) for x in result)
    if new_obs.shape != obs.shape or rewards.shape != (num_envs,) or \
            terminated.shape != (num_envs,):
        raise ContractError(f"{where}.step: must return shapes {obs.shape}, ({num_envs},), "
                            f"({num_envs},); got {new_obs.shape}, {rewards.shape}, "
                            f"{terminated.shape}")
    if num_envs > 1 and not np.array_equal(new_obs[1:], before[1:]):
        raise ContractError(f"{where}.step(actions, mask): copies outside the mask must not "
                            "move (the sampler keeps skills running in some copies only)")
    state = env.get_state(0)
    env.step(actions, mask)
    restored = np.asarray(env.set_state(0, state))
    if not np.allclose(restored, new_obs[0]):
        raise ContractError(f"{where}.set_state(0, get_state(0)) must return the observation "
                            "of that state (new skills are trained from restored states)")


def check_skills(skills: Any, env: Any, where: str = "EnvSuite.skills()") -> None:
    """Every skill has a name and a stop function and acts on a batch of slots."""
    if not isinstance(skills, (list, tuple)) or not skills:
        raise ContractError(f"{where}: must return a non-empty list of Skill objects, not "
                            f"{skills!r}")
    n = env.num_envs
    slots = np.arange(n)
    obs = np.asarray(env.observations())
    for i, skill in enumerate(skills):
        label = f"{where}[{i}] ({_name(skill)})"
        if not isinstance(getattr(skill, "name", None), str):
            raise ContractError(f"{label}.name: every skill needs a string name")
        _require_callable(skill, "Skill", ("reset", "begin", "act"))
        stop = getattr(skill, "stop_function", None)
        if stop is None or not all(callable(getattr(stop, m, None))
                                   for m in ("reset", "begin", "should_stop")):
            raise ContractError(f"{label}.stop_function: must be a StopFunction with reset(), "
                                "begin() and should_stop() (asa_plugin.contracts.protocols.StopFunction)")
        skill.reset(n, np.random.default_rng(0))
        skill.begin(slots, obs)
        actions = np.asarray(skill.act(obs, np.zeros(n, dtype=np.int64), slots))
        if actions.shape[:1] != (n,):
            raise ContractError(f"{label}.act(observations, steps, slots): must return one "
                                f"action per slot ({n}), not shape {actions.shape}")


SUITE_CHECKS = ("members", "vector env", "skills", "reference skills")


def check_suite(suite: Any, num_envs: int = 2, seed: int = 0,
                record: Record | None = None) -> None:
    """Every check of an :class:`~asa_plugin.contracts.protocols.EnvSuite` (builds a small vector env).

    An empty ``reference_skills()`` is allowed (only the skill-quality experiment,
    ``reference_skill:`` in a spec, needs them) but warns; one without ``ideal`` and ``bad``
    warns too."""
    checks = Checks(record, SUITE_CHECKS, f"EnvSuite ({_name(suite)})")
    with checks.check("members"):
        check_suite_members(suite)
    env = None
    try:
        with checks.check("vector env"):
            env = calling("EnvSuite.make_vector_env", suite.make_vector_env, num_envs, seed)
            check_vector_env(env, num_envs)
        with checks.check("skills"):
            check_skills(calling("EnvSuite.skills", suite.skills), env)
        with checks.check("reference skills"):
            references = calling("EnvSuite.reference_skills", suite.reference_skills)
            if not isinstance(references, dict):
                raise ContractError("EnvSuite.reference_skills(): must return a dict name -> "
                                    f"Skill (at least 'ideal' and 'bad'), not "
                                    f"{type(references).__name__}")
            if references:
                check_skills(list(references.values()), env, "EnvSuite.reference_skills()")
        if not references:
            warnings.warn(f"EnvSuite ({_name(suite)}).reference_skills() is empty: the "
                          "skill-quality experiment (reference_skill: in a spec) cannot run "
                          "with this suite; give at least 'ideal' and 'bad'", CheckWarning,
                          stacklevel=2)
        elif not {"ideal", "bad"} <= set(references):
            warnings.warn(f"EnvSuite ({_name(suite)}).reference_skills() has "
                          f"{sorted(references)}, not 'ideal' and 'bad': the skill-quality "
                          "trios of an experiment name those two", CheckWarning, stacklevel=2)
    finally:
        close = getattr(env, "close", None)
        if env is not None and callable(close):
            close()


# ---- adapters ---------------------------------------------------------------------------


def check_adapter_members(adapter: Any) -> None:
    """``n_skills`` (int >= 1) and the methods of :class:`~asa_plugin.contracts.protocols.HRLAdapter`."""
    n = getattr(adapter, "n_skills", None)
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise ContractError(f"HRLAdapter.n_skills: {_name(adapter)} must have n_skills, the "
                            f"number of skills it chooses from (an int >= 1), not {n!r}")
    _require_callable(adapter, "HRLAdapter", ("train_iteration", "collect_batch", "add_skill",
                                              "save", "load"))
    skills = getattr(adapter, "skills", None)
    if skills is not None and len(list(skills)) != n:
        raise ContractError(f"HRLAdapter.skills: lists {len(list(skills))} skills but n_skills "
                            f"is {n}; it must list the executable skills in action order")


def check_metrics(metrics: Any, adapter: Any = None) -> None:
    """What ``train_iteration()`` returned: a dict with :data:`REQUIRED_METRICS` as numbers."""
    who = f"{_name(adapter)}." if adapter is not None else ""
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


def check_iteration_split(first: tuple[dict, Batch], second: tuple[dict, Batch]) -> str:
    """Two consecutive iterations' ``(metrics, batch)``: each batch holds the steps sampled in
    its own iteration (an episode running on across the boundary is split there): no step or
    trajectory of the first batch again in the second, and, when the steps carry their
    ``low_level_steps``, never more primitive steps in the batches so far than the iterations
    reported sampling. Returns a note on what this cannot tell ('' when nothing): fewer steps
    in a batch than sampled are fine for skill executions still running when the iteration
    ended (they are booked in the next batch), not for whole episodes held back."""
    seen = {id(step) for traj in first[1].trajectories for step in traj.steps}
    seen_traj = {id(traj) for traj in first[1].trajectories}
    for t, traj in enumerate(second[1].trajectories):
        if id(traj) in seen_traj or any(id(step) in seen for step in traj.steps):
            raise ContractError(
                f"HRLAdapter.collect_batch(): the second iteration's trajectories[{t}] holds "
                "steps of the first iteration's batch; a batch must hold only the steps sampled "
                "in its own iteration (an episode that runs on across the iteration boundary is "
                "split there, as HierarchySampler.pop_trajectories does)")
    notes = []
    in_batches = sampled = 0
    for i, (metrics, batch) in enumerate((first, second), start=1):
        summed = sum(int(step.low_level_steps) for traj in batch.trajectories
                     for step in traj.steps)
        reported = float(metrics["low_level_steps"])
        if summed == 0 and reported > 0:
            notes.append(f"iteration {i}'s steps carry no low_level_steps (detector."
                         "max_duration needs them)")
            continue
        in_batches, sampled = in_batches + summed, sampled + reported
        if in_batches > sampled:
            raise ContractError(
                f"HRLAdapter.collect_batch(): the batches of iterations 1..{i} hold {in_batches} "
                f"primitive steps (the sum of their HighLevelStep.low_level_steps) but "
                f"train_iteration() reported sampling {sampled:g} (low_level_steps); a batch "
                "must hold only the skill executions of its own iteration, none of an earlier "
                "one (split running episodes at the iteration boundary)")
        if summed < reported:
            notes.append(f"iteration {i}'s batch holds {summed} of the {reported:g} primitive "
                         "steps sampled (fine for executions still running at its end)")
    return "; ".join(notes)


# -- what the adapter checks compare ---------------------------------------------------------


def _fingerprint(metrics: dict, batch: Batch) -> tuple:
    """What two runs of an adapter are compared by: the required metrics and every step."""
    values = tuple(float(metrics[k]) for k in REQUIRED_METRICS)
    steps = tuple(
        tuple((int(s.skill), np.asarray(s.start_obs).tobytes(), np.asarray(s.end_obs).tobytes(),
               int(s.low_level_steps), float(s.reward)) for s in traj.steps)
        for traj in batch.trajectories)
    return values, steps


def _difference(a: tuple, b: tuple, label: str) -> str | None:
    """Where two fingerprints differ, in words, or None when they are the same."""
    for key, x, y in zip(REQUIRED_METRICS, a[0], b[0]):
        if not same_value(x, y):
            return f"{label}: metric {key} {x!r} vs {y!r}"
    if len(a[1]) != len(b[1]):
        return f"{label}: {len(a[1])} vs {len(b[1])} trajectories"
    for t, (x, y) in enumerate(zip(a[1], b[1])):
        if x != y:
            return f"{label}: trajectories[{t}] differ (skills {[s[0] for s in x]} vs " \
                   f"{[s[0] for s in y]})"
    return None


def _first_difference(a: list[tuple], b: list[tuple]) -> str | None:
    for i, (x, y) in enumerate(zip(a, b), start=1):
        found = _difference(x, y, f"iteration {i}")
        if found:
            return found
    return None


#: the global generators an adapter must not draw from: name -> (seed it, save, restore)
def _global_generators() -> dict[str, tuple[Callable, Callable, Callable]]:
    found = {
        "random": (random.seed, random.getstate, random.setstate),
        "numpy's np.random": (lambda s: np.random.seed(s), np.random.get_state,
                              np.random.set_state),
    }
    try:
        import torch
    except ImportError:  # an adapter without torch: two generators to watch
        return found
    found["torch's"] = (torch.manual_seed, torch.get_rng_state, torch.set_rng_state)
    return found


@contextmanager
def _kept_globals() -> Iterator[None]:
    """Run the block, then put every global generator's state back as it was."""
    generators = _global_generators()
    saved = {name: get() for name, (_, get, _) in generators.items()}
    try:
        yield
    finally:
        for name, (_, _, put) in generators.items():
            put(saved[name])


def _seed_globals(run: int, phase: int, only: str | None = None) -> None:
    """Seed the global generators for ``phase`` (0: building the adapter, i: before its
    iteration i) of the checks' ``run`` 1, 2, 3 ...: seed ``100 * run + phase``, so that every
    phase of every run starts them anew (an adapter that seeds them once when built and then
    draws from them is caught too). With ``only``, that generator gets this run's seed and
    the others run 1's."""
    for name, (seed, _, _) in _global_generators().items():
        seed(100 * (run if only in (None, name) else 1) + phase)


def _iterate(adapter: Any, n_skills: int) -> tuple[dict, Batch]:
    """One ``train_iteration`` and ``collect_batch``, checked."""
    metrics = calling("HRLAdapter.train_iteration", adapter.train_iteration)
    check_metrics(metrics, adapter)
    batch = calling("HRLAdapter.collect_batch", adapter.collect_batch)
    check_batch(batch, n_skills)
    return metrics, batch


def _close(adapter: Any) -> None:
    for holder in (adapter, getattr(adapter, "vec_env", None)):
        close = getattr(holder, "close", None)
        if callable(close):
            try:
                close()
            except Exception:  # noqa: BLE001, S110 - closing a checked adapter: best effort
                pass
            return


def _run_fresh(make_adapter: Callable[[], Any], run: int, iterations: int, n_skills: int,
               only: str | None = None) -> list[tuple]:
    """Fingerprints of ``iterations`` iterations of a fresh adapter, the global generators
    seeded for ``run`` (:func:`_seed_globals`) before it is built and before each iteration."""
    with _kept_globals():
        _seed_globals(run, 0, only)
        adapter = calling("the adapter's factory", make_adapter)
        try:
            found = []
            for i in range(1, iterations + 1):
                _seed_globals(run, i, only)
                found.append(_fingerprint(*_iterate(adapter, n_skills)))
            return found
        finally:
            _close(adapter)


def check_global_rng(make_adapter: Callable[[], Any], reference: list[tuple],
                     n_skills: int) -> None:
    """A fresh adapter built and trained with the global generators (``random``, numpy's
    ``np.random``, torch's) seeded otherwise (:func:`_seed_globals` run 2) gives the same
    results as ``reference`` (the fingerprints of the first iterations of run 1); else say
    which generator it depends on, or that it is not reproducible at all."""
    other = _run_fresh(make_adapter, 2, len(reference), n_skills)
    difference = _first_difference(reference, other)
    if difference is None:
        return
    again = _run_fresh(make_adapter, 1, len(reference), n_skills)
    if _first_difference(reference, again) is not None:
        raise ContractError(
            f"HRLAdapter: two adapters built alike with the same seed gave different results "
            f"({_first_difference(reference, again)}); an adapter must depend only on its "
            "seed: seed every generator it makes (np.random.default_rng(seed)), and do not use "
            "the clock or unseeded generators")
    used = [name for name in _global_generators()
            if _first_difference(reference, _run_fresh(make_adapter, 2, len(reference),
                                                       n_skills, only=name)) is not None]
    raise ContractError(
        f"HRLAdapter: the results depend on the global random generator(s) "
        f"{', '.join(used) or 'together'} ({difference} when they were seeded otherwise); "
        "an adapter must keep its own generators (np.random.default_rng(seed), a "
        "torch.Generator, or the global states saved and restored around its work, as "
        "OptionsAdapter._own_rngs does): other components reseed the global ones, and a "
        "resumed run does not restore them")


# -- add_skill -----------------------------------------------------------------------------


@checkpointable
class _StaySkill:
    """A skill for :func:`check_adapter`'s add_skill test: acts as a copy of an existing one."""

    name = "check_added"

    def __init__(self, skill: Any):
        self.inner = skill
        self.stop_function = skill.stop_function

    def reset(self, num_slots: int, rng: np.random.Generator) -> None:
        self.inner.reset(num_slots, rng)

    def begin(self, slots: np.ndarray, start_observations: np.ndarray) -> None:
        self.inner.begin(slots, start_observations)

    def act(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        return self.inner.act(observations, steps, slots)


class _FavourNew:
    """An integrator for the add_skill test: a zero row and the bias ``logsumexp`` of the old
    ones, so that where the old rows add little (a young policy) the new skill is about as
    likely as all the others together: chosen at once, and the sampling still random (what
    the resume check needs)."""

    def __call__(self, weight: Any, bias: Any, context: Any) -> tuple[Any, Any]:
        import torch

        weight = torch.as_tensor(weight).detach()
        grown = torch.cat([weight, torch.zeros_like(weight[:1])], dim=0)
        if bias is None:
            return grown, None
        bias = torch.as_tensor(bias).detach()
        return grown, torch.cat([bias, torch.logsumexp(bias, 0).reshape(1)], dim=0)


def _fresh_skill(suite: Any, adapter: Any) -> Any:
    """A new copy of a skill the agent has: the suite's first, else a copy of the adapter's
    first through plain_state (itself if it cannot be copied); None when there is none."""
    if suite is not None:
        skills = list(calling("EnvSuite.skills", suite.skills))
        if skills:
            return skills[0]
    skills = getattr(adapter, "skills", None)
    if skills:
        from asa_plugin.storage.plain_state import NotPlainData, dumps, loads

        first = next(iter(skills))
        try:
            return loads(dumps(first, "HRLAdapter.skills[0]"))
        except NotPlainData:
            return first
    return None


def _candidate_of(batch: Batch) -> Candidate | None:
    """A one-occurrence candidate from a batch: its first two consecutive steps (or one;
    None for a batch without steps)."""
    traj = next((t for t in batch.trajectories if len(t) >= 2), None) or \
        next((t for t in batch.trajectories if len(t)), None)
    if traj is None:
        return None
    steps = traj.steps[:2]
    return Candidate(skills=tuple(int(s.skill) for s in steps), count=1, null_count=1.0,
                     f_score=1.0, start_observations=np.asarray([steps[0].start_obs]),
                     end_observations=np.asarray([steps[-1].end_obs]),
                     start_states=[steps[0].start_state], end_states=[steps[-1].end_state])


def _optimizers(adapter: Any) -> list[tuple[str, Any]]:
    """``(path, torch optimizer)`` reachable from ``adapter`` (attributes, lists, dicts)."""
    try:
        import torch
    except ImportError:
        return []
    found: list[tuple[str, Any]] = []
    seen: set[int] = set()

    def walk(obj: Any, path: str, depth: int) -> None:
        if id(obj) in seen or depth < 0:
            return
        seen.add(id(obj))
        if isinstance(obj, torch.optim.Optimizer):
            found.append((path, obj))
            return
        if isinstance(obj, (str, bytes, int, float, np.ndarray, torch.Tensor, type)):
            return
        if isinstance(obj, dict):
            items = list(obj.items())[:256]
            for key, value in items:
                walk(value, f"{path}[{key!r}]", depth - 1)
            return
        if isinstance(obj, (list, tuple)):
            for i, value in enumerate(list(obj)[:256]):
                walk(value, f"{path}[{i}]", depth - 1)
            return
        attributes = getattr(obj, "__dict__", None)
        if isinstance(attributes, dict) and type(obj).__module__ != "builtins":
            for key, value in list(attributes.items()):
                walk(value, f"{path}.{key}", depth - 1)

    walk(adapter, "adapter", 5)
    return found


def _optimizer_moments(optimizer: Any) -> dict[tuple[int, int], dict[str, Any]]:
    """(group, position) -> copies of the per-parameter state tensors of ``optimizer``."""
    import torch

    moments = {}
    for g, group in enumerate(optimizer.param_groups):
        for i, param in enumerate(group["params"]):
            state = optimizer.state.get(param) or {}
            tensors = {k: v.detach().clone() for k, v in state.items()
                       if torch.is_tensor(v) and v.ndim > 0}
            if tensors:
                moments[(g, i)] = tensors
    return moments


def check_optimizer_kept(path: str, optimizer: Any, before: dict) -> None:
    """After ``add_skill``: every old per-parameter state tensor (Adam moments ...) of
    ``optimizer`` is still there, with its old entries unchanged (a grown one padded)."""
    import torch

    after = _optimizer_moments(optimizer)
    for (g, i), tensors in before.items():
        for key, old in tensors.items():
            new = after.get((g, i), {}).get(key)
            where = f"{path} (param group {g}, parameter {i}, state {key!r}, shape " \
                    f"{tuple(old.shape)})"
            if new is None:
                raise ContractError(
                    f"HRLAdapter.add_skill: dropped the optimizer state of {where}; grow the "
                    "head and keep its optimizer going (grow_linear_head(..., optimizer=...) or "
                    "asa_plugin.integration.integrators.grow_optimizer_state) instead of building a new "
                    "optimizer: the old skills' moments must be kept")
            if new.ndim != old.ndim or any(n < o for n, o in zip(new.shape, old.shape)):
                raise ContractError(f"HRLAdapter.add_skill: the optimizer state of {where} "
                                    f"became shape {tuple(new.shape)}; it may only grow")
            kept = new[tuple(slice(0, s) for s in old.shape)]
            if not torch.equal(kept, old):
                raise ContractError(f"HRLAdapter.add_skill: changed the old entries of the "
                                    f"optimizer state of {where}; they must be kept exactly "
                                    "(only the new unit's entries start at zero)")


ADAPTER_CHECKS = ("members", "metrics and batch", "trajectories contiguous",
                  "batches split at iteration boundaries", "no global random generators",
                  "add_skill", "optimizer state kept", "added skill sampled",
                  "save and load keep added skills", "resume equals an uninterrupted run")


def check_adapter(make_adapter: Callable[[], Any], integrator: Any = None, suite: Any = None,
                  record: Record | None = None, sample_iterations: int = 3) -> None:
    """Every check of an :class:`~asa_plugin.contracts.protocols.HRLAdapter` built by ``make_adapter()``.

    Builds the adapter with the global generators seeded, trains two iterations and checks
    their metrics and batches (states recorded, trajectories contiguous, each batch holding
    its own iteration's steps only); builds a second one with the global generators seeded
    otherwise, which must give the same results; adds a copy of a skill (the ``suite``'s
    first, else the adapter's ``skills[0]``) with an integrator that makes it by far the most
    likely (``integrator`` is accepted for compatibility and not used): ``n_skills`` must grow
    by one, the optimizer states be kept and the new skill be chosen within
    ``sample_iterations`` iterations; then saves, trains one more iteration, loads the save
    into a third adapter, which must have the added skill and train that iteration exactly
    alike. Anything the adapter raises on the way is a :class:`ContractError` naming the
    member; a check that cannot be made warns (:class:`CheckWarning`).
    """
    del integrator  # the sampled check needs an integrator that favours the new skill
    checks = Checks(record, ADAPTER_CHECKS, "HRLAdapter")
    adapter = None
    try:
        with _kept_globals():  # run 1: what the global-generator check compares with
            with checks.check("members"):
                _seed_globals(1, 0)
                adapter = calling("the adapter's factory", make_adapter)
                checks.who = f"HRLAdapter ({_name(adapter)})"
                check_adapter_members(adapter)
            n = int(adapter.n_skills)
            with checks.check("metrics and batch"):
                _seed_globals(1, 1)
                first = _iterate(adapter, n)
                _seed_globals(1, 2)
                second = _iterate(adapter, n)
        _check_batches(make_adapter, first, second, n, checks)
        _check_add_skill(adapter, suite, second[1], checks, sample_iterations)
        _check_save_load(adapter, make_adapter, checks)
    finally:
        if adapter is not None:
            _close(adapter)


def _check_batches(make_adapter: Callable[[], Any], first: tuple[dict, Batch],
                   second: tuple[dict, Batch], n: int, checks: Checks) -> None:
    with checks.check("trajectories contiguous"):
        check_contiguous(first[1])
        check_contiguous(second[1])
    with checks.check("batches split at iteration boundaries"):
        note = check_iteration_split(first, second)
    if note:
        warnings.warn(f"{checks.who}: whether whole episodes are held back for a later "
                      f"batch was not checked: {note}", CheckWarning, stacklevel=3)
    with checks.check("no global random generators"):
        check_global_rng(make_adapter, [_fingerprint(*first), _fingerprint(*second)], n)


def _check_add_skill(adapter: Any, suite: Any, batch: Batch, checks: Checks,
                     sample_iterations: int) -> None:
    n = int(adapter.n_skills)
    fresh = _fresh_skill(suite, adapter)
    if fresh is None:
        why = ("the adapter exposes no `skills` and no suite was given to take a skill from "
               "(pass suite= to check_adapter)")
        for name in ("add_skill", "optimizer state kept", "added skill sampled"):
            checks.skip(name, why)
        return
    before = [(path, opt, _optimizer_moments(opt)) for path, opt in _optimizers(adapter)]
    with checks.check("add_skill"):
        added = _StaySkill(fresh)
        calling("HRLAdapter.add_skill", adapter.add_skill, TrainedSkill(skill=added),
                _FavourNew(), _candidate_of(batch))
        if adapter.n_skills != n + 1:
            raise ContractError(f"HRLAdapter.add_skill: n_skills must grow from {n} to "
                                f"{n + 1}, it is {adapter.n_skills}")
        skills = getattr(adapter, "skills", None)
        if skills is not None and list(skills)[-1] is not added:
            raise ContractError("HRLAdapter.skills: after add_skill the last skill must be "
                                "the added one (trained.skill), in high-level action "
                                f"order; it is {_name(list(skills)[-1])}")
    stateful = [(path, opt, moments) for path, opt, moments in before if moments]
    if not stateful:
        checks.skip("optimizer state kept", "no torch optimizer holding state (Adam moments, "
                    "momentum) was found in the adapter after two iterations (none, none used "
                    "yet, or not reachable through its attributes)")
    else:
        with checks.check("optimizer state kept"):
            now = dict(_optimizers(adapter))  # by path: the same optimizer, or one built anew
            for path, _, moments in stateful:
                if path not in now:
                    raise ContractError(f"HRLAdapter.add_skill: the optimizer {path} is gone "
                                        "after add_skill; keep it and grow its state")
                check_optimizer_kept(path, now[path], moments)
    with checks.check("added skill sampled"):
        decisions = 0
        for _ in range(sample_iterations):
            _, sampled = _iterate(adapter, n + 1)
            chosen = [s.skill for t in sampled.trajectories for s in t.steps]
            decisions += len(chosen)
            if n in chosen:
                return
        raise ContractError(
            f"HRLAdapter.add_skill: the added skill (high-level action {n}) was not chosen "
            f"once in {sample_iterations} iterations ({decisions} decisions) after add_skill, "
            "though the integrator it was given made it about as likely as all the others "
            "together (its bias the logsumexp of theirs); the agent must sample from the "
            "grown head and run trained.skill for the new action (e.g. "
            "HierarchySampler.add_skill(trained.skill))")


def _check_save_load(adapter: Any, make_adapter: Callable[[], Any], checks: Checks) -> None:
    from asa_plugin.run.checkpoints import pickled_files

    n = int(adapter.n_skills)
    other = None
    with tempfile.TemporaryDirectory() as tmp:
        try:
            with checks.check("save and load keep added skills"):
                directory = Path(tmp) / "adapter"
                calling("HRLAdapter.save", adapter.save, directory)
                for path, what in pickled_files(directory):
                    raise ContractError(f"HRLAdapter.save: wrote {path.name}, {what}, which "
                                        "could run code when read; save without pickle "
                                        "(asa_plugin.storage.plain_state: write_weights / write_state)")
                with _kept_globals():
                    _seed_globals(1, 9)
                    uninterrupted = _fingerprint(*_iterate(adapter, n))
                with _kept_globals():
                    _seed_globals(3, 0)
                    other = calling("the adapter's factory", make_adapter)
                    try:
                        other.load(directory)
                    except Exception as exc:
                        raise ContractError(
                            f"HRLAdapter.save/load: {_name(other)}.load() could not restore "
                            f"what save() wrote after add_skill ({type(exc).__name__}: {exc}); "
                            "save must write the whole hierarchy, the added skills with their "
                            "stop functions included, and load rebuild it (the suite's skills "
                            "plus the added ones) before restoring the weights") from exc
                if other.n_skills != n:
                    raise ContractError(f"HRLAdapter.save/load: a loaded adapter has n_skills "
                                        f"{other.n_skills}, the saved one {n}; save must write "
                                        "the added skills too")
                names = [getattr(s, "name", None) for s in getattr(adapter, "skills", None) or []]
                loaded = [getattr(s, "name", None) for s in getattr(other, "skills", None) or []]
                if names and loaded != names:
                    raise ContractError(f"HRLAdapter.save/load: the loaded adapter's skills "
                                        f"are {loaded}, the saved one's {names}")
            with checks.check("resume equals an uninterrupted run"):
                with _kept_globals():
                    _seed_globals(3, 9)
                    resumed = _fingerprint(*_iterate(other, n))
                difference = _difference(uninterrupted, resumed, "the iteration after loading")
                if difference:
                    raise ContractError(
                        f"HRLAdapter.save/load: training on after load() differs from training "
                        f"on without the checkpoint ({difference}); save must hold everything "
                        "the next iteration depends on: weights, optimizer state, the "
                        "sampler's state (HierarchySampler.state_dict: env states, "
                        "observations, episode counters), the adapter's generators and "
                        "counters")
        finally:
            if other is not None:
                _close(other)


def check_members(suite: Any, adapter: Any) -> None:
    """The cheap checks ``asa run`` makes when it has built the suite and the adapter."""
    check_suite_members(suite)
    check_adapter_members(adapter)


def check_iteration(adapter: Any, metrics: Any, batch: Any, n_skills: int,
                    require_states: bool = True) -> None:
    """The checks ``asa run`` makes after the first iteration (metrics and batch)."""
    check_metrics(metrics, adapter)
    check_batch(batch, n_skills, require_states)
