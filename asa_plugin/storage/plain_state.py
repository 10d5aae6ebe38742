"""State written as plain data, read back without running any code from the file.

A checkpoint must not be able to execute code when it is read: people share run folders
(results, checkpoints, bug reports), and a pickle (``pickle``, ``torch.load(weights_only=False)``,
Stable-Baselines3's zip) runs whatever its author put in it. This module writes nested Python
state (an adapter's sampler state, its generators, its added skills) as

* JSON for the structure: numbers, strings, lists and dicts as themselves, and a tagged object
  (``{"__t": ...}``) for tuples, non-finite floats, numpy scalars and dtypes, generators, and
  objects of the classes marked :func:`checkpointable`;
* numpy arrays in a ``.npz`` read with ``allow_pickle=False`` (:func:`write_state` /
  :func:`read_state`; arrays of at most ``INLINE_BYTES`` bytes inline in its JSON, one zip
  member each would cost more than the data), or inline as base64 bytes in a JSON text
  (:func:`dumps` / :func:`loads`).

Reading only builds what the format names: arrays, numbers, numpy and torch generators, torch
tensors, gymnasium spaces, and instances of classes marked checkpointable, restored like a
pickle would (``__setstate__``, or the ``__dict__`` from ``__getstate__``) but never by calling
anything the file chooses. A class or function is looked up by its module and name among the
modules already imported (``asa_plugin``'s own modules are imported when named), and must carry
the :func:`checkpointable` mark (classes: inherited by subclasses); classes of torch, SB3 and
gymnasium may be named too (e.g. an SB3 policy's ``activation_fn``), as values only.

Saving something else (a lambda, an open file, an object of an unmarked class) raises
:class:`NotPlainData` at save time, naming where it sits (``added_skills[0].stop_function.fn``)
and its type. Networks are written with :func:`write_weights` (``torch.save`` of plain state
dicts) and read with :func:`read_weights` (``torch.load(weights_only=True)``).
"""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

from asa_plugin.storage.plain_data import (
    JSON_ENTRY,
    NotPlainData,
    StateError,
    _Encoder,
)
from asa_plugin.storage.plain_decode import _Decoder

# ---------------------------------------------------------------------- writing


# ---------------------------------------------------------------------- reading


# ---------------------------------------------------------------------- files


def dumps(value: Any, what: str = "state") -> str:
    """``value`` as JSON text, arrays inline (raises :class:`NotPlainData` naming ``what``)."""
    return json.dumps(_Encoder(None).encode(value, what), allow_nan=False, indent=1) + "\n"


def loads(text: str) -> Any:
    """What :func:`dumps` wrote."""
    return _Decoder(None).decode(json.loads(text))


def write_state(path: str | Path, value: Any, what: str = "state") -> None:
    """Write ``value`` to ``path`` (a ``.npz``: the arrays, and the JSON structure as its
    ``state.json`` entry) through a temporary file and a rename. Raises :class:`NotPlainData`
    (nothing written) when a part of ``value`` cannot be saved without pickle; its message
    starts with ``what`` and the part (``what.added_skills[0]``)."""
    import numpy as np

    from asa_plugin.storage.files import atomic_path

    arrays: dict[str, Any] = {}
    encoder = _Encoder(arrays)
    tree = json.dumps(encoder.encode(value, what), allow_nan=False).encode()
    entries = {JSON_ENTRY: np.frombuffer(tree, dtype=np.uint8), **arrays}
    with atomic_path(path) as tmp, open(tmp, "wb") as f:  # a file object: no ".npz" appended
        np.savez(f, **entries)


def read_state(path: str | Path) -> Any:
    """What :func:`write_state` wrote; reads arrays with ``allow_pickle=False`` and builds only
    what the format allows (see the module docstring)."""
    import numpy as np

    with np.load(path, allow_pickle=False) as archive:
        if not isinstance(archive, np.lib.npyio.NpzFile) or JSON_ENTRY not in archive.files:
            raise StateError(f"{path}: not a state file (no {JSON_ENTRY} entry)")
        tree = json.loads(bytes(archive[JSON_ENTRY]).decode("utf-8"))
        return _Decoder(archive).decode(tree)


def write_weights(path: str | Path, state: dict[str, Any]) -> None:
    """``torch.save`` of ``state`` (state dicts: tensors, numbers, strings, lists, dicts) through
    a temporary file and a rename; :func:`read_weights` reads it without running code."""
    import torch

    from asa_plugin.storage.files import atomic_path

    with atomic_path(path) as tmp:
        buffer = io.BytesIO()
        torch.save(state, buffer)
        try:  # a value weights_only cannot read back would fail every resume: refuse it now
            torch.load(io.BytesIO(buffer.getvalue()), weights_only=True, map_location="cpu")
        except Exception as exc:  # noqa: BLE001 - the unpickler's refusal names the type
            raise NotPlainData(f"{path}: the weights hold a value torch.load(weights_only=True) "
                               f"refuses ({exc}); save tensors and plain state dicts only"
                               ) from None
        tmp.write_bytes(buffer.getvalue())


def read_weights(path: str | Path) -> Any:
    """``torch.load(path, weights_only=True)`` on the CPU: tensors and plain containers only."""
    import torch

    return torch.load(path, weights_only=True, map_location="cpu")
