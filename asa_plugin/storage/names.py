"""Names that become file or folder names, and paths that must stay inside their root.

A spec's ``name``, an experiment's ``name``, its condition names, figure names and metric names
all end up in paths the package writes (``runs/NAME/seedS``, ``OUTPUT/runs/CONDITION/seedS``,
``OUTPUT/FIGURE_METRIC.png``). A name with a ``/``, a ``..`` or an absolute path would write,
and a start-over would delete, outside the folder the user chose; so every such name is
restricted to :data:`NAME_PATTERN`, and every path built from one is checked to lie inside its
root (:func:`inside`) before anything is written there. Plain Python: the spec and experiment
models import it.
"""

from __future__ import annotations

import os
import re
from pathlib import Path

from asa_plugin.errors import AsaError

#: what a name that becomes a file or folder name may hold: letters, digits, ``_``, ``.``, ``-``
NAME_PATTERN = re.compile(r"[A-Za-z0-9_.-]+")
#: the longest such name: file systems allow 255 bytes per path component, and a name is part
#: of longer components (``<figure>_<metric>.png``)
MAX_NAME_LENGTH = 100


class PathEscapeError(AsaError, ValueError):
    """A path built from a name lies outside the folder it belongs in, or goes through a
    symbolic link where the package writes only real folders."""


def name_problem(name: object) -> str | None:
    """Why ``name`` cannot become a file or folder name, or None when it can."""
    if not isinstance(name, str):
        return f"a name must be a string, not {type(name).__name__}"
    if not name:
        return "the name is empty; give one of letters, digits, '_', '.' and '-'"
    if name in (".", ".."):
        return (f"{name!r} is not a name (it is the folder itself or its parent); give one of "
                "letters, digits, '_', '.' and '-', e.g. 'asa'")
    if len(name) > MAX_NAME_LENGTH:
        return f"{name[:20]!r}... is {len(name)} characters long; at most {MAX_NAME_LENGTH}"
    if not NAME_PATTERN.fullmatch(name):
        bad = sorted({c for c in name if not NAME_PATTERN.fullmatch(c)})
        return (f"{name!r} holds {' '.join(repr(c) for c in bad)}: it names a file or folder, so "
                "it may hold only letters, digits, '_', '.' and '-' (no '/', spaces or other "
                f"characters), e.g. {safe_name(name)!r}")
    return None


def safe_name(name: str) -> str:
    """``name`` with each run of characters a name may not hold replaced by ``_``, without
    leading or trailing dots and underscores (a suggestion: ``../../x`` -> ``x``)."""
    cleaned = re.sub(r"[^A-Za-z0-9_.-]+", "_", name).strip("._") or "run"
    return cleaned[:MAX_NAME_LENGTH]


def check_name(name: str) -> str:
    """``name`` if it can become a file or folder name; else ValueError saying why (what a
    pydantic validator raises, reported as ``file:LINE field: message``)."""
    problem = name_problem(name)
    if problem is not None:
        raise ValueError(problem)
    return name


def inside(root: str | Path, path: str | Path, what: str) -> Path:
    """``path``, after checking that it lies inside ``root`` once both are resolved (symbolic
    links followed, ``..`` removed); else :class:`PathEscapeError` naming ``what`` (e.g.
    ``condition 'asa'``). ``root`` need not exist yet."""
    root, path = Path(root), Path(path)
    resolved_root = root.resolve()
    resolved = path.resolve()
    if resolved != resolved_root and resolved_root not in resolved.parents:
        raise PathEscapeError(
            f"{what}: {path} lies outside {root} (it resolves to {resolved}); names of files "
            "and folders the package writes may hold only letters, digits, '_', '.' and '-'"
        )
    return path


def no_links_below(root: str | Path, path: str | Path, what: str) -> Path:
    """``path``, after checking that no folder or file from ``root`` (exclusive) down to
    ``path`` (inclusive) is a symbolic link: the package creates those itself, so a link there
    was planted, and writing or deleting through it would reach whatever it points to.
    :class:`PathEscapeError` names the link. ``root`` itself may be a link (the user's choice)."""
    root, path = Path(root), Path(path)
    try:
        parts = path.relative_to(root).parts  # lexically: the caller builds path from root
    except ValueError:
        raise PathEscapeError(f"{what}: {path} is not a path below {root}") from None
    current = root
    for part in parts:
        current = current / part
        if os.path.islink(current):
            raise PathEscapeError(
                f"{what}: {current} is a symbolic link (to {os.readlink(current)}); the package "
                "writes its run folders itself and does not write or delete through links. "
                "Remove the link (the folder it points to is left as it is), or move that "
                "folder here"
            )
    return inside(root, path, what)  # no link, but a '..' could still lead out


def checked_name(name: str, what: str) -> str:
    """``name`` if it can become a file or folder name; else :class:`PathEscapeError` naming
    ``what`` (e.g. ``condition 'a b'``). For names that reach a path from a model built or
    changed in code, which no file's validation has seen."""
    problem = name_problem(name)
    if problem is not None:
        raise PathEscapeError(f"{what}: {problem}")
    return name


def name_in(root: str | Path, name: str, what: str, suffix: str = "") -> Path:
    """``root/NAME+suffix`` for a file the package writes, after checking ``name``
    (:func:`checked_name`) and that the path lies inside ``root`` once resolved (:func:`inside`:
    a link planted there would be written through); else :class:`PathEscapeError` naming
    ``what`` (e.g. ``figure 'main'``)."""
    return inside(root, Path(root) / f"{checked_name(name, what)}{suffix}", what)


def check_template(value: str, placeholders: tuple[str, ...]) -> str:
    """``value`` if it is a ``str.format`` template that uses only ``placeholders`` (e.g.
    ``runs/{name}/seed{seed}``), plain; else ValueError saying what to write instead (the
    message a pydantic validator reports as ``file:LINE field: message``)."""
    import string

    allowed = " and ".join("{" + p + "}" for p in placeholders)
    try:
        used = {f for _, f, _, _ in string.Formatter().parse(value) if f is not None}
    except ValueError as exc:
        raise ValueError(f"{value!r} is not a valid template ({exc}); write {allowed} or no "
                         "braces") from None
    unknown = sorted(used - set(placeholders))
    if unknown:
        verb = "is" if len(placeholders) == 1 else "are"
        raise ValueError(f"{value!r} uses {unknown}; only {allowed} {verb} filled in")
    try:  # a conversion or format spec a name cannot take, e.g. {name!x} or {name:d}
        value.format(**{p: p for p in placeholders})
    except (ValueError, TypeError) as exc:
        raise ValueError(f"{value!r} cannot be filled in ({exc}); write plain {allowed}"
                         ) from None
    return value
