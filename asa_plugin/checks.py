"""Check an env suite or an HRL adapter against the contracts of :mod:`asa_plugin.protocols`.

In the spirit of gymnasium's ``env_checker``: small ``check_*`` functions, each testing one
promise and raising :class:`ContractError` with a message that names the member and what was
expected. :func:`check_suite` and :func:`check_adapter` run them all; ``asa run`` runs the cheap
ones when it builds the components (:func:`check_members`) and after the first iteration
(:func:`check_iteration`), so a wrong adapter fails at once with a clear message instead of
later inside the run loop.

Typical use, while writing an adapter::

    from asa_plugin.checks import check_adapter, check_suite
    check_suite(MySuite())
    check_adapter(lambda: MyAdapter(suite=MySuite(), seed=0, steps_per_iteration=200))
"""

from __future__ import annotations

import math
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from asa_plugin.errors import AsaError
from asa_plugin.plain_state import checkpointable
from asa_plugin.protocols import REQUIRED_METRICS, TrainedSkill
from asa_plugin.records import Batch, Candidate, HighLevelStep, Trajectory


class ContractError(AsaError, TypeError):
    """An object breaks a contract of :mod:`asa_plugin.protocols`; the message says how."""


def _name(obj: Any) -> str:
    return type(obj).__name__


def _require_callable(obj: Any, contract: str, members: tuple[str, ...]) -> None:
    for member in members:
        if not callable(getattr(obj, member, None)):
            raise ContractError(
                f"{contract}.{member}: {_name(obj)} has no method {member}(); you must "
                f"implement it (see asa_plugin.protocols.{contract})"
            )


# ---- env suites -------------------------------------------------------------------------


def check_suite_members(suite: Any) -> None:
    """``env_id`` (str) and the four methods of :class:`~asa_plugin.protocols.EnvSuite`."""
    if not isinstance(getattr(suite, "env_id", None), str):
        raise ContractError(
            f"EnvSuite.env_id: {_name(suite)} must have a string env_id (its gymnasium id, "
            f"e.g. 'me/MyEnv-v0'), not {getattr(suite, 'env_id', None)!r}"
        )
    _require_callable(suite, "EnvSuite", ("make_env", "make_vector_env", "skills",
                                          "reference_skills"))
    cap = getattr(suite, "skill_cap", None)
    if cap is not None and (not isinstance(cap, (int, np.integer)) or cap < 1):
        raise ContractError(f"EnvSuite.skill_cap: must be an int >= 1 (primitive steps of one "
                            f"skill execution) or absent, not {cap!r}")


def check_vector_env(env: Any, num_envs: int) -> None:
    """A :class:`~asa_plugin.protocols.VectorEnv`: sizes, masked steps, state round trip."""
    where = f"VectorEnv ({_name(env)})"
    if getattr(env, "num_envs", None) != num_envs:
        raise ContractError(f"{where}.num_envs: make_vector_env({num_envs}, seed) must give "
                            f"num_envs == {num_envs}, not {getattr(env, 'num_envs', None)!r}")
    _require_callable(env, "VectorEnv", ("seed", "reset_at", "step", "observations",
                                         "get_state", "set_state"))
    obs = np.asarray(env.reset_at(np.arange(num_envs)))
    if obs.ndim < 1 or obs.shape[0] != num_envs:
        raise ContractError(f"{where}.reset_at(indices): must return one observation row per "
                            f"index, shape ({num_envs}, d), not {obs.shape}")
    if np.asarray(env.observations()).shape != obs.shape:
        raise ContractError(f"{where}.observations(): must return shape {obs.shape} (every "
                            f"copy's observation), not {np.asarray(env.observations()).shape}")
    actions = np.stack([env.action_space.sample() for _ in range(num_envs)])
    mask = np.zeros(num_envs, dtype=bool)
    mask[0] = True
    before = np.asarray(env.observations()).copy()
    result = env.step(actions, mask)
    if not (isinstance(result, tuple) and len(result) == 3):
        raise ContractError(f"{where}.step(actions, mask): must return (observations, rewards, "
                            f"terminated), not {type(result).__name__}")
    new_obs, rewards, terminated = (np.asarray(x) for x in result)
    if new_obs.shape != obs.shape or rewards.shape != (num_envs,) or \
            terminated.shape != (num_envs,):
        raise ContractError(f"{where}.step: must return shapes {obs.shape}, ({num_envs},), "
                            f"({num_envs},); got {new_obs.shape}, {rewards.shape}, "
                            f"{terminated.shape}")
    if num_envs > 1 and not np.array_equal(new_obs[1:], before[1:]):
        raise ContractError(f"{where}.step(actions, mask): copies outside the mask must not "
                            "move (the sampler keeps skills running in some copies only)")
    state = env.get_state(0)
    env.step(actions, mask)
    restored = np.asarray(env.set_state(0, state))
    if not np.allclose(restored, new_obs[0]):
        raise ContractError(f"{where}.set_state(0, get_state(0)) must return the observation "
                            "of that state (new skills are trained from restored states)")


