"""The protocols an HRL agent implements to host ASA.

ASA itself is agent-agnostic. An *adapter* connects it to one HRL agent by supplying:

* a :class:`SequenceSource`: the high-level trajectories of the iteration just trained;
* a :class:`SkillFactory`: trains a skill for a detected :class:`~asa_plugin.contracts.records.Candidate`;
* an :class:`Integrator` (usually a built-in one): grows the high-level policy head by one skill;
* a :class:`StopFunction` per skill: decides when a skill execution ends.

The strategies ASA itself is made of have contracts here too: a :class:`Detector` finds
candidates in a batch, a :class:`DecisionRule` says when to add one, a :class:`SkillReward`
scores the new skill's training transitions (with :class:`StopFunctionContext`,
:class:`SkillTrainingContext` and :class:`IntegrationContext`, the contexts the host hands to
stop-function factories, skill factories and integrators). Optional members (what a suite,
an adapter or a strategy *may* offer) are declared in :mod:`asa_plugin.contracts.optional`, one
small protocol each, with their defaults in :data:`OPTIONAL_MEMBERS`; the host reads them with
``isinstance`` against those protocols or :func:`optional_member`, nothing else.
:mod:`asa_plugin.checks.adapter` tests an implementation
against these contracts.

Environments that ASA trains new skills in must be a :class:`StatefulEnv` (the start states of
a candidate are *restored*, not guessed from observations), and for fast sampling a
:class:`VectorEnv` that steps many copies in one call. Skills act on batches too (:class:`Skill`).
An :class:`EnvSuite` bundles an environment with its pre-trained skill set, and an
:class:`HRLAdapter` is the whole agent as the ``asa run`` loop drives it.

All arrays are numpy unless stated; ``k`` is a number of env slots, ``d`` the observation size.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np

from asa_plugin.contracts.optional import OPTIONAL_MEMBERS, optional_member  # noqa: F401
from asa_plugin.contracts.records import Batch, Candidate


@runtime_checkable
class StatefulEnv(Protocol):
    """An env whose full simulator state can be saved and restored exactly.

    ``set_state(get_state())`` must reproduce the same future (given the same actions and RNG
    draws), also for partially observable envs where observations do not determine the state.
    """

    def get_state(self) -> Any:
        """Return a snapshot of the complete env state, as plain data (numbers, numpy arrays,
        lists, dicts: checkpoints save it without pickle)."""
        ...

    def set_state(self, state: Any) -> np.ndarray:
        """Restore a snapshot from :meth:`get_state`; return the observation in that state."""
        ...


@runtime_checkable
class VectorEnv(Protocol):
    """``num_envs`` copies of one env stepped together in array operations.

    Unlike gymnasium's ``VectorEnv``, ``step`` advances only the copies selected by ``mask``
    (so a hierarchical sampler can keep running skills in some copies while others are being
    decided), and episodes do not auto-reset: the caller resets finished copies with
    :meth:`reset_at`. Copies are independent.

    Optional members (:data:`OPTIONAL_MEMBERS`): ``get_states(indices) -> list`` (snapshots of
    several copies in one call; the samplers use it when present, else ``get_state`` per copy),
    ``run_mlp_skill`` (a compiled run of a learned MLP skill) and ``close()``.
    """

    num_envs: int
    observation_space: Any  #: gymnasium space of one copy's observation
    action_space: Any  #: gymnasium space of one copy's action

    def seed(self, seed: int | None) -> None:
        """Seed the batch's random generator (start tiles, maze choice, noise)."""
        ...

    def reset_at(self, indices: np.ndarray) -> np.ndarray:
        """Reset the copies ``indices``; return their observations, shape ``(len(indices), d)``."""
        ...

    def step(
        self, actions: np.ndarray, mask: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Advance copies where ``mask`` is True (all when None) by one primitive action.

        ``actions`` has one row per copy (rows of unmasked copies are ignored). Returns
        ``(observations (num_envs, d), rewards (num_envs,), terminated (num_envs,))``; unmasked
        copies report their current observation, reward 0 and terminated False.
        """
        ...

    def observations(self) -> np.ndarray:
        """Current observations of all copies, shape ``(num_envs, d)``."""
        ...

    def get_state(self, index: int) -> Any:
        """Snapshot of copy ``index`` (same format as the single env's ``get_state``)."""
        ...

    def set_state(self, index: int, state: Any) -> np.ndarray:
        """Restore copy ``index`` to a snapshot; return its observation."""
        ...


@runtime_checkable
class StopFunction(Protocol):
    """Decides when a skill execution ends: ``f_stop(s_{t-c}, a_{t-c}, ..., s_t) -> bool``.

    The batched form is what samplers call on every low-level tick. A stop function may keep
    per-slot memory (for example a randomly drawn duration); :meth:`reset` sizes it and
    :meth:`begin` is called when executions start in some slots.

    Optional member: ``t_max``, the most primitive steps it lets an execution take (the checks
    test that it stops by then).
    """

    def reset(self, num_slots: int, rng: np.random.Generator) -> None:
        """Prepare per-slot memory for ``num_slots`` parallel executions."""
        ...

    def begin(self, slots: np.ndarray, start_observations: np.ndarray) -> None:
        """Executions start in ``slots`` from ``start_observations`` (shape ``(len(slots), d)``)."""
        ...

    def should_stop(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        """After a tick: should the executions in ``slots`` stop?

        ``observations`` (k, d) are the current observations, ``steps`` (k,) how many primitive
        actions each execution has taken so far (>= 1). Returns a bool array (k,).
        """
        ...

    def __call__(self, observations: np.ndarray, actions: np.ndarray | None = None) -> bool:
        """Single-trajectory form: observations ``s_{t-c} .. s_t`` (c+1, d) since the start."""
        ...


@runtime_checkable
class Skill(Protocol):
    """A low-level policy with its stop function, acting on batches of env slots.

    Optional member: ``run(env, slots, max_steps)``, the executions run to their end in one
    call (:class:`~asa_plugin.contracts.optional.RunsToEnd`; see ``docs/architecture.md``).
    """

    name: str
    stop_function: StopFunction

    def reset(self, num_slots: int, rng: np.random.Generator) -> None:
        """Prepare for ``num_slots`` parallel executions (also resets the stop function)."""
        ...

    def begin(self, slots: np.ndarray, start_observations: np.ndarray) -> None:
        """Executions start in ``slots`` (forwarded to the stop function)."""
        ...

    def act(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        """Primitive actions for the executions in ``slots``; one row per slot."""
        ...


@runtime_checkable
class Detector(Protocol):
    """Finds candidate skill sequences in a batch (the ``detector:`` of a spec).

    Optional member (default in :data:`OPTIONAL_MEMBERS`): ``rank_key(candidate)``, a sortable
    value by which :meth:`detect` orders its candidates, ascending (what "best first" means
    for this detector; ``asa check`` tests the order against it). Without it, best first means
    the highest f-score first: the decision rules read ``candidates[0].f_score`` as the
    batch's best.
    """

    def detect(self, batch: Batch) -> list[Candidate]:
        """Candidates of ``batch``, best first (the host adds ``candidates[0]``); may be empty.

        Every candidate carries its occurrences' start/end observations and, when the batch
        recorded them, restorable start/end states.
        """
        ...


@runtime_checkable
class DecisionRule(Protocol):
    """Decides after each iteration whether to add a skill now (the ``decision_rule:``).

    Optional members: ``set_run_length(iterations)``, called once before the first iteration
    with the run's budget (for rules that refer to a share of the run); ``observe(metrics)``,
    called before each :meth:`decide` with the iteration's metrics row (e.g.
    ``policy_entropy``); ``required_metrics``, the metric names ``observe`` must find (the
    host refuses to build a run whose adapter cannot report them); ``needs_states`` (True
    unless the rule never adds a skill: then the host does not require restorable states).
    """

    def decide(self, iteration: int, candidates: list[Candidate], n_added: int) -> Candidate | None:
        """The candidate to add after ``iteration``, or None.

        ``candidates`` are the detector's, best first, and may be empty; ``n_added`` is the
        number of skills already added in this run (by ASA or as reference skills). The
        answer must be one of ``candidates`` (usually the first) or None.
        """
        ...

    def state_dict(self) -> dict[str, Any]:
        """JSON-serialisable memory of earlier calls (``{}`` for a stateless rule), so that a
        resumed run decides exactly as an uninterrupted one."""
        ...

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""
        ...


@runtime_checkable
class SkillReward(Protocol):
    """Scores the new skill's training transitions (the ``reward:`` of a spec).

    ``eps`` (optional attribute): the end-region size the reward tests against; the replay
    warm start reports success with it (0.1 if absent).
    """

    def __call__(self, prev_observations: np.ndarray, observations: np.ndarray,
                 targets: np.ndarray, normalizer: Any) -> tuple[np.ndarray, np.ndarray]:
        """Rewards of the transitions ``prev_observations -> observations`` (all ``(k, d)``).

        Returns ``(rewards float32 (k,), success bool (k,))``; ``success[i]`` means slot ``i``
        reached the end region of ``targets[i]`` (its episode ends there).
        """
        ...


@dataclass
class StopFunctionContext:
    """What a stop-function factory is called with (``factory(context=..., **params)``).

    Attributes:
        end_observations: the candidate's end observations, shape ``(count, d)``.
        normalizer: phi, fitted on the batch the candidate was detected in.
        predicates: named functions ``fn(observations (k, d)) -> bool (k,)`` that ``predicate``
            specs refer to by name (the suite's optional ``predicates``).
        skill_cap: the hierarchy's primitive-step cap of one skill execution, when known (what
            ``t_max: skill_cap`` refers to).
    """

    end_observations: np.ndarray
    normalizer: Any
    predicates: dict[str, Callable[[np.ndarray], np.ndarray]] = field(default_factory=dict)
    skill_cap: int | None = None


@dataclass
class TrainedSkill:
    """What a :class:`SkillFactory` returns.

    Attributes:
        skill: the executable skill (its ``stop_function`` is the one to use in the hierarchy).
        candidate: the candidate it was trained for (``None`` for hand-made reference skills).
        curve: per training iteration, e.g. ``{"iteration": i, "success_rate": x, ...}``.
        info: anything else the factory reports about the training (logged with the skill,
            e.g. the replay warm start's success rate), JSON-serialisable.
    """

    skill: Skill
    candidate: Candidate | None = None
    curve: list[dict[str, float]] = field(default_factory=list)
    info: dict[str, Any] = field(default_factory=dict)


@dataclass
class SkillTrainingContext:
    """Everything a :class:`SkillFactory` needs besides the candidate.

    Attributes:
        make_vector_env: ``make_vector_env(num_envs, seed)`` -> a :class:`VectorEnv` of the task.
        reward: the skill-training reward (``asa_plugin.training.rewards``), already fitted to the batch.
        normalizer: phi, fitted on the batch's observations.
        stop_function: the stop function to attach to the trained skill in the hierarchy.
        seed: seed for every RNG used by the training.
        name: name for the new skill (e.g. ``asa_1``).
        progress: optional callback ``progress(iteration, metrics_dict)``.
        skills: the agent's current skills in high-level action order (what the candidate's
            indices refer to), when the adapter exposes them as a ``skills`` attribute; lets a
            factory replay the candidate. ``None`` when the adapter has no executable skill
            objects (HiPPO's latents).
        skill_cap: primitive steps of one skill execution at most in the hierarchy, if known.

    The training budget (iterations, steps, horizon) is a parameter of the skill factory.
    """

    make_vector_env: Callable[[int, int | None], VectorEnv]
    reward: Any
    normalizer: Any
    stop_function: StopFunction
    seed: int = 0
    name: str = "asa_skill"
    progress: Callable[[int, dict[str, float]], None] | None = None
    skills: list[Any] | None = None
    skill_cap: int | None = None


@dataclass
class IntegrationContext:
    """What an :class:`Integrator` may use to initialise the new skill's output unit.

    Attributes:
        candidate: the detected candidate the new skill was trained for.
        start_features: the policy head's input features at the candidate's start observations,
            shape ``(count, h)`` (torch tensor), so integrators can favour the new skill there.
        generator: torch generator for random initialisation.
        pseudo_features: the head's input features at a sample of the batch's decision states
            where the candidate did not start, shape ``(k, h)``, or None when the adapter gives
            none (``pseudo_rehearsal`` keeps the old behaviour there and refuses None).
    """

    candidate: Candidate
    start_features: Any = None
    generator: Any = None
    pseudo_features: Any = None


@runtime_checkable
class SequenceSource(Protocol):
    """Supplies the batch ASA analyses after each high-level training iteration."""

    def collect_batch(self) -> Batch:
        """The high-level trajectories sampled in the iteration just trained, with env states.

        Every :class:`~asa_plugin.contracts.records.HighLevelStep` must carry ``start_state``/``end_state``
        (from :meth:`StatefulEnv.get_state`) so that new skills can be trained from them.
        """
        ...


@runtime_checkable
class SkillFactory(Protocol):
    """Trains a new skill that performs a candidate's state transition directly.

    Optional member: ``iterations``, its training budget in iterations (the length of the
    run's progress bar of a skill's training).
    """

    def __call__(self, candidate: Candidate, context: SkillTrainingContext) -> TrainedSkill:
        """Train from ``candidate.start_states`` towards the paired ``end_states``."""
        ...


@runtime_checkable
class Integrator(Protocol):
    """Grows a categorical high-level head by one output unit (the new skill).

    Given the head's weight ``(n, h)`` and bias ``(n,)`` tensors, return the grown
    ``(n + 1, h)`` weight and ``(n + 1,)`` bias. Rows ``0..n-1`` must be returned unchanged so
    the old skills keep their relative probabilities.
    """

    def __call__(self, weight: Any, bias: Any, context: IntegrationContext) -> tuple[Any, Any]:
        ...


@runtime_checkable
class EnvSuite(Protocol):
    """An environment together with its pre-trained skill set (what ``env:`` in a spec names).

    Optional members (defaults in :data:`OPTIONAL_MEMBERS`): ``skill_cap`` (primitive-step cap
    of one skill execution), ``decision_reward`` (a reward added to every high-level step that
    does not terminate the episode: a per-decision time penalty), ``predicates`` (named
    observation predicates for ``predicate`` stop functions) and ``plot_batch(batch, path,
    title)`` (a picture of a batch, written as ``visitation.png`` at the end of a run).
    """

    env_id: str  #: gymnasium id, e.g. ``asa/CoinGatherer-v0``

    def make_env(self) -> Any:
        """A single gymnasium env (a :class:`StatefulEnv`)."""
        ...

    def make_vector_env(self, num_envs: int, seed: int | None = None) -> VectorEnv:
        """A :class:`VectorEnv` of ``num_envs`` copies."""
        ...

    def skills(self) -> list[Skill]:
        """The pre-trained (deliberately incomplete) skill set, in high-level action order."""
        ...

    def reference_skills(self) -> dict[str, Skill]:
        """Hand-made skills for the skill-quality experiment: at least ``ideal`` and ``bad``."""
        ...


def decision_reward(suite: Any) -> float:
    """The suite's optional per-decision reward (``suite.decision_reward``), 0 if it has none."""
    return float(optional_member(suite, "decision_reward"))


@runtime_checkable
class HRLAdapter(Protocol):
    """A whole HRL agent as the ``asa run`` loop drives it.

    Built as ``factory(suite=EnvSuite, seed=int, steps_per_iteration=int, **params)``. One call
    of :meth:`train_iteration` samples one batch with the current high-level policy and updates
    it; :meth:`collect_batch` (the :class:`SequenceSource`) then returns that batch's
    trajectories. :meth:`add_skill` integrates a new skill without rebuilding the agent.

    Optional members (defaults in :data:`OPTIONAL_MEMBERS`): ``skills`` (the executable skills
    in high-level action order, added ones last: lets the replay warm start replay a
    candidate), ``skill_cap`` (the primitive-step cap of one execution, else the suite's) and
    ``action_probabilities(observations)`` (the high-level policy's skill probabilities, shape
    ``(k, n_skills)``: the host logs their mean normalised entropy over the batch's decision
    points as ``policy_entropy``) and ``load_pickled(directory)`` (restore a checkpoint an
    earlier version wrote with pickle: only ``asa convert-checkpoint --trust`` calls it),
    ``close()`` (release its envs; called when the host built it only to check it) and
    ``retire_skill(index)`` (mask a skill the high level stopped using: ``retire_unused``).
    """

    n_skills: int

    def train_iteration(self) -> dict[str, float]:
        """Sample + update once. Returns at least :data:`REQUIRED_METRICS`; may add
        ``termination_rate``, ``time_sampling`` / ``time_update`` (seconds; the run's time
        report uses them) and its own diagnostics (logged to TensorBoard)."""
        ...

    def collect_batch(self) -> Batch:
        ...

    def add_skill(self, trained: TrainedSkill, integrator: Integrator, candidate: Candidate | None) -> None:
        """Integrate a skill: grow the high-level head (and optimizer state), extend the action
        space, and use ``trained.skill`` (with its stop function) from now on."""
        ...

    def save(self, directory: Path) -> None:
        """Write the whole hierarchy (added skills included) atomically into ``directory``,
        without pickle: reading it back must not be able to run code (networks as state dicts
        for ``torch.load(weights_only=True)``, the rest through :mod:`asa_plugin.storage.plain_state`;
        the host refuses a checkpoint holding a pickle)."""
        ...

    def load(self, directory: Path) -> None:
        """Restore what :meth:`save` wrote."""
        ...


#: what :meth:`HRLAdapter.train_iteration` must return (NaN averages when no episode ended)
REQUIRED_METRICS = ("avg_discounted_return", "avg_return", "avg_episode_length",
                    "low_level_steps", "n_episodes")

def skill_names(skills: Sequence[Any] | None, sequence: Iterable[int]) -> list[str] | None:
    """The names of the skills of ``sequence`` (indices into ``skills``), or None where the
    skills are not known or one of them has no name."""
    if skills is None:
        return None
    names = [getattr(skills[int(i)], "name", None) for i in sequence]
    return None if any(not isinstance(n, str) for n in names) else names
