"""What a checkpoint holds, how a resume checks it, and converting a pickled one.

A checkpoint (``checkpoint/``, ``checkpoint.tmp/``, ``checkpoint.old/`` of a run directory)
holds the runner's state (``runner_state.json``), the adapter's files (``adapter/``), copies of
the run's logs (see :mod:`asa_plugin.run.logs`), a copy of the run's ``spec.yaml``, and, written
last, ``COMPLETE``: the integrity record, JSON with

* ``files``: the sha256 of every other file of the checkpoint (the spec copy included);
* ``spec_sha256``: the sha256 of the run's ``spec.yaml`` when the checkpoint was written;
* ``log_rows``: the rows of ``metrics.csv`` and ``events.jsonl`` at that moment.

Before a resume reads anything of a checkpoint (:func:`check_checkpoint`):

1. every file is looked at, by content, for a pickle (``*.pkl``, a pickle stream, a
   Stable-Baselines3 zip, whose ``data`` entry is read with cloudpickle, a ``torch.save`` file
   that ``torch.load(weights_only=True)`` refuses): a checkpoint holding one is refused with
   the command that converts it (``asa convert-checkpoint --trust DIR``), never loaded;
2. the record is read and every file's sha256 compared with it: a missing, changed or added
   file makes the checkpoint damaged (the resume then tries the previous one);
3. the run's ``spec.yaml`` is compared with the checkpoint's copy: a changed value (other than
   ``budget.iterations`` and ``checkpoint_every``, which a resume may extend) is refused, naming
   the field and both values.

:func:`convert_checkpoints` is ``asa convert-checkpoint --trust DIR``: it loads the pickled
checkpoints of a run directory written by earlier versions (running whatever code they hold,
which is why it needs ``--trust``) and writes each again in the format above.
"""

from __future__ import annotations

import json
import shutil
import zipfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from asa_plugin.errors import AsaError
from asa_plugin.run.logs import digest
from asa_plugin.storage.files import DamagedFileError, atomic_path, read_back

COMPLETE = "COMPLETE"  # written last into a new checkpoint: its integrity record
RECORD_FORMAT = "asa-checkpoint/2"
RUNNER_STATE = "runner_state.json"
LEGACY_RUNNER_STATE = "runner_state.pkl"  # checkpoints written before RECORD_FORMAT
SPEC_COPY = "spec.yaml"
CONVERT = "asa convert-checkpoint --trust"


class CheckpointRefused(AsaError, RuntimeError):
    """A checkpoint that must not be loaded: it holds a pickle, or the run's spec changed."""


# ---------------------------------------------------------------------- files that run code


def _files(directory: Path) -> Iterator[Path]:
    for path in sorted(directory.rglob("*")):
        if path.is_file() or path.is_symlink():
            yield path


def pickled(path: Path) -> str | None:
    """What makes ``path`` a file that can run code when it is read (a pickle, an SB3 zip, a
    torch file that needs ``weights_only=False``), or None. Reads it only as bytes, a zip
    listing and, for a torch file, with ``torch.load(weights_only=True)``."""
    if path.suffix.lower() in (".pkl", ".pickle"):
        return "a pickle"
    try:
        with open(path, "rb") as f:
            head = f.read(4)
    except OSError:
        return None  # unreadable (a dangling link...): the checksums say so
    if len(head) >= 2 and head[0] == 0x80 and 2 <= head[1] <= 5:
        return "a pickle"
    if head != b"PK\x03\x04":
        return None
    try:
        with zipfile.ZipFile(path) as archive:
            names = archive.namelist()
    except (zipfile.BadZipFile, OSError):
        return None  # damaged: the checksums say so
    if "data" in names and any(n.endswith(".pth") for n in names):
        return "a Stable-Baselines3 zip (its data entry is read with cloudpickle)"
    if any(n == "data.pkl" or n.endswith("/data.pkl") for n in names):
        import pickle

        import torch

        try:
            torch.load(path, weights_only=True, map_location="cpu")
        except pickle.UnpicklingError:
            return "a torch file that needs torch.load(weights_only=False)"
        except Exception:  # noqa: BLE001 - damaged, not a pickle: the checksums say so
            return None
        return None
    if any(n.endswith((".pkl", ".pickle")) for n in names):
        return "a zip holding a pickle"
    return None