def check_skills(skills: Any, env: Any, where: str = "EnvSuite.skills()") -> None:
    """Every skill has a name and a stop function and acts on a batch of slots."""
    if not isinstance(skills, (list, tuple)) or not skills:
        raise ContractError(f"{where}: must return a non-empty list of Skill objects, not "
                            f"{skills!r}")
    n = env.num_envs
    slots = np.arange(n)
    obs = np.asarray(env.observations())
    for i, skill in enumerate(skills):
        label = f"{where}[{i}] ({_name(skill)})"
        if not isinstance(getattr(skill, "name", None), str):
            raise ContractError(f"{label}.name: every skill needs a string name")
        _require_callable(skill, "Skill", ("reset", "begin", "act"))
        stop = getattr(skill, "stop_function", None)
        if stop is None or not all(callable(getattr(stop, m, None))
                                   for m in ("reset", "begin", "should_stop")):
            raise ContractError(f"{label}.stop_function: must be a StopFunction with reset(), "
                                "begin() and should_stop() (asa_plugin.protocols.StopFunction)")
        skill.reset(n, np.random.default_rng(0))
        skill.begin(slots, obs)
        actions = np.asarray(skill.act(obs, np.zeros(n, dtype=np.int64), slots))
        if actions.shape[:1] != (n,):
            raise ContractError(f"{label}.act(observations, steps, slots): must return one "
                                f"action per slot ({n}), not shape {actions.shape}")


def check_suite(suite: Any, num_envs: int = 2, seed: int = 0) -> None:
    """Every check of an :class:`~asa_plugin.protocols.EnvSuite` (builds a small vector env)."""
    check_suite_members(suite)
    env = suite.make_vector_env(num_envs, seed)
    try:
        check_vector_env(env, num_envs)
        check_skills(suite.skills(), env)
        references = suite.reference_skills()
        if not isinstance(references, dict):
            raise ContractError("EnvSuite.reference_skills(): must return a dict name -> Skill "
                                f"(at least 'ideal' and 'bad'), not {type(references).__name__}")
        if references:
            check_skills(list(references.values()), env, "EnvSuite.reference_skills()")
    finally:
        close = getattr(env, "close", None)
        if callable(close):
            close()


# ---- adapters ---------------------------------------------------------------------------


def check_adapter_members(adapter: Any) -> None:
    """``n_skills`` (int >= 1) and the methods of :class:`~asa_plugin.protocols.HRLAdapter`."""
    n = getattr(adapter, "n_skills", None)
    if not isinstance(n, (int, np.integer)) or isinstance(n, bool) or n < 1:
        raise ContractError(f"HRLAdapter.n_skills: {_name(adapter)} must have n_skills, the "
                            f"number of skills it chooses from (an int >= 1), not {n!r}")
    _require_callable(adapter, "HRLAdapter", ("train_iteration", "collect_batch", "add_skill",
                                              "save", "load"))
    skills = getattr(adapter, "skills", None)
    if skills is not None and len(list(skills)) != n:
        raise ContractError(f"HRLAdapter.skills: lists {len(list(skills))} skills but n_skills "
                            f"is {n}; it must list the executable skills in action order")


def check_metrics(metrics: Any, adapter: Any = None) -> None:
    """What ``train_iteration()`` returned: a dict with :data:`REQUIRED_METRICS` as numbers."""
    who = f"{_name(adapter)}." if adapter is not None else ""
    if not isinstance(metrics, dict):
        raise ContractError(f"HRLAdapter.train_iteration(): {who}train_iteration() must return "
                            f"a dict of metrics, not {type(metrics).__name__}")
    missing = [k for k in REQUIRED_METRICS if k not in metrics]
    if missing:
        raise ContractError(f"HRLAdapter.train_iteration(): the metrics lack {missing}; it must "
                            f"return at least {list(REQUIRED_METRICS)} (NaN averages when no "
                            "episode ended)")
    for key in REQUIRED_METRICS:
        try:
            value = float(metrics[key])
        except (TypeError, ValueError):
            raise ContractError(f"HRLAdapter.train_iteration(): metric {key!r} must be a "
                                f"number, not {metrics[key]!r}") from None
        if key in ("low_level_steps", "n_episodes") and not (math.isfinite(value) and value >= 0):
            raise ContractError(f"HRLAdapter.train_iteration(): metric {key!r} must be a "
                                f"count >= 0, not {value}")


