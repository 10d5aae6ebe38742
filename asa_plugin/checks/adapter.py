"""Checking an HRL adapter against its contract (``check_adapter``): its members, the metrics
and batch of an iteration, contiguous trajectories split at iteration boundaries, no global
random generators (:mod:`asa_plugin.checks.repeatability`), the added skill sampled with the
optimizer's state kept, save/load and resume.
"""

from __future__ import annotations

import tempfile
import warnings
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from asa_plugin.checks.repeatability import (
    _close,
    _difference,
    _fingerprint,
    _iterate,
    _kept_globals,
    _seed_globals,
    check_global_rng,
    check_iteration_split,
)
from asa_plugin.contracts.checking import (
    Checks,
    CheckWarning,
    ContractError,
    Record,
    calling,
    check_adapter_members,
    check_contiguous,
    type_name,
)
from asa_plugin.contracts.optional import optional_member
from asa_plugin.contracts.protocols import TrainedSkill
from asa_plugin.contracts.records import Batch, Candidate
from asa_plugin.storage.plain_data import checkpointable

# ---- env suites -------------------------------------------------------------------------


# ---- adapters ---------------------------------------------------------------------------


# -- what the adapter checks compare ---------------------------------------------------------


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
        from asa_plugin.storage.plain_data import NotPlainData
        from asa_plugin.storage.plain_state import dumps, loads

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
                  "save and load keep added skills", "resume equals an uninterrupted run",
                  "retired skill never chosen")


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
                checks.who = f"HRLAdapter ({type_name(adapter)})"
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
        _check_retire(adapter, make_adapter, checks, sample_iterations)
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
                                f"order; it is {type_name(list(skills)[-1])}")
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


def _check_retire(adapter: Any, make_adapter: Callable[[], Any], checks: Checks,
                  sample_iterations: int) -> None:
    """With the optional ``retire_skill``: the added skill, made the likeliest by the check's
    integrator, retired, is chosen in none of ``sample_iterations`` iterations, before and after
    a save and load, and the adapter keeps its number of skills."""
    retire = optional_member(adapter, "retire_skill", "HRLAdapter")
    if retire is None:
        checks.skip("retired skill never chosen", "the adapter offers no retire_skill(index) "
                    "(optional: only retire_unused in a spec needs it)")
        return
    n = int(adapter.n_skills)
    index = n - 1  # the skill _check_add_skill added
    other = None
    with checks.check("retired skill never chosen"), tempfile.TemporaryDirectory() as tmp:
        try:
            calling("HRLAdapter.retire_skill", retire, index)
            if adapter.n_skills != n:
                raise ContractError(f"HRLAdapter.retire_skill: n_skills must stay {n} (the "
                                    f"unit is masked, not removed), it is {adapter.n_skills}")
            calling("HRLAdapter.save", adapter.save, Path(tmp) / "retired")
            with _kept_globals():
                _seed_globals(5, 0)
                other = calling("the adapter's factory", make_adapter)
                calling("HRLAdapter.load", other.load, Path(tmp) / "retired")
            for who, agent in (("after retire_skill", adapter), ("after save and load", other)):
                for _ in range(sample_iterations):
                    _, sampled = _iterate(agent, n)
                    if any(s.skill == index for t in sampled.trajectories for s in t.steps):
                        raise ContractError(
                            f"HRLAdapter.retire_skill: the retired skill (high-level action "
                            f"{index}) was chosen {who}; retiring must give it probability 0 in "
                            "every path that samples (e.g. a mask added to its logit), and save "
                            "must keep the mask")
        finally:
            if other is not None:
                _close(other)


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
                            f"HRLAdapter.save/load: {type_name(other)}.load() could not restore "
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


