"""Preparing and resuming a run behind ``asa run``: ``--set`` overrides parsed (:func:`parse_budget_overrides`), the spec loaded and checked, the run folder chosen, locked and started over or resumed with only the changes a resume may make (:func:`prepare_run`), the components built (:func:`build_run`)."""

from __future__ import annotations

import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

from asa_plugin.contracts.optional import Closable
from asa_plugin.run.checkpoints import (
    RESUMABLE_CHANGES,
    RUNNER_STATE,
    checkpoint_candidates,
    read_runner_state,
)
from asa_plugin.run.failures import BuildError, RunError
from asa_plugin.run.folder import CHECKPOINTS, clear_for_restart
from asa_plugin.run.loop import Run
from asa_plugin.storage.files import (
    RunLockedError,
    atomic_write_text,
    lock_run_dir,
    unlock_run_dir,
)

BUDGET_KEYS = ("iterations", "steps_per_iteration")


# ---------------------------------------------------------------------- entry points
def parse_budget_overrides(items: list[str] | None) -> dict[str, Any]:
    """``["iterations=5", "skill_training.iterations=2"]`` -> nested override dict.

    ``iterations`` and ``steps_per_iteration`` address ``budget``; any other key addresses the
    spec field of that (dotted) path, e.g. ``checkpoint_every=5`` or ``adapter.num_envs=8``.
    """
    import yaml

    overrides: dict[str, Any] = {}
    for item in items or []:
        if "=" not in item:
            raise RunError(f"--set {item!r}: expected KEY=VALUE, e.g. --set iterations=20")
        key, raw = item.split("=", 1)
        path = key.strip().split(".")
        if not all(part.strip() for part in path):
            raise RunError(f"--set {item!r}: {key!r} is not a field path (e.g. adapter.num_envs)")
        if len(path) == 1 and path[0] in BUDGET_KEYS:
            path = ["budget", path[0]]
        node = overrides
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise RunError(f"--set {item!r}: {part!r} was given a value already")
        try:
            node[path[-1]] = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            problem = getattr(exc, "problem", None) or str(exc).splitlines()[0]
            raise RunError(f"--set {item!r}: the value {raw!r} is not valid YAML ({problem}); "
                           "quote lists and mappings in full, e.g. --set 'decision_rule."
                           "iterations=[10, 40]'") from None
    return overrides


def _flat_keys(overrides: dict, prefix: str = "") -> list[str]:
    keys = []
    for key, value in overrides.items():
        path = f"{prefix}{key}"
        keys += _flat_keys(value, path + ".") if isinstance(value, dict) else [path]
    return keys


def _iterations_done(out_dir: Path) -> int | None:
    """Iterations done according to the newest readable checkpoint (None: none readable)."""
    for path in checkpoint_candidates(out_dir):
        try:  # JSON (a pickled runner state is not read: the resume refuses it)
            return int(read_runner_state(path / RUNNER_STATE).next_iteration)
        except Exception:  # noqa: BLE001, S112 - damaged: the resume itself reports it
            continue
    return None


def _check_resume_overrides(out_dir: Path, overrides: list[dict]) -> None:
    """Refuse, before anything is loaded, a change a resumed run cannot honour."""
    changed = [key for layer in overrides for key in _flat_keys(layer)]
    refused = [key for key in changed if key not in RESUMABLE_CHANGES]
    if refused:
        raise RunError(
            f"--resume {out_dir}: {', '.join(refused)} cannot change when a run is resumed (it "
            "would no longer be the run that was started); only "
            f"{' and '.join(RESUMABLE_CHANGES)} can. Start a new run (another --out) to use "
            "other settings"
        )