def check_batch(batch: Any, n_skills: int, require_states: bool = True) -> None:
    """What ``collect_batch()`` returned, for an agent that chose from ``n_skills`` skills."""
    if not isinstance(batch, Batch):
        raise ContractError(f"HRLAdapter.collect_batch(): must return an asa_plugin.records."
                            f"Batch, not {type(batch).__name__}")
    if batch.n_skills != n_skills:
        raise ContractError(f"HRLAdapter.collect_batch(): Batch.n_skills is {batch.n_skills} but "
                            f"the agent chose from {n_skills} skills; set n_skills to the size "
                            "of the skill set the batch was sampled with (the null count uses it)")
    for t, traj in enumerate(batch.trajectories):
        if not isinstance(traj, Trajectory):
            raise ContractError(f"HRLAdapter.collect_batch(): trajectories[{t}] must be a "
                                f"Trajectory, not {type(traj).__name__}")
        for s, step in enumerate(traj.steps):
            if not isinstance(step, HighLevelStep):
                raise ContractError(f"trajectories[{t}].steps[{s}] must be a HighLevelStep")
            if not 0 <= step.skill < n_skills:
                raise ContractError(f"trajectories[{t}].steps[{s}].skill is {step.skill}, not a "
                                    f"skill index in 0..{n_skills - 1}")
            if require_states and (step.start_state is None or step.end_state is None):
                raise ContractError(
                    f"trajectories[{t}].steps[{s}]: start_state and end_state are required "
                    "(VectorEnv.get_state); ASA trains new skills from the restored start states"
                )


def check_members(suite: Any, adapter: Any) -> None:
    """The cheap checks ``asa run`` makes when it has built the suite and the adapter."""
    check_suite_members(suite)
    check_adapter_members(adapter)


def check_iteration(adapter: Any, metrics: Any, batch: Any, n_skills: int,
                    require_states: bool = True) -> None:
    """The checks ``asa run`` makes after the first iteration (metrics and batch)."""
    check_metrics(metrics, adapter)
    check_batch(batch, n_skills, require_states)


@checkpointable
class _StaySkill:
    """A skill for :func:`check_adapter`'s add_skill test: repeats the first action."""

    name = "check_stay"

    def __init__(self, skill: Any):
        self.inner = skill
        self.stop_function = skill.stop_function

    def reset(self, num_slots: int, rng: np.random.Generator) -> None:
        self.inner.reset(num_slots, rng)

    def begin(self, slots: np.ndarray, start_observations: np.ndarray) -> None:
        self.inner.begin(slots, start_observations)

    def act(self, observations: np.ndarray, steps: np.ndarray, slots: np.ndarray) -> np.ndarray:
        return self.inner.act(observations, steps, slots)


def check_adapter(make_adapter: Callable[[], Any], integrator: Any = None) -> None:
    """Every check of an :class:`~asa_plugin.protocols.HRLAdapter` built by ``make_adapter()``.

    Trains one iteration, checks the metrics and the batch, integrates a copy of its first
    skill (``n_skills`` must grow by one), and saves/loads into a second adapter (which must
    then have the same ``n_skills`` and continue training).
    """
    from asa_plugin.integrators import RandomIntegrator

    adapter = make_adapter()
    check_adapter_members(adapter)
    n = int(adapter.n_skills)
    metrics = adapter.train_iteration()
    check_metrics(metrics, adapter)
    batch = adapter.collect_batch()
    check_batch(batch, n)
    skills = getattr(adapter, "skills", None)
    if skills:
        obs = batch.all_observations()[:2]
        candidate = Candidate(skills=(0,), count=len(obs), null_count=1.0, f_score=1.0,
                              start_observations=obs, end_observations=obs)
        adapter.add_skill(TrainedSkill(skill=_StaySkill(next(iter(skills)))),
                          integrator or RandomIntegrator(), candidate)
        if adapter.n_skills != n + 1:
            raise ContractError(f"HRLAdapter.add_skill: n_skills must grow from {n} to {n + 1}, "
                                f"it is {adapter.n_skills}")
        check_metrics(adapter.train_iteration(), adapter)
        check_batch(adapter.collect_batch(), n + 1)
    with tempfile.TemporaryDirectory() as tmp:
        adapter.save(Path(tmp))
        other = make_adapter()
        other.load(Path(tmp))
        if other.n_skills != adapter.n_skills:
            raise ContractError(f"HRLAdapter.save/load: a loaded adapter has n_skills "
                                f"{other.n_skills}, the saved one {adapter.n_skills}; save must "
                                "write the added skills too")
        check_metrics(other.train_iteration(), other)
