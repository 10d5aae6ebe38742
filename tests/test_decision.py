"""Tests of asa_plugin.detection.decision: when each rule adds a skill, max_skills, resume state."""

from __future__ import annotations

import json

import numpy as np
import pytest
from pydantic import ValidationError

from asa_plugin.contracts.records import Candidate
from asa_plugin.detection.decision import (
    FScoreJumpParams,
    FScoreJumpRule,
    ManualParams,
    ManualRule,
    NeverRule,
    ThresholdParams,
    ThresholdRule,
    policy_entropy,
)


def cand(f_score: float, skills=(0, 1)) -> Candidate:
    return Candidate(
        skills=tuple(skills),
        count=10,
        null_count=10 / f_score,
        f_score=f_score,
        start_observations=np.zeros((10, 2)),
        end_observations=np.ones((10, 2)),
    )


def run(rule, tops, n_added_of=lambda i: 0):
    """decide() over iterations 0.. with one top f-score (or None) per iteration."""
    out = []
    for i, f in enumerate(tops):
        candidates = [] if f is None else [cand(f, (i, i + 1)), cand(f / 2)]
        chosen = rule.decide(i, candidates, n_added_of(i))
        out.append(None if chosen is None else chosen.f_score)
        if chosen is not None:
            assert chosen is candidates[0]
    return out


# ---- f_score_jump ---------------------------------------------------------------------------


def test_f_score_jump_adds_only_when_top_jumps_above_factor_times_previous():
    rule = FScoreJumpRule(factor=1.5, max_skills=5, min_iteration=0)
    # first call has no previous; 4 -> 6 is exactly 1.5x (not above); 6 -> 9.1 jumps
    assert run(rule, [4.0, 6.0, 9.1, 10.0, 30.0]) == [None, None, 9.1, None, 30.0]


def test_f_score_jump_needs_a_previous_top():
    rule = FScoreJumpRule(factor=1.5, max_skills=5, min_iteration=0)
    assert run(rule, [None, 100.0, None, 50.0, 80.0]) == [None, None, None, None, 80.0]


def test_f_score_jump_respects_min_iteration_and_max_skills():
    rule = FScoreJumpRule(factor=1.5, max_skills=5, min_iteration=3)
    assert run(rule, [1.0, 2.0, 4.0, 8.0]) == [None, None, None, 8.0]
    rule = FScoreJumpRule(factor=1.5, max_skills=1, min_iteration=0)
    # n_added counts skills already added by the runner
    added = [0, 0, 1, 1]
    assert run(rule, [1.0, 2.0, 4.0, 8.0], lambda i: added[i]) == [None, 2.0, None, None]


def test_f_score_jump_window_compares_with_the_recent_maximum():
    rule = FScoreJumpRule(factor=1.5, max_skills=5, min_iteration=0, window=3)
    # a noisy spike (2 -> 3.5) does not count once the window is the baseline; the real rise
    # (4.4 -> 11.1, over 1.5 x max(3.5, 4.2, 4.4)) does; None in the window blocks a decision
    tops = [2.1, 2.0, 3.5, 4.2, 4.4, 11.1, None, 30.0, 31.0, 32.0, 60.0]
    assert run(rule, tops) == [None, None, None, None, None, 11.1, None, None, None, None, 60.0]
    one = FScoreJumpRule(factor=1.5, max_skills=5, min_iteration=0)
    assert run(one, tops)[:3] == [None, None, 3.5]  # the paper's window of one is fooled


