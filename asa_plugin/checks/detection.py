"""Checking a detector and a decision rule against their contracts (``check_detector`` on a batch with a planted sequence, ``check_decision_rule`` on a scripted run of candidates)."""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from asa_plugin.contracts.checking import (
    Checks,
    ContractError,
    Record,
    calling,
    is_real_number,
    type_name,
)
from asa_plugin.contracts.protocols import REQUIRED_METRICS
from asa_plugin.contracts.records import Batch, Candidate, HighLevelStep, Trajectory

#: the sequence :func:`planted_batch` plants
PLANTED = (1, 2, 3)


def planted_batch(n_skills: int = 4, n_trajectories: int = 40, length: int = 25, dim: int = 3,
                  seed: int = 0) -> Batch:
    """A batch for checking a detector: random skills with :data:`PLANTED` written in every
    few steps, a random walk of observations (each step starts where the previous ended),
    restorable states (dicts of the observation and the step) and two primitive steps per
    skill execution."""
    if n_skills <= max(PLANTED):
        raise ValueError(f"planted_batch needs n_skills > {max(PLANTED)}, not {n_skills}")
    rng = np.random.default_rng(seed)
    trajectories = []
    for _ in range(n_trajectories):
        skills = rng.integers(0, n_skills, size=length)
        for start in range(int(rng.integers(0, 3)), length - len(PLANTED), 6):
            skills[start:start + len(PLANTED)] = PLANTED
        obs = np.cumsum(rng.normal(size=(length + 1, dim)), axis=0).astype(np.float32)
        states = [{"observation": obs[i].copy(), "step": i} for i in range(length + 1)]
        steps = [HighLevelStep(int(k), obs[i], obs[i + 1], states[i], states[i + 1],
                               low_level_steps=2, reward=0.0) for i, k in enumerate(skills)]
        trajectories.append(Trajectory(steps))
    return Batch(trajectories, n_skills=n_skills)


def _batch_copy(batch: Batch) -> list[tuple]:
    return [(tuple(int(s.skill) for s in t.steps), t.observations.tobytes()) for t in
            batch.trajectories]


def _default_rank_key(candidate: Candidate) -> float:
    return -float(candidate.f_score)


def check_candidates(candidates: Any, batch: Batch, who: str = "Detector.detect(batch)") -> None:
    """What ``detect(batch)`` returned: a list of :class:`Candidate`, each a sequence of the
    batch's skills with an integer count, finite null count and f-score, and as many start and
    end observations (rows of the batch) and, when the batch recorded states, states."""
    if not isinstance(candidates, list):
        raise ContractError(f"{who}: must return a list of Candidate (best first, maybe empty), "
                            f"not {type(candidates).__name__}")
    observations = {row.tobytes() for row in batch.all_observations()}
    has_states = any(s.start_state is not None for t in batch.trajectories for s in t.steps)
    for i, c in enumerate(candidates):
        label = f"{who}: candidate {i}"
        if not isinstance(c, Candidate):
            raise ContractError(f"{label} is a {type(c).__name__}, not an asa_plugin.contracts.records."
                                "Candidate")
        if not isinstance(c.skills, tuple) or not c.skills or \
                not all(isinstance(k, (int, np.integer)) and 0 <= k < batch.n_skills
                        for k in c.skills):
            raise ContractError(f"{label}.skills is {c.skills!r}; it must be a non-empty tuple "
                                f"of skill indices in 0..{batch.n_skills - 1} (the batch's)")
        if not isinstance(c.count, (int, np.integer)) or isinstance(c.count, bool) or c.count < 1:
            raise ContractError(f"{label}.count is {c.count!r}; it must be the number of "
                                "occurrences, an integer >= 1")
        for field in ("null_count", "f_score"):
            value = getattr(c, field)
            if not is_real_number(value) or not math.isfinite(value) or value < 0:
                raise ContractError(f"{label}.{field} is {value!r}; it must be a finite number "
                                    ">= 0 (an f-score C / C_H is infinite or NaN when the null "
                                    "count C_H is 0)")
        for field in ("start_observations", "end_observations"):
            rows = np.asarray(getattr(c, field), dtype=np.float32)
            if rows.ndim != 2 or rows.shape[0] != c.count:
                raise ContractError(f"{label}.{field} has shape {rows.shape}; it must be "
                                    f"(count, d) = ({c.count}, d): one row per occurrence")
            foreign = [j for j, row in enumerate(rows) if row.tobytes() not in observations]
            if foreign:
                raise ContractError(f"{label}.{field}[{foreign[0]}] is not an observation of "
                                    "the batch; it must be where that occurrence started "
                                    "(ended), taken from the batch's steps")
        if has_states:
            for field in ("start_states", "end_states"):
                states = getattr(c, field)
                if len(states) != c.count or any(s is None for s in states):
                    raise ContractError(
                        f"{label}.{field} has {len(states)} entries "
                        f"({sum(s is None for s in states)} None); the batch recorded states, "
                        f"so it must give one per occurrence ({c.count}): new skills are "
                        "trained from the restored start states")


