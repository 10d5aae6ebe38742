"""Candidates of a missing skill, the second half of detection: :func:`detect` scores
``f(delta) = C(delta) / C_H(delta)`` for the sequences :class:`~asa_plugin.detection.trie.SubsequenceTrie`
counted, filters, ranks, and returns :class:`~asa_plugin.contracts.records.Candidate` records
carrying the start/end observations and env states of every occurrence.
:class:`TrieDetector` is the ``trie`` detector strategy; :func:`detect_file` runs :func:`detect`
on a JSON-lines log (the ``asa detect`` command).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from asa_plugin.contracts.records import Batch, Candidate, Trajectory
from asa_plugin.detection.param_checks import (
    NullModel,
)
from asa_plugin.detection.trajectory_files import LoggedTrajectory, load_batch_jsonl
from asa_plugin.detection.trie import (
    MAX_SKILLS,
    SubsequenceTrie,
    check_detect_options,
    skill_probabilities,
    window_count,
)


def _own_arrays(tau: Trajectory) -> tuple[np.ndarray, np.ndarray] | None:
    """A :class:`LoggedTrajectory`'s own ``(skills, observations)`` arrays (not the copies its
    properties give; :func:`detect` only reads them), or None for any other trajectory."""
    if isinstance(tau, LoggedTrajectory) and tau._steps is None:
        return tau._skill_array, tau._observation_array
    return None


def _observation_table(trajectories: Sequence[Trajectory]) -> tuple[np.ndarray, np.ndarray]:
    """All observations stacked ``(sum(|tau| + 1), d)`` and each trajectory's first row."""
    parts, offsets, total = [], [], 0
    dims = set()
    for tau in trajectories:
        offsets.append(total)
        if len(tau):
            own = _own_arrays(tau)
            obs = (tau.observations if own is None else own[1]).reshape(len(tau) + 1, -1)
            dims.add(obs.shape[1])
            parts.append(obs)
            total += obs.shape[0]
    if len(dims) > 1:
        raise ValueError(
            f"trajectories have observations of different sizes {sorted(dims)}; every "
            "observation in one batch must have the same size."
        )
    table = parts[0] if len(parts) == 1 else (
        np.concatenate(parts, axis=0) if parts else np.zeros((0, 0), dtype=np.float32))
    return table, np.asarray(offsets, dtype=np.int64)


