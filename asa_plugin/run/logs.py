"""A run's two logs, ``metrics.csv`` and ``events.jsonl``: their lines, their copies in each
checkpoint, and how a resume restores them.

Both logs only grow while a run goes on: one ``metrics.csv`` row and a few events per iteration.
So at the checkpoint of iteration ``k`` each log is exactly the lines of the iterations before
``k``, and that is what it must be again when the run resumes from that checkpoint. Each
checkpoint therefore keeps a copy of both (``checkpoint/metrics.csv``,
``checkpoint/events.jsonl``, small files) and a record of their sizes, row counts and sha256
(``checkpoint/logs.json``). On resume (:func:`checked_logs`, then :func:`restore_logs`):

* a log whose first bytes are the recorded ones is cut back to them (the lines after them
  belong to iterations that will be done again);
* a log that was zeroed, deleted, truncated, overwritten or turned into binary garbage is
  rebuilt from the checkpoint's copy, and the resume says so, naming the file;
* when the copy is damaged too, the checkpoint cannot restore the log: the resume tries the
  previous checkpoint (see ``Run.load_checkpoint``) and refuses, naming both files, when none
  can. A log is never silently shortened.

Checkpoints written before the copies were kept are resumed as before (:func:`truncate_logs`),
except that a log which is not text or whose last row was cut short is reported, not kept.
"""

from __future__ import annotations

import csv
import hashlib
import json
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from asa_plugin.errors import AsaError
from asa_plugin.storage.files import DamagedFileError, atomic_path, atomic_write_text, read_back

METRICS = "metrics.csv"
EVENTS = "events.jsonl"
LOGS = (METRICS, EVENTS)
LOG_RECORD = "logs.json"  # in a checkpoint: {log: {"bytes", "rows", "sha256"}}


class LogError(AsaError, RuntimeError):
    """A run's log cannot be written or restored; the message names the file."""


# ---------------------------------------------------------------------- writing events


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def non_finite_entry(value: Any, path: str = "") -> str | None:
    """Where ``value`` (nested dicts, lists, numpy values) holds a NaN or an infinity, as
    ``path = value`` (e.g. ``top[0].f_score = nan``), or None."""
    if isinstance(value, dict):
        for key, item in value.items():
            found = non_finite_entry(item, f"{path}.{key}" if path else str(key))
            if found:
                return found
    elif isinstance(value, (list, tuple)):
        for i, item in enumerate(value):
            found = non_finite_entry(item, f"{path}[{i}]")
            if found:
                return found
    elif isinstance(value, np.ndarray):
        if value.dtype.kind == "f" and not np.isfinite(value).all():
            index = [int(i) for i in np.argwhere(~np.isfinite(value))[0]]
            return f"{path}{index} = {value[tuple(index)]}"
    elif isinstance(value, (float, np.floating)) and not math.isfinite(value):
        return f"{path} = {value}"
    return None


def event_line(path: Path, record: dict[str, Any]) -> str:
    """``record`` as one line of ``events.jsonl``: strict JSON, so a NaN or an infinity (which
    JSON cannot hold) is refused with a :class:`LogError` naming the event and the entry,
    instead of a line other JSON readers reject."""
    try:
        return json.dumps(record, default=_json_default, allow_nan=False) + "\n"
    except ValueError:
        where = non_finite_entry(record) or "a non-finite number"
        raise LogError(
            f"{path}: the {record.get('event')!r} event of iteration {record.get('iteration')} "
            f"holds a non-finite number ({where}); JSON has no NaN or Infinity, so the event was "
            "not written and the run stops here. The value comes from the component that "
            "produced that entry: fix it (or have it report a finite value or null), then "
            "resume the run from its last checkpoint"
        ) from None


# ---------------------------------------------------------------------- checkpoint copies


def digest(data: bytes) -> str:
    """The sha256 of ``data`` as hex: what a checkpoint records of each of its files."""
    return hashlib.sha256(data).hexdigest()


def _rows(name: str, data: bytes) -> int:
    """Lines of a log (``metrics.csv``: without its header)."""
    lines = data.count(b"\n")
    return max(0, lines - 1) if name == METRICS else lines