DETECTOR_CHECKS = ("empty batch", "detect on a small batch", "candidates well-formed",
                   "ranked best first", "deterministic, batch unchanged")


def check_detector(detector: Any, batch: Batch | None = None,
                   record: Record | None = None) -> None:
    """Every check of a :class:`~asa_plugin.contracts.protocols.Detector`.

    ``detect`` must return ``[]`` for a batch without steps and, on ``batch`` (default
    :func:`planted_batch`), well-formed candidates (:func:`check_candidates`) ranked best first
    by the detector's ``rank_key`` (an optional member: ``rank_key(candidate)`` sorts
    ascending; without it, by f-score, highest first), the same ones on a second call,
    leaving the batch as it was. A detector that finds nothing in the batch cannot have its
    candidates checked: that warns.
    """
    batch = planted_batch() if batch is None else batch
    checks = Checks(record, DETECTOR_CHECKS, f"Detector ({type_name(detector)})")
    with checks.check("empty batch"):
        if not callable(getattr(detector, "detect", None)):
            raise ContractError(f"Detector.detect: {type_name(detector)} has no method detect(batch)")
        empty = calling("Detector.detect", detector.detect, Batch([], batch.n_skills))
        if empty != []:
            raise ContractError(f"Detector.detect(batch): a batch without steps must give [], "
                                f"not {empty!r:.80}")
    before = _batch_copy(batch)
    with checks.check("detect on a small batch"):
        found = calling("Detector.detect", detector.detect, batch)
        if not isinstance(found, list):
            raise ContractError(f"Detector.detect(batch): must return a list of Candidate, not "
                                f"{type(found).__name__}")
    if not found:
        why = (f"the detector found no candidate in the check's batch ({len(batch.trajectories)} "
               f"trajectories, {batch.n_steps} steps, the sequence {list(PLANTED)} planted "
               "every 6 steps); nothing to check in a candidate")
        checks.skip("candidates well-formed", why)
        checks.skip("ranked best first", why)
    else:
        with checks.check("candidates well-formed"):
            check_candidates(found, batch)
        with checks.check("ranked best first"):
            key = getattr(detector, "rank_key", None) or _default_rank_key
            keys = [calling("Detector.rank_key", key, c) for c in found]
            for i in range(1, len(found)):
                if keys[i] < keys[i - 1]:
                    order = ("its rank_key" if key is not _default_rank_key else
                             "f-score, highest first (declare rank_key(candidate) if the "
                             "detector ranks by something else)")
                    raise ContractError(
                        f"Detector.detect(batch): candidate {i} (skills {list(found[i].skills)}, "
                        f"f-score {found[i].f_score:.3g}) ranks before candidate {i - 1} "
                        f"(skills {list(found[i - 1].skills)}, f-score "
                        f"{found[i - 1].f_score:.3g}) by {order}; candidates must come best "
                        "first: the host adds candidates[0] and the decision rules read its "
                        "f-score as the batch's best")
    with checks.check("deterministic, batch unchanged"):
        if _batch_copy(batch) != before:
            raise ContractError("Detector.detect(batch): changed the batch it was given (skills "
                                "or observations); a detector must only read it")
        again = calling("Detector.detect", detector.detect, batch)
        if [c.summary() for c in again] != [c.summary() for c in found]:
            raise ContractError("Detector.detect(batch): a second call on the same batch gave "
                                "other candidates; detection must depend on the batch only")


def _candidates(iteration: int, top: float, count: int = 3) -> list[Candidate]:
    """``count`` fresh candidates, best first, the best with f-score ``top``."""
    rows = np.zeros((2, 3), dtype=np.float32) + iteration
    return [Candidate(skills=(k % 4, (k + 1) % 4), count=2, null_count=1.0, f_score=top / (k + 1),
                      start_observations=rows, end_observations=rows + 1)
            for k in range(count)]


#: the top f-scores of the decision-rule script, one per iteration (None: no candidate)
RULE_SCRIPT = (None, 2.0, 2.0, 2.2, 2.1, 10.0, 10.5, None, 11.0, 30.0, 30.0, 31.0)


