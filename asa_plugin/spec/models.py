"""The YAML run spec: pydantic models built from the registry, and line-accurate diagnostics.

A spec names one strategy per role with ``kind`` and its parameters::

    name: coin_gatherer_asa
    env: {kind: asa/CoinGatherer-v0}
    budget: {iterations: 300, steps_per_iteration: 5000}
    detector: {kind: trie, min_count: 10}

:func:`build_spec_model` turns every registered strategy into a model ``{kind: Literal[name],
**params}`` (``extra="forbid"``) and each strategy field of :class:`AsaSpec` into a
discriminated union over ``kind``, so third-party strategies validate exactly like built-ins.

Defaults (the paper's set-up; used when a section is left out):

* ``adapter``: the env suite's default adapter (``default_adapter=`` of its registration; the
  bundled suites name ``options``, the state-terminated options agent with a TRPO high level),
  also when the section is written without ``kind``;
* ``detector: {kind: trie}``: subsequences of length 2..5, ``min_count`` 10, ``min_f_score`` 2;
* ``decision_rule: {kind: f_score_jump}``: add a skill when the best f-score jumps by 1.5x;
* ``reward: {kind: hypercube}``: eps 0.1 in the batch-normalised state space;
* ``skill_training: {kind: sb3}``: TRPO;
* ``integrator: {kind: start_obs_avg}``: the new output unit warm-started from the old units
  the policy prefers at the candidate's start observations, so the new skill starts out as
  likely there as the skills it replaces;
* ``stop_function: {kind: end_region}``: end region reached (eps 0.1) or ``t_max`` 150 steps;
* ``budget.steps_per_iteration``: 5000 high-level steps per iteration.

``env``, ``name`` and ``budget.iterations`` have no default. A section that is written must
name its ``kind``.

:func:`load_spec` reads a file and raises :class:`SpecError` with one
``file:LINE path.to.field: message`` line per problem (made by :mod:`asa_plugin.spec.diagnostics`).
"""

from __future__ import annotations

import copy
import re
import weakref
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, Union

import yaml
from pydantic import (
    AfterValidator,
    BaseModel,
    Field,
    PrivateAttr,
    ValidationError,
    create_model,
    field_validator,
    model_validator,
)

from asa_plugin.errors import AsaError
from asa_plugin.plugins.registry import Registration, Registry, get_registry
from asa_plugin.plugins.roles import Role, in_spec_order
from asa_plugin.spec.diagnostics import (
    MAX_NODES,
    duplicate_keys,
    spec_problems,
    too_large,
)
from asa_plugin.spec.sections import (  # noqa: F401  (re-exported: the spec's sections)
    MAX_INT,
    Budget,
    ReferenceSkill,
    RetireUnused,
    SkillGoal,
    _Strict,
)
from asa_plugin.spec.types import STEP_LIMIT, T_MAX_REFERENCE, marked_fields
from asa_plugin.storage.names import check_name, check_template, inside, name_in


class SpecError(AsaError, ValueError):
    """A spec is invalid. ``problems`` holds one ``file:LINE path: message`` line each."""

    def __init__(self, problems: list[str]) -> None:
        self.problems = list(problems)
        super().__init__("\n".join(self.problems))


def resolve_output_dir(spec: Any, out: str | None = None) -> Path:
    """The run directory: ``out`` if given, else the spec's ``output_dir`` with ``{name}`` and
    ``{seed}`` filled in, checked to lie inside the folder the template names before its first
    ``{`` (``runs`` of ``runs/{name}``): the name is checked when the file is loaded, this holds
    for a spec built or changed in code too, and for a planted symbolic link."""
    if out:
        return Path(out)
    template = spec.output_dir
    root = Path(template.split("{", 1)[0] + "x").parent  # "runs/{name}" -> runs, "{name}" -> .
    if "{name}" in template:
        name_in(root, spec.name, f"name {spec.name!r}")
    return inside(root, Path(template.format(name=spec.name, seed=spec.seed)),
                  f"output_dir {template!r} with name {spec.name!r}")


