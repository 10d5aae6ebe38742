"""State written as plain data, read back without running any code from the file.

A checkpoint must not be able to execute code when it is read: people share run folders
(results, checkpoints, bug reports), and a pickle (``pickle``, ``torch.load(weights_only=False)``,
Stable-Baselines3's zip) runs whatever its author put in it. This module writes nested Python
state (an adapter's sampler state, its generators, its added skills) as

* JSON for the structure: numbers, strings, lists and dicts as themselves, and a tagged object
  (``{"__t": ...}``) for tuples, non-finite floats, numpy scalars and dtypes, generators, and
  objects of the classes marked :func:`checkpointable`;
* numpy arrays in a ``.npz`` read with ``allow_pickle=False`` (:func:`write_state` /
  :func:`read_state`), or inline as base64 bytes in a JSON text (:func:`dumps` / :func:`loads`).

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

import base64
import importlib
import io
import json
import math
import sys
import types
from pathlib import Path
from typing import Any

from asa_plugin.errors import AsaError

TAG = "__t"
MARK = "__asa_checkpointable__"
JSON_ENTRY = "state.json"  # the structure inside a state .npz

#: modules whose classes a state may name as values (never instantiated by the reader)
LIBRARY_CLASS_MODULES = ("torch.", "stable_baselines3.", "sb3_contrib.", "gymnasium.spaces.")
#: numpy bit generators a state may hold
BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")

_PLAIN = (str, int, bool, type(None))


class NotPlainData(AsaError, TypeError):
    """A value cannot be written without pickle; the message names where it is and its type."""


class StateError(AsaError, ValueError):
    """A state file names something it may not (an unmarked class, an unknown tag)."""


def checkpointable(obj: Any) -> Any:
    """Mark a class (and its subclasses) or a module-level function as allowed in a state
    written by :func:`write_state`: its instances are saved by ``__getstate__`` (by default
    their ``__dict__``) and restored with ``__setstate__`` (by default into ``__dict__``)
    without calling ``__init__``; their state must itself be plain data. Returns ``obj``, so it
    is used as a decorator::

        @checkpointable
        class MySkill: ...
    """
    setattr(obj, MARK, True)
    return obj


def is_checkpointable(obj: Any) -> bool:
    return bool(getattr(obj, MARK, False))


# ---------------------------------------------------------------------- writing


def _path_of(obj: Any) -> str:
    return f"{obj.__module__}:{obj.__qualname__}"


class _Encoder:
    def __init__(self, arrays: dict[str, Any] | None):
        self.arrays = arrays  # None: arrays inline (base64)
        self.refs: dict[int, int] = {}
        self.keep: list[Any] = []  # objects whose ids are in refs stay alive

    def _ref(self, obj: Any) -> tuple[int, bool]:
        key = id(obj)
        if key in self.refs:
            return self.refs[key], True
        self.refs[key] = len(self.refs)
        self.keep.append(obj)
        return self.refs[key], False

    def array(self, value: Any, where: str) -> dict[str, Any]:
        import numpy as np

        if type(value) is not np.ndarray:
            raise NotPlainData(f"{where} is a {type(value).__name__} (an ndarray subclass), which "
                               "cannot be saved without pickle; store np.asarray(value)")
        if value.dtype.hasobject:
            raise NotPlainData(f"{where} is a numpy array of Python objects (dtype object), "
                               "which cannot be saved without pickle; store numbers, or a list")
        if self.arrays is not None:
            key = f"a{len(self.arrays)}"
            self.arrays[key] = value
            return {TAG: "array", "key": key}
        if value.dtype.kind == "V":
            raise NotPlainData(f"{where} is a structured numpy array, which this JSON state "
                               "cannot hold; store its fields as separate arrays")
        data = np.ascontiguousarray(value)
        return {TAG: "array", "dtype": data.dtype.str, "shape": list(data.shape),
                "b64": base64.b64encode(data.tobytes()).decode("ascii")}

    def encode(self, value: Any, where: str) -> Any:
        kind = type(value)
        if kind in _PLAIN:
            return value
        if kind is float:
            return value if math.isfinite(value) else {TAG: "float", "value": repr(value)}
        if kind is list:
            return [self.encode(v, f"{where}[{i}]") for i, v in enumerate(value)]
        if kind is tuple:
            return {TAG: "tuple", "items": [self.encode(v, f"{where}[{i}]")
                                            for i, v in enumerate(value)]}
        if kind is dict:
            if all(type(k) is str for k in value) and TAG not in value:
                return {k: self.encode(v, f"{where}.{k}" if where else k)
                        for k, v in value.items()}
            return {TAG: "dict", "items": [[self.encode(k, f"{where} key {k!r}"),
                                            self.encode(v, f"{where}[{k!r}]")]
                                           for k, v in value.items()]}
        if kind in (set, frozenset):
            return {TAG: kind.__name__, "items": [self.encode(v, f"{where} item")
                                                  for v in value]}
        if kind is bytes:
            return {TAG: "bytes", "b64": base64.b64encode(value).decode("ascii")}
        numpy = sys.modules.get("numpy")
        if numpy is not None:
            found = self._numpy(value, where, numpy)
            if found is not None:
                return found
        torch = sys.modules.get("torch")
        if torch is not None:
            found = self._torch(value, where, torch)
            if found is not None:
                return found
        spaces = sys.modules.get("gymnasium.spaces")
        if spaces is not None and isinstance(value, spaces.Space):
            return self._space(value, where, spaces)
        if kind.__name__ == "deque" and kind.__module__ == "collections":
            return {TAG: "deque", "maxlen": value.maxlen,
                    "items": [self.encode(v, f"{where}[{i}]") for i, v in enumerate(value)]}
        if isinstance(value, type):
            if is_checkpointable(value) or (value.__module__ + ".").startswith(
                    LIBRARY_CLASS_MODULES):
                return {TAG: "class", "path": _path_of(value)}
            raise NotPlainData(f"{where} is the class {_path_of(value)}, which a state may name "
                               "only if it is marked with @asa_plugin.storage.plain_state.checkpointable")
        if isinstance(value, types.FunctionType):
            if value.__dict__.get(MARK):
                return {TAG: "function", "path": _path_of(value)}
            raise NotPlainData(f"{where} is the function {_path_of(value)}, which a state may "
                               "name only if it is a module-level function marked with "
                               "@asa_plugin.storage.plain_state.checkpointable")
        if is_checkpointable(kind):
            return self._object(value, where)
        raise NotPlainData(
            f"{where} is a {kind.__name__} ({kind.__module__}.{kind.__qualname__}), which cannot "
            "be saved without pickle: mark its class (or function) with "
            "@asa_plugin.storage.plain_state.checkpointable, with a state of plain data (numbers, "
            "strings, lists, dicts, numpy arrays, generators, other checkpointable objects)"
        )

    def _object(self, value: Any, where: str) -> dict[str, Any]:
        ref, seen = self._ref(value)
        if seen:
            return {TAG: "ref", "ref": ref}
        state = value.__getstate__()
        return {TAG: "object", "class": _path_of(type(value)), "ref": ref,
                "state": self.encode(state, where)}

    def _numpy(self, value: Any, where: str, np: Any) -> Any:
        if isinstance(value, np.ndarray):
            return self.array(value, where)
        if isinstance(value, np.generic):
            if value.dtype.hasobject or value.dtype.kind == "V":
                raise NotPlainData(f"{where} is a numpy {value.dtype} scalar, which cannot be "
                                   "saved without pickle")
            return {TAG: "scalar", "dtype": value.dtype.str,
                    "b64": base64.b64encode(value.tobytes()).decode("ascii")}
        if isinstance(value, np.dtype):
            if value.hasobject or value.kind == "V":
                raise NotPlainData(f"{where} is the numpy dtype {value}, which a state cannot name")
            return {TAG: "dtype", "dtype": value.str}
        if isinstance(value, type) and issubclass(value, np.generic):
            return {TAG: "scalar_type", "dtype": np.dtype(value).str}
        if isinstance(value, np.random.Generator):
            ref, seen = self._ref(value)
            if seen:
                return {TAG: "ref", "ref": ref}
            bit_generator = type(value.bit_generator).__name__
            if bit_generator not in BIT_GENERATORS:
                raise NotPlainData(f"{where} is a Generator over a {bit_generator}, which this "
                                   f"state cannot hold (known: {', '.join(BIT_GENERATORS)})")
            return {TAG: "generator", "ref": ref, "bit_generator": bit_generator,
                    "state": self.encode(value.bit_generator.state, f"{where}.state")}
        if isinstance(value, np.random.RandomState):
            ref, seen = self._ref(value)
            if seen:
                return {TAG: "ref", "ref": ref}
            return {TAG: "random_state", "ref": ref,
                    "state": self.encode(value.get_state(legacy=False), f"{where}.state")}
        return None

    def _torch(self, value: Any, where: str, torch: Any) -> Any:
        if isinstance(value, torch.Tensor):
            tensor = value.detach().cpu()
            try:
                array = tensor.numpy()
            except TypeError:
                raise NotPlainData(f"{where} is a torch {tensor.dtype} tensor, which numpy cannot "
                                   "hold; store it with write_weights") from None
            return {TAG: "tensor", "dtype": str(tensor.dtype).removeprefix("torch."),
                    "parameter": isinstance(value, torch.nn.Parameter),
                    "requires_grad": bool(value.requires_grad),
                    "array": self.array(array.copy(), where)}
        if isinstance(value, torch.Generator):
            ref, seen = self._ref(value)
            if seen:
                return {TAG: "ref", "ref": ref}
            if value.device.type != "cpu":
                raise NotPlainData(f"{where} is a torch generator on {value.device}; only CPU "
                                   "generators are saved")
            return {TAG: "torch_generator", "ref": ref,
                    "state": self.array(value.get_state().numpy().copy(), f"{where}.state")}
        if isinstance(value, torch.dtype):
            return {TAG: "torch_dtype", "name": str(value).removeprefix("torch.")}
        return None

    def _space(self, value: Any, where: str, spaces: Any) -> dict[str, Any]:
        kind = type(value)
        if kind is spaces.Discrete:
            return {TAG: "space", "kind": "Discrete", "n": int(value.n), "start": int(value.start)}
        if kind is spaces.Box:
            return {TAG: "space", "kind": "Box", "low": self.array(value.low, f"{where}.low"),
                    "high": self.array(value.high, f"{where}.high"),
                    "dtype": value.dtype.str}
        if kind is spaces.MultiDiscrete:
            return {TAG: "space", "kind": "MultiDiscrete",
                    "nvec": self.array(value.nvec, f"{where}.nvec"), "dtype": value.dtype.str,
                    "start": self.array(value.start, f"{where}.start")}
        if kind is spaces.MultiBinary:
            return {TAG: "space", "kind": "MultiBinary", "n": self.encode(value.n, where)}
        raise NotPlainData(f"{where} is a gymnasium {kind.__name__} space, which a state cannot "
                           "hold (Discrete, Box, MultiDiscrete and MultiBinary can)")


# ---------------------------------------------------------------------- reading


def _resolve(path: str, what: str) -> Any:
    """The class or function ``module:qualname`` names, from an imported module (asa_plugin's
    own modules are imported); never a dunder or a local name."""
    module_name, _, qualname = str(path).partition(":")
    parts = qualname.split(".")
    if not module_name or not qualname or any(not p or p.startswith("_") and p.endswith("_")
                                              or p == "<locals>" for p in parts):
        raise StateError(f"{what} {path!r} is not a module:name reference")
    module = sys.modules.get(module_name)
    if module is None and (module_name == "asa_plugin" or module_name.startswith("asa_plugin.")):
        module = importlib.import_module(module_name)
    if module is None:
        raise StateError(f"the state names {what} {path}, whose module {module_name} is not "
                         "imported: import the plugin that defines it before loading")
    obj = module
    for part in parts:
        obj = getattr(obj, part, None)
        if obj is None:
            raise StateError(f"the state names {what} {path}, which does not exist")
    return obj


class _Decoder:
    def __init__(self, arrays: Any):
        self.arrays = arrays  # the npz (None: inline arrays only)
        self.refs: dict[int, Any] = {}

    def array(self, item: Any) -> Any:
        import numpy as np

        if not isinstance(item, dict) or item.get(TAG) != "array":
            raise StateError(f"expected an array, found {type(item).__name__}")
        if "key" in item:
            if self.arrays is None:
                raise StateError("an array refers to a .npz entry, but this state has none")
            return self.arrays[str(item["key"])]
        dtype = np.dtype(str(item["dtype"]))
        if dtype.hasobject:
            raise StateError("an inline array of Python objects")
        shape = tuple(int(n) for n in item["shape"])
        data = base64.b64decode(item["b64"], validate=True)
        return np.frombuffer(data, dtype=dtype).reshape(shape).copy()

    def decode(self, item: Any) -> Any:
        kind = type(item)
        if kind in _PLAIN or kind is float:
            return item
        if kind is list:
            return [self.decode(v) for v in item]
        if kind is not dict:
            raise StateError(f"unexpected {kind.__name__} in a state")
        tag = item.get(TAG)
        if tag is None:
            return {k: self.decode(v) for k, v in item.items()}
        if tag == "float":
            value = float(item["value"])
            if math.isfinite(value):
                raise StateError("a tagged float must be nan or an infinity")
            return value
        if tag == "tuple":
            return tuple(self.decode(v) for v in item["items"])
        if tag == "dict":
            return {self.decode(k): self.decode(v) for k, v in item["items"]}
        if tag in ("set", "frozenset"):
            values = (self.decode(v) for v in item["items"])
            return set(values) if tag == "set" else frozenset(values)
        if tag == "bytes":
            return base64.b64decode(item["b64"], validate=True)
        if tag == "deque":
            from collections import deque

            maxlen = item["maxlen"]
            return deque((self.decode(v) for v in item["items"]),
                         maxlen=None if maxlen is None else int(maxlen))
        if tag == "ref":
            ref = item["ref"]
            if ref not in self.refs:
                raise StateError(f"reference {ref!r} to an object not read yet")
            return self.refs[ref]
        if tag == "array":
            return self.array(item)
        if tag in ("scalar", "dtype", "scalar_type", "generator", "random_state"):
            return self._numpy(tag, item)
        if tag in ("tensor", "torch_generator", "torch_dtype"):
            return self._torch(tag, item)
        if tag == "space":
            return self._space(item)
        if tag == "class":
            cls = _resolve(item["path"], "the class")
            if not isinstance(cls, type) or not (
                    is_checkpointable(cls)
                    or (cls.__module__ + ".").startswith(LIBRARY_CLASS_MODULES)):
                raise StateError(f"the state names {item['path']}, which is not a class marked "
                                 "checkpointable (nor one of torch, SB3 or gymnasium)")
            return cls
        if tag == "function":
            fn = _resolve(item["path"], "the function")
            if not isinstance(fn, types.FunctionType) or not fn.__dict__.get(MARK):
                raise StateError(f"the state names the function {item['path']}, which is not "
                                 "marked checkpointable")
            return fn
        if tag == "object":
            return self._object(item)
        raise StateError(f"unknown tag {tag!r} in a state")

    def _object(self, item: dict[str, Any]) -> Any:
        cls = _resolve(item["class"], "the class")
        if not isinstance(cls, type) or not is_checkpointable(cls):
            raise StateError(f"the state holds an object of {item['class']}, which is not a "
                             "class marked with @asa_plugin.storage.plain_state.checkpointable")
        obj = cls.__new__(cls)
        self.refs[item["ref"]] = obj
        state = self.decode(item["state"])
        setstate = getattr(obj, "__setstate__", None)
        if setstate is not None:
            setstate(state)
            return obj
        if isinstance(state, tuple) and len(state) == 2:  # (__dict__ or None, __slots__ values)
            state, slots = state
            for name, value in (slots or {}).items():
                setattr(obj, name, value)
        if state:
            if not isinstance(state, dict) or not all(type(k) is str for k in state):
                raise StateError(f"the state of a {item['class']} is not a dict of attributes")
            obj.__dict__.update(state)
        return obj

    def _numpy(self, tag: str, item: dict[str, Any]) -> Any:
        import numpy as np

        if tag == "scalar":
            dtype = np.dtype(str(item["dtype"]))
            if dtype.hasobject or dtype.kind == "V":
                raise StateError(f"a numpy scalar of dtype {dtype}")
            return np.frombuffer(base64.b64decode(item["b64"], validate=True), dtype=dtype)[0]
        if tag in ("dtype", "scalar_type"):
            dtype = np.dtype(str(item["dtype"]))
            if dtype.hasobject or dtype.kind == "V":
                raise StateError(f"the numpy dtype {dtype}")
            return dtype if tag == "dtype" else dtype.type
        if tag == "generator":
            name = item["bit_generator"]
            if name not in BIT_GENERATORS:
                raise StateError(f"unknown bit generator {name!r}")
            generator = np.random.Generator(getattr(np.random, name)())
            self.refs[item["ref"]] = generator
            generator.bit_generator.state = self.decode(item["state"])
            return generator
        random_state = np.random.RandomState()
        self.refs[item["ref"]] = random_state
        random_state.set_state(self.decode(item["state"]))
        return random_state

    def _torch(self, tag: str, item: dict[str, Any]) -> Any:
        import torch

        if tag == "torch_dtype":
            dtype = getattr(torch, str(item["name"]), None)
            if not isinstance(dtype, torch.dtype):
                raise StateError(f"unknown torch dtype {item['name']!r}")
            return dtype
        if tag == "torch_generator":
            generator = torch.Generator()
            self.refs[item["ref"]] = generator
            generator.set_state(torch.from_numpy(self.array(item["state"]).copy()))
            return generator
        dtype = getattr(torch, str(item["dtype"]), None)
        if not isinstance(dtype, torch.dtype):
            raise StateError(f"unknown torch dtype {item['dtype']!r}")
        tensor = torch.from_numpy(self.array(item["array"]).copy()).to(dtype)
        if item.get("parameter"):
            return torch.nn.Parameter(tensor, requires_grad=bool(item.get("requires_grad")))
        return tensor.requires_grad_(bool(item.get("requires_grad")))

    def _space(self, item: dict[str, Any]) -> Any:
        import numpy as np
        from gymnasium import spaces

        kind = item["kind"]
        if kind == "Discrete":
            return spaces.Discrete(int(item["n"]), start=int(item["start"]))
        if kind == "Box":
            return spaces.Box(self.array(item["low"]), self.array(item["high"]),
                              dtype=np.dtype(str(item["dtype"])))
        if kind == "MultiDiscrete":
            return spaces.MultiDiscrete(self.array(item["nvec"]),
                                        dtype=np.dtype(str(item["dtype"])),
                                        start=self.array(item["start"]))
        if kind == "MultiBinary":
            return spaces.MultiBinary(self.decode(item["n"]))
        raise StateError(f"unknown space {kind!r}")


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
