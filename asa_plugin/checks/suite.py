"""Checking an env suite against its contracts (``check_suite``): its members, its vector env (masked steps, no auto-reset, states), its skills and reference skills."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np

from asa_plugin.contracts.checking import (
    Checks,
    CheckWarning,
    ContractError,
    Record,
    calling,
    check_suite_members,
    require_callable,
    type_name,
)


def check_vector_env(env: Any, num_envs: int) -> None:
    """A :class:`~asa_plugin.contracts.protocols.VectorEnv`: sizes, masked steps, state round trip."""
    where = f"VectorEnv ({type_name(env)})"
    if getattr(env, "num_envs", None) != num_envs:
        raise ContractError(f"{where}.num_envs: make_vector_env({num_envs}, seed) must give "
                            f"num_envs == {num_envs}, not {getattr(env, 'num_envs', None)!r}")
    require_callable(env, "VectorEnv", ("seed", "reset_at", "step", "observations",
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
        label = f"{where}[{i}] ({type_name(skill)})"
        if not isinstance(getattr(skill, "name", None), str):
            raise ContractError(f"{label}.name: every skill needs a string name")
        require_callable(skill, "Skill", ("reset", "begin", "act"))
        stop = getattr(skill, "stop_function", None)
        if stop is None or not all(callable(getattr(stop, m, None))
                                   for m in ("reset", "begin", "should_stop")):
            raise ContractError(f"{label}.stop_function: must be a StopFunction with reset(), "
                                "begin() and should_stop() (asa_plugin.contracts.protocols.StopFunction)")
        skill.reset(n, np.random.default_rng(0))
        skill.begin(slots, obs)
        actions = np.asarray(skill.act(obs, np.zeros(n, dtype=np.int64), slots))
        if actions.shape[:1] != (n,):
            raise ContractError(f"{label}.act(observations, steps, slots): must return one "
                                f"action per slot ({n}), not shape {actions.shape}")


SUITE_CHECKS = ("members", "vector env", "skills", "reference skills")


def check_suite(suite: Any, num_envs: int = 2, seed: int = 0,
                record: Record | None = None) -> None:
    """Every check of an :class:`~asa_plugin.contracts.protocols.EnvSuite` (builds a small vector env).

    An empty ``reference_skills()`` is allowed (only the skill-quality experiment,
    ``reference_skill:`` in a spec, needs them) but warns; one without ``ideal`` and ``bad``
    warns too."""
    checks = Checks(record, SUITE_CHECKS, f"EnvSuite ({type_name(suite)})")
    with checks.check("members"):
        check_suite_members(suite)
    env = None
    try:
        with checks.check("vector env"):
            env = calling("EnvSuite.make_vector_env", suite.make_vector_env, num_envs, seed)
            check_vector_env(env, num_envs)
        with checks.check("skills"):
            check_skills(calling("EnvSuite.skills", suite.skills), env)
        with checks.check("reference skills"):
            references = calling("EnvSuite.reference_skills", suite.reference_skills)
            if not isinstance(references, dict):
                raise ContractError("EnvSuite.reference_skills(): must return a dict name -> "
                                    f"Skill (at least 'ideal' and 'bad'), not "
                                    f"{type(references).__name__}")
            if references:
                check_skills(list(references.values()), env, "EnvSuite.reference_skills()")
        if not references:
            warnings.warn(f"EnvSuite ({type_name(suite)}).reference_skills() is empty: the "
                          "skill-quality experiment (reference_skill: in a spec) cannot run "
                          "with this suite; give at least 'ideal' and 'bad'", CheckWarning,
                          stacklevel=2)
        elif not {"ideal", "bad"} <= set(references):
            warnings.warn(f"EnvSuite ({type_name(suite)}).reference_skills() has "
                          f"{sorted(references)}, not 'ideal' and 'bad': the skill-quality "
                          "trios of an experiment name those two", CheckWarning, stacklevel=2)
    finally:
        close = getattr(env, "close", None)
        if env is not None and callable(close):
            close()