def prepare_run(
    spec_path: str | Path | None,
    *,
    seed: int | None = None,
    out: str | None = None,
    budget: list[str] | None = None,
    resume: str | None = None,
    show_progress: bool = True,
    overrides: list[dict] | None = None,
) -> Run:
    """Load and validate the spec, choose the run directory, and build the :class:`Run`.

    ``budget`` are ``KEY=VALUE`` items (``asa run --set``), ``overrides`` layers of nested
    overrides applied before them (an experiment's). New runs write the resolved spec to
    ``DIR/spec.yaml`` only after the spec validated and the components were built, so a bad
    spec leaves nothing behind.
    """
    from asa_plugin.spec.models import dump_resolved, load_spec, resolve_output_dir

    layers = list(overrides or [])
    cli = parse_budget_overrides(budget)
    if seed is not None:
        cli["seed"] = seed
    layers.append(cli)
    overrides = [layer for layer in layers if layer]
    if resume:
        out_dir = Path(resume)
        resolved = out_dir / "spec.yaml"
        if not out_dir.is_dir():  # not locked: the lock would create the folder
            raise RunError(f"--resume {out_dir}: {resolved} not found; is this an asa run directory?")
        with _run_lock(out_dir):  # before reading: a live run may be writing the folder
            if not resolved.exists():
                raise RunError(f"--resume {out_dir}: {resolved} not found; is this an asa run "
                               "directory?")
            _check_resume_overrides(out_dir, overrides)
            spec, _ = load_spec(resolved, overrides=overrides or None)
            done = _iterations_done(out_dir)
            if done is not None and spec.budget.iterations < done:
                raise RunError(
                    f"--resume {out_dir}: budget.iterations {spec.budget.iterations} is below the "
                    f"{done} iterations the run has done; a budget can only be extended"
                )
            run = _build_run(spec, out_dir, resolved, show_progress)
            if overrides:  # a longer budget is part of the run from now on (a later resume keeps it)
                atomic_write_text(resolved, dump_resolved(spec))
        return run
    if spec_path is None:
        raise RunError("asa run needs a SPEC.yaml (or --resume DIR)")
    spec, _ = load_spec(spec_path, overrides=overrides or None)
    out_dir = resolve_output_dir(spec, out)
    run = _build_run(spec, out_dir, spec_path, show_progress)  # reads nothing of out_dir
    with _run_lock(out_dir):  # before reading or writing it: a live run may be writing there
        if checkpoint_candidates(out_dir) or any((out_dir / name).exists() for name in CHECKPOINTS):
            raise RunError(
                f"{out_dir} already holds a run; continue it with `asa run --resume {out_dir}`, "
                "or pick another directory with --out"
            )
        removed = clear_for_restart(out_dir)  # a run stopped before its first checkpoint
        if removed and show_progress:
            print(f"{out_dir}: starting over the run stopped there before its first checkpoint "
                  f"(removed the {len(removed)} files it wrote)", file=sys.stderr, flush=True)
        atomic_write_text(out_dir / "spec.yaml", dump_resolved(spec))
    return run


@contextmanager
def _run_lock(out_dir: Path) -> Iterator[None]:
    """Take ``out_dir``'s run lock (:class:`RunError` when a live process holds it); the block
    runs holding it. On success it stays held for :meth:`Run.run`, which releases it at the end;
    if the block raises, a lock this call took is released."""
    try:
        took = lock_run_dir(out_dir)
    except RunLockedError as exc:
        raise RunError(str(exc)) from None
    try:
        yield
    except BaseException:
        if took:
            unlock_run_dir(out_dir)
        raise


def check_run_spec(path: str | Path, overrides: list[dict] | None = None,
                   where: str | None = None) -> Any:
    """Validate a run spec and build its components (what ``asa validate`` does for a run
    spec): every problem a run would meet before its first iteration, as :class:`SpecError`
    lines. Nothing is written. Returns the validated spec."""
    import tempfile

    from asa_plugin.spec.models import load_spec

    spec, _ = load_spec(path, overrides=overrides or None)
    with tempfile.TemporaryDirectory() as tmp:
        run = _build_run(spec, Path(tmp) / "run", path, show_progress=False)
        if isinstance(run.adapter, Closable):
            run.adapter.close()
    return spec


def _build_run(spec: Any, out_dir: Path, spec_path: str | Path, show_progress: bool) -> Run:
    """``Run(...)``; a section that cannot be built is reported as ``file:LINE section: ...``."""
    from asa_plugin.spec.models import SpecError, section_line

    try:
        return Run(spec, out_dir, show_progress=show_progress)
    except BuildError as exc:
        line = section_line(spec_path, exc.section)
        raise SpecError([f"{spec_path}:{line} {exc}"]) from None