class SpecBase(_Strict):
    """Base of the generated ``AsaSpec`` model."""

    #: the registry the model was built from, and the forward reference -> union the nested
    #: specs of each role validate with (what the diagnostics walk an error's location through)
    _asa_registry: ClassVar[Any] = None
    _asa_nested: ClassVar[dict[str, Any]] = {}
    #: (section, field) -> what the file wrote where validation filled in a reference
    #: (``max_duration: t_max``): the resolved spec is written with the reference kept
    _references: dict[tuple[str, str], Any] = PrivateAttr(default_factory=dict)

    @model_validator(mode="before")
    @classmethod
    def _defaults_from_other_roles(cls, data: Any) -> Any:
        return cls.with_default_kinds(data)

    @classmethod
    def with_default_kinds(cls, data: Any) -> Any:
        """``data`` (a copy) where a role whose default kind another role's registration gives
        (the adapter: the env suite's ``default_adapter``) has it, when its section is left
        out or names no kind (what the model validates, and the diagnostics walk)."""
        registry = cls._asa_registry
        if not isinstance(data, dict) or registry is None:
            return data
        data = dict(data)  # the caller's mapping stays as written (diagnostics read it)
        for role in registry.roles:
            section = data.get(role.spec_field)
            if role.default_from is None or not (section is None or (
                    isinstance(section, dict) and "kind" not in section)):
                continue
            kind = registry.default_kind(role.name, data)
            if kind is not None:
                data[role.spec_field] = {"kind": kind, **(section or {})}
        return data

    @model_validator(mode="after")
    def _resolve_t_max(self) -> SpecBase:
        """Every ``t_max`` of a :data:`~asa_plugin.spec.types.StopFunctionStepLimit` field
        becomes the stop function's step limit (an int, or ``skill_cap`` for the host)."""
        for section in type(self).model_fields:
            value = getattr(self, section)
            if not isinstance(value, BaseModel) or section == "stop_function":
                continue
            update = {}
            for name in marked_fields(value, T_MAX_REFERENCE):
                if getattr(value, name) != "t_max":
                    continue
                stop = self.stop_function  # a section: every variant model has its kind
                limits = marked_fields(stop, STEP_LIMIT) if isinstance(stop, BaseModel) else []
                if not limits:
                    raise ValueError(
                        f"{section}.{name} is 't_max', but stop_function {stop.kind!r} has no "
                        f"t_max; give {name} in primitive steps, or use a stop function with "
                        "t_max (end_region)")
                update[name] = getattr(stop, limits[0])
                self._references[(section, name)] = "t_max"
            if update:
                setattr(self, section, value.model_copy(update=update))
        return self

    @field_validator("output_dir", check_fields=False)
    @classmethod
    def _placeholders(cls, value: str) -> str:
        return check_template(value, ("name", "seed"))


# ---- building the models from the registry -------------------------------------------------


def _class_name(role: str, name: str) -> str:
    words = re.split(r"[^0-9A-Za-z]+", f"{role} {name}")
    return "".join(w[:1].upper() + w[1:] for w in words if w) + "Spec"


def _nested_ref(role: Role) -> str:
    """The forward reference a nested-spec field of ``role`` is annotated with (resolved to the
    role's union once every variant exists): ``StopFunctionSpec``."""
    return _class_name(role.name, "")


def _variant_model(role: Role, reg: Registration) -> type[BaseModel]:
    """``{kind: Literal[name], **params}`` for one registration, always ``extra="forbid"``;
    the role's nested-spec fields are lists of the role's own specs."""
    bases = (reg.params, _Strict) if reg.params is not None else (_Strict,)
    fields: dict[str, Any] = {
        "kind": (Literal[reg.name], Field(description=f"{reg.description} [{reg.source}]")),
    }
    for name in role.nested:
        if reg.params is not None and name in reg.params.model_fields:
            # same constraints and default as the plugin's field, but validated as specs
            info = copy.copy(reg.params.model_fields[name])
            fields[name] = (list[_nested_ref(role)], info)  # type: ignore[name-defined]
    return create_model(
        _class_name(role.name, reg.name),
        __base__=bases,
        __module__=__name__,
        __doc__=reg.description or None,
        **fields,
    )


def _union(variants: list[type[BaseModel]]) -> Any:
    if len(variants) == 1:
        return variants[0]
    return Annotated[Union[tuple(variants)], Field(discriminator="kind")]  # noqa: UP007


def _strategy_field(role: Role, union: Any, variants: dict[str, Any]) -> Any:
    description = (f"{role.name} strategy: {{kind: one of {', '.join(variants) or 'none'}, "
                   "...params}")
    if role.default_from is not None:
        description += (f"; left out or without kind: the {role.default_from[0]}'s "
                        f"{role.default_from[1]}")
    default_kind = role.default_kind
    if default_kind in variants:
        try:
            default = variants[default_kind].model_validate({"kind": default_kind})
        except ValidationError:  # its parameters have no defaults: the section is required
            default = None
        if default is not None:
            return (union, Field(default=default, description=description))
    return (union, Field(description=description))


