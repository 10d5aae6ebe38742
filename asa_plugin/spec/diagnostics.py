"""Line-accurate diagnostics of a YAML spec: pydantic's errors as ``file:LINE path: message``.

:func:`spec_problems` turns the :class:`~pydantic.ValidationError` of a spec (validated by the
models of :mod:`asa_plugin.spec.models`) into one readable line per problem: the line of the field in
the file (:func:`node_at`), its dotted path without pydantic's union tags, and a message that
names the known kinds or fields with a "did you mean". Duplicate keys, which YAML loaders
silently collapse, are reported too (:func:`duplicate_keys`).
"""

from __future__ import annotations

import re
import types
from typing import Annotated, Any, ForwardRef, Union, get_args, get_origin

import yaml
from pydantic import BaseModel, ValidationError

from asa_plugin.plugins.registry import Registry, did_you_mean
from asa_plugin.plugins.roles import default_kinds, strategy_fields

#: spec field -> registry role (the strategy sections of a spec), from the role table
STRATEGY_FIELDS: dict[str, str] = strategy_fields()

#: role -> kind used when the section is left out (None: the section is required, or another
#: role's registration names its kind: the adapter's comes from the env suite), from the table
DEFAULT_KINDS: dict[str, str | None] = default_kinds()


# ---- YAML with line numbers ----------------------------------------------------------------


def node_at(root: yaml.Node | None, path: list[Any]) -> tuple[int, bool]:
    """1-based line of ``path`` in the node tree, and whether the whole path was found.

    For a missing path the line of the deepest existing key is returned.
    """
    if root is None:
        return 1, False
    line = root.start_mark.line + 1
    node: yaml.Node = root
    for part in path:
        if isinstance(node, yaml.MappingNode):
            match = next((kv for kv in node.value if kv[0].value == str(part)), None)
            if match is None:
                return line, False
            key, node = match
            line = key.start_mark.line + 1
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int):
            if part >= len(node.value):
                return line, False
            node = node.value[part]
            line = node.start_mark.line + 1
        else:
            return line, False
    return line, True


#: the most values a spec or experiment file may expand to (aliases counted as often as used)
MAX_NODES = 10_000


def too_large(root: yaml.Node | None, limit: int = MAX_NODES) -> bool:
    """Whether the node tree expands (through anchors and aliases) to more than ``limit`` nodes:
    a "billion laughs" document is refused before anything walks it."""
    if root is None:
        return False
    stack, seen = [root], 0
    while stack:
        node = stack.pop()
        seen += 1
        if seen > limit:
            return True
        if isinstance(node, yaml.MappingNode):
            for key, value in node.value:
                stack += (key, value)
        elif isinstance(node, yaml.SequenceNode):
            stack += node.value
    return False


def duplicate_keys(node: yaml.Node, path: list[Any], out: list[tuple[int, str, str]]) -> None:
    if isinstance(node, yaml.MappingNode):
        seen: dict[str, int] = {}
        for key, value in node.value:
            line = key.start_mark.line + 1
            if key.value in seen:
                out.append((line, dotted(path + [key.value]),
                            f"duplicate key (first at line {seen[key.value]}); keep only one"))
            else:
                seen[key.value] = line
            duplicate_keys(value, path + [key.value], out)
    elif isinstance(node, yaml.SequenceNode):
        for i, item in enumerate(node.value):
            duplicate_keys(item, path + [i], out)


def dotted(path: list[Any]) -> str:
    return ".".join(str(p) for p in path) or "(top level)"


# ---- pydantic errors -> spec problems ------------------------------------------------------


def _unwrap(tp: Any, nested: dict[str, Any]) -> list[Any]:
    """The member types of an annotation (through Annotated / Union / Optional, and the
    forward references of nested specs, ``nested``: name -> the role's union)."""
    if isinstance(tp, (str, ForwardRef)):
        name = tp if isinstance(tp, str) else tp.__forward_arg__
        return _unwrap(nested[name], nested) if name in nested else [tp]
    origin = get_origin(tp)
    if origin is Annotated:
        return _unwrap(get_args(tp)[0], nested)
    if origin is Union or origin is types.UnionType:
        return [m for a in get_args(tp) for m in _unwrap(a, nested)]
    return [tp]