def save_log_copies(out_dir: Path, checkpoint: Path) -> dict[str, dict[str, Any]]:
    """Copy both logs of ``out_dir`` into the checkpoint being written, with their record
    (``{log: {"bytes", "rows", "sha256"}}``, also returned)."""
    record = {}
    for name in LOGS:
        try:
            data = (out_dir / name).read_bytes()
        except FileNotFoundError:
            data = b""
        (checkpoint / name).write_bytes(data)
        record[name] = {"bytes": len(data), "rows": _rows(name, data),
                        "sha256": digest(data)}
    (checkpoint / LOG_RECORD).write_text(json.dumps(record, indent=1) + "\n")
    return record


def _load_record(path: Path) -> dict[str, dict[str, Any]]:
    record = json.loads(path.read_text())
    for name in LOGS:
        entry = record[name]
        if not (isinstance(entry["bytes"], int) and isinstance(entry["rows"], int)
                and isinstance(entry["sha256"], str)):
            raise TypeError(f"{name}: bytes, rows and sha256 must be int, int, str")
    return record


def _matches(data: bytes | None, entry: dict[str, Any]) -> bool:
    return (data is not None and len(data) == entry["bytes"]
            and digest(data) == entry["sha256"])


def _damage(data: bytes | None, entry: dict[str, Any]) -> str:
    """What is wrong with a log compared to what the checkpoint recorded."""
    if data is None:
        return "is missing"
    if not data:
        return "is empty"
    if len(data) < entry["bytes"]:
        return f"is shorter than at the checkpoint ({len(data)} of its {entry['bytes']} bytes)"
    return f"no longer starts with the {entry['rows']} rows it had at the checkpoint"


def _damaged_lines(name: str, start: int, tail: bytes) -> list[int]:
    """Line numbers (from ``start``) of the lines after a checkpoint's part of a log that are
    not whole lines (a crash in the middle of a write); they are dropped with the rest."""
    damaged = []
    for number, raw in enumerate(tail.split(b"\n"), start=start):
        line = raw.rstrip(b"\r")
        if not line.strip():
            continue
        try:
            text = line.decode("utf-8")
            if name == METRICS:
                fields = next(csv.reader([text]))
                float(fields[0])
                if len(fields) not in {len(METRIC_FIELDS), *map(len, EARLIER_METRIC_FIELDS)}:
                    raise ValueError("not a whole row")
            elif not isinstance(json.loads(text).get("iteration"), int):
                raise ValueError("no iteration")
        except (ValueError, AttributeError, IndexError, csv.Error):
            damaged.append(number)
    return damaged


def checked_logs(out_dir: Path, checkpoint: Path
                 ) -> dict[str, tuple[bytes, str | None, list[int]]] | None:
    """What each log must hold when the run resumes from ``checkpoint``, with what was wrong
    with it (``None``: nothing) and the damaged lines among those after the checkpoint's part,
    or ``None`` when the checkpoint keeps no copies (written before they were kept).

    Raises :class:`DamagedFileError` when a log is damaged and so is the checkpoint's copy
    of it (or its record): this checkpoint cannot restore the log, an older one may.
    """
    try:
        record = read_back(checkpoint / LOG_RECORD, _load_record)
    except FileNotFoundError:
        return None
    logs: dict[str, tuple[bytes, str | None, list[int]]] = {}
    for name in LOGS:
        entry = record[name]
        try:
            live = (out_dir / name).read_bytes()
        except FileNotFoundError:
            live = None
        prefix = None if live is None else live[:entry["bytes"]]
        if _matches(prefix, entry):
            logs[name] = (prefix, None, _damaged_lines(name, prefix.count(b"\n") + 1,
                                                      live[len(prefix):]))
            continue
        try:
            copy = (checkpoint / name).read_bytes()
        except FileNotFoundError:
            copy = None
        if not _matches(copy, entry):
            copy_damage = ("is missing" if copy is None else
                           f"does not match its record in {checkpoint / LOG_RECORD}")
            raise DamagedFileError(
                f"{out_dir / name} {_damage(live, entry)}, and its copy {checkpoint / name} "
                f"{copy_damage}: this checkpoint cannot restore the log"
            )
        logs[name] = (copy, _damage(live, entry), [])
    return logs


