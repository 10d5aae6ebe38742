"""Reading logged trajectories from a JSON-lines file, every line checked, streamed (long lines in pieces), for ``asa detect`` and offline analysis; the bundled sample log."""

from __future__ import annotations

import importlib.resources
import itertools
import json
import math
import os
import re
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from asa_plugin.contracts.records import Batch, Trajectory
from asa_plugin.detection.trie import MAX_SKILLS, check_detect_options
from asa_plugin.errors import AsaError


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
        first = trajectories[0]
        line = first.line if isinstance(first, LoggedTrajectory) and first.line else 1
        raise TrajectoryFileError(
            f"{path}:{line}: none of the file's {len(trajectories)} trajectories holds a skill "
            '("skills" is [] on every line); detection counts skill sequences, so give '
            "trajectories with at least 2 skills"
        )
    return Batch(trajectories=trajectories, n_skills=highest + 1 if n_skills is None else n_skills)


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