def test_f_score_jump_deadline_adds_the_top_candidate_when_no_jump_came():
    # a habit that forms gradually: 2.0 -> 3.3 over many iterations never jumps 1.5x
    tops = [None, 2.0, 2.2, 2.4, 2.6, 2.8, 3.0, 3.1, 3.2, 3.3]
    assert run(FScoreJumpRule(factor=1.5), tops) == [None] * 10
    assert run(FScoreJumpRule(factor=1.5, deadline=6), tops, lambda i: int(i > 6)) == \
        [None] * 6 + [3.0, None, None, None]
    # a share of the run's iterations: 0.25 of 20 iterations is iteration 5
    rule = FScoreJumpRule(factor=1.5, deadline=0.25)
    rule.set_run_length(20)
    assert rule.deadline_iteration == 5
    assert run(rule, tops)[5] == 2.8
    # a jump before the deadline still decides, and only once (max_skills)
    early = [None, 2.0, 4.0, 2.0, 2.0, 2.0, 2.0]
    assert run(FScoreJumpRule(factor=1.5, deadline=5), early, lambda i: int(i > 2)) == \
        [None, None, 4.0, None, None, None, None]
    # no candidates at the deadline: decide at the first iteration that has some
    late = [None, 2.0, 2.0, 2.0, None, None, 2.1]
    assert run(FScoreJumpRule(factor=1.5, deadline=4), late)[4:] == [None, None, 2.1]
    with pytest.raises(ValueError, match="run's length"):
        FScoreJumpRule(deadline=0.5).decide(3, [cand(2.0)], 0)


def run_observed(rule, tops, entropies, n_added_of=lambda i: 0):
    """run() with ``observe({"policy_entropy": e})`` before every decide()."""
    out = []
    for i, (f, e) in enumerate(zip(tops, entropies)):
        rule.observe({"policy_entropy": e})
        candidates = [] if f is None else [cand(f, (i, i + 1))]
        chosen = rule.decide(i, candidates, n_added_of(i))
        out.append(None if chosen is None else chosen.f_score)
    return out


def test_policy_entropy_is_one_for_uniform_and_zero_for_deterministic_rows():
    assert policy_entropy(np.full((5, 4), 0.25)) == pytest.approx(1.0)
    assert policy_entropy(np.eye(3)) == pytest.approx(0.0)
    # the mean over rows: one uniform row and one deterministic row of two skills
    assert policy_entropy(np.array([[0.5, 0.5], [1.0, 0.0]])) == pytest.approx(0.5)
    assert policy_entropy(np.ones((3, 1))) == 0.0
    with pytest.raises(ValueError, match="shape"):
        policy_entropy(np.zeros((0, 3)))


def test_f_score_jump_entropy_guard_holds_jumps_and_the_deadline_back():
    tops = [2.0, 2.0, 4.0, 2.0, 2.0, 2.0, 2.0, 2.1]
    high = [1.0, 0.95, 0.95, 0.9, 0.9, 0.9, 0.6, 0.5]
    # without the guard the jump at 2 decides; with it, the policy is still near-uniform there
    assert run_observed(FScoreJumpRule(factor=1.5), tops, high)[2] == 4.0
    guarded = FScoreJumpRule(factor=1.5, max_policy_entropy=0.7)
    assert run_observed(guarded, tops, high) == [None] * 8  # no jump once the guard opens
    # a deadline passed while the guard held: the first iteration the guard lets through
    guarded = FScoreJumpRule(factor=1.5, deadline=3, max_policy_entropy=0.7)
    assert run_observed(guarded, tops, high, lambda i: int(i > 6)) == [None] * 6 + [2.0, None]
    # a jump after the guard opened still decides
    late_jump = [2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 2.0, 4.0]
    assert run_observed(FScoreJumpRule(factor=1.5, max_policy_entropy=0.7), late_jump, high)[7] == 4.0
    # NaN (a batch without decision points) holds too
    assert run_observed(FScoreJumpRule(deadline=1, max_policy_entropy=0.7), [2.0, 2.0],
                        [float("nan")] * 2) == [None, None]


def test_f_score_jump_entropy_guard_needs_the_metric():
    rule = FScoreJumpRule(max_policy_entropy=0.5)
    assert rule.required_metrics == ("policy_entropy",)
    assert FScoreJumpRule().required_metrics == ()
    with pytest.raises(ValueError, match="observe"):
        rule.decide(3, [cand(2.0)], 0)
    # a reading is used once: a second decide without observe() refuses as well
    rule.observe({"policy_entropy": 0.1})
    rule.decide(3, [cand(2.0)], 0)
    with pytest.raises(ValueError, match="observe"):
        rule.decide(4, [cand(2.0)], 0)
    with pytest.raises(ValidationError):
        FScoreJumpParams(max_policy_entropy=1.5)


