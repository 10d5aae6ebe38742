"""Decision rules: after each training iteration, should ASA add the best candidate as a skill?

The runner calls ``rule.decide(iteration, candidates, n_added)`` once per iteration with the
detector's candidates (best first) and the number of skills ASA has added so far. A rule
returns the candidate to turn into a skill, or ``None``. Rules that remember earlier
iterations expose it through ``state_dict()`` / ``load_state_dict()`` so a resumed run decides
exactly as an uninterrupted one.

Exact semantics (``top`` is ``candidates[0]``, the candidate with the highest f-score):

* ``f_score_jump``: add ``top`` when ``top.f_score > factor * previous`` where ``previous`` is
  the largest top f-score of the last ``window`` calls to ``decide``; all of those calls must
  have had candidates (no add before ``window`` such calls). ``window=1`` is the paper's rule
  (compare with the previous iteration only); a longer window makes the rule robust to the
  noisy f-scores of an untrained, near-random high level, where a single lucky batch can show
  a spurious 1.5x "jump". Also requires ``iteration >= min_iteration`` and ``n_added <
  max_skills``. Every call records its top f-score (or "none"), whether or not it adds.
  With ``deadline`` (this project's extension, off by default) the rule also adds ``top`` at
  the deadline if no jump has come by then: where a habit forms gradually from the first
  iterations (Maze-bot's two skills), its f-score never jumps. A deadline below 1 is a share
  of the run's iterations (the runner tells the rule its length), 1 or more an iteration.
  The deadline is for the first skill only: with ``max_skills`` above 1, every later skill
  waits for a jump (else each iteration after the deadline would add one).
  With ``max_policy_entropy`` (this project's extension, off by default) the rule adds
  nothing, neither on a jump nor at the deadline, while the high level is still undecided:
  while its ``policy_entropy`` (the mean entropy of its skill probabilities at the batch's
  decision points, divided by ``log n_skills``: 1 for the uniform initial policy, 0 for a
  deterministic one) is above this value. A sequence frequent in the batch of a policy that
  still chooses almost at random is a regularity of the skills, not a workaround the agent
  has learned. A deadline passed while the guard held adds ``top`` at the first iteration
  the guard lets through. The runner computes the metric from the adapter's
  ``action_probabilities`` and passes it through ``observe(metrics)`` before each call.
* ``threshold``: add ``top`` when ``top.f_score >= min_f_score``, ``iteration >=
  min_iteration`` and ``n_added < max_skills``.
* ``manual``: add ``top`` at exactly the listed iterations (``None`` at a listed iteration
  without candidates); ``n_added`` is not limited. With ``skills`` it adds the candidate with
  exactly that sequence instead (``None`` where the detector does not list it).
* ``never``: never add (the baseline without ASA).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from asa_plugin.contracts.records import Candidate

# the rules' parameters live in a module without numpy (the registry imports only that one)
from asa_plugin.detection.decision_params import FScoreJumpParams, ManualParams, ThresholdParams


class DecisionRule:
    """Base class: ``decide`` plus (empty) state for checkpointing."""

    def decide(self, iteration: int, candidates: list[Candidate], n_added: int) -> Candidate | None:
        """The candidate to add as a new skill after ``iteration``, or ``None``."""
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        """JSON-serialisable memory of earlier calls (empty for stateless rules)."""
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore what :meth:`state_dict` returned."""
        if state:
            raise ValueError(
                f"{type(self).__name__} keeps no state but got keys {sorted(state)}; pass the "
                "state_dict() of the same rule kind."
            )


def policy_entropy(probabilities: np.ndarray) -> float:
    """Mean entropy of the rows of ``probabilities`` ``(k, n)`` divided by ``log n``: 1 when
    every row is uniform, 0 when every row is deterministic (0 for ``n == 1``)."""
    probs = np.asarray(probabilities, dtype=np.float64)
    if probs.ndim != 2 or probs.shape[0] == 0:
        raise ValueError(f"policy_entropy needs probabilities of shape (k >= 1, n), got {probs.shape}")
    n = probs.shape[1]
    if n < 2:
        return 0.0
    p = np.clip(probs, 0.0, 1.0)
    with np.errstate(divide="ignore", invalid="ignore"):
        terms = np.where(p > 0.0, -p * np.log(p), 0.0)
    return float(terms.sum(axis=1).mean() / np.log(n))


# ---- f_score_jump -----------------------------------------------------------------------------