def pickled_files(directory: Path) -> list[tuple[Path, str]]:
    """The files under ``directory`` that can run code when read, with what they are."""
    found = []
    for path in _files(directory):
        what = pickled(path)
        if what is not None:
            found.append((path, what))
    return found


def refusal(path: Path, what: str, run_dir: Path) -> CheckpointRefused:
    """The one line a resume ends with when a checkpoint holds a pickle."""
    return CheckpointRefused(
        f"{path}: {what}, which can run code when it is read; asa does not load pickled "
        f"checkpoints. If you trust this folder, convert it explicitly with `{CONVERT} "
        f"{run_dir}` (it loads the old files once, running what they hold, and writes "
        "checkpoints that cannot run code)"
    )


def is_legacy(checkpoint: Path) -> bool:
    """A checkpoint of the format before this one (its runner state pickled)."""
    return (checkpoint / LEGACY_RUNNER_STATE).exists() and not (checkpoint / RUNNER_STATE).exists()


# ---------------------------------------------------------------------- the integrity record


def write_record(checkpoint: Path, run_dir: Path, iteration: int,
                 logs: dict[str, dict[str, Any]] | None) -> dict[str, Any]:
    """Copy the run's ``spec.yaml`` into ``checkpoint`` and write ``COMPLETE`` (last): the
    sha256 of every file, of the spec, and the logs' row counts (from ``logs``, the record
    :func:`~asa_plugin.run.logs.save_log_copies` returned)."""
    spec = run_dir / "spec.yaml"
    if spec.exists():
        shutil.copyfile(spec, checkpoint / SPEC_COPY)
    files = {path.relative_to(checkpoint).as_posix(): digest(path.read_bytes())
             for path in _files(checkpoint) if path.name != COMPLETE}
    record = {
        "format": RECORD_FORMAT,
        "iteration": int(iteration),
        "files": files,
        "spec_sha256": files.get(SPEC_COPY),
        "log_rows": {name: entry["rows"] for name, entry in (logs or {}).items()},
    }
    with atomic_path(checkpoint / COMPLETE) as tmp:
        tmp.write_text(json.dumps(record, indent=1) + "\n")
    return record


_RECORD_KEYS = {"format", "iteration", "files", "spec_sha256", "log_rows"}


def _load_record(path: Path) -> dict[str, Any]:
    record = json.loads(path.read_text())
    if not isinstance(record, dict) or record.get("format") != RECORD_FORMAT:
        raise ValueError(f"not an integrity record of format {RECORD_FORMAT}")
    if set(record) != _RECORD_KEYS:
        raise ValueError(f"its entries are {sorted(record)}, not {sorted(_RECORD_KEYS)}")
    files = record["files"]
    if not isinstance(files, dict) or not all(
            isinstance(k, str) and isinstance(v, str) for k, v in files.items()):
        raise ValueError("'files' must map file names to sha256")
    if record["spec_sha256"] != files.get(SPEC_COPY):
        raise ValueError(f"spec_sha256 is not the sha256 it records for {SPEC_COPY}")
    if type(record["iteration"]) is not int or not isinstance(record["log_rows"], dict):
        raise ValueError("iteration must be an integer and log_rows a mapping")
    return record


