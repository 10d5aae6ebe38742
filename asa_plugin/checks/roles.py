"""Check ASA's strategies against their contracts: one ``check_<role>`` per role.

The roles are the six of a plugin (``docs/writing_a_plugin.md``): a detector
(:func:`check_detector`), a decision rule (:func:`check_decision_rule`), a skill reward
(:func:`check_reward`), a stop function (:func:`check_stop_function`), an integrator
(:func:`check_integrator`) and a skill factory (:func:`check_skill_factory`); env suites and
adapters are checked by :mod:`asa_plugin.checks.adapter`. Each checker feeds its component small
inputs made for the check (a batch with a planted sequence, a script of candidate lists, a
few transitions, a small head), calls it as the host does, and raises
:class:`~asa_plugin.checks.adapter.ContractError` naming the member and what was expected at the
first broken promise; a check that does not apply warns
(:class:`~asa_plugin.checks.adapter.CheckWarning`) and, with ``record``, is recorded ``not
applicable`` with the reason. ``asa check SPEC.yaml`` runs them on a spec's components.

Typical use, while writing a plugin::

    from asa_plugin.checks.roles import check_detector, check_decision_rule
    check_detector(MyDetector(min_count=5))
    check_decision_rule(lambda: MyRule(iteration=3))
"""

from __future__ import annotations

import json
import math
from collections.abc import Callable
from typing import Any

import numpy as np

from asa_plugin.checks.adapter import (
    Checks,
    ContractError,
    Record,
    calling,
    check_skills,
    same_value,
)
from asa_plugin.contracts.protocols import REQUIRED_METRICS, StopFunctionContext
from asa_plugin.contracts.records import Batch, Candidate, HighLevelStep, Trajectory


def _name(obj: Any) -> str:
    return type(obj).__name__


def _real(value: Any) -> bool:
    return isinstance(value, (int, float, np.integer, np.floating)) and not isinstance(value, bool)


# ---- detector ----------------------------------------------------------------------------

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
            if not _real(value) or not math.isfinite(value) or value < 0:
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
    checks = Checks(record, DETECTOR_CHECKS, f"Detector ({_name(detector)})")
    with checks.check("empty batch"):
        if not callable(getattr(detector, "detect", None)):
            raise ContractError(f"Detector.detect: {_name(detector)} has no method detect(batch)")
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