class FScoreJumpRule(DecisionRule):
    """Add the top candidate when its f-score jumps above ``factor`` x the recent top f-scores."""

    def __init__(self, **params: Any):
        self.params = FScoreJumpParams(**params)
        self.history: list[float | None] = []  # top f-score of the last `window` calls
        self.run_iterations: int | None = None
        self.policy_entropy: float | None = None  # of the iteration being decided (observe)

    @property
    def required_metrics(self) -> tuple[str, ...]:
        """The metrics :meth:`observe` must be given (the runner checks the adapter has them)."""
        return ("policy_entropy",) if self.params.max_policy_entropy is not None else ()

    def observe(self, metrics: dict[str, Any]) -> None:
        """The iteration's metrics row, before :meth:`decide` (the guard reads policy_entropy)."""
        value = metrics.get("policy_entropy")
        self.policy_entropy = None if value is None else float(value)

    def set_run_length(self, iterations: int) -> None:
        """The run's number of iterations (what a fractional ``deadline`` refers to)."""
        self.run_iterations = int(iterations)

    @property
    def deadline_iteration(self) -> int | None:
        deadline = self.params.deadline
        if deadline is None:
            return None
        if deadline >= 1:
            return int(deadline)
        if self.run_iterations is None:
            raise ValueError(
                "decision_rule.deadline is a share of the run's iterations, but the rule was "
                "not told the run's length; call set_run_length(iterations) or give an iteration"
            )
        return round(deadline * self.run_iterations)

    @property
    def previous_f_score(self) -> float | None:
        """The baseline the next call compares with (None until ``window`` calls had candidates)."""
        if len(self.history) < self.params.window or any(f is None for f in self.history):
            return None
        return max(self.history)  # type: ignore[type-var]

    def decide(self, iteration: int, candidates: list[Candidate], n_added: int) -> Candidate | None:
        top = candidates[0] if candidates else None
        entropy, self.policy_entropy = self.policy_entropy, None  # one reading per call
        previous = self.previous_f_score
        self.history = (self.history + [None if top is None else float(top.f_score)])[
            -self.params.window :
        ]
        p = self.params
        if top is None or iteration < p.min_iteration or n_added >= p.max_skills:
            return None
        if p.max_policy_entropy is not None:
            if entropy is None:
                raise ValueError(
                    "decision_rule.max_policy_entropy is set, but the rule was not given the "
                    "iteration's policy_entropy; call observe(metrics) with it before decide(), "
                    "or remove max_policy_entropy"
                )
            if not entropy <= p.max_policy_entropy:  # NaN (no decision points) holds too
                return None
        deadline = self.deadline_iteration
        if deadline is not None and iteration >= deadline and n_added == 0:
            return top  # no jump by the deadline: the best candidate now (first skill only)
        if previous is None:
            return None
        return top if top.f_score > p.factor * previous else None

    def state_dict(self) -> dict[str, Any]:
        return {"history": list(self.history)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if set(state) != {"history"}:
            raise ValueError(
                f"FScoreJumpRule state must have exactly the key 'history', got "
                f"{sorted(state)}; pass FScoreJumpRule.state_dict()."
            )
        self.history = [None if f is None else float(f) for f in state["history"]]


# ---- threshold --------------------------------------------------------------------------------


class ThresholdRule(DecisionRule):
    """Add the top candidate as soon as its f-score reaches ``min_f_score``."""

    def __init__(self, **params: Any):
        self.params = ThresholdParams(**params)

    def decide(self, iteration: int, candidates: list[Candidate], n_added: int) -> Candidate | None:
        p = self.params
        if not candidates or iteration < p.min_iteration or n_added >= p.max_skills:
            return None
        top = candidates[0]
        return top if top.f_score >= p.min_f_score else None


# ---- manual -----------------------------------------------------------------------------------


class ManualRule(DecisionRule):
    """Add the top candidate at the listed iterations (for ablations and reproductions)."""

    def __init__(self, **params: Any):
        self.params = ManualParams(**params)
        self._iterations = frozenset(self.params.iterations)

    def decide(self, iteration: int, candidates: list[Candidate], n_added: int) -> Candidate | None:
        if iteration not in self._iterations or not candidates:
            return None
        if self.params.skills is None:
            return candidates[0]
        wanted = tuple(self.params.skills)
        return next((c for c in candidates if tuple(c.skills) == wanted), None)


# ---- never ------------------------------------------------------------------------------------


class NeverRule(DecisionRule):
    """Never add a skill: the base agent without ASA (detection may still be logged)."""

    #: it adds no skill, so the batch's steps need no restorable states
    needs_states = False

    def decide(self, iteration: int, candidates: list[Candidate], n_added: int) -> Candidate | None:
        return None
