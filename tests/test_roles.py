"""The role table (asa_plugin/plugins/roles.py) drives the hooks, the registry, the spec's
strategy sections and their defaults, the nested-spec path and the docs' role table; the
adapter a spec leaves out comes from the env suite's registration."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import pytest
from pydantic import BaseModel, ConfigDict, Field

from asa_plugin.plugins import hookspecs
from asa_plugin.plugins.registry import Registrar, Registry, RegistryError, get_registry
from asa_plugin.plugins.roles import (
    ROLE_TABLE,
    Role,
    default_kinds,
    markdown_table,
    registration_hooks,
    strategy_fields,
)
from asa_plugin.spec import diagnostics
from asa_plugin.spec.models import SpecError, build_spec_model, load_spec, validate_spec

ROOT = Path(__file__).resolve().parents[1]
ENV = "asa/CoinGatherer-v0"


def test_the_derived_tables_are_the_role_table():
    assert hookspecs.REGISTRATION_HOOKS == registration_hooks()
    assert hookspecs.ROLES == tuple(role.name for role in ROLE_TABLE)
    assert diagnostics.STRATEGY_FIELDS == strategy_fields()
    assert diagnostics.DEFAULT_KINDS == default_kinds()
    assert get_registry().roles == ROLE_TABLE
    for role in ROLE_TABLE:  # every hook pluggy knows is one of the table's
        spec = getattr(hookspecs, role.hook)
        assert spec.__name__ == role.hook
        for keyword, _ in role.host_args:
            assert f"{keyword}=" in spec.__doc__
    assert registration_hooks()["skill_factory"] == "asa_register_skill_factories"
    assert strategy_fields()["skill_training"] == "skill_factory"
    assert default_kinds()["adapter"] is None  # the env suite names it, not the core


def test_each_roles_optional_members_are_its_contracts():
    from asa_plugin.contracts import protocols
    from asa_plugin.contracts.optional import OPTIONAL_MEMBERS

    for role in ROLE_TABLE:
        module, _, name = role.protocol.partition(":")
        assert module == protocols.__name__ and hasattr(protocols, name), role.protocol
        assert role.optional_members == tuple(OPTIONAL_MEMBERS.get(role.contract, {}))
    assert "close" in {r.name: r for r in ROLE_TABLE}["adapter"].optional_members


def test_the_architecture_page_holds_the_current_role_table():
    page = (ROOT / "docs" / "architecture.md").read_text()
    found = re.search(r"<!-- role table: begin -->\n(.*?)\n<!-- role table: end -->", page,
                      flags=re.DOTALL)
    assert found, "docs/architecture.md has no generated role table"
    assert found.group(1) == markdown_table(), (
        "docs/architecture.md's role table is stale: paste markdown_table() of "
        "asa_plugin.plugins.roles between its markers")
    plugin_page = (ROOT / "docs" / "writing_a_plugin.md").read_text()
    rows = dict(re.findall(r"^\| [\w ]+ \(`(asa_register_\w+)`\) \| `(factory\(.*?\))` \|",
                           plugin_page, flags=re.MULTILINE))
    hooks = {role.hook: role for role in ROLE_TABLE}
    # the page's table: every strategy role (adapters and envs have pages of their own)
    assert set(rows) == {r.hook for r in ROLE_TABLE if r.name not in ("adapter", "env")}
    for hook, call in rows.items():
        assert call == hooks[hook].call, (hook, call)


class PlannerParams(BaseModel):
    model_config = ConfigDict(extra="forbid")

    depth: int = Field(3, ge=1)
    items: list[dict] = Field(default_factory=list)


def _planner_registry() -> Registry:
    """The live registrations, plus a role the table does not have, in a copy of the table."""
    planner = Role("planner", "planning", "Planner", default_kind="greedy",
                   host_args=(("horizon", "int"),), nested=("items",))
    registry = Registry(roles=(*ROLE_TABLE, planner))
    for reg in get_registry().registrations():
        registry._add(reg)
    register = Registrar(registry, "planner", "test_plugin")

    def plan(horizon, depth=3, items=()):
        return ("plan", horizon, depth, list(items))

    register("greedy", plan, params=PlannerParams, description="greedy planner")
    return registry


def test_a_role_added_to_the_table_gets_a_spec_section_a_default_and_a_builder():
    registry = _planner_registry()
    assert registry.names("planner") == ["greedy"]
    model = build_spec_model(registry)
    assert "planning" in model.model_fields
    spec = validate_spec({"name": "r", "env": {"kind": ENV}, "budget": {"iterations": 1}},
                         registry=registry)
    assert spec.planning.kind == "greedy" and spec.planning.depth == 3  # the table's default
    spec = validate_spec({"name": "r", "env": {"kind": ENV}, "budget": {"iterations": 1},
                          "planning": {"kind": "greedy", "items": [
                              {"kind": "greedy", "depth": 2}]}}, registry=registry)
    # nested specs of the new role validate as its specs and are built first, same host args
    assert type(spec.planning.items[0]).__name__ == "PlannerGreedySpec"
    assert registry.build("planner", spec.planning, horizon=7) == (
        "plan", 7, 3, [("plan", 7, 2, [])])
    assert registry.build("planner", {"kind": "greedy", "items": [{"kind": "greedy"}]},
                          horizon=1) == ("plan", 1, 3, [("plan", 1, 3, [])])
    with pytest.raises(SpecError, match=r"planning\.items\.0\.depth: Input should be"):
        validate_spec({"name": "r", "env": {"kind": ENV}, "budget": {"iterations": 1},
                       "planning": {"kind": "greedy", "items": [{"kind": "greedy", "depth": 0}]}},
                      registry=registry)
    with pytest.raises(SpecError, match="unknown planner kind 'gredy'; did you mean 'greedy'"):
        validate_spec({"name": "r", "env": {"kind": ENV}, "budget": {"iterations": 1},
                       "planning": {"kind": "gredy"}}, registry=registry)


def test_the_stop_functions_items_take_the_nested_spec_path():
    from asa_plugin.contracts.protocols import StopFunctionContext

    registry = get_registry()
    spec = validate_spec({"name": "r", "env": {"kind": ENV}, "budget": {"iterations": 1},
                          "stop_function": {"kind": "any_of", "items": [
                              {"kind": "fixed_duration", "n": 4},
                              {"kind": "all_of", "items": [{"kind": "random_duration"}]}]}})
    item = spec.stop_function.items[1].items[0]
    assert (item.kind, item.min, item.max) == ("random_duration", 5, 15)  # validated, defaults
    contexts = []
    original = Registry.build

    def recording(self, role, config, **extra):
        contexts.append((role, extra.get("context")))
        return original(self, role, config, **extra)

    context = StopFunctionContext(end_observations=None, normalizer=None)
    Registry.build = recording
    try:
        built = registry.build("stop_function", spec.stop_function, context=context)
    finally:
        Registry.build = original
    assert [type(i).__name__ for i in built.items] == ["FixedDuration", "AllOf"]
    assert type(built.items[1].items[0]).__name__ == "RandomDuration"
    assert len(contexts) == 4 and all(c is context for _, c in contexts)  # each level, one path


def test_a_spec_without_adapter_kind_takes_the_env_suites_default(tmp_path):
    reg = get_registry().get("env", ENV)
    assert reg.options == {"default_adapter": "options"}
    spec = validate_spec({"name": "r", "env": {"kind": ENV}, "budget": {"iterations": 1}})
    assert spec.adapter.kind == "options"
    spec = validate_spec({"name": "r", "env": {"kind": ENV}, "budget": {"iterations": 1},
                          "adapter": {"num_envs": 4}})
    assert (spec.adapter.kind, spec.adapter.num_envs) == ("options", 4)

    # the adapter's parameters, written without kind, are reported at their own lines
    path = tmp_path / "spec.yaml"
    path.write_text(f"name: r\nenv: {{kind: {ENV}}}\nbudget: {{iterations: 1}}\n"
                    "adapter:\n  num_envs: -1\n  horizn: 3\n")
    with pytest.raises(SpecError) as caught:
        load_spec(path)
    assert [p.split(": ")[0] for p in caught.value.problems] == [
        f"{path}:5 adapter.num_envs", f"{path}:6 adapter.horizn"]
    from asa_plugin.spec.models import spec_json_schema

    assert "adapter" not in spec_json_schema()["required"]
    path.write_text("name: r\nenv: {kind: asa/Nope-v0}\nbudget: {iterations: 1}\n")
    with pytest.raises(SpecError) as caught:  # the env's error only: no adapter line after it
        load_spec(path)
    assert [p.split(": ")[0] for p in caught.value.problems] == [f"{path}:2 env.kind"]

    # a suite that names another default: its spec gets that adapter
    registry = Registry()
    for r in get_registry().registrations():
        registry._add(dataclasses.replace(r, options={"default_adapter": "option_critic"})
                      if r.name == ENV else r)
    spec = validate_spec({"name": "r", "env": {"kind": ENV}, "budget": {"iterations": 1}},
                         registry=registry)
    assert spec.adapter.kind == "option_critic"

    # a suite that names none: the spec must name one, told at the file's line
    registry = Registry()
    for r in get_registry().registrations():
        registry._add(dataclasses.replace(r, options={}) if r.name == ENV else r)
    path = tmp_path / "spec.yaml"
    path.write_text(f"name: r\nenv: {{kind: {ENV}}}\nbudget: {{iterations: 1}}\n"
                    "adapter:\n  num_envs: 4\n")
    with pytest.raises(SpecError) as caught:
        load_spec(path, registry=registry)
    assert caught.value.problems == [
        f"{path}:4 adapter: missing 'kind'; you must name one of: options, option_critic, hippo"]
    path.write_text(f"name: r\nenv: {{kind: {ENV}}}\nbudget: {{iterations: 1}}\n")
    with pytest.raises(SpecError) as caught:
        load_spec(path, registry=registry)
    assert caught.value.problems == [
        (f"{path}:1 adapter: missing required section (env '{ENV}' names no default_adapter "
         "in its registration); you must add e.g. adapter: {kind: options}")]


def test_register_takes_the_roles_options_only():
    registry = Registry()
    register = Registrar(registry, "env", "p")
    register("my/Env-v0", dict, default_adapter="options")
    assert registry.get("env", "my/Env-v0").options == {"default_adapter": "options"}
    with pytest.raises(RegistryError, match="unknown keyword 'default_adapter'"):
        Registrar(registry, "detector", "p")("d", dict, default_adapter="options")
    with pytest.raises(RegistryError, match="did you mean 'default_adapter'"):
        register("my/Other-v0", dict, default_adaptor="options")
    with pytest.raises(RegistryError, match="must be a non-empty string"):
        register("my/Third-v0", dict, default_adapter=3)
