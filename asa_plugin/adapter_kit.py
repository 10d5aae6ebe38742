"""What every HRL adapter needs from the host, written once: the adapter kit.

An adapter (``docs/writing_an_adapter.md``) samples high-level steps, reports the same episode
metrics as every other adapter, grows its policy head when ASA adds a skill and records
restorable env states. The bundled adapters and the minimal example all use these pieces:

* :func:`skill_cap_of` and :func:`make_sampler`: the core sampler
  (:class:`~asa_plugin.sampling.sampler.HierarchySampler`) built from the suite, with the suite's
  per-decision reward and primitive-step cap, so that every adapter sees the same task;
* :func:`episode_metrics` (with :func:`mean_of` and :func:`low_level_steps_of`): the metrics
  ``asa run`` requires, averaged over the episodes that ended in an iteration (NaN when none
  did);
* :func:`integrator_for`, :func:`start_features_of`, :func:`pseudo_features_of` and
  :func:`grow_head`: one more row in a ``torch.nn.Linear`` head over skills, warm-started by the
  spec's integrator, the optimizer's state kept, and the ``random`` integrator (with a warning)
  when there is no candidate to imitate;
* :func:`get_states`: restorable states of several env copies, in one call where the env
  offers ``get_states``;
* :class:`VecEnvSkills`: ``n_skills``, ``skills`` and ``close`` of an adapter that steps a
  :class:`~asa_plugin.sampling.vec_env.HierarchicalVecEnv` held as ``vec_env``;
* :func:`read_checkpoint`: the files a ``save`` wrote without pickle, read back and checked,
  with the one-line errors a resume shows (a file missing, an earlier pickled format, another
  writer); :func:`read_pickled_torch`: an earlier version's pickled ``torch.save`` file, for
  ``asa convert-checkpoint --trust``.

Importing this module imports neither torch nor an RL library (the head functions import
torch when called).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from asa_plugin.contracts.protocols import (
    EnvSuite,
    IntegrationContext,
    Integrator,
    Skill,
    decision_reward,
    optional_member,
)
from asa_plugin.contracts.records import Batch, Candidate, Trajectory
from asa_plugin.sampling.sampler import HierarchySampler
from asa_plugin.sampling.skill_runner import get_states
from asa_plugin.storage.files import read_back
from asa_plugin.storage.plain_state import read_state, read_weights

__all__ = [
    "VecEnvSkills",
    "episode_metrics",
    "get_states",
    "grow_head",
    "integrator_for",
    "low_level_steps_of",
    "make_sampler",
    "mean_of",
    "pseudo_features_of",
    "read_checkpoint",
    "read_pickled_torch",
    "skill_cap_of",
    "start_features_of",
]


class VecEnvSkills:
    """The skill-set members of an adapter that steps a
    :class:`~asa_plugin.sampling.vec_env.HierarchicalVecEnv` held as ``self.vec_env``."""

    vec_env: Any

    @property
    def n_skills(self) -> int:
        """Size of the current skill set (the high level's number of actions)."""
        return self.vec_env.n_skills

    @property
    def skills(self) -> list[Any]:
        """The executable skills in high-level action order (added ones last), as the sampler
        runs them; ASA's ``replay`` warm start replays candidates with them."""
        return list(self.vec_env.skills)

    def close(self) -> None:
        """Close the env copies the sampler steps."""
        self.vec_env.close()


# ---- the core sampler --------------------------------------------------------------------


def skill_cap_of(own: int | None, suite: EnvSuite, default: int | None = None) -> int:
    """The primitive-step cap of one skill execution: the adapter's own parameter ``own``,
    else the suite's ``skill_cap``, else ``default``; with none of them a ``ValueError``."""
    for value in (own, optional_member(suite, "skill_cap", "EnvSuite"), default):
        if value is not None:
            return int(value)
    raise ValueError(
        "skill_cap: the suite has no skill_cap attribute; set skill_cap in the adapter "
        "parameters (max primitive steps per skill execution)"
    )


def make_sampler(
    suite: EnvSuite,
    skills: Sequence[Skill],
    *,
    num_envs: int,
    seed: int,
    horizon: int,
    skill_cap: int,
    gamma: float,
    record_states: bool = True,
    compiled: bool = True,
) -> HierarchySampler:
    """The core sampler over ``num_envs`` copies of the suite's task (seeded with ``seed``),
    executing ``skills``, with the suite's per-decision reward (``gamma``: the discount per
    high-level step of the episodes' ``discounted_return``)."""
    return HierarchySampler(
        suite.make_vector_env(num_envs, seed), skills, horizon=horizon, skill_cap=skill_cap,
        seed=seed, record_states=record_states, gamma=gamma,
        decision_reward=decision_reward(suite), compiled=compiled,
    )


# ---- the metrics of an iteration -----------------------------------------------------------


def mean_of(rows: Sequence[Mapping[str, Any]], key: str) -> float:
    """The mean of ``row[key]`` over ``rows``; NaN when there are none."""
    return float(np.mean([row[key] for row in rows])) if rows else float("nan")


def low_level_steps_of(trajectories: Iterable[Trajectory]) -> int:
    """The primitive steps of all the high-level steps in ``trajectories``."""
    return sum(step.low_level_steps for t in trajectories for step in t.steps)


def episode_metrics(
    stats: Sequence[Mapping[str, Any]], *, low_level_steps: float, n_skills: int
) -> dict[str, float]:
    """The metrics every adapter reports for one iteration.

    ``stats`` are the episodes that ended in it, as the sampler's ``pop_episode_stats()`` gives
    them (``return``, ``discounted_return``, ``length`` in high-level steps, ``terminated``);
    ``low_level_steps`` the primitive steps sampled in it; ``n_skills`` the skills the high
    level chose from. Averages are NaN when no episode ended. ``termination_rate`` is the share
    of episodes the task ended (e.g. a goal reached) rather than the horizon.
    """
    return {
        "avg_discounted_return": mean_of(stats, "discounted_return"),
        "avg_return": mean_of(stats, "return"),
        "avg_episode_length": mean_of(stats, "length"),
        "termination_rate": mean_of(stats, "terminated"),
        "n_episodes": float(len(stats)),
        "low_level_steps": float(low_level_steps),
        "n_skills": float(n_skills),
    }


# ---- growing a head over skills ------------------------------------------------------------


def integrator_for(integrator: Integrator, candidate: Candidate | None) -> Integrator:
    """``integrator``, or the ``random`` integrator when there is no candidate to imitate.

    A skill added without a detection (a hand-made reference skill) has no candidate; every
    integrator but a random one needs it, so it is replaced, with a warning saying so.
    """
    from asa_plugin.integration.integrators import RandomIntegrator

    if candidate is None and not isinstance(integrator, RandomIntegrator):
        warnings.warn(
            f"add_skill without a candidate: {type(integrator).__name__} needs one, so the "
            "new unit is initialised by the random integrator",
            stacklevel=3,
        )
        return RandomIntegrator()
    return integrator


def start_features_of(candidate: Candidate | None, features: Callable[[np.ndarray], Any]) -> Any:
    """``features(candidate.start_observations)``: the head's inputs where the candidate's
    occurrences started (what integrators see as ``start_features``); None without a
    candidate or start observations."""
    if candidate is None or not len(candidate.start_observations):
        return None
    return features(np.asarray(candidate.start_observations))


#: the most batch states whose features :func:`pseudo_features_of` computes
PSEUDO_FEATURES_LIMIT = 16384


def _row_keys(rows: np.ndarray) -> np.ndarray:
    """One bytes key per row (float32), so rows can be matched with ``np.isin``."""
    flat = np.ascontiguousarray(rows.reshape(len(rows), -1), dtype=np.float32)
    return flat.view(np.dtype((np.void, flat.dtype.itemsize * flat.shape[1]))).ravel()


def pseudo_features_of(
    batch: Batch | None,
    candidate: Candidate | None,
    features: Callable[[np.ndarray], Any],
    seed: int,
    limit: int = PSEUDO_FEATURES_LIMIT,
) -> Any:
    """``features(observations)`` at the batch's decision states where none of the
    candidate's occurrences started (what integrators see as ``pseudo_features``: the states
    ``pseudo_rehearsal`` keeps the old behaviour at); at most ``limit`` of them, drawn without
    replacement with ``seed``. None when the batch has no such state."""
    if batch is None:
        return None
    observations = [step.start_obs for t in batch.trajectories for step in t.steps]
    if not observations:
        return None
    obs = np.stack([np.asarray(o) for o in observations])
    if candidate is not None and len(candidate.start_observations):
        starts = np.asarray(candidate.start_observations)
        if starts.shape[1:] == obs.shape[1:]:
            obs = obs[~np.isin(_row_keys(obs), _row_keys(starts))]
    if not len(obs):
        return None
    if len(obs) > limit:
        rng = np.random.default_rng(int(seed))
        obs = obs[np.sort(rng.choice(len(obs), size=int(limit), replace=False))]
    return features(obs)


def grow_head(
    head: Any,
    integrator: Integrator,
    candidate: Candidate | None,
    start_features: Any,
    seed: int,
    optimizer: Any = None,
    pseudo_features: Any = None,
) -> Any:
    """``head`` (a ``torch.nn.Linear`` over skills) with one more output row for a new skill.

    The row is ``integrator``'s warm start from the candidate, ``start_features`` and
    ``pseudo_features`` (:func:`pseudo_features_of`; ``pseudo_rehearsal`` needs them); a random
    warm start draws from a torch generator seeded with ``seed``. The old rows are kept exactly;
    with ``optimizer`` the new parameters replace the old ones in it, their Adam moments kept
    for the old rows (:func:`asa_plugin.integration.integrators.grow_linear_head`). Pass the integrator
    through :func:`integrator_for` first.
    """
    import torch

    from asa_plugin.integration.integrators import grow_linear_head

    context = IntegrationContext(candidate=candidate, start_features=start_features,
                                 generator=torch.Generator().manual_seed(int(seed)),
                                 pseudo_features=pseudo_features)
    return grow_linear_head(head, integrator, context, optimizer=optimizer)


# ---- checkpoints ---------------------------------------------------------------------------


def read_checkpoint(
    directory: str | Path,
    owner: str,
    state_files: Sequence[str],
    weights_file: str,
    weight_keys: Iterable[str],
    pickled: Sequence[str] = (),
    label: str | None = None,
) -> tuple[list[Any], dict[str, Any]]:
    """The plain-data files ``state_files`` and the weights ``weights_file`` that ``owner``'s
    ``save`` wrote in ``directory``: ``([state, ...], weights)``.

    The first state file must hold a dict with ``"format": 2`` and the weights dict the
    ``weight_keys``; otherwise, or when a file is missing, one error line names the file and
    what to do. A folder that holds only ``pickled`` files (an earlier version's checkpoint,
    which can run code when read) is refused with the command that converts it. ``label``
    names the checkpoint in the message (default: ``owner``).
    """
    directory = Path(directory)
    first = directory / state_files[0]
    earlier = [name for name in pickled if (directory / name).exists()]
    if earlier and not first.exists():
        raise FileNotFoundError(
            f"{first} is missing, and {directory} holds {', '.join(earlier)}, the pickled "
            "checkpoint of an earlier version, which is not loaded (it can run code): convert "
            "the run with `asa convert-checkpoint --trust RUN_DIR`")
    for name in (*state_files, weights_file):
        if not (directory / name).exists():
            raise FileNotFoundError(
                f"{directory / name} is missing: no {label or owner} checkpoint in {directory}; "
                f"pass a directory written by {owner}.save()")
    states = [read_back(directory / name, read_state) for name in state_files]
    weights = read_back(directory / weights_file, read_weights)
    if not (isinstance(states[0], dict) and states[0].get("format") == 2
            and isinstance(weights, dict) and set(weight_keys) <= set(weights)):
        raise ValueError(f"{directory}: not a checkpoint written by {owner}.save()")
    return states, weights


def read_pickled_torch(directory: str | Path, name: str) -> tuple[Path, Any]:
    """The pickled checkpoint file ``name`` an earlier version wrote with ``torch.save`` in
    ``directory``: its path and contents. It is loaded with ``weights_only=False``, which runs
    any code it holds: only ``load_pickled`` calls it, for ``asa convert-checkpoint --trust``
    (the user trusts the folder)."""
    import torch

    path = Path(directory) / name
    return path, torch.load(path, weights_only=False)