def detect(
    batch: Batch | Sequence[Trajectory],
    min_length: int = 2,
    max_length: int = 5,
    min_count: int = 10,
    min_f_score: float = 2.0,
    null_model: NullModel = "empirical",
    top_k: int | None = None,
    max_duration: int | None = None,
    drop_last_step: bool = False,
) -> list[Candidate]:
    """Find the skill sequences that occur more often than a random policy would produce.

    For every sequence ``delta`` of length ``min_length..max_length`` seen in the batch:
    ``C(delta)`` from a :class:`SubsequenceTrie`, ``C_H(delta)`` from :func:`null_count`, and
    ``f(delta) = C / C_H``. Sequences with ``C >= min_count`` and ``f >= min_f_score`` are
    ranked by f-score (desc), then count (desc), then length (desc), then the skills
    (ascending, so ties are deterministic).

    Args:
        batch: a :class:`Batch` (``n_skills`` taken from it) or a list of trajectories
            (``n_skills`` = max skill index + 1).
        top_k: return only the best ``top_k`` candidates (all when ``None``).
        max_duration: drop candidates whose occurrences took more primitive steps than this
            (median over occurrences of the summed ``HighLevelStep.low_level_steps``): a new
            skill stopped after ``t_max`` steps cannot do what a longer sequence did. ``None``
            keeps every candidate.
        drop_last_step: count ``C(delta)`` without each trajectory's last high-level step, as
            the original code's trie does (it kept no observation after the last skill); the
            null count still takes the whole lengths ``|tau|``. ``False`` counts every window.

    Returns:
        Candidates best first. Each carries, for every occurrence (trajectory order, then start
        position), the observation and env state where it started (before its first skill) and
        where it ended (after its last skill).
    """
    check_detect_options(min_length, max_length, min_count, min_f_score, null_model, top_k,
                         max_duration)
    if isinstance(batch, Batch):
        trajectories, n_skills = list(batch.trajectories), batch.n_skills
    else:
        trajectories = list(batch)
        n_skills = max((int(t.skills.max()) + 1 for t in trajectories if len(t)), default=0)
    skill_arrays = [t.skills if _own_arrays(t) is None else _own_arrays(t)[0]
                    for t in trajectories]  # a logged trajectory's own array: not copied
    lengths = [a.size for a in skill_arrays]
    if sum(lengths) == 0:
        return []
    if n_skills > MAX_SKILLS:
        raise ValueError(
            f"the batch has n_skills={n_skills} (or a skill index that large), above "
            f"{MAX_SKILLS}: the null model takes memory in proportion to it; number the skills "
            f"0, 1, 2, ... of the skill set, below asa_plugin.detection.trie.MAX_SKILLS={MAX_SKILLS}."
        )
    p = skill_probabilities(skill_arrays, n_skills, null_model)

    trie = SubsequenceTrie(min_length, max_length)
    for j, skills in enumerate(skill_arrays):
        counted = skills[:-1] if drop_last_step else skills
        if counted.size:
            trie.add(counted, j)

    # score every counted node, one vectorised pass per length m
    rows = []  # (m, node indices passing the filters, counts, null counts, f-scores)
    for m in range(min_length, max_length + 1):
        seqs, counts = trie.nodes(m)
        n_windows = window_count(m, lengths)
        if seqs.shape[0] == 0 or n_windows == 0:
            continue
        keep = np.flatnonzero(counts >= min_count)
        null = n_windows * np.sort(p[seqs[keep]], axis=1).prod(axis=1)
        f_score = counts[keep] / null
        ok = f_score >= min_f_score
        rows.append((m, keep[ok], counts[keep][ok], null[ok], f_score[ok]))
    if not rows:
        return []

    lengths_all = np.concatenate([np.full(r[1].size, r[0]) for r in rows])
    node_all = np.concatenate([r[1] for r in rows])
    count_all = np.concatenate([r[2] for r in rows])
    null_all = np.concatenate([r[3] for r in rows])
    f_all = np.concatenate([r[4] for r in rows])
    # nodes of one length are in lexicographic order, so the node index breaks the last ties
    order = np.lexsort((node_all, -lengths_all, -count_all, -f_all))
    if top_k is not None and max_duration is None:
        order = order[:top_k]

    obs_table, obs_offset = _observation_table(trajectories)
    states = [t.states if _own_arrays(t) is None else None  # a log holds no states
              for t in trajectories]
    if max_duration is not None:
        # steps_before[row]: primitive steps of a trajectory before its high-level step `row`
        durations = [np.fromiter((st.low_level_steps for st in t.steps), dtype=np.int64,
                                 count=len(t)) for t in trajectories]
        # (rows laid out like _observation_table's: len(tau) + 1 per non-empty trajectory)
        steps_before = np.concatenate(
            [np.concatenate([[0], np.cumsum(d)]) for d in durations if d.size] or [np.zeros(0)]
        ).astype(np.int64)
    candidates = []
    for i in order:
        if top_k is not None and len(candidates) >= top_k:
            break
        skills = tuple(int(k) for k in trie.nodes(int(lengths_all[i]))[0][node_all[i]])
        m = len(skills)
        occ = trie.occurrences(skills)
        rows_start = obs_offset[occ[:, 0]] + occ[:, 1]
        if max_duration is not None:
            taken = steps_before[rows_start + m] - steps_before[rows_start]
            if float(np.median(taken)) > max_duration:
                continue
        candidates.append(
            Candidate(
                skills=skills,
                count=int(count_all[i]),
                null_count=float(null_all[i]),
                f_score=float(f_all[i]),
                start_observations=obs_table[rows_start],
                end_observations=obs_table[rows_start + m],
                start_states=[None if states[j] is None else states[j][t]
                              for j, t in occ.tolist()],
                end_states=[None if states[j] is None else states[j][t + m]
                            for j, t in occ.tolist()],
            )
        )
    return candidates


class TrieDetector:
    """Detector strategy ``trie``: :func:`detect` with fixed parameters."""

    def __init__(self, **params: Any):
        from asa_plugin.detection.params import TrieDetectorParams

        self.params = TrieDetectorParams(**params)
        if isinstance(self.params.max_duration, str):
            raise ValueError(  # noqa: TRY004 - a valid value the detector alone cannot resolve
                "detector.max_duration is 't_max', which only a run can resolve (from the stop "
                "function's t_max); give a number of primitive steps to use the detector alone"
            )

    def detect(self, batch: Batch) -> list[Candidate]:
        """Candidates of ``batch``, best first."""
        return detect(batch, **self.params.model_dump())

    @staticmethod
    def rank_key(candidate: Candidate) -> tuple:
        """The order of :func:`detect`'s candidates: f-score, count and length descending,
        then the skills ascending."""
        return (-candidate.f_score, -candidate.count, -candidate.length, candidate.skills)


def detect_file(path: str | Path, n_skills: int | None = None, **detect_kwargs: Any) -> list[dict]:
    """Run :func:`detect` on a JSON-lines trajectory file; ``Candidate.summary()`` dicts, best first.

    ``detect_kwargs`` are those of :func:`detect` (``min_length``, ``max_length``,
    ``min_count``, ``min_f_score``, ``null_model``, ``top_k``, ``max_duration``); they are
    checked before the file is read.
    """
    check_detect_options(**detect_kwargs, n_skills=n_skills)
    batch = load_batch_jsonl(path, n_skills=n_skills)
    return [c.summary() for c in detect(batch, **detect_kwargs)]


def __getattr__(name: str) -> Any:
    """``TrieDetectorParams`` beside its detector, on first access (pydantic, which
    ``asa detect`` does not need)."""
    if name == "TrieDetectorParams":
        from asa_plugin.detection.params import TrieDetectorParams

        return TrieDetectorParams
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