# ---- decision rule -----------------------------------------------------------------------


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
        checks.who = f"DecisionRule ({_name(rule)})"
        for member in ("decide", "state_dict", "load_state_dict"):
            if not callable(getattr(rule, member, None)):
                raise ContractError(
                    f"DecisionRule.{member}: {_name(rule)} has no method {member}(); the host "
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


# ---- skill reward ------------------------------------------------------------------------


def _normalizer_for(observations: np.ndarray) -> Any:
    from asa_plugin.training.normalization import RunningNormalizer

    return RunningNormalizer.fit(np.asarray(observations, dtype=np.float64))


def _sample_observations(seed: int = 0, n: int = 32, dim: int = 3) -> np.ndarray:
    return np.random.default_rng(seed).normal(size=(n, dim)).astype(np.float32)


REWARD_CHECKS = ("shapes and types", "success at the target, none far from it",
                 "deterministic, inputs unchanged", "eps")


def check_reward(reward: Any, observations: np.ndarray | None = None, normalizer: Any = None,
                 record: Record | None = None) -> None:
    """Every check of a :class:`~asa_plugin.contracts.protocols.SkillReward`.

    ``reward(prev_observations, observations, targets, normalizer)`` for ``k`` = 5 and 1
    transitions among ``observations`` (default: 32 random 3-d ones; ``normalizer`` default:
    fitted on them) must return ``(rewards (k,), success (k,))``: numbers, finite rewards,
    boolean (or 0/1) success flags (:func:`asa_plugin.contracts.boundary.check_skill_reward`, what the
    host checks on every call). A transition that ends exactly on its target is a success;
    one that ends far away (100 standard deviations in every dimension) is not. The same call
    gives the same answer and leaves its inputs as they were; ``eps``, if the reward has it,
    is a finite number > 0.
    """
    from asa_plugin.contracts.boundary import PluginOutputError, check_skill_reward

    obs = _sample_observations() if observations is None else np.asarray(observations)
    if obs.ndim != 2 or obs.shape[0] < 2:
        raise ValueError(f"check_reward needs observations of shape (n >= 2, d), not {obs.shape}")
    normalizer = _normalizer_for(obs) if normalizer is None else normalizer
    rng = np.random.default_rng(0)
    checks = Checks(record, REWARD_CHECKS, f"SkillReward ({_name(reward)})")

    def call(prev: np.ndarray, now: np.ndarray, targets: np.ndarray) -> tuple:
        result = calling("SkillReward.__call__", reward, prev, now, targets, normalizer)
        try:
            return check_skill_reward(reward, result, len(now))
        except PluginOutputError as exc:
            raise ContractError(f"SkillReward.__call__: {exc}") from None

    picks = rng.integers(0, obs.shape[0], size=(3, 5))
    prev, now, targets = (obs[p].copy() for p in picks)
    with checks.check("shapes and types"):
        if not callable(reward):
            raise ContractError(f"SkillReward: {_name(reward)} is not callable; a reward is "
                                "called as reward(prev_observations, observations, targets, "
                                "normalizer)")
        call(prev, now, targets)
        call(prev[:1], now[:1], targets[:1])
    with checks.check("success at the target, none far from it"):
        _, success = call(prev, targets.copy(), targets)
        if not success.all():
            i = int(np.flatnonzero(~success)[0])
            raise ContractError(f"SkillReward.__call__: transition {i} ends exactly on its "
                                "target (observations == targets) but success is False; "
                                "reaching the target must be a success (it ends the episode)")
        spread = np.asarray(obs, dtype=np.float64).std(axis=0) + 1.0
        far = (targets + 100.0 * spread).astype(obs.dtype)
        _, success = call(prev, far, targets)
        if success.any():
            i = int(np.flatnonzero(success)[0])
            raise ContractError(f"SkillReward.__call__: transition {i} ends 100 standard "
                                "deviations away from its target in every dimension but "
                                "success is True; success must mean the target's end region "
                                "was reached")
    with checks.check("deterministic, inputs unchanged"):
        copies = (prev.copy(), now.copy(), targets.copy())
        first = call(prev, now, targets)
        if not all(np.array_equal(a, b) for a, b in zip(copies, (prev, now, targets))):
            raise ContractError("SkillReward.__call__: changed the arrays it was given; a "
                                "reward must only read them")
        second = call(prev, now, targets)
        if not (same_value(first[0], second[0]) and same_value(first[1], second[1])):
            raise ContractError("SkillReward.__call__: two calls with the same transitions "
                                "gave different rewards; a reward must depend on its inputs "
                                "only")
    eps = getattr(reward, "eps", None)
    if eps is None:
        checks.skip("eps", "the reward has no eps (the replay warm start then tests success "
                    "with eps 0.1)")
    else:
        with checks.check("eps"):
            if not _real(eps) or not math.isfinite(eps) or eps <= 0:
                raise ContractError(f"SkillReward.eps is {eps!r}; it must be a finite number > "
                                    "0 (the end-region size the replay warm start tests)")


# ---- stop function -----------------------------------------------------------------------


def _stop_answer(stop: Any, observations: np.ndarray, steps: np.ndarray,
                 slots: np.ndarray) -> np.ndarray:
    """``should_stop``'s answer as a bool array, checked: one bool per slot."""
    out = calling("StopFunction.should_stop", stop.should_stop, observations, steps, slots)
    answer = np.asarray(out)
    if answer.dtype != bool and not (answer.dtype.kind in "iu" and np.isin(answer, (0, 1)).all()):
        raise ContractError(f"StopFunction.should_stop(observations, steps, slots): returned "
                            f"{answer.dtype} values ({out!r:.60}); it must return a bool per "
                            "slot")
    if answer.reshape(-1).shape != (len(slots),):
        raise ContractError(f"StopFunction.should_stop(observations, steps, slots): returned "
                            f"shape {answer.shape} for {len(slots)} slots; it must return one "
                            "bool per slot, shape (k,)")
    return answer.reshape(-1).astype(bool)


STOP_FUNCTION_CHECKS = ("members", "a bool per slot", "t_max respected", "checkpoint round trip")


def check_stop_function(stop: Any, observations: np.ndarray | None = None,
                        t_max: int | None = None, record: Record | None = None) -> None:
    """Every check of a :class:`~asa_plugin.contracts.protocols.StopFunction`.

    After ``reset(4, rng)`` and ``begin`` in every slot, ``should_stop`` answers one bool per
    slot, for all slots and for a subset; at ``steps >= t_max`` (``t_max``, default the stop
    function's own ``t_max`` attribute) it stops every slot. A copy written and read back as a
    checkpoint does (:mod:`asa_plugin.storage.plain_state`, without pickle) in the middle of an
    execution answers the next ticks as the original does.
    """
    obs = _sample_observations() if observations is None else np.asarray(observations)
    rng = np.random.default_rng(0)
    k = 4
    checks = Checks(record, STOP_FUNCTION_CHECKS, f"StopFunction ({_name(stop)})")
    with checks.check("members"):
        for member in ("reset", "begin", "should_stop"):
            if not callable(getattr(stop, member, None)):
                raise ContractError(f"StopFunction.{member}: {_name(stop)} has no method "
                                    f"{member}() (see asa_plugin.contracts.protocols.StopFunction)")

    def start(target: Any, seed: int) -> None:
        calling("StopFunction.reset", target.reset, k, np.random.default_rng(seed))
        calling("StopFunction.begin", target.begin, np.arange(k), obs[:k].copy())

    def ticks(target: Any, seed: int, n: int = 5) -> list[np.ndarray]:
        local = np.random.default_rng(seed)
        return [_stop_answer(target, obs[local.integers(0, len(obs), size=k)].copy(),
                             np.full(k, step, dtype=np.int64), np.arange(k))
                for step in range(2, 2 + n)]

    with checks.check("a bool per slot"):
        start(stop, 0)
        _stop_answer(stop, obs[:k].copy(), np.ones(k, dtype=np.int64), np.arange(k))
        subset = np.array([1, 3])
        calling("StopFunction.begin", stop.begin, subset, obs[k:k + 2].copy())
        _stop_answer(stop, obs[k:k + 2].copy(), np.ones(2, dtype=np.int64), subset)
    limit = t_max if t_max is not None else getattr(stop, "t_max", None)
    if limit is None:
        checks.skip("t_max respected", "the stop function has no t_max (the sampler's skill_cap "
                    "still ends every execution)")
    else:
        with checks.check("t_max respected"):
            start(stop, 0)
            answer = _stop_answer(stop, obs[rng.integers(0, len(obs), size=k)].copy(),
                                  np.full(k, int(limit), dtype=np.int64), np.arange(k))
            if not answer.all():
                raise ContractError(f"StopFunction.should_stop: at steps = t_max = {limit} it "
                                    f"did not stop slot(s) {np.flatnonzero(~answer).tolist()}; "
                                    "an execution must end after t_max primitive steps")
    with checks.check("checkpoint round trip"):
        from asa_plugin.storage.plain_state import NotPlainData, StateError, dumps, loads

        start(stop, 1)
        ticks(stop, 2, n=2)
        try:
            copy = loads(dumps(stop, f"the stop function {_name(stop)}"))
        except (NotPlainData, StateError) as exc:
            raise ContractError(f"StopFunction: cannot be checkpointed without pickle: {exc}; "
                                "mark its class @asa_plugin.storage.plain_state.checkpointable (the "
                                "subclasses of StopFunctionBase are) and keep plain data in "
                                "it") from None
        mine, theirs = ticks(stop, 3), ticks(copy, 3)
        for step, (a, b) in enumerate(zip(mine, theirs)):
            if not np.array_equal(a, b):
                raise ContractError(
                    f"StopFunction: a copy read back from a checkpoint answered "
                    f"{b.tolist()} where the original answered {a.tolist()} ({step + 1} "
                    "ticks after the copy); everything should_stop depends on (per-slot "
                    "memory, generators) must be in its state")


# ---- integrator --------------------------------------------------------------------------


INTEGRATOR_CHECKS = ("grown head", "old rows unchanged", "inputs unchanged",
                     "optimizer state kept")


def check_integrator(integrator: Any, n: int = 4, h: int = 5,
                     record: Record | None = None) -> None:
    """Every check of an :class:`~asa_plugin.contracts.protocols.Integrator`.

    Called on a ``torch.nn.Linear`` head of ``n`` units over ``h`` features (after one Adam
    step, so its optimizer has moments) with a candidate of skills ``(0, 1)`` and its start
    features: it must return a finite float ``(n + 1, h)`` weight and ``(n + 1,)`` bias
    (:func:`asa_plugin.integration.integrators.check_grown_head`, what the host checks), rows ``0..n-1``
    bit for bit the old ones, without changing the tensors it was given; grown through
    :func:`~asa_plugin.integration.integrators.grow_linear_head` with the optimizer, the head's old rows
    keep their Adam moments and the new one starts at zero.
    """
    import torch

    from asa_plugin.contracts.boundary import PluginOutputError
    from asa_plugin.contracts.protocols import IntegrationContext
    from asa_plugin.integration.integrators import check_grown_head, grow_linear_head

    torch_rng = torch.Generator().manual_seed(0)
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(0)
        linear = torch.nn.Linear(h, n)
    optimizer = torch.optim.Adam(linear.parameters(), lr=1e-2)
    features = torch.randn(6, h, generator=torch_rng)
    (linear(features) ** 2).sum().backward()
    optimizer.step()
    optimizer.zero_grad()
    rows = np.random.default_rng(0).normal(size=(3, 2)).astype(np.float32)
    candidate = Candidate(skills=(0, 1), count=3, null_count=1.0, f_score=3.0,
                          start_observations=rows, end_observations=rows + 1)

    def context() -> IntegrationContext:
        return IntegrationContext(candidate=candidate, start_features=features[:3].clone(),
                                  generator=torch.Generator().manual_seed(1))

    checks = Checks(record, INTEGRATOR_CHECKS, f"Integrator ({_name(integrator)})")
    weight = linear.weight.detach().clone()
    bias = linear.bias.detach().clone()
    with checks.check("grown head"):
        if not callable(integrator):
            raise ContractError(f"Integrator: {_name(integrator)} is not callable; it is "
                                "called as integrator(weight, bias, context)")
        given = (weight.clone(), bias.clone())
        with torch.no_grad():
            result = calling("Integrator.__call__", integrator, given[0], given[1], context())
        try:
            new_weight, new_bias = check_grown_head(integrator, result, linear)
        except PluginOutputError as exc:
            raise ContractError(f"Integrator.__call__: {exc}") from None
    with checks.check("old rows unchanged"):
        if not torch.equal(new_weight[:n].to(weight.dtype), weight) or \
                not torch.equal(new_bias[:n].to(bias.dtype), bias):
            row = next(i for i in range(n) if not torch.equal(new_weight[i], weight[i])
                       or not torch.equal(new_bias[i], bias[i]))
            raise ContractError(f"Integrator.__call__: returned row {row} changed (weight or "
                                "bias); rows 0..n-1 must come back bit for bit, so the old "
                                "skills keep their relative probabilities")
    with checks.check("inputs unchanged"):
        if not (torch.equal(given[0], weight) and torch.equal(given[1], bias)):
            raise ContractError("Integrator.__call__: changed the weight or bias tensors it was "
                                "given (in place); it must return new tensors")
    with checks.check("optimizer state kept"):
        old_moments = {name: {k: v.clone() for k, v in optimizer.state[p].items()}
                       for name, p in (("weight", linear.weight), ("bias", linear.bias))}
        try:
            grown = grow_linear_head(linear, integrator, context(), optimizer=optimizer)
        except PluginOutputError as exc:
            raise ContractError(f"Integrator.__call__: {exc}") from None
        for name, old in old_moments.items():
            param = getattr(grown, name)
            state = optimizer.state.get(param, {})
            for key, value in old.items():
                new = state.get(key)
                if not torch.is_tensor(value) or value.ndim == 0:
                    continue
                if new is None or not torch.equal(new[:n], value) or bool(new[n:].any()):
                    raise ContractError(
                        f"Integrator: growing the head with grow_linear_head(..., optimizer=) "
                        f"did not keep the Adam {key!r} of the {name} (old rows kept, the new "
                        "one zero)")


# ---- skill factory -----------------------------------------------------------------------


def sample_batch(suite: Any, skill_cap: int | None = None, num_envs: int = 4, n_steps: int = 6,
                 seed: int = 0) -> Batch:
    """A small batch of the suite's own env and skills: ``n_steps`` high-level steps of
    uniformly random skills in ``num_envs`` copies, with states (what the checks of the
    skill factory, the reward and the stop function take candidates and observations from)."""
    from asa_plugin.sampling.sampler import HierarchySampler

    skills = list(calling("EnvSuite.skills", suite.skills))
    cap = skill_cap or getattr(suite, "skill_cap", None) or 100
    env = calling("EnvSuite.make_vector_env", suite.make_vector_env, num_envs, seed)
    sampler = HierarchySampler(env, skills, horizon=max(2, n_steps), skill_cap=int(cap),
                               seed=seed)
    rng = np.random.default_rng(seed)

    def decide(observations: np.ndarray, copies: np.ndarray) -> tuple[np.ndarray, dict]:
        return rng.integers(0, len(skills), size=len(copies)), {}

    sampler.collect(n_steps, decide)
    return Batch(sampler.pop_trajectories(), n_skills=len(skills))


def candidate_of(batch: Batch) -> Candidate | None:
    """The most frequent pair of consecutive skills of ``batch`` as a candidate (states and
    observations of every occurrence), or None when the batch has no two consecutive steps."""
    from asa_plugin.detection.candidates import detect

    found = detect(batch, min_length=2, max_length=2, min_count=1, min_f_score=0.0)
    if not found:
        return None
    return max(found, key=lambda c: (c.count, -c.f_score))


SKILL_FACTORY_CHECKS = ("trains a skill", "the skill runs", "curve and info",
                        "checkpointable")


def check_skill_factory(factory: Any, suite: Any, candidate: Candidate | None = None,
                        reward: Any = None, normalizer: Any = None, stop_function: Any = None,
                        skill_cap: int | None = None, seed: int = 0,
                        record: Record | None = None) -> None:
    """Every check of a :class:`~asa_plugin.contracts.protocols.SkillFactory`; give it a tiny budget.

    ``factory(candidate, context)`` with the suite's env and skills, for ``candidate``
    (default: the most frequent pair of skills in a small random batch of the suite,
    :func:`sample_batch`), ``reward`` (default ``hypercube``), ``normalizer`` (default fitted
    on that batch) and ``stop_function`` (default ``end_region`` of the candidate's end
    observations) must return a :class:`~asa_plugin.contracts.protocols.TrainedSkill` whose skill has a
    name and a stop function and runs to its end in the suite's env (a high-level step of a
    :class:`~asa_plugin.sampling.sampler.HierarchySampler`); its ``curve`` and ``info`` fit in
    ``events.jsonl`` (strict JSON); the skill can be checkpointed without pickle and acts the
    same when read back.
    """
    from asa_plugin.contracts.protocols import SkillTrainingContext, TrainedSkill
    from asa_plugin.sampling.sampler import HierarchySampler

    cap = skill_cap or getattr(suite, "skill_cap", None) or 100
    checks = Checks(record, SKILL_FACTORY_CHECKS, f"SkillFactory ({_name(factory)})")
    with checks.check("trains a skill"):
        batch = None
        if candidate is None or normalizer is None:
            batch = sample_batch(suite, cap, seed=seed)
        if candidate is None:
            candidate = candidate_of(batch)
            if candidate is None:
                raise ValueError("check_skill_factory: the suite's sample batch has no two "
                                 "consecutive steps to make a candidate of; pass a candidate")
        if normalizer is None:
            normalizer = _normalizer_for(batch.all_observations())
        if reward is None:
            from asa_plugin.training.rewards import HypercubeReward

            reward = HypercubeReward(eps=0.1)
        if stop_function is None:
            from asa_plugin.training.stop_functions import make_end_region

            stop_function = make_end_region(StopFunctionContext(
                candidate.end_observations, normalizer, skill_cap=int(cap)), t_max="skill_cap")
        progress: list[tuple[Any, Any]] = []
        context = SkillTrainingContext(
            make_vector_env=suite.make_vector_env, reward=reward, normalizer=normalizer,
            stop_function=stop_function, seed=seed, name="check_skill",
            progress=lambda i, metrics: progress.append((i, metrics)),
            skills=list(suite.skills()), skill_cap=int(cap))
        trained = calling("SkillFactory.__call__", factory, candidate, context)
        if not isinstance(trained, TrainedSkill):
            raise ContractError(f"SkillFactory.__call__(candidate, context): returned "
                                f"{type(trained).__name__}; it must return an "
                                "asa_plugin.contracts.protocols.TrainedSkill")
    skill = trained.skill
    with checks.check("the skill runs"):
        env = calling("EnvSuite.make_vector_env", suite.make_vector_env, 2, seed)
        check_skills([skill], env, "TrainedSkill.skill")
        sampler = HierarchySampler(env, [skill], horizon=2, skill_cap=int(cap), seed=seed)
        rollout = calling("TrainedSkill.skill (run by the sampler)", sampler.collect, 1,
                          lambda obs, copies: (np.zeros(len(copies), dtype=np.int64), {}))
        if int(rollout.low_level_steps.min()) < 1:
            raise ContractError("TrainedSkill.skill: an execution took no primitive step")
    with checks.check("curve and info"):
        for i, metrics in progress:
            if not isinstance(i, (int, np.integer)) or not isinstance(metrics, dict):
                raise ContractError(f"SkillTrainingContext.progress: the factory called it with "
                                    f"({i!r:.40}, {metrics!r:.40}); it takes (iteration int, "
                                    "metrics dict)")
        if not isinstance(trained.curve, list) or \
                not all(isinstance(row, dict) for row in trained.curve):
            raise ContractError("TrainedSkill.curve: must be a list of dicts (one per training "
                                f"iteration), not {trained.curve!r:.60}")
        for field in ("curve", "info"):
            try:
                json.dumps(getattr(trained, field), allow_nan=False,
                           default=lambda o: o.item() if isinstance(o, np.generic) else str(o))
            except (TypeError, ValueError) as exc:
                raise ContractError(f"TrainedSkill.{field}: does not fit in events.jsonl "
                                    f"(strict JSON: {exc}); report finite numbers, strings, "
                                    "lists and dicts (null for a missing value)") from None
    with checks.check("checkpointable"):
        from asa_plugin.storage.plain_state import NotPlainData, StateError, dumps, loads

        try:
            copy = loads(dumps(skill, f"the trained skill {_name(skill)}"))
        except (NotPlainData, StateError) as exc:
            raise ContractError(f"TrainedSkill.skill: cannot be checkpointed without pickle: "
                                f"{exc}; the adapters save added skills with "
                                "asa_plugin.storage.plain_state: mark its class @checkpointable and "
                                "keep plain data (numpy arrays, state dicts) in it") from None
        obs = np.asarray(env.reset_at(np.arange(2)))
        answers = []
        for target in (skill, copy):
            target.reset(2, np.random.default_rng(5))
            target.begin(np.arange(2), obs)
            answers.append(np.asarray(target.act(obs, np.ones(2, dtype=np.int64), np.arange(2))))
        if not same_value(answers[0], answers[1]):
            raise ContractError("TrainedSkill.skill: a copy read back from a checkpoint acts "
                                f"otherwise ({answers[1].tolist()} vs {answers[0].tolist()}); "
                                "its state must hold its whole policy")
