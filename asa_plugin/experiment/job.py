"""One run of an experiment, the job every backend runs: ``run_job`` starts or resumes one condition x seed in its run folder, locked, and returns its status; ``exit_on_sigterm`` turns SIGTERM into SystemExit in a scheduler, so that its workers are stopped, not orphaned."""

from __future__ import annotations

import signal
from pathlib import Path
from typing import Any

from asa_plugin.experiment.grid import run_dir_problem


def run_job(args: tuple) -> tuple[str, int, str]:
    """Worker: run (or resume) one condition x seed. Returns (condition, seed, status).

    A run with a checkpoint is resumed; one without is started, or started over when it was
    stopped before its first checkpoint (``prepare_run`` removes only the files a run writes).
    """
    spec_path, overrides, run_dir, condition, seed = args
    problem = run_dir_problem(run_dir)
    if problem is not None:  # before the lock, which would create folders through the link
        return condition, seed, f"failed: {problem}"
    import torch

    torch.set_num_threads(1)
    from asa_plugin.run.checkpoints import checkpoint_candidates
    from asa_plugin.run.prepare import prepare_run
    from asa_plugin.storage.files import RunLockedError, lock_run_dir, unlock_run_dir

    run_dir = Path(run_dir)
    try:
        lock_run_dir(run_dir)  # before touching its files: one writer per run directory
    except RunLockedError as exc:
        return condition, seed, f"failed: {exc}"
    try:
        if checkpoint_candidates(run_dir):
            prepare_run(None, resume=str(run_dir), show_progress=False).run(resume=True)
        else:
            prepare_run(spec_path, out=str(run_dir), overrides=overrides,
                        show_progress=False).run()
        (run_dir / "DONE").write_text("finished\n")
        return condition, seed, "done"
    except Exception as exc:  # noqa: BLE001  (reported; the other runs go on)
        return condition, seed, f"failed: {type(exc).__name__}: {exc}"
    finally:
        unlock_run_dir(run_dir)


def exit_on_sigterm() -> Any:
    """Turn SIGTERM into SystemExit (so the workers are terminated, not orphaned).

    Returns the previous handler, or None where no handler can be set (not the main thread).
    """
    def handler(signum: int, frame: Any) -> None:
        raise SystemExit(128 + signum)

    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:
        return None