def build_spec_model(registry: Registry) -> type[BaseModel]:
    """The ``AsaSpec`` model of every strategy in ``registry``."""
    fields: dict[str, Any] = {
        "name": (Annotated[str, AfterValidator(check_name)], Field(
            description="run name ({name} in output_dir; letters, digits, '_', '.' and '-')")),
        "seed": (int, Field(0, ge=0, le=2**32 - 1, description="seed of every RNG of the run")),
        "output_dir": (
            str,
            Field("runs/{name}", description="run directory; {name} and {seed} are filled in"),
        ),
        "checkpoint_every": (
            int,
            Field(10, ge=1, description="write the checkpoint every N iterations (and at the end)"),
        ),
        "skill_goal": (
            SkillGoal,
            Field(default_factory=SkillGoal, description="state dimensions of new skills' goals"),
        ),
    }
    nested: dict[str, Any] = {}
    for role in in_spec_order(registry.roles):
        if role.spec_field == "detector":
            fields["budget"] = (Budget, Field(description="training budget"))
        registrations = registry.registrations(role.name)
        variants = {reg.name: _variant_model(role, reg) for reg in registrations}
        if not variants:  # nothing registered: any value fails with an explanation
            fields[role.spec_field] = (dict[str, Any],
                                       Field(description=f"no {role.name} is registered"))
            continue
        union = _union(list(variants.values()))
        if role.nested:
            nested[_nested_ref(role)] = union
            for model in variants.values():
                model.model_rebuild(_types_namespace={_nested_ref(role): union})
        fields[role.spec_field] = _strategy_field(role, union, variants)
    fields["retire_unused"] = (
        RetireUnused | None,
        Field(None, description="retire added skills the high level stopped using, e.g. "
              "{iterations: 30, below_share: 0.01} or just 30; the adapter must offer "
              "retire_skill (null: never retire, the paper)"),
    )
    fields["reference_skill"] = (
        ReferenceSkill | None,
        Field(None, description="add a hand-made reference skill of the env suite instead"),
    )
    model = create_model("AsaSpec", __base__=SpecBase, __module__=__name__, **fields)
    model.__doc__ = "An asa-plugin run: env, HRL adapter, budget and one strategy per ASA role."
    model._asa_registry = registry
    model._asa_nested = nested
    return model


_models: weakref.WeakKeyDictionary[Registry, type[BaseModel]] = weakref.WeakKeyDictionary()


def get_spec_model(registry: Registry | None = None) -> type[BaseModel]:
    """``build_spec_model`` of ``registry`` (default: the current one), cached per registry."""
    registry = registry or get_registry()
    if registry not in _models:
        _models[registry] = build_spec_model(registry)
    return _models[registry]


# ---- overrides -----------------------------------------------------------------------------


def _apply_overrides(raw: dict, overrides: dict, prefix: tuple = ()) -> set[tuple]:
    """Merge ``overrides`` (nested dicts and/or dotted keys) into ``raw``; return their paths.

    A mapping merges into a mapping, except when it names a different ``kind`` (then it
    replaces the section, so parameters of the old kind do not leak into the new one).
    """
    touched: set[tuple] = set()
    for key, value in overrides.items():
        parts = str(key).split(".")
        node = raw
        for part in parts[:-1]:
            if not isinstance(node.get(part), dict):
                node[part] = {}
            node = node[part]
        last = parts[-1]
        path = prefix + tuple(parts)
        old = node.get(last)
        same_kind = not isinstance(value, dict) or value.get("kind", None) in (
            None, old.get("kind") if isinstance(old, dict) else None)
        if isinstance(value, dict) and isinstance(old, dict) and same_kind:
            touched |= _apply_overrides(old, value, path)
        else:
            node[last] = value
            touched.add(path)
    return touched


# ---- public API ----------------------------------------------------------------------------


def validate_spec(raw: Any, file: str = "<spec>", root: yaml.Node | None = None,
                  overridden: set[tuple] | None = None,
                  registry: Registry | None = None) -> BaseModel:
    """Validate an already parsed spec mapping; :class:`SpecError` lists every problem."""
    registry = registry or get_registry()
    if not isinstance(raw, dict):
        what = "an empty file" if raw is None else f"a {type(raw).__name__}"
        message = (f"{file}:1 (top level): the spec must be a mapping of fields "
                   f"(name, env, budget, detector, ...), not {what}")
        raise SpecError([message])
    spec_model = get_spec_model(registry)
    problems: list[tuple[int, str]] = []
    if root is not None:
        dups: list[tuple[int, str, str]] = []
        duplicate_keys(root, [], dups)
        problems += [(line, f"{file}:{line} {path}: {msg}") for line, path, msg in dups]
    try:
        spec = spec_model.model_validate(raw)
    except ValidationError as exc:
        problems += spec_problems(exc, spec_model.with_default_kinds(raw), root, file,
                                  overridden or set(), spec_model, registry)
        spec = None
    if problems:
        raise SpecError([text for _, text in sorted(problems, key=lambda p: p[0])])
    return spec