def _observe(rule: Any) -> None:
    observe = getattr(rule, "observe", None)
    if callable(observe):
        metrics = {key: 0.0 for key in REQUIRED_METRICS}
        for name in tuple(getattr(rule, "required_metrics", ()) or ()) + ("policy_entropy",):
            metrics[name] = 0.1
        calling("DecisionRule.observe", observe, metrics)


def _decide(rule: Any, iteration: int, candidates: list[Candidate], n_added: int) -> int | None:
    """The index of the rule's answer among ``candidates`` (None for None), checked."""
    _observe(rule)
    chosen = calling("DecisionRule.decide", rule.decide, iteration, candidates, n_added)
    if chosen is None:
        return None
    for i, c in enumerate(candidates):
        if chosen is c:
            return i
    what = ("an equal copy of one of them" if isinstance(chosen, Candidate) and
            any(chosen.summary() == c.summary() for c in candidates) else
            f"a {type(chosen).__name__}" if not isinstance(chosen, Candidate) else
            f"a Candidate with skills {list(chosen.skills)} that is not among them")
    raise ContractError(
        f"DecisionRule.decide(iteration {iteration}, {len(candidates)} candidates, n_added "
        f"{n_added}): returned {what}; it must return one of the candidates it was given "
        "(that object, usually candidates[0]) or None")


DECISION_RULE_CHECKS = ("members", "decides among the candidates", "state_dict round trip")


def check_decision_rule(make_rule: Callable[[], Any], record: Record | None = None) -> None:
    """Every check of a :class:`~asa_plugin.contracts.protocols.DecisionRule` built by ``make_rule()``.

    Runs the rule through :data:`RULE_SCRIPT` (an iteration without candidates, then top
    f-scores that hold, jump and hold again; fresh candidates every iteration, ``n_added``
    counted as the host does, ``set_run_length`` and ``observe`` called when the rule has
    them): every answer must be None or one of the candidates given. Then a second rule
    restored from the first one's ``state_dict()`` (through JSON, as a checkpoint keeps it)
    halfway must decide the rest of the script exactly as the first one goes on deciding.
    """
    checks = Checks(record, DECISION_RULE_CHECKS, "DecisionRule")
    length = len(RULE_SCRIPT)

    def build() -> Any:
        rule = calling("the decision rule's factory", make_rule)
        set_run_length = getattr(rule, "set_run_length", None)
        if callable(set_run_length):
            calling("DecisionRule.set_run_length", set_run_length, length)
        return rule

    with checks.check("members"):
        rule = build()
        checks.who = f"DecisionRule ({type_name(rule)})"
        for member in ("decide", "state_dict", "load_state_dict"):
            if not callable(getattr(rule, member, None)):
                raise ContractError(
                    f"DecisionRule.{member}: {type_name(rule)} has no method {member}(); the host "
                    "calls decide after every iteration, and state_dict / load_state_dict at "
                    "every checkpoint and resume (return {} from a rule that remembers "
                    "nothing; see asa_plugin.contracts.protocols.DecisionRule)")
    script = [[] if top is None else _candidates(i, top) for i, top in enumerate(RULE_SCRIPT)]
    half = length // 2
    with checks.check("decides among the candidates"):
        answers, n_added = [], 0
        for i, candidates in enumerate(script[:half]):
            answers.append(_decide(rule, i, candidates, n_added))
            n_added += answers[-1] is not None
        state = calling("DecisionRule.state_dict", rule.state_dict)
        try:
            kept = json.loads(json.dumps(state))
        except (TypeError, ValueError) as exc:
            raise ContractError(f"DecisionRule.state_dict(): returned {state!r:.80}, which is "
                                f"not JSON ({exc}); a checkpoint keeps it as JSON: return "
                                "numbers, strings, lists and dicts") from None
        split_added = n_added
        for i in range(half, length):
            answers.append(_decide(rule, i, script[i], n_added))
            n_added += answers[-1] is not None
    with checks.check("state_dict round trip"):
        restored = build()
        calling("DecisionRule.load_state_dict", restored.load_state_dict, kept)
        n_added = split_added
        for i in range(half, length):
            answer = _decide(restored, i, script[i], n_added)
            if answer != answers[i]:
                def said(a: int | None) -> str:
                    return "None" if a is None else f"candidate {a}"
                raise ContractError(
                    f"DecisionRule.state_dict: a rule restored from state_dict() after "
                    f"iteration {half - 1} answered {said(answer)} at iteration {i}, the rule "
                    f"that went on {said(answers[i])}; state_dict must hold everything decide "
                    "remembers between calls, so that a resumed run decides as an "
                    "uninterrupted one")
            n_added += answer is not None