def _model_at(model: type[BaseModel], loc: tuple) -> type[BaseModel] | None:
    """The model that owns field ``loc[-1]``, walking pydantic's error location."""
    nested = model._asa_nested  # an AsaSpec model (asa_plugin.spec.models.SpecBase)
    current: list[Any] = [model]
    for part in loc[:-1]:
        nxt: list[Any] = []
        for tp in current:
            if isinstance(tp, type) and issubclass(tp, BaseModel):
                if part in tp.model_fields:
                    nxt += _unwrap(tp.model_fields[part].annotation, nested)
                elif "kind" in tp.model_fields and part in _kinds(tp):
                    nxt.append(tp)  # the discriminator tag of a union member
            elif get_origin(tp) in (list, tuple) and isinstance(part, int):
                nxt += _unwrap(get_args(tp)[0], nested)
        current = [t for t in nxt if t is not type(None)]
        if not current:
            return None
    models = [t for t in current if isinstance(t, type) and issubclass(t, BaseModel)]
    return models[0] if len(models) == 1 else None


def _kinds(model: type[BaseModel]) -> tuple:
    return get_args(model.model_fields["kind"].annotation)


def _raw_path(raw: Any, loc: tuple) -> list[Any]:
    """Pydantic's location without the discriminator tags: the path in the YAML file."""
    path: list[Any] = []
    node = raw
    for part in loc:
        if isinstance(node, dict):
            if part in node:
                path.append(part)
                node = node[part]
            elif part == node.get("kind"):
                continue  # tag of the chosen union member, not a key of the file
            else:
                path.append(part)
                node = None
        elif isinstance(node, list) and isinstance(part, int) and part < len(node):
            path.append(part)
            node = node[part]
        else:
            path.append(part)
            node = None
    return path


def _role_of(path: list[Any], registry: Registry) -> str:
    fields = {role.spec_field: role.name for role in registry.roles}
    return fields.get(str(path[0]), str(path[0])) if path else "spec"


def _short(value: Any) -> str:
    text = repr(value)
    return text if len(text) <= 60 else text[:57] + "..."


def _message(error: dict, path: list[Any], raw: Any, spec_model: type[BaseModel],
             registry: Registry) -> tuple[list[Any], str | None]:
    """A readable message for one pydantic error, and the path it belongs to (None: the error
    follows from another one, which is reported)."""
    kind = error["type"]
    loc = tuple(error["loc"])
    role = _role_of(path, registry)
    records = {record.name: record for record in registry.roles}
    known = registry.names(role) if role in records else []
    known_text = ", ".join(known) or "none registered"
    if kind == "union_tag_invalid" or (kind == "literal_error" and path[-1:] == ["kind"]):
        tag = error.get("ctx", {}).get("tag", error.get("input"))
        kind_path = path if path[-1:] == ["kind"] else path + ["kind"]
        return kind_path, (f"unknown {role} kind {tag!r}{did_you_mean(tag, known)} "
                           f"(known: {known_text})")
    if kind == "union_tag_not_found" or (kind == "missing" and path[-1:] == ["kind"]):
        section = path[:-1] if path[-1:] == ["kind"] else path
        return section, f"missing 'kind'; you must name one of: {known_text}"
    if kind == "extra_forbidden":
        owner = _model_at(spec_model, loc)
        allowed = sorted(owner.model_fields, key=lambda f: f != "kind") if owner else []
        hint = did_you_mean(path[-1], allowed)
        return path, f"unknown field {path[-1]!r}{hint} (allowed: {', '.join(allowed)})"
    if kind == "missing":
        if len(path) == 1 and role in records and not known:
            skipped = [f"{u.what}: {u.reason}" for u in registry.unavailable if u.role == role]
            why = f" ({'; '.join(skipped)})" if skipped else ""
            return path, f"no {role} strategy is registered{why}; install a plugin that adds one"
        if len(path) == 1 and role in records and records[role].default_from is not None:
            return path, _no_default_from(records[role], raw, registry, known)
        if len(path) == 1 and role in records:
            default = records[role].default_kind
            note = ""
            if default and default not in known:
                skipped = [u.reason for u in registry.unavailable if u.role == role
                           and u.what.rsplit(".", 1)[-1] in (default, f"{default}s")]
                note = f" (the default {default!r} is unavailable" + (
                    f": {skipped[0]})" if skipped else ")")
            return path, (f"missing required section{note}; you must add e.g. "
                          f"{path[0]}: {{kind: {known[0]}}}")
        return path, "missing required field"
    if len(path) == 1 and role in records and not known:
        return path, f"no {role} strategy is registered; install a plugin that adds one"
    if kind in ("model_type", "model_attributes_type", "dict_type"):
        return path, f"must be a mapping (key: value lines), not {_short(error.get('input'))}"
    if kind in ("value_error", "assertion_error"):
        return path, re.sub(r"^(Value|Assertion) error, ", "", error["msg"])
    return path, f"{error['msg']} (got {_short(error.get('input'))})"


