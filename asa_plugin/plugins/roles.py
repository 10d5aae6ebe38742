"""The roles of asa-plugin, one :class:`Role` record each: what a role *is*, written once.

A role is a kind of strategy a plugin registers (a detector, a reward, an adapter, an env
suite, ...). Its record says everything the host derives from it:

* ``spec_field``: the section of a YAML spec that names the role's ``kind``
  (``skill_training`` for the skill factory);
* :attr:`Role.hook`: the registration hook, ``asa_register_<role>s``
  (:mod:`asa_plugin.plugins.hookspecs` declares one per record);
* ``default_kind``: the kind used when the section is left out (None: no core default);
  ``default_from`` names a registration option of another role that gives it instead (the
  adapter's default comes from the env suite's registration, ``default_adapter=``);
* ``host_args``: the keyword arguments the host passes to the factory besides the parameters;
* ``contract``: the protocol the built object satisfies, by name
  (:attr:`Role.protocol`, ``asa_plugin.contracts.protocols:<contract>``, not imported here);
  :attr:`Role.optional_members` are its optional members, as declared in
  :mod:`asa_plugin.contracts.optional`;
* ``nested``: fields of the parameters that hold specs of the same role (the stop function's
  ``items`` of ``any_of``/``all_of``): the spec validates them as such and the registry builds
  them first, with the same host arguments;
* ``options``: extra keyword arguments a registration of the role may give
  (``default_adapter`` of an env suite).

From :data:`ROLE_TABLE` derive the hooks (:mod:`~asa_plugin.plugins.hookspecs`), the registry's
roles (:mod:`~asa_plugin.plugins.registry`), the strategy sections of the spec model and their
defaults (:mod:`asa_plugin.spec`), the runner's factory calls and the role tables of
``docs/architecture.md`` (checked by ``tests/test_roles.py``).

Plain Python: nothing here imports numpy, torch or pydantic.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from asa_plugin.contracts.optional import OPTIONAL_MEMBERS

PROTOCOLS_MODULE = "asa_plugin.contracts.protocols"


@dataclass(frozen=True)
class Role:
    """One role of the plugin registry (see the module docstring for each field)."""

    name: str
    spec_field: str
    contract: str
    default_kind: str | None = None
    default_from: tuple[str, str] | None = None  # (role, registration option)
    host_args: tuple[tuple[str, str], ...] = ()  # (keyword, type the host passes)
    nested: tuple[str, ...] = ()
    options: tuple[str, ...] = ()
    summary: str = ""

    @property
    def plural(self) -> str:
        """``detectors``, ``skill_factories``: the role's name in its hook."""
        return self.name[:-1] + "ies" if self.name.endswith("y") else self.name + "s"

    @property
    def hook(self) -> str:
        """The name of the role's registration hook."""
        return f"asa_register_{self.plural}"

    @property
    def protocol(self) -> str:
        """``module:Name`` of the contract (imported by whoever checks against it)."""
        return f"{PROTOCOLS_MODULE}:{self.contract}"

    @property
    def optional_members(self) -> tuple[str, ...]:
        """The contract's optional members (:data:`asa_plugin.contracts.optional.OPTIONAL_MEMBERS`)."""
        return tuple(OPTIONAL_MEMBERS.get(self.contract, {}))

    @property
    def call(self) -> str:
        """How the host calls the factory: ``factory(context=StopFunctionContext, **params)``."""
        return "factory(" + "".join(f"{k}={t}, " for k, t in self.host_args) + "**params)"

    def host_kwargs(self, available: Mapping[str, Any]) -> dict[str, Any]:
        """The host arguments of this role taken from ``available`` (every one must be there)."""
        return {key: available[key] for key, _ in self.host_args}


#: every role, in the order the registry asks the plugins and the spec lists the sections
ROLE_TABLE: tuple[Role, ...] = (
    Role("detector", "detector", "Detector", default_kind="trie",
         summary="`detect(batch) -> list[Candidate]` (best first)"),
    Role("decision_rule", "decision_rule", "DecisionRule", default_kind="f_score_jump",
         summary="`decide(iteration, candidates, n_added) -> Candidate or None`, "
                 "`state_dict()/load_state_dict()`"),
    Role("reward", "reward", "SkillReward", default_kind="hypercube"),
    Role("stop_function", "stop_function", "StopFunction", default_kind="end_region",
         host_args=(("context", "StopFunctionContext"),), nested=("items",),
         summary="the new skill's"),
    Role("integrator", "integrator", "Integrator", default_kind="start_obs_avg"),
    Role("skill_factory", "skill_training", "SkillFactory", default_kind="sb3"),
    Role("adapter", "adapter", "HRLAdapter", default_from=("env", "default_adapter"),
         host_args=(("suite", "EnvSuite"), ("seed", "int"), ("steps_per_iteration", "int"))),
    Role("env", "env", "EnvSuite", options=("default_adapter",)),
)

#: the order of the spec's strategy sections (the adapter's default needs the env's kind)
SPEC_ORDER: tuple[str, ...] = ("env", "adapter", "detector", "decision_rule", "reward",
                               "skill_factory", "integrator", "stop_function")


def role_map(table: tuple[Role, ...] = ROLE_TABLE) -> dict[str, Role]:
    """role name -> record."""
    return {role.name: role for role in table}


def in_spec_order(table: tuple[Role, ...] = ROLE_TABLE) -> list[Role]:
    """The roles in the order of the spec's sections (roles :data:`SPEC_ORDER` does not list
    come last, in table order)."""
    rank = {name: i for i, name in enumerate(SPEC_ORDER)}
    return sorted(table, key=lambda role: rank.get(role.name, len(rank)))


def strategy_fields(table: tuple[Role, ...] = ROLE_TABLE) -> dict[str, str]:
    """spec field -> role name, in spec order."""
    return {role.spec_field: role.name for role in in_spec_order(table)}


def default_kinds(table: tuple[Role, ...] = ROLE_TABLE) -> dict[str, str | None]:
    """role name -> the core's default kind (None: required, or given by another role)."""
    return {role.name: role.default_kind for role in in_spec_order(table)}


def registration_hooks(table: tuple[Role, ...] = ROLE_TABLE) -> dict[str, str]:
    """role name -> its registration hook, in table order."""
    return {role.name: role.hook for role in table}


def markdown_table(table: tuple[Role, ...] = ROLE_TABLE) -> str:
    """The role table of ``docs/architecture.md``: role, how the host calls the factory, what
    it returns, spec field, hook, default kind and nested-spec fields."""
    lines = ["| role | call | returns | spec field | hook | default kind | nested specs |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for role in table:
        if role.default_kind:
            default = f"`{role.default_kind}`"
        elif role.default_from:
            default = f"the {role.default_from[0]}'s `{role.default_from[1]}`"
        else:
            default = "(required)"
        returns = f"`{role.contract}`" + (f": {role.summary}" if role.summary else "")
        nested = ", ".join(f"`{field}`" for field in role.nested) or "-"
        lines.append(f"| {role.name} | `{role.call}` | {returns} | `{role.spec_field}` | "
                     f"`{role.hook}` | {default} | {nested} |")
    return "\n".join(lines)
