"""Does an adapter repeat itself? Two fresh adapters of one seed give the same iterations, an iteration's trajectories are split where its batch ends, and no global random generator (Python's, numpy's, torch's) changes what an adapter does."""

from __future__ import annotations

import random
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np

from asa_plugin.contracts.checking import (
    ContractError,
    calling,
    check_batch,
    check_metrics,
    same_value,
)
from asa_plugin.contracts.optional import Closable
from asa_plugin.contracts.protocols import REQUIRED_METRICS
from asa_plugin.contracts.records import Batch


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
    if isinstance(adapter, Closable):
        try:
            adapter.close()
        except Exception:  # noqa: BLE001, S110 - closing a checked adapter: best effort
            pass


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