def test_f_score_jump_state_dict_round_trip_resumes_identically():
    tops = [2.0, 3.5, 3.0, 5.0, 4.0, 9.0]
    uninterrupted = run(FScoreJumpRule(max_skills=9, min_iteration=0), tops)
    first = FScoreJumpRule(max_skills=9, min_iteration=0)
    head = run(first, tops[:3])
    state = json.loads(json.dumps(first.state_dict()))  # checkpoints are JSON
    assert state == {"history": [3.0]}
    resumed = FScoreJumpRule(max_skills=9, min_iteration=0)
    resumed.load_state_dict(state)
    tail = [
        None if (c := resumed.decide(i, [cand(f)], 0)) is None else c.f_score
        for i, f in enumerate(tops[3:], start=3)
    ]
    assert head + tail == uninterrupted
    assert uninterrupted == [None, 3.5, None, 5.0, None, 9.0]  # 3.5 > 3.0, 5 > 4.5, 9 > 6
    fresh = FScoreJumpRule(max_skills=9, min_iteration=0)
    assert fresh.decide(3, [cand(5.0)], 0) is None  # without the state it would not know 3.0
    with pytest.raises(ValueError, match="exactly the key 'history'"):
        resumed.load_state_dict({"previous": 1.0})


# ---- threshold ------------------------------------------------------------------------------


def test_threshold_adds_when_top_reaches_min_f_score():
    rule = ThresholdRule(min_f_score=5.0, max_skills=3, min_iteration=0)
    assert run(rule, [4.9, None, 5.0, 7.0]) == [None, None, 5.0, 7.0]


def test_threshold_respects_min_iteration_and_max_skills():
    rule = ThresholdRule(min_f_score=5.0, max_skills=2, min_iteration=2)
    added = [0, 0, 0, 1, 2, 2]
    assert run(rule, [9.0] * 6, lambda i: added[i]) == [None, None, 9.0, 9.0, None, None]
    assert ThresholdRule(max_skills=0, min_iteration=0).decide(5, [cand(99.0)], 0) is None


def test_threshold_is_stateless():
    rule = ThresholdRule()
    assert rule.state_dict() == {}
    rule.load_state_dict({})
    with pytest.raises(ValueError, match="keeps no state"):
        rule.load_state_dict({"x": 1})


# ---- manual and never -----------------------------------------------------------------------


def test_manual_adds_top_candidate_at_listed_iterations_only():
    rule = ManualRule(iterations=[3, 1, 3])
    assert rule.params.iterations == [1, 3]
    assert run(rule, [2.0, 2.0, 2.0, None, 2.0]) == [None, 2.0, None, None, None]
    # n_added does not limit manual additions
    assert rule.decide(1, [cand(1.0)], 50) is not None


def test_never_never_adds():
    rule = NeverRule()
    assert run(rule, [1.0, 1e9, 1e12]) == [None, None, None]
    assert rule.state_dict() == {}


# ---- parameters -----------------------------------------------------------------------------


def test_param_models_defaults_and_validation():
    assert FScoreJumpParams().model_dump() == {
        "factor": 1.5,
        "max_skills": 1,
        "min_iteration": 1,
        "window": 1,
        "deadline": None,
        "max_policy_entropy": None,
    }
    assert ThresholdParams().model_dump() == {
        "min_f_score": 5.0,
        "max_skills": 1,
        "min_iteration": 1,
    }
    assert ManualParams().iterations == []
    with pytest.raises(ValidationError, match="extra"):
        FScoreJumpParams(kind="f_score_jump")
    with pytest.raises(ValidationError):
        FScoreJumpRule(factor=0.0)
    with pytest.raises(ValidationError, match="iterations must be >= 0"):
        ManualRule(iterations=[2, -1])
    for model in (FScoreJumpParams, ThresholdParams, ManualParams):
        assert all(f.description for f in model.model_fields.values())