def restore_logs(out_dir: Path, next_iteration: int, checkpoint: Path,
                 logs: dict[str, tuple[bytes, str | None, list[int]]] | None,
                 log: Callable[[str], None] | None = None) -> None:
    """Put both logs back to what they were at ``checkpoint`` (iteration ``next_iteration``):
    from :func:`checked_logs`, or, for a checkpoint without copies, by :func:`truncate_logs`.
    A rebuilt log is reported through ``log``, naming the file and the copy."""
    if logs is None:
        truncate_logs(out_dir, next_iteration, log, checkpoint)
        return
    for name, (content, problem, damaged) in logs.items():
        path = out_dir / name
        for number in damaged if log is not None else ():
            log(f"{path}:{number}: damaged line dropped")
        try:
            same = path.read_bytes() == content
        except FileNotFoundError:
            same = False
        if not same:
            with atomic_path(path) as tmp:
                tmp.write_bytes(content)
        if problem is not None and log is not None:
            log(f"{path} {problem}; rebuilt from {checkpoint / name} ({_rows(name, content)} "
                f"{'rows' if name == METRICS else 'events'}, the iterations before "
                f"{next_iteration})")


def _unreadable(path: Path, exc: Exception, checkpoint: Path | None) -> LogError:
    where = f"the checkpoint {checkpoint}" if checkpoint is not None else "the checkpoint"
    what = (f"not text (byte 0x{exc.object[exc.start]:02x} at byte {exc.start + 1} is not "
            "UTF-8)" if isinstance(exc, UnicodeDecodeError) else f"not CSV ({exc})")
    return LogError(
        f"{path}: {what}: the file is damaged, and {where} keeps no copy of it to rebuild it from "
        "(it was written before checkpoints kept one). Restore the file from a backup and "
        "resume again, or start the run anew in another directory (--out)"
    )


def truncate_logs(out_dir: Path, next_iteration: int, log: Any = None,
                  checkpoint: Path | None = None) -> None:
    """Drop log lines written after the checkpoint being resumed (they will be re-done), and
    lines a crash left damaged, a row cut short included (reported through ``log`` with file
    and line). For checkpoints without log copies; a log that is not text is refused."""
    metrics = out_dir / METRICS
    if metrics.exists():
        keep = []
        try:
            with open(metrics, newline="", encoding="utf-8") as f:
                rows = list(enumerate(csv.DictReader(f), start=2))
        except (UnicodeDecodeError, csv.Error) as exc:
            raise _unreadable(metrics, exc, checkpoint) from None
        for number, row in rows:
            try:
                if None in row or None in row.values():  # fields missing or extra: cut short
                    raise ValueError("not a whole row")
                if int(float(row["iteration"])) < next_iteration:
                    keep.append(row)
            except (TypeError, ValueError, KeyError):
                if log is not None:
                    log(f"{metrics}:{number}: damaged line dropped")
        fieldnames = metric_fields(metrics)
        with atomic_path(metrics) as tmp, open(tmp, "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=fieldnames, extrasaction="ignore")
            writer.writeheader()
            writer.writerows(keep)
    events = out_dir / EVENTS
    if events.exists():
        keep_lines = []
        for number, line in enumerate(events.read_text(errors="replace").splitlines(), start=1):
            if not line.strip():
                continue
            try:
                record = json.loads(line)
                iteration = int(record.get("iteration", -1))
            except (ValueError, TypeError, AttributeError):
                if log is not None:
                    log(f"{events}:{number}: damaged line dropped")
                continue
            if iteration < next_iteration:
                keep_lines.append(line)
        atomic_write_text(events, "".join(ln + "\n" for ln in keep_lines))


def metric_fields(path: Path) -> list[str]:
    """The columns a row appended to the ``metrics.csv`` at ``path`` takes: those of its
    header when it is one an earlier version wrote (a resumed run keeps its layout), else
    :data:`METRIC_FIELDS`."""
    try:
        with open(path, newline="", encoding="utf-8") as f:
            header = next(csv.reader(f), None)
    except (OSError, UnicodeDecodeError, csv.Error):
        return list(METRIC_FIELDS)
    return list(header) if header in EARLIER_METRIC_FIELDS else list(METRIC_FIELDS)


METRIC_FIELDS = [
    "iteration",
    "avg_discounted_return",
    "avg_return",
    "avg_episode_length",
    "termination_rate",
    "policy_entropy",
    "n_episodes",
    "n_skills",
    "added_skill_share",
    "low_level_steps",
    "wall_time",
]

#: the ``metrics.csv`` layouts of earlier versions a resumed run goes on writing
EARLIER_METRIC_FIELDS = [[f for f in METRIC_FIELDS if f != "added_skill_share"]]
