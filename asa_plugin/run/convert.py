"""``asa convert-checkpoint --trust``: a run's checkpoints of the format before this one (a pickled runner state) rewritten as plain data, after the user said they trust the files."""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

from asa_plugin.run.checkpoints import (
    COMPLETE,
    CONVERT,
    LEGACY_RUNNER_STATE,
    RUNNER_STATE,
    CheckpointRefused,
    is_legacy,
    pickled_files,
    write_record,
    write_runner_state,
)
from asa_plugin.run.logs import LOGS


def convert_checkpoints(run_dir: str | Path, *, trust: bool,
                        log: Callable[[str], None] = print) -> list[Path]:
    """``asa convert-checkpoint --trust DIR``: rewrite the pickled checkpoints of the run in
    ``run_dir`` in the format that cannot run code. Each is loaded with the earlier version's
    code (the adapter's ``load_pickled``), written to a temporary folder, then renamed into
    place; the pickled originals are kept as ``<name>.pickled`` (never read by a resume).
    Returns the converted checkpoints."""
    from asa_plugin.storage.files import RunLockedError, lock_run_dir, unlock_run_dir

    run_dir = Path(run_dir)
    if not trust:
        raise CheckpointRefused(
            f"{run_dir}: converting a pickled checkpoint loads it, which runs any code its "
            f"files hold; do it only for a folder you trust, with `{CONVERT} {run_dir}`")
    spec = run_dir / "spec.yaml"
    if not spec.is_file():
        raise CheckpointRefused(f"{spec} not found; give the directory of an asa run "
                                "(the one holding spec.yaml and checkpoint/)")
    try:
        took = lock_run_dir(run_dir)
    except RunLockedError as exc:
        raise CheckpointRefused(str(exc)) from None
    try:
        return _convert(run_dir, spec, log)
    finally:
        if took is not False:
            unlock_run_dir(run_dir)


def _legacy_sources(run_dir: Path) -> list[tuple[Path, Path]]:
    """(source, target) of each checkpoint to convert: a legacy ``checkpoint*`` folder, or its
    ``.pickled`` original when a conversion stopped between its two renames."""
    from asa_plugin.run.checkpoints import CHECKPOINT

    found = []
    for name in (CHECKPOINT, CHECKPOINT + ".tmp", CHECKPOINT + ".old"):
        target, original = run_dir / name, run_dir / f"{name}.pickled"
        if target.is_dir() and is_legacy(target):
            if name.endswith(".tmp") and not (target / COMPLETE).exists():
                continue  # an incomplete checkpoint: never resumed from
            found.append((target, target))
        elif not target.exists() and original.is_dir() and is_legacy(original):
            found.append((original, target))
    return found


def _convert(run_dir: Path, spec_path: Path, log: Callable[[str], None]) -> list[Path]:
    import pickle

    from asa_plugin.contracts.protocols import optional_member
    from asa_plugin.run.checkpoints import RunnerState
    from asa_plugin.run.logs import LOG_RECORD
    from asa_plugin.run.prepare import _build_run
    from asa_plugin.spec.models import load_spec

    sources = _legacy_sources(run_dir)
    if not sources:
        log(f"{run_dir}: no pickled checkpoint to convert")
        return []
    spec, _ = load_spec(spec_path)
    run = _build_run(spec, run_dir, spec_path, show_progress=False)
    log(f"{run_dir}: loading {len(sources)} pickled checkpoint(s); this runs any code they hold")
    converted = []
    for index, (source, target) in enumerate(sources):
        if index:
            run._rebuild_components()  # a fresh adapter for each checkpoint
        with open(source / LEGACY_RUNNER_STATE, "rb") as f:
            state = pickle.load(f)  # the user trusts this folder (--trust)
        if not isinstance(state, RunnerState):
            raise CheckpointRefused(f"{source / LEGACY_RUNNER_STATE}: holds a "
                                    f"{type(state).__name__}, not a RunnerState")
        adapter_dir = source / "adapter"
        tmp = run_dir / f".{target.name}.converting"
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
        if pickled_files(adapter_dir):
            load_pickled = optional_member(run.adapter, "load_pickled", "HRLAdapter")
            if load_pickled is None:
                shutil.rmtree(tmp, ignore_errors=True)
                raise CheckpointRefused(
                    f"{adapter_dir}: the adapter {spec.adapter.kind!r} wrote pickled files and "
                    "has no load_pickled(directory) to read them, so this checkpoint cannot be "
                    "converted; resume it with the version of the adapter that wrote it")
            load_pickled(adapter_dir)
            run.adapter.save(tmp / "adapter")
        else:  # the adapter's own files are safe already: only the runner's state was pickled
            shutil.copytree(adapter_dir, tmp / "adapter")
        write_runner_state(tmp / RUNNER_STATE, state)
        logs = None
        if (source / LOG_RECORD).exists():
            for name in (*LOGS, LOG_RECORD):
                shutil.copyfile(source / name, tmp / name)
            logs = json.loads((source / LOG_RECORD).read_text())
        write_record(tmp, run_dir, state.next_iteration, logs)
        original = run_dir / f"{target.name}.pickled"
        if source == target:
            shutil.rmtree(original, ignore_errors=True)
            os.replace(target, original)
        os.replace(tmp, target)
        log(f"{target}: converted (iteration {state.next_iteration}); the pickled original is "
            f"kept in {original}: delete it once the run resumes as expected")
        converted.append(target)
    return converted
