"""Counting skill sequences against chance: the first half of detection, in the order the
maths runs.

1. :func:`skill_probabilities` estimates ``p(k)``, how often skill ``k`` is invoked in a batch
   (the empirical null model of the paper) or ``1 / n_skills`` (uniform null model).
2. :func:`null_count` computes ``C_H(delta)``, how often a sequence ``delta`` of length ``m``
   would occur if a random policy drew every skill independently from ``p``.
3. :class:`SubsequenceTrie` counts ``C(delta)`` for every contiguous window of length
   ``min_length..max_length`` of every trajectory, overlapping occurrences included, and
   remembers where each occurrence is.

:mod:`asa_plugin.detection.candidates` scores and ranks what the trie counted;
:mod:`asa_plugin.detection.trajectory_files` reads offline logs.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

import numpy as np

from asa_plugin.contracts.records import Batch, Trajectory
from asa_plugin.detection.param_checks import (
    NullModel,
    _check_lengths,
    _is_int,
    _option,
    _shown,
)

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


# ----------------------------------------------------------------------------------------------
# 5. The `trie` detector strategy
# ----------------------------------------------------------------------------------------------


# ----------------------------------------------------------------------------------------------
# Offline logs: JSON lines
# ----------------------------------------------------------------------------------------------
