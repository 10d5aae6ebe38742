"""Detection of a missing skill: frequent skill sequences normalised by a null count.

The module reads top to bottom in the order the maths runs:

1. :func:`skill_probabilities` estimates ``p(k)``, how often skill ``k`` is invoked in a batch
   (the empirical null model of the paper) or ``1 / n_skills`` (uniform null model).
2. :func:`null_count` computes ``C_H(delta)``, how often a sequence ``delta`` of length ``m``
   would occur if a random policy drew every skill independently from ``p``.
3. :class:`SubsequenceTrie` counts ``C(delta)`` for every contiguous window of length
   ``min_length..max_length`` of every trajectory, overlapping occurrences included, and
   remembers where each occurrence is.
4. :func:`detect` scores ``f(delta) = C(delta) / C_H(delta)``, filters, ranks, and returns
   :class:`~asa_plugin.contracts.records.Candidate` records carrying the start/end observations and
   env states of every occurrence.
5. :class:`TrieDetector` is the ``trie`` detector strategy; :func:`load_trajectories_jsonl`
   (streamed, every line checked) and :func:`detect_file` analyse offline logs (the
   ``asa detect`` command); :func:`sample_trajectories_path` is the bundled sample log.
"""

from __future__ import annotations

import importlib.resources
import itertools
import json
import math
import numbers
import os
import re
import tempfile
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from asa_plugin.contracts.records import Batch, Candidate, Trajectory

# the option checks live in a module without numpy or pydantic, the trie detector's parameters
# in one without numpy (the registry imports only that one); both are re-exported here
from asa_plugin.detection.param_checks import (  # noqa: F401  (re-exported)
    _FLAGS,
    MAX_SEQUENCE_LENGTH,
    NullModel,
    _check_lengths,
    _is_int,
    _option,
    _shown,
)
from asa_plugin.errors import AsaError

#: Largest skill set :func:`detect` scores and largest ``n_skills`` a trajectory file may use:
#: skill indices are ``0 .. MAX_SKILLS - 1``. The null model takes memory in proportion to
#: ``n_skills`` (a stray index of 10**12 would ask for terabytes).
MAX_SKILLS = 100_000


def _skill_arrays(
    batch: Batch | Sequence[Trajectory] | Sequence[Sequence[int]],
) -> list[np.ndarray]:
    """The skill index arrays of a batch, a list of trajectories or a list of int sequences."""
    trajectories = batch.trajectories if isinstance(batch, Batch) else batch
    arrays = []
    for tau in trajectories:
        skills = tau.skills if isinstance(tau, Trajectory) else np.asarray(tau, dtype=np.int64)
        arrays.append(np.asarray(skills, dtype=np.int64).reshape(-1))
    return arrays


def _not_count(value: Any) -> str:
    return "is below 1" if _is_int(value) else "is not an integer"


def check_detect_options(
    min_length: int = 2,
    max_length: int = 5,
    min_count: int = 10,
    min_f_score: float = 2.0,
    null_model: str = "empirical",
    top_k: int | None = None,
    max_duration: int | None = None,
    n_skills: int | None = None,
    *,
    as_flags: bool = False,
) -> None:
    """Raise ``ValueError`` naming the first bad option of :func:`detect` and how to fix it.

    ``as_flags``: name the options as ``asa detect`` spells them (``--min-count -1``) instead
    of as Python arguments (``min_count=-1``). ``n_skills`` (``None``: inferred) must be
    ``1 .. MAX_SKILLS``.
    """
    _check_lengths(min_length, max_length, as_flags)

    def bad(name: str, value: Any, problem: str) -> ValueError:
        return ValueError(f"{_shown(name, value, as_flags)} {problem}")

    if not _is_int(min_count) or min_count < 1:
        raise bad("min_count", min_count, f"{_not_count(min_count)}: it is how often a candidate "
                  f"must occur in the batch; you must use {_option('min_count', as_flags)} >= 1 "
                  "(default 10).")
    if (not isinstance(min_f_score, numbers.Real) or isinstance(min_f_score, bool)
            or not math.isfinite(min_f_score) or min_f_score < 0):
        raise bad("min_f_score", min_f_score, "is not a finite number >= 0: it is the least "
                  "f-score C / C_H a candidate needs (1 = as often as a random policy); you must "
                  f"use a number such as {_shown('min_f_score', 2.0, as_flags)} (the default).")
    if null_model not in ("empirical", "uniform"):
        raise bad("null_model", null_model, "is unknown; you must use 'empirical' or 'uniform'.")
    if top_k is not None and (not _is_int(top_k) or top_k < 1):
        raise bad("top_k", top_k, f"{_not_count(top_k)}; you must use "
                  f"{_option('top_k', as_flags)} >= 1 or leave it out (all candidates).")
    if max_duration is not None and (not _is_int(max_duration) or max_duration < 1):
        raise bad("max_duration", max_duration, f"{_not_count(max_duration)}; you must give a "
                  "number of primitive steps >= 1 or leave it out (keep every candidate).")
    if n_skills is not None and (not _is_int(n_skills) or not 1 <= n_skills <= MAX_SKILLS):
        raise bad("n_skills", n_skills, f"is not an integer in 1..{MAX_SKILLS}: it is the size "
                  "of the skill set, and the null model takes memory in proportion to it; you "
                  f"must use {_option('n_skills', as_flags)} between 1 and {MAX_SKILLS} "
                  "(asa_plugin.detection.trie.MAX_SKILLS) or leave it out (largest index + 1).")


