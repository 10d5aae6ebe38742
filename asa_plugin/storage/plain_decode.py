"""Reading plain data back without running code from the file: only what the format names is built (arrays, numbers, generators, tensors, gymnasium spaces, instances of classes marked checkpointable, restored like a pickle would but never by calling what the file chooses)."""

from __future__ import annotations

import base64
import importlib
import math
import sys
import types
from typing import Any

from asa_plugin.storage.plain_data import (
    _PLAIN,
    BIT_GENERATORS,
    LIBRARY_CLASS_MODULES,
    MARK,
    TAG,
    StateError,
    is_checkpointable,
)

#: where the modules of asa-plugin's own checkpointable classes and functions were before the
#: core was laid out in subpackages, and where they are now: a checkpoint written before names
#: the old module, and still loads
MOVED_MODULES = {
    "asa_plugin.records": "asa_plugin.contracts.records",
    "asa_plugin.normalization": "asa_plugin.training.normalization",
    "asa_plugin.skill_training": "asa_plugin.training.sb3",
    "asa_plugin.stop_functions": "asa_plugin.training.stop_functions",
}


def _resolve(path: str, what: str) -> Any:
    """The class or function ``module:qualname`` names, from an imported module (asa_plugin's
    own modules are imported); never a dunder or a local name."""
    module_name, _, qualname = str(path).partition(":")
    module_name = MOVED_MODULES.get(module_name, module_name)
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
                             "class marked with @asa_plugin.storage.plain_data.checkpointable")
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
