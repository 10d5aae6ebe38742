"""What a run writes in its folder, and starting a run over that stopped before its first
checkpoint.

A run killed before it wrote its first checkpoint leaves ``spec.yaml``, the first rows of
``metrics.csv`` and ``events.jsonl``, ``provenance.json``, TensorBoard logs and perhaps a
``checkpoint.tmp`` being written: nothing to resume from. Run again with the same command
(``asa run SPEC --out DIR``, or ``asa experiment``), it starts over: :func:`clear_for_restart`
removes those files, and only those. The names a run writes are a fixed list
(:data:`RUN_FILES`, :data:`TENSORBOARD`, :data:`PARTIAL_CHECKPOINT`); any other entry, and any
symbolic link, was not written by the package, so the folder is refused with a message naming
them and nothing is removed. Links are never followed: an entry is removed as the entry it is
(``unlink``), never through it.

The caller holds the folder's lock (:func:`asa_plugin.storage.files.lock_run_dir`), so no live run's
files are removed, and has checked that the folder holds no checkpoint (a run with one is
resumed, never started over). Plain Python.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

from asa_plugin.errors import AsaError

#: the files a run writes at the top of its folder: the resolved spec, its logs, where its code
#: came from, its time split and plots (the runner), ``DONE`` (``asa experiment``, once the run
#: finished)
RUN_FILES = frozenset({
    "spec.yaml", "metrics.csv", "events.jsonl", "provenance.json", "timings.json", "curve.png",
    "visitation.png", "DONE",
})
#: the run lock's file (:func:`asa_plugin.storage.files.lock_run_dir`): kept, the caller holds it
LOCK = ".lock"
#: the TensorBoard folder: its ``events.out.tfevents.*`` files only
TENSORBOARD = "tensorboard"
#: a checkpoint being written (``Run.save_checkpoint``): the package's own folder, removed whole
#: (as the next checkpoint would remove it)
PARTIAL_CHECKPOINT = "checkpoint.tmp"
#: complete checkpoints: a folder with one of these holds a run to resume, never to start over
CHECKPOINTS = ("checkpoint", "checkpoint.old")

_TENSORBOARD_FILE = re.compile(r"events\.out\.tfevents\.[A-Za-z0-9_.-]+")
#: ``atomic_path``'s temporary file of ``NAME`` (``.NAME.PID.tmp``), left by a kill mid-write
_TEMPORARY = re.compile(r"\.(?P<name>.+)\.\d+\.tmp")


class RunFolderError(AsaError, RuntimeError):
    """A run folder holds something the package did not write; nothing was removed."""


def _file(entry: os.DirEntry) -> bool:
    return entry.is_file(follow_symlinks=False)


def _written_file(entry: os.DirEntry) -> bool:
    """``entry`` is a regular file whose name a run writes (or its temporary file)."""
    if not _file(entry):
        return False
    temporary = _TEMPORARY.fullmatch(entry.name)
    return entry.name in RUN_FILES or bool(temporary and temporary["name"] in RUN_FILES)


def leftovers(out_dir: str | Path) -> tuple[list[Path], list[str]]:
    """What a run stopped before its first checkpoint left in ``out_dir``: (the paths to
    remove, files and the ``checkpoint.tmp`` folder; the entries the package did not write,
    relative to ``out_dir``). Symbolic links are never followed and always count as not
    written."""
    out_dir = Path(out_dir)
    remove: list[Path] = []
    foreign: list[str] = []
    if not out_dir.is_dir():
        return remove, foreign
    with os.scandir(out_dir) as entries:
        for entry in sorted(entries, key=lambda e: e.name):
            name = entry.name
            if name == LOCK and _file(entry):
                continue
            if entry.is_symlink():
                foreign.append(f"{name} (a symbolic link)")
            elif _written_file(entry) or (name == PARTIAL_CHECKPOINT
                                          and entry.is_dir(follow_symlinks=False)):
                remove.append(Path(entry.path))
            elif name == TENSORBOARD and entry.is_dir(follow_symlinks=False):
                with os.scandir(entry.path) as logs:
                    for log in sorted(logs, key=lambda e: e.name):
                        if _file(log) and _TENSORBOARD_FILE.fullmatch(log.name):
                            remove.append(Path(log.path))
                        else:
                            foreign.append(f"{name}/{log.name}")
                remove.append(Path(entry.path))  # the folder, once empty
            else:
                foreign.append(name + ("/" if entry.is_dir(follow_symlinks=False) else ""))
    return remove, foreign


def clear_for_restart(out_dir: str | Path) -> list[Path]:
    """Remove what a run stopped before its first checkpoint left in ``out_dir`` (see the
    module's docstring); returns what was removed. :class:`RunFolderError` naming the entries
    the package did not write, removing nothing, when there are any."""
    out_dir = Path(out_dir)
    remove, foreign = leftovers(out_dir)
    if foreign:
        shown = ", ".join(foreign[:8]) + (f" and {len(foreign) - 8} more" if len(foreign) > 8
                                          else "")
        raise RunFolderError(
            f"{out_dir} holds files asa-plugin did not write ({shown}); a run starts only in an "
            "empty folder or one holding what a run wrote before its first checkpoint (which is "
            "then removed). Nothing was removed: move those files elsewhere, or choose another "
            "folder (--out DIR)")
    for path in remove:  # files first, then their folders (sorted: a folder before its files)
        if path.name == PARTIAL_CHECKPOINT:
            shutil.rmtree(path)  # refuses a link; removes links inside as links
        elif path.name != TENSORBOARD:
            path.unlink()
    for path in remove:
        if path.name == TENSORBOARD:
            path.rmdir()  # empty now; fails rather than removes anything else
    return remove