def _no_default_from(role: Any, raw: Any, registry: Registry, known: list[str]) -> str | None:
    """Why a section whose default another role's registration gives is missing (the env
    suite names no default adapter), and what to write; None when the other role's kind is
    itself wrong (that error is reported)."""
    other, option = role.default_from
    field = registry.role(other).spec_field
    section = raw.get(field) if isinstance(raw, dict) else None
    kind = section.get("kind") if isinstance(section, dict) else None
    example = f"{role.spec_field}: {{kind: {known[0]}}}" if known else f"{role.spec_field}: {{kind: ...}}"
    if kind not in registry.names(other):
        return None
    return (f"missing required section ({other} {kind!r} names no {option} in its "
            f"registration); you must add e.g. {example}")


#: pydantic's location parts naming a member of a union (``int``, ``literal['skill_cap']``)
_UNION_TAG = re.compile(r"^(int|float|str|bool|none|list\[.*\]|dict\[.*\]|literal\[.*\]|"
                        r"function-\w+\[.*\]|tagged-union\[.*\])$")


def _join_alternatives(messages: list[str]) -> str:
    """``Input should be a valid integer (got 'x')`` + ``Input should be 'a' (got 'x')`` ->
    ``Input should be a valid integer or 'a' (got 'x')``."""
    got = ""
    wants = []
    for text in messages:
        match = re.match(r"^Input should be (.*?)( \(got .*\))?$", text)
        if not match:
            return "; or ".join(dict.fromkeys(messages))
        wants.append(match.group(1))
        got = match.group(2) or got
    return "Input should be " + " or ".join(dict.fromkeys(wants)) + got


def spec_problems(exc: ValidationError, raw: dict, root: yaml.Node | None, file: str,
              overridden: set[tuple], spec_model: type[BaseModel],
              registry: Registry) -> list[tuple[int, str]]:
    out: list[tuple[int, str]] = []
    merged: dict[tuple, list[str]] = {}  # one line per field, the union members' messages joined
    for error in exc.errors(include_url=False):
        path = _raw_path(raw, tuple(error["loc"]))
        while len(path) > 1 and isinstance(path[-1], str) and _UNION_TAG.match(path[-1]):
            path = path[:-1]  # pydantic's name of a union member, not a key of the file
        path, message = _message(error, path, raw, spec_model, registry)
        if message is None:
            continue
        named = re.match(r"^(\w+)\.(\w+) ", message) if not path else None
        if named and isinstance(raw.get(named[1]), dict) and named[2] in raw[named[1]]:
            path = [named[1], named[2]]  # a check across sections, at the field it names
            message = message[len(named[0]):]
        if tuple(path) in merged:
            merged[tuple(path)].append(message)
            continue
        merged[tuple(path)] = [message]
    for path_key, messages in merged.items():
        path = list(path_key)
        message = messages[0] if len(messages) == 1 else _join_alternatives(messages)
        if any(tuple(path[: len(o)]) == o for o in overridden):
            out.append((0, f"{file} (override) {dotted(path)}: {message}"))
            continue
        line, _ = node_at(root, path)
        out.append((line, f"{file}:{line} {dotted(path)}: {message}"))
    return out
