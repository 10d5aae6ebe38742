"""Skill-stopping functions ``f_stop(s_{t-c}, a_{t-c}, ..., s_t) -> bool`` (paper, Sec. 4.3).

Every stop function here implements the :class:`~asa_plugin.contracts.protocols.StopFunction` protocol:
samplers call the batched form :meth:`StopFunctionBase.should_stop` on every low-level tick for the
slots still executing the skill; ``steps`` counts the primitive actions taken so far (>= 1).

* :class:`FixedDuration` - stop after ``n`` steps (most HRL architectures).
* :class:`EndRegion` - the new skill's stop function: stop when the state lies in the
  hypercube end region of *any* recorded end observation, or after ``t_max`` steps.
* :class:`RandomDuration` - a duration drawn uniformly from ``[min, max]`` per execution.
* :class:`Predicate` - a user function of the current observations.
* :class:`AnyOf` / :class:`AllOf` - logical combinations.

The ``make_*`` functions are the registry factories, called as
``factory(context=StopFunctionContext, **params)``. Every stop function is checkpointable
(skills are checkpointed together with their stop functions, without pickle:
:mod:`asa_plugin.storage.plain_state`); a :class:`Predicate`'s function must be a module-level function
marked ``@checkpointable`` for that (the bundled suites' predicates are).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any, NamedTuple

import numpy as np
from pydantic import BaseModel

from asa_plugin.contracts.protocols import StopFunctionContext
from asa_plugin.plugins.registry import get_registry
from asa_plugin.storage.plain_data import checkpointable
from asa_plugin.training.normalization import RunningNormalizer, matches_any

# the params models live in a module without numpy (the registry imports only that one)
from asa_plugin.training.stop_function_params import (  # noqa: F401  (re-exported)
    STOP_FUNCTION_PARAMS,
    CompositeParams,
    EndRegionParams,
    FixedDurationParams,
    PredicateParams,
    RandomDurationParams,
)


@checkpointable
class StopFunctionBase:
    """Shared plumbing: per-slot memory sizing, the single-trajectory form, pickling.

    Subclasses implement :meth:`should_stop` and, if they keep per-execution memory, override
    :meth:`reset` / :meth:`begin` (calling ``super()``).

    The single-trajectory form ``f(observations)`` runs the batched form on slot 0 with
    ``steps = len(observations) - 1``. It starts a new execution (``begin`` on slot 0) when it
    is called for the first time or with a trajectory no longer than the previous one, so do
    not interleave it with batched use of slot 0.
    """

    def __init__(self) -> None:
        self.num_slots = 0
        self.rng: np.random.Generator | None = None
        self._single_steps = -1

    def reset(self, num_slots: int, rng: np.random.Generator) -> None:
        """Prepare per-slot memory for ``num_slots`` parallel executions."""
        if int(num_slots) < 0:
            raise ValueError(f"{type(self).__name__}.reset: num_slots must be >= 0, not {num_slots}")
        self.num_slots = int(num_slots)
        self.rng = rng
        self._single_steps = -1

    def begin(self, slots: np.ndarray, start_observations: np.ndarray) -> None:
        """Executions start in ``slots`` from ``start_observations`` (``(len(slots), d)``)."""
        self._check_slots(slots, "begin")

    def should_stop(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        """Bool ``(k,)``: should the executions in ``slots`` stop after this tick?"""
        raise NotImplementedError

    def __call__(self, observations: np.ndarray, actions: np.ndarray | None = None) -> bool:
        """Single-trajectory form on observations ``s_{t-c} .. s_t`` (shape ``(c + 1, d)``)."""
        obs = np.asarray(observations)
        if obs.ndim == 1:
            obs = obs[None, :]
        if obs.ndim != 2 or obs.shape[0] == 0:
            raise ValueError(
                f"{type(self).__name__}(observations): pass the observations since the skill "
                f"started, shape (c + 1, d); got {obs.shape}"
            )
        steps = obs.shape[0] - 1
        slot = np.zeros(1, dtype=np.int64)
        if self.num_slots < 1:
            self.reset(1, np.random.default_rng(0))
        if steps <= self._single_steps or self._single_steps < 0:
            self.begin(slot, obs[:1])
        self._single_steps = steps
        return bool(self.should_stop(obs[-1:], np.array([steps], dtype=np.int64), slot)[0])

    def _check_slots(self, slots: np.ndarray, where: str) -> np.ndarray:
        slots = np.asarray(slots, dtype=np.int64)
        if slots.size and (slots.min() < 0 or slots.max() >= self.num_slots):
            raise IndexError(
                f"{type(self).__name__}.{where}: slot {int(slots.max())} out of range for "
                f"{self.num_slots} slots; call reset(num_slots, rng) with enough slots first"
            )
        return slots


class FixedDuration(StopFunctionBase):
    """Stop after exactly ``n`` primitive steps."""

    def __init__(self, n: int = 10):
        super().__init__()
        if int(n) < 1:
            raise ValueError(f"FixedDuration(n={n}): n must be >= 1 primitive steps")
        self.n = int(n)

    def should_stop(self, observations, steps, slots):
        return np.asarray(steps) >= self.n

    def __repr__(self) -> str:
        return f"FixedDuration(n={self.n})"


class EndRegionTest(NamedTuple):
    """What :meth:`EndRegion.should_stop` computes, as arrays for a compiled kernel.

    Stop when ``steps >= t_max`` or when, for some row ``e`` of ``end_observations``, every
    dimension ``d`` has ``|x_d - e_d| / scale_d < eps`` (``exact_d``: ``x_d == e_d``); this is
    :func:`~asa_plugin.training.normalization.matches_any` with the normaliser's ``scale()`` and
    ``exact``. Unpacks as ``end_observations, scale, exact, eps, t_max``.
    """

    end_observations: np.ndarray
    scale: np.ndarray
    exact: np.ndarray
    eps: float
    t_max: int


class EndRegion(StopFunctionBase):
    """The new skill's stop function (paper, Sec. 4.3).

    Stops when ``max_d |phi(s_t)_d - phi(s_e)_d| < eps`` for *any* recorded end observation
    ``s_e``, or when ``steps >= t_max``. Duplicate end observations are dropped once, here.
    """

    def __init__(
        self,
        end_observations: np.ndarray,
        normalizer: RunningNormalizer,
        eps: float = 0.1,
        t_max: int = 150,
    ):
        super().__init__()
        ends = np.asarray(end_observations, dtype=np.float64)
        if ends.ndim != 2 or ends.shape[0] == 0:
            raise ValueError(
                "EndRegion: end_observations must be a non-empty (count, d) array (the "
                f"candidate's end observations); got shape {ends.shape}"
            )
        if normalizer.count == 0 or normalizer.dim != ends.shape[1]:
            raise ValueError(
                f"EndRegion: the normaliser must be fitted on {ends.shape[1]}-dimensional "
                f"observations (got dim={normalizer.dim}, count={normalizer.count:g}); fit it on "
                "the batch the candidate was detected in"
            )
        if not float(eps) > 0:
            raise ValueError(f"EndRegion(eps={eps}): eps must be > 0")
        if int(t_max) < 1:
            raise ValueError(f"EndRegion(t_max={t_max}): t_max must be >= 1 primitive steps")
        self.end_observations = np.unique(ends, axis=0)
        self.normalizer = normalizer
        self.eps = float(eps)
        self.t_max = int(t_max)

    def should_stop(self, observations, steps, slots):
        timeout = np.asarray(steps) >= self.t_max
        reached = matches_any(self.normalizer, observations, self.end_observations, self.eps)
        return reached | timeout

    def compiled_test(self) -> EndRegionTest | None:
        """The stop test as :class:`EndRegionTest` arrays (read from the normaliser now), or
        ``None`` for a subclass that changes :meth:`should_stop` (it keeps the ticked path)."""
        if type(self).should_stop is not EndRegion.should_stop:
            return None
        normalizer = self.normalizer
        return EndRegionTest(np.ascontiguousarray(self.end_observations, dtype=np.float64),
                             np.asarray(normalizer.scale(), dtype=np.float64),
                             np.asarray(normalizer.exact, dtype=bool), self.eps, self.t_max)

    def __repr__(self) -> str:
        return (
            f"EndRegion({self.end_observations.shape[0]} end observations, eps={self.eps}, "
            f"t_max={self.t_max})"
        )


class RandomDuration(StopFunctionBase):
    """Stop after a duration drawn uniformly from ``{min, ..., max}`` at each execution start.

    Durations come from the generator given to :meth:`reset`, so a seeded rng reproduces them.
    """

    def __init__(self, min: int = 5, max: int = 15):
        super().__init__()
        if int(min) < 1 or int(max) < int(min):
            raise ValueError(
                f"RandomDuration(min={min}, max={max}): need 1 <= min <= max primitive steps"
            )
        self.min = int(min)
        self.max = int(max)
        self.durations = np.zeros(0, dtype=np.int64)

    def reset(self, num_slots, rng):
        super().reset(num_slots, rng)
        self.durations = np.full(self.num_slots, self.max, dtype=np.int64)

    def begin(self, slots, start_observations):
        slots = self._check_slots(slots, "begin")
        self.durations[slots] = self.rng.integers(self.min, self.max + 1, size=slots.size)

    def should_stop(self, observations, steps, slots):
        slots = self._check_slots(slots, "should_stop")
        return np.asarray(steps) >= self.durations[slots]

    def __repr__(self) -> str:
        return f"RandomDuration(min={self.min}, max={self.max})"


class Predicate(StopFunctionBase):
    """Stop when ``fn(observations (k, d)) -> bool (k,)`` says so."""

    def __init__(self, fn: Callable[[np.ndarray], np.ndarray], name: str | None = None):
        super().__init__()
        if not callable(fn):
            raise TypeError(f"Predicate(fn): fn must be callable, got {type(fn).__name__}")
        self.fn = fn
        self.name = name or getattr(fn, "__name__", "predicate")

    def should_stop(self, observations, steps, slots):
        out = np.asarray(self.fn(observations), dtype=bool).reshape(-1)
        if out.shape[0] != np.asarray(steps).shape[0]:
            raise ValueError(
                f"Predicate {self.name!r} returned {out.shape[0]} values for "
                f"{np.asarray(steps).shape[0]} observations; it must return one bool per row"
            )
        return out

    def __repr__(self) -> str:
        return f"Predicate({self.name!r})"


class _Composite(StopFunctionBase):
    """Combination of stop functions; dict items are specs, built by the registry without a
    context."""

    _combine: Callable[..., np.ndarray]

    def __init__(self, items: Sequence[Any]):
        super().__init__()
        items = list(items)
        if any(isinstance(item, Mapping) for item in items):
            items = _build_items(None, items, type(self).__name__)
        if not items:
            raise ValueError(f"{type(self).__name__}: give at least one stop function in items")
        for i, item in enumerate(items):
            if not (hasattr(item, "should_stop") and hasattr(item, "reset") and hasattr(item, "begin")):
                raise TypeError(
                    f"{type(self).__name__} items[{i}] is a {type(item).__name__}, not a stop "
                    "function; pass built stop functions (or specs to make_any_of/make_all_of)"
                )
        self.items = items

    def reset(self, num_slots, rng):
        super().reset(num_slots, rng)
        for item in self.items:
            item.reset(num_slots, rng)

    def begin(self, slots, start_observations):
        super().begin(slots, start_observations)
        for item in self.items:
            item.begin(slots, start_observations)

    def should_stop(self, observations, steps, slots):
        answers = [np.asarray(i.should_stop(observations, steps, slots), dtype=bool) for i in self.items]
        return type(self)._combine(answers)

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.items!r})"


class AnyOf(_Composite):
    """Stop when any of ``items`` says stop."""

    @staticmethod
    def _combine(answers):
        return np.logical_or.reduce(answers)


class AllOf(_Composite):
    """Stop when all of ``items`` say stop."""

    @staticmethod
    def _combine(answers):
        return np.logical_and.reduce(answers)


# -- end_region's t_max (the params models are in stop_function_params.py) ----------------------


def resolve_t_max(t_max: int | str, skill_cap: int | None) -> int:
    """``t_max`` as a number of steps: ``'skill_cap'`` is replaced by ``skill_cap``."""
    if t_max == "skill_cap":
        if skill_cap is None:
            raise ValueError(
                "stop_function.t_max is 'skill_cap' but the hierarchy's skill cap is unknown; "
                "you must give t_max as a number of primitive steps for this adapter"
            )
        return int(skill_cap)
    return int(t_max)


# -- registry factories: factory(context=StopFunctionContext, **params) -------------------------


def make_fixed_duration(context: StopFunctionContext | None = None, n: int = 10) -> FixedDuration:
    """``fixed_duration`` factory."""
    return FixedDuration(n)


def make_end_region(
    context: StopFunctionContext, eps: float = 0.1, t_max: int | str = 150
) -> EndRegion:
    """``end_region`` factory: the candidate's end observations and phi come from ``context``."""
    if context is None:
        raise ValueError(
            "end_region needs a StopFunctionContext with the candidate's end_observations and "
            "the fitted normalizer; it cannot be built without a candidate"
        )
    return EndRegion(context.end_observations, context.normalizer, eps=eps,
                     t_max=resolve_t_max(t_max, context.skill_cap))


