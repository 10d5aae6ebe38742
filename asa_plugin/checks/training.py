"""Checking the training strategies against their contracts: a skill reward
(:func:`check_reward`), a stop function (:func:`check_stop_function`) and a skill factory
(:func:`check_skill_factory`, on a small batch sampled from a suite, :func:`sample_batch`).

Like every checker of this package, each feeds its component small inputs made for the check
(a few transitions, a candidate of a sampled batch), calls it as the host does, and raises
:class:`~asa_plugin.contracts.checking.ContractError` naming the member and what was expected at
the first broken promise; a check that does not apply warns
(:class:`~asa_plugin.contracts.checking.CheckWarning`) and, with ``record``, is recorded ``not
applicable`` with the reason.
"""

from __future__ import annotations

import json
import math
from typing import Any

import numpy as np

from asa_plugin.checks.suite import check_skills
from asa_plugin.contracts.checking import (
    Checks,
    ContractError,
    Record,
    calling,
    is_real_number,
    same_value,
    type_name,
)
from asa_plugin.contracts.protocols import StopFunctionContext, optional_member
from asa_plugin.contracts.records import Batch, Candidate

# ---- detector ----------------------------------------------------------------------------


# ---- decision rule -----------------------------------------------------------------------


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
    checks = Checks(record, REWARD_CHECKS, f"SkillReward ({type_name(reward)})")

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
            raise ContractError(f"SkillReward: {type_name(reward)} is not callable; a reward is "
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
            if not is_real_number(eps) or not math.isfinite(eps) or eps <= 0:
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
    checks = Checks(record, STOP_FUNCTION_CHECKS, f"StopFunction ({type_name(stop)})")
    with checks.check("members"):
        for member in ("reset", "begin", "should_stop"):
            if not callable(getattr(stop, member, None)):
                raise ContractError(f"StopFunction.{member}: {type_name(stop)} has no method "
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
    limit = t_max if t_max is not None else optional_member(stop, "t_max", "StopFunction")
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
        from asa_plugin.storage.plain_data import NotPlainData, StateError
        from asa_plugin.storage.plain_state import dumps, loads

        start(stop, 1)
        ticks(stop, 2, n=2)
        try:
            copy = loads(dumps(stop, f"the stop function {type_name(stop)}"))
        except (NotPlainData, StateError) as exc:
            raise ContractError(f"StopFunction: cannot be checkpointed without pickle: {exc}; "
                                "mark its class @asa_plugin.storage.plain_data.checkpointable (the "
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


# ---- skill factory -----------------------------------------------------------------------


def sample_batch(suite: Any, skill_cap: int | None = None, num_envs: int = 4, n_steps: int = 6,
                 seed: int = 0) -> Batch:
    """A small batch of the suite's own env and skills: ``n_steps`` high-level steps of
    uniformly random skills in ``num_envs`` copies, with states (what the checks of the
    skill factory, the reward and the stop function take candidates and observations from)."""
    from asa_plugin.sampling.sampler import HierarchySampler

    skills = list(calling("EnvSuite.skills", suite.skills))
    cap = skill_cap or optional_member(suite, "skill_cap", "EnvSuite") or 100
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

    cap = skill_cap or optional_member(suite, "skill_cap", "EnvSuite") or 100
    checks = Checks(record, SKILL_FACTORY_CHECKS, f"SkillFactory ({type_name(factory)})")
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
        from asa_plugin.storage.plain_data import NotPlainData, StateError
        from asa_plugin.storage.plain_state import dumps, loads

        try:
            copy = loads(dumps(skill, f"the trained skill {type_name(skill)}"))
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
