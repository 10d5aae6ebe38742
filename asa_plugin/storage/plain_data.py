"""What plain data is, and writing it: the tags of the JSON structure, the :func:`checkpointable` mark a class or function needs to be saved, and the encoder that turns nested state into JSON plus arrays, raising :class:`NotPlainData` (naming where the value sits) for anything else. :mod:`asa_plugin.storage.plain_state` is the interface."""

from __future__ import annotations

import base64
import math
import sys
import types
from typing import Any

from asa_plugin.errors import AsaError

TAG = "__t"


MARK = "__asa_checkpointable__"


JSON_ENTRY = "state.json"  # the structure inside a state .npz


#: arrays up to this size go into the JSON structure (base64) even when a state has a .npz:
#: an .npz entry costs a zip member and a header each, which made a batch of ~20,000 small
#: per-step arrays (HiPPO's last batch) take ~2 s to write instead of ~0.3 s
INLINE_BYTES = 1024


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
        if self.arrays is not None and (value.nbytes > INLINE_BYTES or value.dtype.kind == "V"):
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
                               "only if it is marked with @asa_plugin.storage.plain_data.checkpointable")
        if isinstance(value, types.FunctionType):
            if value.__dict__.get(MARK):
                return {TAG: "function", "path": _path_of(value)}
            raise NotPlainData(f"{where} is the function {_path_of(value)}, which a state may "
                               "name only if it is a module-level function marked with "
                               "@asa_plugin.storage.plain_data.checkpointable")
        if is_checkpointable(kind):
            return self._object(value, where)
        raise NotPlainData(
            f"{where} is a {kind.__name__} ({kind.__module__}.{kind.__qualname__}), which cannot "
            "be saved without pickle: mark its class (or function) with "
            "@asa_plugin.storage.plain_data.checkpointable, with a state of plain data (numbers, "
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
