"""The state normaliser phi and the hypercube end-region test.

ASA rewards a new skill when every dimension of the normalised state is within ``eps`` of the
normalised end state (paper, Sec. 4.2)::

    R(s_t) = [ max_d |phi(s_t)_d - phi(s_e)_d| < eps ]

``phi`` standardises each dimension with the mean and standard deviation of the batch the
candidate was detected in. :class:`RunningNormalizer` keeps those statistics and can be updated
with further data (parallel merge of count, mean and sum of squared deviations ``M2``).

Dimensions whose standard deviation is (numerically) zero are *constant*: dividing by their
std is meaningless, so the hypercube test treats them as a hard constraint instead. A constant
dimension contributes distance 0 when the two raw values are equal and ``+inf`` otherwise.

*Ignored* dimensions (:meth:`RunningNormalizer.ignoring`) are left out of phi altogether:
``phi(x)_d = 0`` there, so they add distance 0 to the hypercube test and a policy fed phi does
not see them. The run uses this for ``skill_goal: {dims: changed}``: dimensions that a
candidate sequence never changed (e.g. coin flags during a walk) then neither define the new
skill's end region nor reach its policy, and the skill works in flag combinations the batch
never showed.

The per-dimension distance is computed as ``|x_d - t_d| / std_d``, which is
``|phi(x)_d - phi(t)_d|`` without the rounding of two separate mean subtractions; every helper
below uses the same formula so the reward and the stop function agree bit for bit.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from asa_plugin.storage.plain_data import checkpointable

#: relative tolerance below which a dimension counts as constant: std <= tol * max(1, |mean|)
CONSTANT_TOLERANCE = 1e-8

#: matches_any works on blocks of at most this many k x m x d elements (float64: 8 MiB)
_BLOCK_ELEMENTS = 1 << 20


def _as_rows(x: Any, name: str) -> np.ndarray:
    """``x`` as a float64 2-D array of rows; a single vector becomes one row."""
    arr = np.asarray(x, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2:
        raise ValueError(f"{name} must have shape (n, d) or (d,), not {arr.shape}")
    return arr


@checkpointable
class RunningNormalizer:
    """Per-dimension running mean and variance, and the standardisation phi built from them.

    Args:
        dim: observation size ``d``; ``None`` infers it from the first :meth:`update`.

    Attributes:
        count: number of rows seen so far.
        mean: per-dimension mean, shape ``(d,)``, float64.
        var: per-dimension population variance (``M2 / count``).
        std: ``sqrt(var)``.
        constant: bool ``(d,)``, dimensions with ``std <= 1e-8 * max(1, |mean|)``.
        ignored: bool ``(d,)``, dimensions left out of phi (all False unless :meth:`ignoring`).
    """

    #: class default, so normalisers pickled before ``ignoring`` existed still load
    _ignored: np.ndarray | None = None

    def __init__(self, dim: int | None = None):
        if dim is not None and int(dim) < 0:
            raise ValueError(f"RunningNormalizer(dim={dim}): dim must be >= 0 or None")
        self.dim: int | None = None if dim is None else int(dim)
        self.count: float = 0.0
        d = 0 if dim is None else int(dim)
        self.mean = np.zeros(d, dtype=np.float64)
        self._m2 = np.zeros(d, dtype=np.float64)
        self._ignored: np.ndarray | None = None

    # -- statistics ---------------------------------------------------------------------------

    def update(self, x: np.ndarray) -> None:
        """Merge the rows of ``x`` (shape ``(n, d)``) into the statistics.

        Uses the pairwise merge of two (count, mean, M2) summaries, which is numerically stable
        also for large offsets (no sum-of-squares cancellation).
        """
        batch = _as_rows(x, "x")
        if self.dim is None:
            self.dim = batch.shape[1]
            self.mean = np.zeros(self.dim, dtype=np.float64)
            self._m2 = np.zeros(self.dim, dtype=np.float64)
        if batch.shape[1] != self.dim:
            raise ValueError(
                f"RunningNormalizer.update: rows have {batch.shape[1]} dimensions but the "
                f"normaliser was built for {self.dim}; pass observations of the same env"
            )
        n_b = batch.shape[0]
        if n_b == 0:
            return
        if not np.all(np.isfinite(batch)):
            bad = np.argwhere(~np.isfinite(batch))[0]
            raise ValueError(
                f"RunningNormalizer.update: non-finite value {batch[bad[0], bad[1]]} at row "
                f"{bad[0]}, dimension {bad[1]}; remove NaN/inf observations before fitting"
            )
        mean_b = batch.mean(axis=0)
        m2_b = np.square(batch - mean_b).sum(axis=0)
        if self.count == 0:
            self.count, self.mean, self._m2 = float(n_b), mean_b, m2_b
            return
        n_a = self.count
        total = n_a + n_b
        delta = mean_b - self.mean
        self.mean = self.mean + delta * (n_b / total)
        self._m2 = self._m2 + m2_b + np.square(delta) * (n_a * n_b / total)
        self.count = total

    @classmethod
    def fit(cls, x: np.ndarray) -> RunningNormalizer:
        """A normaliser fitted on the rows of ``x`` (shape ``(n, d)``)."""
        normalizer = cls()
        normalizer.update(x)
        return normalizer

    @property
    def var(self) -> np.ndarray:
        if self.count == 0:
            return np.zeros_like(self.mean)
        return self._m2 / self.count

    @property
    def std(self) -> np.ndarray:
        return np.sqrt(self.var)

    @property
    def constant(self) -> np.ndarray:
        return self.std <= CONSTANT_TOLERANCE * np.maximum(1.0, np.abs(self.mean))

    @property
    def ignored(self) -> np.ndarray:
        if self._ignored is None:
            return np.zeros(self.mean.shape, dtype=bool)
        return self._ignored.copy()

    @property
    def exact(self) -> np.ndarray:
        """Dimensions the hypercube test requires to match exactly: constant, not ignored."""
        return self.constant & ~self.ignored

    def ignoring(self, dims: np.ndarray) -> RunningNormalizer:
        """A copy with the same statistics that leaves the bool mask ``dims`` out of phi."""
        self._check_fitted("RunningNormalizer.ignoring")
        mask = np.asarray(dims, dtype=bool).reshape(-1)
        if mask.shape != (self.dim,):
            raise ValueError(
                f"RunningNormalizer.ignoring: the mask must have one entry per dimension "
                f"({self.dim}), not shape {np.shape(dims)}"
            )
        if mask.all():
            raise ValueError(
                "RunningNormalizer.ignoring: every dimension would be ignored, which leaves phi "
                "empty; keep at least one dimension"
            )
        out = RunningNormalizer(self.dim)
        out.count, out.mean, out._m2 = self.count, self.mean.copy(), self._m2.copy()
        out._ignored = mask.copy() if mask.any() else None
        return out

    def _check_fitted(self, where: str) -> None:
        if self.count == 0:
            raise RuntimeError(
                f"{where}: the normaliser has seen no data; call update(x) or "
                "RunningNormalizer.fit(x) with the batch's observations first"
            )

    def scale(self) -> np.ndarray:
        """Divisor per dimension: ``std``, 1 for constant and ``inf`` for ignored dimensions."""
        self._check_fitted("RunningNormalizer.scale")
        scale = np.where(self.constant, 1.0, self.std)
        if self._ignored is not None:
            scale = np.where(self._ignored, np.inf, scale)
        return scale

    # -- phi ----------------------------------------------------------------------------------

    def normalize(self, x: np.ndarray) -> np.ndarray:
        """``phi(x) = (x - mean) / std`` per dimension (float64, same shape as ``x``).

        Constant dimensions are only centred (``x - mean``), never divided by ~0; ignored
        dimensions are 0.
        """
        self._check_fitted("RunningNormalizer.normalize")
        arr = np.asarray(x, dtype=np.float64)
        if arr.shape[-1:] != (self.dim,):
            raise ValueError(
                f"RunningNormalizer.normalize: last axis must have size {self.dim}, "
                f"got shape {arr.shape}"
            )
        return (arr - self.mean) / self.scale()

    # -- persistence --------------------------------------------------------------------------

    def state_dict(self) -> dict:
        """JSON-serialisable statistics (``dim``, ``count``, ``mean``, ``m2``, ``ignored``)."""
        return {
            "dim": self.dim,
            "count": float(self.count),
            "mean": [float(v) for v in self.mean],
            "m2": [float(v) for v in self._m2],
            "ignored": None if self._ignored is None else [bool(v) for v in self._ignored],
        }

    def load_state_dict(self, d: dict) -> None:
        """Restore statistics written by :meth:`state_dict`."""
        missing = {"dim", "count", "mean", "m2"} - set(d)
        if missing:
            raise KeyError(
                f"RunningNormalizer.load_state_dict: missing keys {sorted(missing)}; pass the "
                "dict returned by state_dict()"
            )
        mean = np.asarray(d["mean"], dtype=np.float64).reshape(-1)
        m2 = np.asarray(d["m2"], dtype=np.float64).reshape(-1)
        if mean.shape != m2.shape:
            raise ValueError(
                f"RunningNormalizer.load_state_dict: 'mean' has {mean.size} entries but 'm2' "
                f"has {m2.size}"
            )
        self.dim = None if d["dim"] is None else int(d["dim"])
        self.count = float(d["count"])
        self.mean, self._m2 = mean, m2
        ignored = d.get("ignored")  # absent in state dicts written before ignoring() existed
        self._ignored = None if ignored is None else np.asarray(ignored, dtype=bool).reshape(-1)

    def __repr__(self) -> str:
        ignored = "" if self._ignored is None else f", ignored={np.flatnonzero(self._ignored).tolist()}"
        return f"RunningNormalizer(dim={self.dim}, count={self.count:g}{ignored})"


def goal_normalizer(
    batch: Any, candidate: Any, dims: str = "all", max_change_rate: float = 0.25
) -> RunningNormalizer:
    """phi for a new skill: fitted on the ``batch``'s observations, per ``skill_goal``.

    ``dims="all"`` keeps every dimension (the paper). ``dims="changed"`` ignores the *context*
    dimensions: those whose value is the same at the start and the end of every occurrence of
    ``candidate`` (its ``start_observations`` / ``end_observations``) *and* that change in at
    most ``max_change_rate`` of the batch's high-level steps. The second condition keeps a
    dimension most skills move (a position coordinate that this particular sequence happens not
    to move) and leaves out event flags (a coin picked). If nothing qualifies, or everything
    would, every dimension is kept.
    """
    normalizer = RunningNormalizer.fit(batch.all_observations())
    if dims == "all":
        return normalizer
    if dims != "changed":
        raise ValueError(f"goal_normalizer: dims must be 'all' or 'changed', not {dims!r}")
    starts = _as_rows(candidate.start_observations, "candidate.start_observations")
    ends = _as_rows(candidate.end_observations, "candidate.end_observations")
    if starts.shape != ends.shape or starts.shape[1] != normalizer.dim:
        raise ValueError(
            f"goal_normalizer: the candidate's start and end observations must both be "
            f"(count, {normalizer.dim}); got {starts.shape} and {ends.shape}"
        )
    moved = [np.asarray(s.end_obs) != np.asarray(s.start_obs)
             for t in batch.trajectories for s in t.steps]
    change_rate = np.mean(moved, axis=0) if moved else np.zeros(normalizer.dim)
    context = np.all(starts == ends, axis=0) & (change_rate <= max_change_rate)
    if not context.any() or context.all():
        return normalizer
    return normalizer.ignoring(context)


# -- hypercube test ---------------------------------------------------------------------------


def _distance_terms(
    diff: np.ndarray, scale: np.ndarray, constant: np.ndarray
) -> np.ndarray:
    """Per-dimension hypercube distances from raw differences ``x - t`` (any leading shape)."""
    dist = np.abs(diff) / scale
    if constant.any():
        dist = np.where(constant, np.where(diff == 0, 0.0, np.inf), dist)
    return dist


def _max_last(dist: np.ndarray) -> np.ndarray:
    if dist.shape[-1] == 0:
        return np.zeros(dist.shape[:-1], dtype=np.float64)
    return dist.max(axis=-1)


def _prepare(normalizer: RunningNormalizer, x: Any, targets: Any) -> tuple[np.ndarray, ...]:
    normalizer._check_fitted("hypercube test")
    xs = _as_rows(x, "x")
    ts = _as_rows(targets, "targets")
    for name, arr in (("x", xs), ("targets", ts)):
        if arr.shape[1] != normalizer.dim:
            raise ValueError(
                f"hypercube test: {name} has {arr.shape[1]} dimensions but the normaliser was "
                f"fitted on {normalizer.dim}"
            )
    return xs, ts, normalizer.scale(), normalizer.exact


def hypercube_distance(normalizer: RunningNormalizer, x: Any, targets: Any) -> np.ndarray:
    """``max_d |phi(x)_d - phi(t)_d|`` for paired rows, shape ``(k,)``.

    ``x`` and ``targets`` are ``(k, d)`` (or one of them a single ``(d,)`` row, broadcast). A
    constant dimension adds 0 when the raw values are equal and ``+inf`` otherwise; an ignored
    one always adds 0.
    """
    xs, ts, scale, constant = _prepare(normalizer, x, targets)
    if xs.shape[0] != ts.shape[0] and 1 not in (xs.shape[0], ts.shape[0]):
        raise ValueError(
            f"hypercube_distance pairs rows: x has {xs.shape[0]} rows and targets "
            f"{ts.shape[0]}; pass equally many (or one of them a single row). For 'any of m "
            "targets' use matches_any"
        )
    return _max_last(_distance_terms(xs - ts, scale, constant))


def within_hypercube(
    normalizer: RunningNormalizer, x: Any, targets: Any, eps: float
) -> np.ndarray:
    """Bool ``(k,)``: row ``i`` of ``x`` is strictly within ``eps`` of row ``i`` of ``targets``."""
    return hypercube_distance(normalizer, x, targets) < eps


def matches_any(normalizer: RunningNormalizer, x: Any, targets: Any, eps: float) -> np.ndarray:
    """Bool ``(k,)``: row ``i`` of ``x`` lies within ``eps`` of *any* row of ``targets`` (m, d).

    This is the end-region test of the new skill's stop function, asked on every low-level
    tick. ``max_d dist_d < eps`` holds iff ``dist_d < eps`` in every dimension, so it is
    decided one dimension at a time: the first dimension is tested for all ``k x m`` pairs (in
    blocks of about 10^6 pairs), later dimensions only for the pairs still inside. Each
    per-dimension distance is the same expression as in :func:`hypercube_distance`, so the
    answer agrees exactly with :func:`within_hypercube` against each target.
    """
    xs, ts, scale, constant = _prepare(normalizer, x, targets)
    k, d = xs.shape
    m = ts.shape[0]
    result = np.zeros(k, dtype=bool)
    if m == 0 or k == 0:
        return result
    if d == 0:
        result[:] = eps > 0
        return result
    one_scale = scale[:, None]
    one_const = constant[:, None]
    rows = max(1, _BLOCK_ELEMENTS // m)
    for start in range(0, k, rows):
        x_block = xs[start : start + rows]
        for t_start in range(0, m, _BLOCK_ELEMENTS):
            t_block = ts[t_start : t_start + _BLOCK_ELEMENTS]
            # dimension 0 on the full grid of pairs
            diff = x_block[:, None, 0] - t_block[None, :, 0]
            inside = _distance_terms(diff, one_scale[0], one_const[0]) < eps
            ii, jj = np.nonzero(inside)
            # remaining dimensions on the surviving pairs only
            for dim in range(1, d):
                if ii.size == 0:
                    break
                diff = x_block[ii, dim] - t_block[jj, dim]
                keep = _distance_terms(diff, one_scale[dim], one_const[dim]) < eps
                ii, jj = ii[keep], jj[keep]
            result[start + ii] = True
    return result