# ----------------------------------------------------------------------------------------------
# 1. Skill probabilities p(k)
# ----------------------------------------------------------------------------------------------


def skill_probabilities(
    batch: Batch | Sequence[Trajectory] | Sequence[Sequence[int]],
    n_skills: int,
    null_model: NullModel = "empirical",
) -> np.ndarray:
    """Probability ``p(k)`` of invoking each skill ``k`` under the null model, shape ``(n_skills,)``.

    ``"empirical"``: the fraction of all high-level steps of the batch that executed ``k``
    (the paper's choice). ``"uniform"``: ``1 / n_skills`` for every skill.
    """
    if n_skills < 1:
        raise ValueError(f"n_skills={n_skills}; you must pass n_skills >= 1 (the skill set size).")
    if null_model not in ("empirical", "uniform"):
        raise ValueError(
            f"null_model={null_model!r} is unknown; you must use 'empirical' or 'uniform'."
        )
    arrays = _skill_arrays(batch)
    for j, a in enumerate(arrays):
        if a.size and (a.min() < 0 or a.max() >= n_skills):
            bad = int(a[(a < 0) | (a >= n_skills)][0])
            raise ValueError(
                f"trajectory {j} holds skill index {bad}, outside 0..{n_skills - 1}; you must "
                f"pass n_skills > every skill index (n_skills={n_skills} was given)."
            )
    if null_model == "uniform":
        return np.full(n_skills, 1.0 / n_skills)
    skills = arrays[0] if len(arrays) == 1 else (
        np.concatenate(arrays) if arrays else np.zeros(0, dtype=np.int64))
    if skills.size == 0:
        raise ValueError(
            "the batch holds no high-level steps, so empirical skill probabilities are "
            "undefined; pass a batch with at least one step or use null_model='uniform'."
        )
    counts = np.bincount(skills, minlength=n_skills).astype(np.float64)
    return counts / counts.sum()


# ----------------------------------------------------------------------------------------------
# 2. Null count C_H(delta)
# ----------------------------------------------------------------------------------------------


def window_count(m: int, trajectory_lengths: Iterable[int]) -> int:
    """Number of length-``m`` windows the batch holds: ``sum_tau max(0, |tau| - m + 1)``.

    Whenever every ``|tau| >= m - 1`` this equals the paper's ``sum_tau |tau| - (m-1)|T|``;
    shorter trajectories hold no window and contribute 0 instead of a negative amount.
    """
    return int(sum(max(0, int(n) - m + 1) for n in trajectory_lengths))


def null_count(m: int, trajectory_lengths: Iterable[int], p_seq: Sequence[float]) -> float:
    """Expected count of a sequence ``delta`` of length ``m`` under the null policy.

    ``C_H(delta) = (sum_tau |tau| - (m-1)|T|) * prod_i p(delta_i)``, with the number of windows
    taken per trajectory as ``max(0, |tau| - m + 1)`` (see :func:`window_count`). The two agree
    whenever every trajectory has ``|tau| >= m - 1``.

    Args:
        m: length of ``delta``.
        trajectory_lengths: ``|tau|`` of every trajectory of the batch.
        p_seq: ``p(delta_1), ..., p(delta_m)``.
    """
    p_seq = [float(p) for p in p_seq]
    if len(p_seq) != m:
        raise ValueError(f"p_seq has {len(p_seq)} entries; you must give one per skill (m={m}).")
    # sorted product: permutations of the same skills get bit-identical null counts
    return float(window_count(m, trajectory_lengths) * math.prod(sorted(p_seq)))


# ----------------------------------------------------------------------------------------------
# 3. Subsequence trie C(delta)
# ----------------------------------------------------------------------------------------------