def load_spec(path: str | Path, overrides: dict | list[dict] | None = None,
              registry: Registry | None = None) -> tuple[BaseModel, dict]:
    """Read and validate a YAML spec.

    Args:
        path: the YAML file.
        overrides: values replacing the file's, as nested dicts (``{"budget": {"iterations":
            5}}``) or dotted keys (``{"budget.iterations": 5}``); or a list of such layers,
            applied in order (an experiment's, then its condition's, then the seed). A mapping
            merges into a mapping unless it names another ``kind``: then it replaces the section.
        registry: the registry to validate against (default: :func:`get_registry`).

    Returns:
        ``(spec, raw)``: the validated ``AsaSpec`` and the raw mapping (overrides applied).

    Raises:
        SpecError: the file is missing, is not valid YAML, or the spec is invalid; one line
            per problem, ``file:LINE path.to.field: message``.
    """
    file = str(path)
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        raise SpecError([f"{file}: no such file; check the path"]) from None
    except (IsADirectoryError, PermissionError, UnicodeDecodeError) as exc:
        raise SpecError([f"{file}: cannot read the spec: {exc}"]) from None
    try:
        root = yaml.compose(text, Loader=yaml.SafeLoader)
        if too_large(root):
            raise SpecError([(f"{file}:1: the YAML expands to more than {MAX_NODES} values "
                              "(through anchors and aliases?); a spec is a few dozen lines")])
        raw = yaml.safe_load(text)
    except yaml.MarkedYAMLError as exc:
        mark = exc.problem_mark or exc.context_mark
        line = mark.line + 1 if mark else 1
        column = f" (column {mark.column + 1})" if mark else ""
        problem = exc.problem or exc.context or "invalid YAML"
        raise SpecError([f"{file}:{line}{column}: YAML syntax error: {problem}"]) from None
    except yaml.YAMLError as exc:
        raise SpecError([f"{file}:1: YAML error: {exc}"]) from None
    overridden: set[tuple] = set()
    layers = overrides if isinstance(overrides, list) else [overrides] if overrides else []
    if layers:
        if raw is None:
            raw = {}
        if isinstance(raw, dict):
            for layer in layers:  # in order: a later layer that names another kind replaces
                overridden |= _apply_overrides(raw, layer or {})
    spec = validate_spec(raw, file, root, overridden, registry)
    return spec, raw


def section_line(path: str | Path, section: str) -> int:
    """The line of ``section`` (a dotted path, e.g. ``reference_skill.name``) in a spec file
    (1 when the file cannot be read or the section is not written in it)."""
    from asa_plugin.spec.diagnostics import node_at

    try:
        root = yaml.compose(Path(path).read_text(encoding="utf-8"), Loader=yaml.SafeLoader)
    except (OSError, yaml.YAMLError):
        return 1
    line, _ = node_at(root, section.split("."))
    return line


def _kind_first(value: Any) -> Any:
    if isinstance(value, dict):
        ordered = {"kind": value["kind"]} if "kind" in value else {}
        ordered.update({k: _kind_first(v) for k, v in value.items() if k != "kind"})
        return ordered
    if isinstance(value, list):
        return [_kind_first(v) for v in value]
    return value


def dump_resolved(spec: BaseModel) -> str:
    """YAML of the fully resolved spec (every default filled in); loads back to the same spec."""
    data = spec.model_dump(mode="json")
    for (section, name), written in spec._references.items():  # as the file wrote them
        data[section][name] = written
    data = _kind_first(data)
    header = "# resolved asa-plugin spec: every default filled in\n"
    return header + yaml.safe_dump(data, sort_keys=False, default_flow_style=None, width=100)


def spec_json_schema(registry: Registry | None = None) -> dict:
    """JSON Schema of ``AsaSpec`` (what ``asa schema`` prints). A section whose default kind
    another role's registration gives (``adapter``) is not required: the spec may leave it
    out when that registration names one."""
    model = get_spec_model(registry)
    schema = model.model_json_schema()
    filled = {role.spec_field for role in model._asa_registry.roles if role.default_from}
    if "required" in schema:
        schema["required"] = [name for name in schema["required"] if name not in filled]
    return schema