def _consistent(checkpoint: Path, record: dict[str, Any]) -> None:
    """The record's iteration and log rows are those of the runner state and log record it
    lists (their checksums were compared already)."""
    from asa_plugin.run.logs import LOG_RECORD

    marker = checkpoint / COMPLETE
    state = read_back(checkpoint / RUNNER_STATE, read_runner_state)
    if state.next_iteration != record["iteration"]:
        raise DamagedFileError(f"{marker}: records iteration {record['iteration']}, but "
                               f"{checkpoint / RUNNER_STATE} is at {state.next_iteration}")
    logs = (json.loads((checkpoint / LOG_RECORD).read_text())
            if LOG_RECORD in record["files"] else {})
    rows = {name: entry.get("rows") for name, entry in logs.items()}
    if rows != record["log_rows"]:
        raise DamagedFileError(f"{marker}: records log rows {record['log_rows']}, but "
                               f"{checkpoint / LOG_RECORD} counts {rows}")


def verify_record(checkpoint: Path) -> dict[str, Any]:
    """The checkpoint's integrity record, after comparing every file with it and the record
    with the runner state and log record it lists; a missing, changed or unrecorded file, or a
    record that does not fit, raises :class:`~asa_plugin.storage.files.DamagedFileError` naming it."""
    marker = checkpoint / COMPLETE
    try:
        record = read_back(marker, _load_record)
    except FileNotFoundError:
        raise DamagedFileError(f"{marker} is missing: the checkpoint was not completed (or its "
                               "integrity record was removed)") from None
    listed = set()
    for name, expected in record["files"].items():
        path = checkpoint / name
        if Path(name).is_absolute() or ".." in Path(name).parts:
            raise DamagedFileError(f"{marker}: names {name!r}, not a file of the checkpoint")
        listed.add(path)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise DamagedFileError(f"{path} is missing (it is recorded in {marker})") from None
        if digest(data) != expected:
            raise DamagedFileError(
                f"{path}: its sha256 differs from the one recorded in {marker}: the file was "
                "changed or damaged after the checkpoint was written")
    for path in _files(checkpoint):
        if path.name != COMPLETE and path not in listed:
            raise DamagedFileError(f"{path}: not recorded in {marker}; it was added after the "
                                   "checkpoint was written")
    _consistent(checkpoint, record)
    return record


# ---------------------------------------------------------------------- the run's spec


def _flat(value: Any, prefix: str = "") -> dict[str, Any]:
    if isinstance(value, dict) and value:
        out: dict[str, Any] = {}
        for key, item in value.items():
            out.update(_flat(item, f"{prefix}.{key}" if prefix else str(key)))
        return out
    return {prefix: value}


_ABSENT = object()


def _shown(value: Any) -> str:
    return "absent" if value is _ABSENT else json.dumps(value, default=str)


def check_spec(checkpoint: Path, run_dir: Path, resumable: tuple[str, ...]) -> None:
    """Refuse a run whose ``spec.yaml`` differs from the checkpoint's copy in a field other
    than ``resumable`` ones, naming the field and both values."""
    import yaml

    copy, live = checkpoint / SPEC_COPY, run_dir / "spec.yaml"
    if not copy.exists():
        return  # converted from a checkpoint that kept no copy
    saved, now = copy.read_bytes(), live.read_bytes()
    if saved == now:
        return
    try:
        current = yaml.safe_load(now)
    except yaml.YAMLError as exc:
        raise CheckpointRefused(f"{live}: not valid YAML ({exc}); restore it from {copy}"
                                ) from None
    old, new = _flat(yaml.safe_load(saved) or {}), _flat(current or {})
    changed = [key for key in sorted(set(old) | set(new), key=lambda k: (k not in old, k))
               if old.get(key, _ABSENT) != new.get(key, _ABSENT) and key not in resumable]
    if not changed:
        return
    first = changed[0]
    more = f" (and {len(changed) - 1} more: {', '.join(changed[1:4])})" if len(changed) > 1 else ""
    raise CheckpointRefused(
        f"{live}: {first}: {_shown(old.get(first, _ABSENT))} in the checkpoint, "
        f"{_shown(new.get(first, _ABSENT))} in spec.yaml{more}; a resumed run keeps the spec "
        f"it was started with (only {' and '.join(resumable)} may change). Put the value back "
        f"(the checkpoint's copy is {copy}), or start a new run with the changed spec (--out)"
    )