def test_default_rules_do_not_add_at_iteration_zero():
    assert FScoreJumpRule().decide(0, [cand(1.0)], 0) is None
    rule = FScoreJumpRule()
    rule.decide(0, [cand(1.0)], 0)
    assert rule.decide(1, [cand(2.0)], 0) is not None
    assert ThresholdRule().decide(0, [cand(50.0)], 0) is None
    assert ThresholdRule().decide(1, [cand(50.0)], 0) is not None


def test_replaying_a_logged_run_finds_the_rules_first_decision():
    """benchmarks/replay_decision_rule.py feeds a base run's logged top candidates to the real
    rule, and an optional (hypothetical) guard holds decisions back until a return is reached."""
    import importlib.util
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location(
        "replay_decision_rule", root / "benchmarks" / "replay_decision_rule.py")
    replay = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(replay)
    top = {"skills": [1, 2], "count": 20, "null_count": 5.0}
    f_scores = {0: 4.0, 1: 4.0, 2: None, 3: 9.0, 4: 5.0, 5: 8.0}
    tops = {i: None if f is None else {**top, "f_score": f} for i, f in f_scores.items()}
    returns = [0.0, 0.0, 0.0, 0.5, 1.0, 2.0]
    kw = {"factor": 1.5, "deadline": None, "min_return": None}
    # iteration 2 had candidates: 9 > 1.5 x 4 at iteration 3
    assert replay.first_decision({**tops, 2: {**top, "f_score": 4.0}}, returns, window=1, **kw) == 3
    # iteration 2 empty: no baseline at 3; then 8 > 1.5 x 5 at 5, but not 1.5 x max(9, 5)
    assert replay.first_decision(tops, returns, window=1, **kw) == 5
    assert replay.first_decision(tops, returns, window=2, **kw) is None
    # the guard holds iteration 3 back (return 0.5 < 1) but still records its f-score
    guarded = {"factor": 1.5, "min_return": 1.0}
    assert replay.first_decision({**tops, 2: {**top, "f_score": 4.0}}, returns, window=1,
                                 deadline=None, **guarded) == 5
    assert replay.first_decision(tops, returns, window=1, deadline=4, **guarded) == 4
    # the rule's own entropy guard on a logged policy_entropy column
    entropies = [1.0, 1.0, 1.0, 0.9, 0.5, 0.5]
    assert replay.first_decision(tops, returns, window=1, entropies=entropies, max_entropy=0.6,
                                 **kw) == 5
    assert replay.first_decision(tops, returns, window=1, entropies=entropies, max_entropy=0.95,
                                 **kw) == 5
    assert replay.first_decision({**tops, 2: {**top, "f_score": 4.0}}, returns, window=1,
                                 entropies=entropies, max_entropy=0.95, **kw) == 3


def test_manual_rule_with_skills_adds_that_sequence_or_nothing():
    from asa_plugin.detection.decision import ManualRule

    def cand(skills, f):
        return Candidate(skills=skills, count=5, null_count=1.0, f_score=f,
                         start_observations=np.zeros((1, 2)), end_observations=np.zeros((1, 2)))

    candidates = [cand((1, 1), 9.0), cand((0, 1, 1, 1, 0), 3.0)]
    rule = ManualRule(iterations=[4], skills=[0, 1, 1, 1, 0])
    assert rule.decide(3, candidates, 0) is None
    assert rule.decide(4, candidates, 0) is candidates[1]
    assert rule.decide(4, candidates[:1], 0) is None  # not listed: nothing
    assert ManualRule(iterations=[4]).decide(4, candidates, 0) is candidates[0]


def test_the_deadline_adds_only_the_first_skill():
    """With max_skills above 1, skills after the first need a jump: the deadline does not add
    one per iteration once it has passed."""
    rule = FScoreJumpRule(factor=1.5, max_skills=3, min_iteration=0, deadline=2)
    flat = [cand(3.0)]
    assert rule.decide(0, flat, 0) is None
    assert rule.decide(1, flat, 0) is None
    assert rule.decide(2, flat, 0) is flat[0]  # the deadline, no jump
    assert rule.decide(3, flat, 1) is None and rule.decide(4, flat, 1) is None
    jump = [cand(5.0)]
    assert rule.decide(5, jump, 1) is jump[0]  # a jump still adds the second