class SubsequenceTrie:
    """Prefix tree of every contiguous window (length ``min_length..max_length``) of skill sequences.

    Overlapping occurrences are all counted (``[1, 1, 1]`` holds ``(1, 1)`` twice). Each node at
    depth ``>= min_length`` holds its count and its occurrences as ``(trajectory_index, start)``
    pairs, so callers can look up start/end observations without copies per node.

    The tree is stored level by level in numpy arrays: the nodes of depth ``L`` are sorted edge
    keys ``parent * base + skill`` (``parent`` a node of depth ``L - 1``, the root is 0), so the
    children of a node are contiguous and a lookup walks one edge per level by binary search.
    :meth:`add` only buffers a sequence; the levels are (re)built vectorised, one stable sort
    per depth, on the first query after an addition. Building takes about 60 bytes per step of
    the sequences at its peak and keeps about 25 (positions as int32 while they fit).
    """

    def __init__(self, min_length: int = 2, max_length: int = 5):
        _check_lengths(min_length, max_length)
        self.min_length = min_length
        self.max_length = max_length
        self._sequences: list[np.ndarray] = []
        self._indices: list[int] = []
        self._built = False
        self._base = 1
        # per depth L (index L - 1): sorted edge keys, counts, occurrence starts (global
        # positions grouped by node), offsets into them, and the node sequences (n, L)
        self._keys: list[np.ndarray] = []
        self._counts: list[np.ndarray] = []
        self._occ_starts: list[np.ndarray] = []
        self._occ_offsets: list[np.ndarray] = []
        self._seqs: list[np.ndarray | None] = []
        # where each added sequence ends among all positions, its length and its index
        self._ends = np.zeros(0, dtype=np.int64)
        self._lengths = np.zeros(0, dtype=np.int64)
        self._tagged = np.zeros(0, dtype=np.int64)

    def add(self, skills: Sequence[int] | np.ndarray, trajectory_index: int) -> None:
        """Add every window of one trajectory's skill sequence, tagged with ``trajectory_index``."""
        arr = np.asarray(skills, dtype=np.int64).reshape(-1)
        if arr.size and arr.min() < 0:
            raise ValueError(
                f"trajectory {trajectory_index} holds a negative skill index "
                f"({int(arr.min())}); skill indices must be >= 0."
            )
        self._sequences.append(arr)
        self._indices.append(int(trajectory_index))
        self._built = False

    # -- construction -----------------------------------------------------------------------

    def _build(self) -> None:
        seqs = self._sequences
        lengths = np.array([len(q) for q in seqs], dtype=np.int64)
        s = seqs[0] if len(seqs) == 1 else (
            np.concatenate(seqs) if seqs else np.zeros(0, dtype=np.int64))
        n = s.size
        self._base = int(s.max()) + 1 if n else 1
        self._ends, self._lengths = np.cumsum(lengths), lengths
        self._tagged = np.array(self._indices, dtype=np.int64)
        position = np.int32 if n + self.max_length < 2**31 else np.int64

        self._keys, self._counts, self._occ_starts, self._occ_offsets = [], [], [], []
        self._seqs = []
        starts = np.arange(n, dtype=position)  # the windows still long enough, ascending
        node = np.zeros(n, dtype=np.int64)  # every window's node at the previous depth (root 0)
        for depth in range(1, self.max_length + 1):
            if depth > 1:  # the windows that begin depth - 1 steps before their sequence's end
                ended = (self._ends - (depth - 1))[lengths >= depth - 1]
                keep = np.ones(starts.size, dtype=bool)
                keep[np.searchsorted(starts, ended)] = False
                starts, node = starts[keep], node[keep]
                del keep
            edge_keys = node
            edge_keys *= self._base
            edge_keys += s[starts + (depth - 1)]
            # one stable sort: the sorted keys give the nodes, their counts and each window's
            # node; the same order groups the occurrences by node, in ascending start order
            order = np.argsort(edge_keys, kind="stable")
            sorted_keys = edge_keys[order]
            del edge_keys
            first = np.empty(sorted_keys.size, dtype=bool)
            first[:1] = True
            np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=first[1:])
            self._keys.append(sorted_keys[first])
            del sorted_keys
            begins = np.flatnonzero(first)
            counts = np.diff(np.append(begins, first.size)).astype(np.int64)
            self._counts.append(counts)
            rank = np.cumsum(first, dtype=np.int64)
            rank -= 1
            del first
            node = np.empty(rank.size, dtype=np.int64)
            node[order] = rank
            del rank
            if depth >= self.min_length:
                self._occ_starts.append(starts[order])
                self._occ_offsets.append(np.concatenate([[0], np.cumsum(counts)]))
            else:
                self._occ_starts.append(np.zeros(0, dtype=position))
                self._occ_offsets.append(np.zeros(1, dtype=np.int64))
            del order
            self._seqs.append(None)
        self._built = True

    def _ensure_built(self) -> None:
        if not self._built:
            self._build()

    def _find(self, seq: Sequence[int]) -> int:
        """Node index of ``seq`` at depth ``len(seq)``, or -1 if it never occurred."""
        node = 0
        for depth, k in enumerate(seq, start=1):
            k = int(k)
            if k < 0 or k >= self._base:
                return -1
            keys = self._keys[depth - 1]
            key = node * self._base + k
            i = int(np.searchsorted(keys, key))
            if i >= keys.size or keys[i] != key:
                return -1
            node = i
        return node

    def _check_query(self, seq: Sequence[int]) -> tuple[int, ...]:
        seq = tuple(int(k) for k in seq)
        if not self.min_length <= len(seq) <= self.max_length:
            raise ValueError(
                f"sequence {seq} has length {len(seq)}, but this trie counts lengths "
                f"{self.min_length}..{self.max_length}; build it with min_length/max_length "
                "covering the lengths you query."
            )
        return seq

    # -- queries ----------------------------------------------------------------------------

    def count(self, seq: Sequence[int]) -> int:
        """``C(seq)``: number of (possibly overlapping) occurrences of ``seq``."""
        seq = self._check_query(seq)
        self._ensure_built()
        node = self._find(seq)
        return 0 if node < 0 else int(self._counts[len(seq) - 1][node])

    def occurrences(self, seq: Sequence[int]) -> np.ndarray:
        """Where ``seq`` occurs: int64 array ``(count, 2)`` of ``(trajectory_index, start)`` rows.

        Rows are in the order trajectories were added, then by start position.
        """
        seq = self._check_query(seq)
        self._ensure_built()
        node = self._find(seq)
        if node < 0:
            return np.zeros((0, 2), dtype=np.int64)
        d = len(seq) - 1
        lo, hi = self._occ_offsets[d][node], self._occ_offsets[d][node + 1]
        starts = self._occ_starts[d][lo:hi].astype(np.int64)
        sequence = np.searchsorted(self._ends, starts, side="right")
        begin = self._ends[sequence] - self._lengths[sequence]
        return np.stack([self._tagged[sequence], starts - begin], axis=1)

    def nodes(self, length: int) -> tuple[np.ndarray, np.ndarray]:
        """All counted sequences of one length at once: ``(sequences (n, length), counts (n,))``.

        Sequences are in lexicographic order. This is the vectorised view :func:`detect` scores.
        """
        self._check_query(range(length))
        self._ensure_built()
        return self._sequences_at(length), self._counts[length - 1]

    def _sequences_at(self, depth: int) -> np.ndarray:
        cached = self._seqs[depth - 1]
        if cached is not None:
            return cached
        keys = self._keys[depth - 1]
        symbols = (keys % self._base)[:, None]
        if depth == 1:
            seqs = symbols
        else:
            seqs = np.concatenate([self._sequences_at(depth - 1)[keys // self._base], symbols], 1)
        self._seqs[depth - 1] = seqs
        return seqs

    def items(self) -> Iterator[tuple[tuple[int, ...], int]]:
        """Yield ``(sequence, count)`` for every counted node (lengths min..max)."""
        for length in range(self.min_length, self.max_length + 1):
            seqs, counts = self.nodes(length)
            for row, c in zip(seqs.tolist(), counts.tolist()):
                yield tuple(row), c

    def __len__(self) -> int:
        """Number of counted nodes (distinct sequences of length min..max)."""
        self._ensure_built()
        return int(sum(k.size for k in self._keys[self.min_length - 1 :]))


# ----------------------------------------------------------------------------------------------
# 4. f-score, filters, ranking, candidates
# ----------------------------------------------------------------------------------------------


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


# ----------------------------------------------------------------------------------------------
# 5. The `trie` detector strategy
# ----------------------------------------------------------------------------------------------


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


# ----------------------------------------------------------------------------------------------
# Offline logs: JSON lines
# ----------------------------------------------------------------------------------------------


class TrajectoryFileError(AsaError, ValueError):
    """A trajectory file cannot be read; the message is ``PATH:LINE: problem; fix``."""


_FORMAT = 'each line must be {"skills": [int, ...], "observations": [[float, ...], ...]}'
_SKILLS_FIX = "write skill indices as integers >= 0, like [0, 3, 1]"
_ROWS_FIX = "write one observation per row, like [[0.0, 1.5], [0.2, 1.4]]"
_SAME_SIZE = "every observation in the file must have the same number of values"


class LoggedTrajectory(Trajectory):
    """A :class:`Trajectory` read from a log, kept as two arrays until its steps are needed.

    ``skills`` (n,) int64 and ``observations`` (n + 1, d) float32 are stored as they were read,
    so a large log takes about the memory of its numbers. The per-step
    :class:`~asa_plugin.contracts.records.HighLevelStep` objects are built the first time ``steps`` is
    used, and from then on they are the trajectory (as in any other :class:`Trajectory`).
    ``line`` is the trajectory's line in its file.
    """

    def __init__(self, skills: np.ndarray, observations: np.ndarray, line: int | None = None):
        self._skill_array: np.ndarray | None = skills
        self._observation_array: np.ndarray | None = observations
        self._steps: list | None = None
        self.line = line

    @property  # type: ignore[override]
    def steps(self) -> list:
        if self._steps is None:
            self._steps = Trajectory.from_arrays(self._skill_array, self._observation_array).steps
            self._skill_array = self._observation_array = None
        return self._steps

    @steps.setter
    def steps(self, value: list) -> None:
        self._steps = list(value)
        self._skill_array = self._observation_array = None

    def __len__(self) -> int:
        return len(self._skill_array) if self._steps is None else len(self._steps)

    @property
    def skills(self) -> np.ndarray:
        if self._steps is None:
            return self._skill_array.copy()
        return super().skills

    @property
    def observations(self) -> np.ndarray:
        if self._steps is None:
            if not len(self):  # as Trajectory: no steps, no observations
                return np.zeros((0, 0), dtype=np.float32)
            return self._observation_array.copy()
        return super().observations

    @property
    def states(self) -> list[Any]:
        if self._steps is None:
            return [None] * (len(self) + 1) if len(self) else []
        return super().states

    def __repr__(self) -> str:
        where = f", line {self.line}" if self.line is not None else ""
        return f"LoggedTrajectory({len(self)} steps{where})"


class _DuplicateKey(Exception):
    def __init__(self, key: str):
        self.key = key


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    record = dict(pairs)
    if len(record) != len(pairs):
        seen: set[str] = set()
        for key, _ in pairs:
            if key in seen:
                raise _DuplicateKey(key)
            seen.add(key)
    return record


_DECODER = json.JSONDecoder(object_pairs_hook=_unique_keys)


def _show(value: Any) -> str:
    """A value as JSON, cut to a readable length."""
    try:
        text = json.dumps(value)
    except (ValueError, RecursionError):  # e.g. nested too deeply to write back
        text = type(value).__name__
    return text if len(text) <= 40 else text[:37] + "..."


def _values(n: int) -> str:
    return "1 value" if n == 1 else f"{n} values"


def _parse_line(
    text: str, where: str, first: tuple[int, int] | None, n_skills: int | None
) -> tuple[np.ndarray, np.ndarray]:
    """One line's ``(skills (n,) int64, observations (n + 1, d) float32)``, or an error.

    ``first``: ``(d, line)`` of the first trajectory of the file, whose observation size every
    other line must have. ``n_skills``: skill indices must be below it (``None``: below
    :data:`MAX_SKILLS`). The checks run on whole lists at C speed; only when one fails is the
    offending entry searched for, to name it.
    """

    def fail(problem: str, fix: str = _FORMAT) -> TrajectoryFileError:
        return TrajectoryFileError(f"{where}: {problem}; {fix}")

    try:
        record = _DECODER.decode(text)
    except json.JSONDecodeError as e:
        raise fail(f"invalid JSON ({e.msg} at column {e.colno})") from None
    except _DuplicateKey as e:
        raise fail(f'key "{e.key}" appears twice', 'give "skills" and "observations" once each') \
            from None
    except RecursionError:
        raise fail("invalid JSON (nested too deeply to read)",
                   "a trajectory nests three levels (the object, observations, a row); "
                   + _FORMAT) from None
    except ValueError as e:  # e.g. an integer of more than 4300 digits (Python's limit)
        problem = "an integer of more than 4300 digits" if "digits" in str(e) else str(e)
        raise fail(f"invalid JSON ({problem})") from None
    if not isinstance(record, dict):
        raise fail(f"expected a JSON object, got {type(record).__name__}")
    for key in ("skills", "observations"):
        if key not in record:
            raise fail(f'missing key "{key}"')
    unknown = sorted(set(record) - {"skills", "observations"})
    if unknown:
        raise fail(f"unknown key(s) {unknown}", 'use only "skills" and "observations"')

    skills = record["skills"]
    if type(skills) is not list:
        raise fail(f"skills is {_show(skills)}, not a list", _SKILLS_FIX)
    if skills and set(map(type, skills)) != {int}:  # bool, float, str...: not a skill index
        i = next(i for i, k in enumerate(skills) if type(k) is not int)
        raise fail(f"skills[{i}] is {_show(skills[i])}, not an integer", _SKILLS_FIX)
    if skills and min(skills) < 0:
        i = next(i for i, k in enumerate(skills) if k < 0)
        raise fail(f"skills[{i}] is {skills[i]}, below 0", _SKILLS_FIX)
    limit = MAX_SKILLS if n_skills is None else n_skills
    if skills and max(skills) >= limit:
        i = next(i for i, k in enumerate(skills) if k >= limit)
        if n_skills is None:
            raise fail(
                f"skills[{i}] is {_show(skills[i])}, above the largest skill index accepted "
                f"({MAX_SKILLS - 1})",
                f"number the skills 0, 1, 2, ... of the skill set, below {MAX_SKILLS} "
                "(asa_plugin.detection.trie.MAX_SKILLS)",
            )
        raise fail(
            f"skills[{i}] is {_show(skills[i])}, not below n_skills={n_skills}",
            f"skill indices must be 0..{n_skills - 1}; pass a larger n_skills (asa detect "
            "--n-skills), or leave it out to infer it",
        )

    rows = record["observations"]
    if type(rows) is not list:
        raise fail(f"observations is {_show(rows)}, not a list of rows", _ROWS_FIX)
    if rows and set(map(type, rows)) != {list}:
        i = next(i for i, r in enumerate(rows) if type(r) is not list)
        raise fail(f"observations[{i}] is {_show(rows[i])}, not a list of numbers", _ROWS_FIX)
    sizes = set(map(len, rows))
    if 0 in sizes:
        i = next(i for i, r in enumerate(rows) if not r)
        raise fail(f"observations[{i}] is empty", "an observation holds at least one number; "
                   + _ROWS_FIX)
    if not set(map(type, itertools.chain.from_iterable(rows))) <= {int, float}:
        i, j = next((i, j) for i, r in enumerate(rows) for j, x in enumerate(r)
                    if type(x) not in (int, float))
        raise fail(f"observations[{i}][{j}] is {_show(rows[i][j])}, not a number", _ROWS_FIX)
    if len(rows) != len(skills) + 1:
        raise fail(
            f"observations has {len(rows)} rows but skills has {len(skills)} entries",
            f"give len(skills) + 1 = {len(skills) + 1} observations (one before each skill "
            "and one after the last)",
        )
    size = len(rows[0])
    if len(sizes) > 1:
        i = next(i for i, r in enumerate(rows) if len(r) != size)
        raise fail(f"observations[{i}] has {_values(len(rows[i]))} but observations[0] has "
                   f"{_values(size)}", _SAME_SIZE)
    if first is not None and size != first[0]:
        raise fail(f"observations have {_values(size)} per row but line {first[1]} has "
                   f"{_values(first[0])}", _SAME_SIZE)
    try:
        wide = np.array(rows, dtype=np.float64)
    except OverflowError:  # an integer beyond the float range
        i, j = next((i, j) for i, r in enumerate(rows) for j, x in enumerate(r)
                    if type(x) is int and abs(x) > 1e308)
        raise fail(f"observations[{i}][{j}] is a {len(str(abs(rows[i][j])))}-digit integer, "
                   "beyond the float range", "every observation value must be a finite number "
                   "of magnitude below 3.4e38 (float32)") from None
    with np.errstate(over="ignore", invalid="ignore"):
        observations = wide.astype(np.float32)
    finite = np.isfinite(observations)
    if not finite.all():
        i, j = (int(v) for v in np.argwhere(~finite)[0])
        x = float(wide[i, j])
        what = ("NaN" if math.isnan(x) else "infinite" if math.isinf(x)
                else f"{x:g}, beyond the float32 range (magnitude at most 3.4e38)")
        raise fail(f"observations[{i}][{j}] is {what}", "every observation value must be a "
                   "finite number of magnitude below 3.4e38 (float32)")
    return np.array(skills, dtype=np.int64), observations


#: a line longer than this (in characters) is parsed in pieces of about this size (whole rows
#: and skill indices; :func:`_parse_long_line`), so that its numbers do not all exist as
#: Python objects at once (about 30 bytes each, 10 to 20 times the line's text)
LONG_LINE = 1 << 16

_WS = re.compile(r"[ \t\n\r]*")  # JSON's whitespace, exactly
_ROWS_END = re.compile(r"\][ \t\n\r]*\]")  # a row's end, then the end of the list of rows
_COMMA = re.compile(r"[ \t\n\r]*,[ \t\n\r]*")


def _loads_list(text: str) -> list | None:
    """``text`` (a part of a JSON list, without its brackets) as a list, or None if it is not."""
    try:
        value = json.loads("[" + text + "]")
    except (ValueError, RecursionError):  # invalid JSON, nested too deeply, a 4300-digit int
        return None
    return value


def _long_skills(text: str, start: int, limit: int) -> tuple[np.ndarray, int] | None:
    """The skill list opening at ``text[start] == "["``, read in pieces: ``(skills int64,
    position after its "]")``, or None if it is not a list of integers ``0 .. limit - 1``."""
    end = text.find("]", start)
    if end < 0 or text.find("[", start + 1, end) >= 0:
        return None
    if _WS.match(text, start + 1).end() == end:
        return np.zeros(0, dtype=np.int64), end + 1
    skills = np.empty(text.count(",", start + 1, end) + 1, dtype=np.int64)
    filled, a = 0, start + 1
    while a < end:
        b = text.find(",", min(a + LONG_LINE, end), end)
        b = end if b < 0 else b
        piece = _loads_list(text[a:b])
        if (not piece or set(map(type, piece)) != {int} or min(piece) < 0
                or max(piece) >= limit or filled + len(piece) > skills.size):
            return None
        skills[filled:filled + len(piece)] = piece
        filled, a = filled + len(piece), b + 1
    return (skills, end + 1) if filled == skills.size else None


def _long_rows(text: str, start: int) -> tuple[np.ndarray, int] | None:
    """The observation rows opening at ``text[start] == "["``, read a piece of whole rows at a
    time: ``(observations (n, d) float32, position after the list's "]")``, or None if they
    are not non-empty rows of one size holding finite numbers (float32)."""
    first = _WS.match(text, start + 1).end()
    ends = _ROWS_END.search(text, first)
    if not text.startswith("[", first) or ends is None:
        return None
    last = ends.start()  # the last row's "]"
    observations = None
    n = text.count("[", first, last + 1)  # one "[" per row
    filled, a = 0, first
    while a <= last:
        b = text.find("]", min(a + LONG_LINE, last), last + 1)
        rows = _loads_list(text[a:b + 1])
        if not rows or set(map(type, rows)) != {list}:
            return None
        sizes = set(map(len, rows))
        if len(sizes) != 1 or 0 in sizes or (observations is not None
                                             and sizes != {observations.shape[1]}):
            return None
        if not set(map(type, itertools.chain.from_iterable(rows))) <= {int, float}:
            return None
        try:
            wide = np.array(rows, dtype=np.float64)
        except OverflowError:
            return None
        with np.errstate(over="ignore", invalid="ignore"):
            block = wide.astype(np.float32)
        if not np.isfinite(block).all() or filled + len(block) > n:
            return None
        if observations is None:
            observations = np.empty((n, block.shape[1]), dtype=np.float32)
        observations[filled:filled + len(block)] = block
        filled, a = filled + len(block), b + 1
        if a <= last:
            comma = _COMMA.match(text, a)
            if comma is None:
                return None
            a = comma.end()
    return (observations, ends.end()) if filled == n else None


def _parse_long_line(text: str, first: tuple[int, int] | None,
                     n_skills: int | None) -> tuple[np.ndarray, np.ndarray] | None:
    """A long line's ``(skills, observations)`` as :func:`_parse_line` gives them, read in
    pieces of about :data:`LONG_LINE` characters: at most one piece's numbers are Python
    objects at a time, the arrays are allocated once, at their final size.

    Returns None unless the line is a valid trajectory (the same checks as
    :func:`_parse_line`, which then reads the line whole and says what is wrong with it). The
    object's keys may come in either order and JSON's whitespace may be anywhere.
    """
    values: dict[str, np.ndarray] = {}
    limit = MAX_SKILLS if n_skills is None else n_skills
    pos = _WS.match(text).end()
    if not text.startswith("{", pos):
        return None
    pos = _WS.match(text, pos + 1).end()
    while True:
        if not text.startswith('"', pos):
            return None
        try:
            key, pos = json.decoder.scanstring(text, pos + 1)
        except ValueError:
            return None
        if key in values or key not in ("skills", "observations"):
            return None
        pos = _WS.match(text, pos).end()
        if not text.startswith(":", pos):
            return None
        pos = _WS.match(text, pos + 1).end()
        if not text.startswith("[", pos):
            return None
        parsed = _long_skills(text, pos, limit) if key == "skills" else _long_rows(text, pos)
        if parsed is None:
            return None
        values[key], pos = parsed
        pos = _WS.match(text, pos).end()
        if text.startswith(",", pos):
            pos = _WS.match(text, pos + 1).end()
            continue
        if not text.startswith("}", pos) or _WS.match(text, pos + 1).end() != len(text):
            return None
        break
    if len(values) != 2:
        return None
    skills, observations = values["skills"], values["observations"]
    if len(observations) != len(skills) + 1 or (first is not None
                                                 and observations.shape[1] != first[0]):
        return None
    return skills, observations


def iter_trajectories_jsonl(
    path: str | Path, n_skills: int | None = None
) -> Iterator[LoggedTrajectory]:
    """Read a JSON-lines trajectory file one line at a time, yielding one trajectory per line.

    Each line is ``{"skills": [int, ...], "observations": [[float, ...], ...]}`` with
    ``len(observations) == len(skills) + 1``; blank lines are ignored. The file must be UTF-8
    (a leading byte-order mark is allowed), hold at least one trajectory, skill indices must be
    integers in ``0 .. n_skills - 1`` (``n_skills`` not given: ``0 .. MAX_SKILLS - 1``) and
    observations finite numbers, every row of the file of the same size. Only one line is held
    as Python objects at a time; each trajectory keeps its numbers as two arrays
    (:class:`LoggedTrajectory`). A problem raises :class:`TrajectoryFileError` with a
    ``PATH:LINE: what is wrong (the field, e.g. skills[3]); how to fix it`` message.
    """
    path = Path(path)
    if n_skills is not None:
        check_detect_options(n_skills=n_skills)

    def unreadable(e: OSError) -> TrajectoryFileError:
        return TrajectoryFileError(
            f"{path}: cannot read the file ({e.strerror or e}); pass the path of an existing "
            ".jsonl trajectory file"
        )

    try:
        handle = path.open("rb")
    except OSError as e:
        raise unreadable(e) from None
    first: tuple[int, int] | None = None  # (observation size, line) of the first trajectory
    number = 0
    with handle:
        lines = enumerate(handle, start=1)
        while True:
            try:
                number, raw = next(lines)
            except StopIteration:
                break
            except OSError as e:
                raise unreadable(e) from None
            end = len(raw)  # without the line end, so that JSON errors count this line's columns
            while end and raw[end - 1] in b"\r\n":
                end -= 1
            try:  # decoded in place: a long line is held once as bytes, once as text
                text = str(memoryview(raw)[:end], "utf-8-sig" if number == 1 else "utf-8")
            except UnicodeDecodeError as e:
                raise TrajectoryFileError(
                    f"{path}:{number}: not UTF-8 text (byte 0x{raw[e.start]:02x} at byte "
                    f"{e.start + 1} of the line); save the file as UTF-8 (JSON lines are UTF-8 "
                    "text), or check that it is a trajectory log and not, e.g., compressed"
                ) from None
            raw = None  # the bytes go before the line is parsed
            if not text or text.isspace():  # (not text.strip(), without a copy of the line)
                continue
            parsed = _parse_long_line(text, first, n_skills) if len(text) > LONG_LINE else None
            skills, observations = parsed or _parse_line(text, f"{path}:{number}", first,
                                                         n_skills)
            text = parsed = None  # not held while the caller works on the trajectory
            if first is None:
                first = (observations.shape[1], number)
            yield LoggedTrajectory(skills, observations, line=number)
    if first is None:
        what = "it is empty" if number == 0 else f"its {number} line(s) are blank"
        raise TrajectoryFileError(
            f"{path}:{max(number, 1)}: no trajectory in the file ({what}); write one trajectory "
            f"per line: {_FORMAT}"
        )


def load_trajectories_jsonl(path: str | Path, n_skills: int | None = None) -> list[Trajectory]:
    """All trajectories of a JSON-lines file, read by :func:`iter_trajectories_jsonl`.

    The file is streamed: each line is checked and turned into two arrays as it is read, a
    line longer than :data:`LONG_LINE` characters in pieces of whole rows, so memory is about
    the size of the file's numbers plus twice the longest line's text (1.5 times the file by
    tracemalloc on the sample repeated; under 4 times for one trajectory on a single line,
    which took 14 times when such a line was decoded whole). A 100 MB file (the sample file
    repeated 1671 times: 167,100 trajectories, 5.1 million steps) loads in 5.2 s with 199 MB
    peak resident memory, interpreter and numpy included; it took 25 s and 2.4 GB when the
    whole text was read and every step was its own object. ``benchmarks/bench_detect_memory.py``
    measures a single-line file.
    """
    return list(iter_trajectories_jsonl(path, n_skills))


def load_batch_jsonl(path: str | Path, n_skills: int | None = None) -> Batch:
    """:func:`load_trajectories_jsonl` as a :class:`Batch`; ``n_skills`` defaults to max skill + 1.

    A file none of whose trajectories holds a skill is refused: it has nothing to detect.
    """
    trajectories = load_trajectories_jsonl(path, n_skills)
    highest = max((int(t.skills.max()) for t in trajectories if len(t)), default=-1)
    if highest < 0:
        line = getattr(trajectories[0], "line", 1)
        raise TrajectoryFileError(
            f"{path}:{line}: none of the file's {len(trajectories)} trajectories holds a skill "
            '("skills" is [] on every line); detection counts skill sequences, so give '
            "trajectories with at least 2 skills"
        )
    return Batch(trajectories=trajectories, n_skills=highest + 1 if n_skills is None else n_skills)


def detect_file(path: str | Path, n_skills: int | None = None, **detect_kwargs: Any) -> list[dict]:
    """Run :func:`detect` on a JSON-lines trajectory file; ``Candidate.summary()`` dicts, best first.

    ``detect_kwargs`` are those of :func:`detect` (``min_length``, ``max_length``,
    ``min_count``, ``min_f_score``, ``null_model``, ``top_k``, ``max_duration``); they are
    checked before the file is read.
    """
    check_detect_options(**detect_kwargs, n_skills=n_skills)
    batch = load_batch_jsonl(path, n_skills=n_skills)
    return [c.summary() for c in detect(batch, **detect_kwargs)]


def sample_trajectories_path() -> Path:
    """Path of the bundled sample trajectories (package data ``data/sample_trajectories.jsonl``).

    100 trajectories of a point agent in the plane with 10 skills, in which the planted sequence
    ``(2, 2, 5, 8, 8)`` recurs (written by ``benchmarks/make_sample_trajectories.py``);
    ``asa detect --sample`` runs on it. Works from a checkout and from an installed wheel.
    """
    resource = importlib.resources.files("asa_plugin") / "data" / "sample_trajectories.jsonl"
    if isinstance(resource, Path):
        return resource
    # the package is not a directory (e.g. imported from a zip): copy the file out once
    from asa_plugin import __version__

    target = Path(tempfile.gettempdir()) / f"asa_plugin-{__version__}-sample_trajectories.jsonl"
    if not target.is_file():
        tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
        tmp.write_bytes(resource.read_bytes())
        os.replace(tmp, target)
    return target


def __getattr__(name: str) -> Any:
    """``TrieDetectorParams`` on first access (pydantic, which ``asa detect`` does not need)."""
    if name == "TrieDetectorParams":
        from asa_plugin.detection.params import TrieDetectorParams

        return TrieDetectorParams
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