def make_random_duration(
    context: StopFunctionContext | None = None, min: int = 5, max: int = 15
) -> RandomDuration:
    """``random_duration`` factory."""
    return RandomDuration(min, max)


def make_predicate(context: StopFunctionContext | None, name: str) -> Predicate:
    """``predicate`` factory: looks ``name`` up in ``context.predicates``."""
    predicates = {} if context is None else context.predicates
    if name not in predicates:
        known = ", ".join(sorted(predicates)) or "none"
        raise KeyError(
            f"predicate stop function: no predicate named {name!r} (known: {known}); register "
            "it in StopFunctionContext.predicates"
        )
    return Predicate(predicates[name], name=name)


def _build_items(context: StopFunctionContext | None, items: Sequence[Any], where: str) -> list:
    """``items`` with each spec (a mapping with ``kind``) built by the registry, the one path
    of nested specs (:attr:`asa_plugin.plugins.roles.Role.nested`): built-in and third-party
    kinds alike, with ``context``; built stop functions are kept as they are."""
    registry = get_registry()
    known = registry.names("stop_function")
    built = []
    for i, item in enumerate(items):
        if isinstance(item, Mapping):
            kind = item.get("kind")
            if kind not in known:
                raise ValueError(
                    f"{where} items[{i}]: unknown stop-function kind {kind!r}; use one of "
                    f"{', '.join(sorted(known))}"
                )
            built.append(registry.build("stop_function", item, context=context))
        else:
            built.append(item)
    return built


def make_any_of(context: StopFunctionContext | None, items: Sequence[Any]) -> AnyOf:
    """``any_of`` factory: ``items`` are built stop functions (or built-in specs as dicts)."""
    return AnyOf(_build_items(context, items, "any_of"))


def make_all_of(context: StopFunctionContext | None, items: Sequence[Any]) -> AllOf:
    """``all_of`` factory: ``items`` are built stop functions (or built-in specs as dicts)."""
    return AllOf(_build_items(context, items, "all_of"))


#: kind -> (factory, params model): the built-in stop functions (registered by builtins.py)
STOP_FUNCTION_FACTORIES: dict[str, tuple[Callable[..., StopFunctionBase], type[BaseModel]]] = {
    "fixed_duration": (make_fixed_duration, FixedDurationParams),
    "end_region": (make_end_region, EndRegionParams),
    "random_duration": (make_random_duration, RandomDurationParams),
    "predicate": (make_predicate, PredicateParams),
    "any_of": (make_any_of, CompositeParams),
    "all_of": (make_all_of, CompositeParams),
}
