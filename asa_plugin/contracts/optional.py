"""The optional members of the contracts: what a suite, an adapter or a strategy *may* offer.

Each optional member is declared once, here, as a small ``runtime_checkable`` protocol (a
skill that can run to its end in one call is a :class:`RunsToEnd`; a vector env that snapshots
several copies in one call is a :class:`BatchedStates`; an adapter or a vector env that holds
resources is :class:`Closable`), and :data:`OPTIONAL_MEMBERS` says which contract of
:mod:`asa_plugin.contracts.protocols` may offer which of them and what the host uses when an
object has none. The host asks for an optional member in one of two ways only: ``isinstance``
against its protocol, or :func:`optional_member` (the member or its default). A member no
contract declares is never probed (``tests/test_architecture.py`` counts the probes).

Plain Python: the registry and ``asa validate`` may import this module without numpy.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Protocol, runtime_checkable

# ---- suites and adapters -------------------------------------------------------------------


@runtime_checkable
class HasSkillCap(Protocol):
    """``skill_cap``: the primitive-step cap of one skill execution (an adapter's overrides
    its suite's; what ``t_max: skill_cap`` refers to)."""

    skill_cap: int


@runtime_checkable
class HasDecisionReward(Protocol):
    """``decision_reward``: a reward added to every high-level step that does not end the
    episode (a per-decision time penalty)."""

    decision_reward: float


@runtime_checkable
class HasPredicates(Protocol):
    """``predicates``: named observation predicates ``fn(observations (k, d)) -> bool (k,)``
    for ``predicate`` stop functions."""

    predicates: dict[str, Any]


@runtime_checkable
class PlotsBatches(Protocol):
    """``plot_batch(batch, path, title)``: a picture of a batch (``visitation.png``)."""

    def plot_batch(self, batch: Any, path: Path, title: str = "") -> None: ...


@runtime_checkable
class HasSkills(Protocol):
    """``skills``: the executable skills in high-level action order, added ones last (lets the
    replay warm start replay a candidate)."""

    skills: list[Any]


@runtime_checkable
class ReportsProbabilities(Protocol):
    """``action_probabilities(observations)``: the high level's skill probabilities, shape
    ``(k, n_skills)`` (the host logs their normalised entropy as ``policy_entropy``)."""

    def action_probabilities(self, observations: Any) -> Any: ...


@runtime_checkable
class LoadsPickled(Protocol):
    """``load_pickled(directory)``: restore a checkpoint an earlier version wrote with pickle
    (only ``asa convert-checkpoint --trust`` calls it)."""

    def load_pickled(self, directory: Path) -> None: ...


@runtime_checkable
class RetiresSkills(Protocol):
    """``retire_skill(index)``: mask high-level action ``index`` so that the policy no longer
    chooses it (probability 0), keeping its output unit so checkpoints keep their shape; a
    checkpoint restores the mask (what ``retire_unused`` in the spec needs)."""

    def retire_skill(self, index: int) -> None: ...


@runtime_checkable
class Closable(Protocol):
    """``close()``: release what the object holds (env processes, simulators); the host calls
    it when it is done with an adapter or a vector env it built only to check it."""

    def close(self) -> None: ...


# ---- envs and skills -----------------------------------------------------------------------


@runtime_checkable
class BatchedStates(Protocol):
    """``get_states(indices) -> list``: snapshots of several copies in one call (else the
    samplers call ``get_state`` per copy)."""

    def get_states(self, indices: Any) -> list[Any]: ...


@runtime_checkable
class RunsMlpSkills(Protocol):
    """``run_mlp_skill(...)``: a vector env's compiled run of a learned MLP skill to its end
    (the sb3 skill factory's skills use it when the env offers it)."""

    def run_mlp_skill(self, *args: Any, **kwargs: Any) -> Any: ...


@runtime_checkable
class RunsToEnd(Protocol):
    """``run(env, slots, max_steps) -> (steps, rewards, terminated)``: a skill executed to its
    end in one call (after ``begin``), or ``None`` to be ticked; exactly the ticked path's
    transitions."""

    def run(self, env: Any, slots: Any, max_steps: int) -> Any: ...


@runtime_checkable
class HasStepLimit(Protocol):
    """``t_max``: the most primitive steps a stop function lets an execution take (the checks
    test that it stops by then)."""

    t_max: int


# ---- strategies ----------------------------------------------------------------------------


@runtime_checkable
class RanksCandidates(Protocol):
    """``rank_key(candidate)``: the sortable value a detector orders its candidates by,
    ascending (without it, best first means the highest f-score first)."""

    def rank_key(self, candidate: Any) -> Any: ...


@runtime_checkable
class KnowsRunLength(Protocol):
    """``set_run_length(iterations)``: called once before the first iteration with the run's
    budget (for decision rules that refer to a share of the run)."""

    def set_run_length(self, iterations: int) -> None: ...


@runtime_checkable
class ObservesMetrics(Protocol):
    """``observe(metrics)``: called before each ``decide`` with the iteration's metrics row."""

    def observe(self, metrics: dict[str, Any]) -> None: ...


@runtime_checkable
class NeedsMetrics(Protocol):
    """``required_metrics``: the metric names ``observe`` must find (the host refuses a run
    whose adapter cannot report them)."""

    required_metrics: tuple[str, ...]


@runtime_checkable
class NeedsStates(Protocol):
    """``needs_states``: whether the rule may add a skill, so that the batch's steps must carry
    restorable states (a rule that never adds one says False; the host then does not check)."""

    needs_states: bool


@runtime_checkable
class HasEndRegion(Protocol):
    """``eps``: the end-region size a skill reward tests against (the replay warm start
    reports success with it)."""

    eps: float


@runtime_checkable
class HasTrainingBudget(Protocol):
    """``iterations``: how many training iterations a skill factory runs at most (the
    progress bar's length)."""

    iterations: int


@runtime_checkable
class ReportsFit(Protocol):
    """``last_fit``: numbers describing the new unit the integrator made last (the host logs
    them with the ``skill_added`` event as ``integration``): finite floats, or None for a value
    that does not apply (JSON has no infinity)."""

    last_fit: dict[str, float | None]


#: contract -> optional member -> (its protocol, what the host uses when an object has none)
OPTIONAL_PROTOCOLS: dict[str, dict[str, tuple[type, Any]]] = {
    "EnvSuite": {"skill_cap": (HasSkillCap, None), "decision_reward": (HasDecisionReward, 0.0),
                 "predicates": (HasPredicates, {}), "plot_batch": (PlotsBatches, None)},
    "HRLAdapter": {"skills": (HasSkills, None), "skill_cap": (HasSkillCap, None),
                   "action_probabilities": (ReportsProbabilities, None),
                   "load_pickled": (LoadsPickled, None), "close": (Closable, None),
                   "retire_skill": (RetiresSkills, None)},
    "VectorEnv": {"get_states": (BatchedStates, None), "run_mlp_skill": (RunsMlpSkills, None),
                  "close": (Closable, None)},
    "Skill": {"run": (RunsToEnd, None)},
    "StopFunction": {"t_max": (HasStepLimit, None)},
    "Detector": {"rank_key": (RanksCandidates, None)},
    "DecisionRule": {"set_run_length": (KnowsRunLength, None), "observe": (ObservesMetrics, None),
                     "required_metrics": (NeedsMetrics, ()), "needs_states": (NeedsStates, True)},
    "SkillReward": {"eps": (HasEndRegion, 0.1)},
    "SkillFactory": {"iterations": (HasTrainingBudget, None)},
    "Integrator": {"last_fit": (ReportsFit, {})},
}

#: The optional members of each contract and what the host uses when an object has none.
OPTIONAL_MEMBERS: dict[str, dict[str, Any]] = {
    contract: {name: default for name, (_, default) in members.items()}
    for contract, members in OPTIONAL_PROTOCOLS.items()
}


def optional_member(obj: Any, name: str, contract: str | None = None) -> Any:
    """``obj.name`` if ``obj`` has it (and it is not None), else the contract's default.

    ``contract`` names the table of :data:`OPTIONAL_MEMBERS` (found by ``name`` when omitted;
    a name listed by several contracts has the same default in each). A name no contract
    declares is a ``KeyError``: declare it here first.
    """
    tables = [OPTIONAL_MEMBERS[contract]] if contract else [
        t for t in OPTIONAL_MEMBERS.values() if name in t]
    if not tables or name not in tables[0]:
        raise KeyError(f"{name!r} is not an optional member of "
                       f"{contract or 'any contract'} (see asa_plugin.contracts.optional)")
    value = getattr(obj, name, None)
    return tables[0][name] if value is None else value