def check_checkpoint(checkpoint: Path, run_dir: Path, resumable: tuple[str, ...]) -> dict:
    """The checks a resume makes before reading a checkpoint (see the module docstring):
    :class:`CheckpointRefused` for a pickle or a changed spec, ``DamagedFileError`` for a file
    that does not match the record. Returns the record."""
    for path, what in pickled_files(checkpoint):
        raise refusal(path, what, run_dir)
    record = verify_record(checkpoint)
    check_spec(checkpoint, run_dir, resumable)
    return record


# ---------------------------------------------------------------------- the runner's state


_STATE_TYPES = {"next_iteration": int, "n_added": int, "decision_rule_state": (dict, type(None)),
                "wall_time": (float, int), "low_level_steps": int,
                "added_skills": (list, type(None)), "timings": (dict, type(None))}


def write_runner_state(path: Path, state: Any) -> None:
    """The runner's :class:`~asa_plugin.run.checkpoints.RunnerState` as JSON."""
    from dataclasses import fields

    from asa_plugin.storage.plain_data import _Encoder

    values = {f.name: getattr(state, f.name) for f in fields(state)}
    encoded = {"format": RECORD_FORMAT,
               **{k: _Encoder(None).encode(v, f"runner state {k}") for k, v in values.items()}}
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(encoded, indent=1, allow_nan=False) + "\n")


def read_runner_state(path: Path) -> Any:
    """What :func:`write_runner_state` wrote, its fields' types checked."""
    from asa_plugin.storage.plain_decode import _Decoder

    data = json.loads(path.read_text())
    if not isinstance(data, dict) or data.pop("format", None) != RECORD_FORMAT:
        raise ValueError(f"not a runner state of format {RECORD_FORMAT}")
    unknown = set(data) - set(_STATE_TYPES)
    if unknown:
        raise ValueError(f"unknown fields {sorted(unknown)}")
    values = {k: _Decoder(None).decode(v) for k, v in data.items()}
    for key, value in values.items():
        if not isinstance(value, _STATE_TYPES[key]) or isinstance(value, bool):
            raise TypeError(f"{key} is a {type(value).__name__}")
    if values.get("next_iteration", 0) < 0:
        raise ValueError("next_iteration < 0")
    return RunnerState(**values)


# ---------------------------------------------------------------------- converting


CHECKPOINT = "checkpoint"


def checkpoint_candidates(out_dir: Path) -> list[Path]:
    """The checkpoints of a run directory a resume may load, newest first: ``checkpoint``,
    ``checkpoint.tmp`` if it was completed (a crash between the two renames of
    :meth:`Run.save_checkpoint`), ``checkpoint.old`` (the previous one). A checkpoint of an
    earlier version (its runner state pickled) is listed too: a resume refuses it, naming
    ``asa convert-checkpoint``, and a new run does not overwrite it."""
    out_dir = Path(out_dir)
    found = []
    for name, needs_marker in ((CHECKPOINT, False), (CHECKPOINT + ".tmp", True),
                               (CHECKPOINT + ".old", False)):
        path = out_dir / name
        state = (path / RUNNER_STATE).exists() or (path / LEGACY_RUNNER_STATE).exists()
        if state and (not needs_marker or (path / COMPLETE).exists()):
            found.append(path)
    return found


@dataclass
class RunnerState:
    """What the loop itself needs to resume (the adapter saves its own state)."""

    next_iteration: int = 0
    n_added: int = 0
    decision_rule_state: dict | None = None
    wall_time: float = 0.0
    low_level_steps: int = 0
    added_skills: list | None = None  # [{"iteration", "skills", "f_score", "name"}]
    timings: dict | None = None  # seconds per phase, see TIMING_PHASES


#: what ``--resume`` may change: how long the run goes on and how often it checkpoints
RESUMABLE_CHANGES = ("budget.iterations", "checkpoint_every")
