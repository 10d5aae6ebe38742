"""What code a run ran on: ``provenance.json`` in every run folder.

A result is only comparable with another if both ran on the same code. Each time a run starts
or resumes, :func:`record_provenance` appends one *segment* to ``DIR/provenance.json``: the
iteration it started from, the package version, the git commit of the source tree the package
was imported from (with ``dirty: true`` when that tree's code differs from the commit: a
modified or untracked file under ``asa_plugin/``, ``adapters/``, ``envs/`` or
``pyproject.toml``), and the versions of the libraries that decide what is computed (torch,
stable-baselines3, sb3-contrib, gymnasium, MuJoCo, numpy, numba). An installed wheel has no
git tree: its ``commit`` is ``None`` unless ``ASA_SOURCE_COMMIT`` names it.

:func:`run_commits` reads the commits back for ``asa experiment``'s aggregate, which names each
condition's commit(s) in ``summary.md`` and marks comparisons whose sides differ.
"""

from __future__ import annotations

import json
import os
import platform
import subprocess
from datetime import datetime, timezone
from importlib import metadata
from pathlib import Path
from typing import Any

from asa_plugin.storage.files import atomic_write_text

PROVENANCE = "provenance.json"

#: distributions whose versions decide what a run computes
LIBRARIES = ("torch", "stable-baselines3", "sb3-contrib", "gymnasium", "mujoco", "numpy",
             "numba", "pydantic")

#: the parts of the source tree that are code (results/, docs/ and tests/ do not make a run dirty)
CODE_PATHS = ("asa_plugin", "adapters", "envs", "pyproject.toml")


def _version(distribution: str) -> str | None:
    try:
        return metadata.version(distribution)
    except metadata.PackageNotFoundError:
        return None


def _git(root: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(["git", "-C", str(root), *args], capture_output=True, text=True,
                              timeout=20, check=False)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout.strip() if done.returncode == 0 else None


def source_root() -> Path:
    """The folder holding the imported ``asa_plugin`` package's source tree."""
    import asa_plugin

    return Path(asa_plugin.__file__).resolve().parent.parent


def code_provenance() -> dict[str, Any]:
    """Package version, git commit and dirtiness of the code, library versions, Python."""
    root = source_root()
    commit = None
    dirty = None
    if (root / ".git").exists():
        commit = _git(root, "rev-parse", "HEAD")
        if commit is not None:
            status = _git(root, "status", "--porcelain", "--", *CODE_PATHS)
            dirty = None if status is None else bool(status)
    if commit is None and os.environ.get("ASA_SOURCE_COMMIT"):
        commit = os.environ["ASA_SOURCE_COMMIT"]
    return {
        "package_version": _version("asa-plugin"),
        "commit": commit,
        "dirty": dirty,
        "source": str(root),
        "python": platform.python_version(),
        "libraries": {name: _version(name) for name in LIBRARIES},
    }


def read_provenance(run_dir: str | Path) -> list[dict[str, Any]]:
    """The segments of ``run_dir/provenance.json`` (``[]`` when the run predates the file or
    the file is unreadable: provenance is a record, never a reason to stop a run)."""
    path = Path(run_dir) / PROVENANCE
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return []
    segments = data.get("segments") if isinstance(data, dict) else None
    return [s for s in segments if isinstance(s, dict)] if isinstance(segments, list) else []


def record_provenance(run_dir: str | Path, from_iteration: int) -> dict[str, Any]:
    """Append this process's segment (starting at ``from_iteration``) to ``provenance.json``,
    atomically; segments of iterations at or after ``from_iteration`` that an earlier process
    recorded are dropped (those iterations are being run again). Returns the segment."""
    run_dir = Path(run_dir)
    segment = {"from_iteration": int(from_iteration),
               "started": datetime.now(timezone.utc).isoformat(timespec="seconds"),
               **code_provenance()}
    kept = [s for s in read_provenance(run_dir)
            if isinstance(s.get("from_iteration"), int) and s["from_iteration"] < from_iteration]
    atomic_write_text(run_dir / PROVENANCE,
                      json.dumps({"segments": [*kept, segment]}, indent=2) + "\n")
    return segment


def run_commits(run_dir: str | Path) -> list[str]:
    """The distinct commits a run ran on, in order (a dirty tree marked ``+dirty``, an unknown
    commit ``unknown``); ``[]`` when the run has no provenance record."""
    commits: list[str] = []
    for segment in read_provenance(run_dir):
        commit = segment.get("commit")
        label = (str(commit)[:7] if commit else "unknown") + ("+dirty" if segment.get("dirty")
                                                             else "")
        if label not in commits:
            commits.append(label)
    return commits
