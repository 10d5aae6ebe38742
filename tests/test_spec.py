"""YAML spec: defaults, pinned diagnostics with line numbers, overrides, round trip."""

from __future__ import annotations

import json
import textwrap

import pytest
from conftest import TINY_SPEC, write_spec
from pydantic import BaseModel, ConfigDict, Field

from asa_plugin.plugins.hookspecs import hookimpl
from asa_plugin.plugins.registry import get_plugin_manager, get_registry
from asa_plugin.spec.models import (
    SpecError,
    dump_resolved,
    get_spec_model,
    load_spec,
    resolve_output_dir,
    spec_json_schema,
)

pytestmark = pytest.mark.usefixtures("fresh_registry")


def problems(path, **kwargs):
    with pytest.raises(SpecError) as info:
        load_spec(path, **kwargs)
    return info.value.problems


def test_minimal_spec_gets_the_papers_defaults(tmp_path):
    spec, raw = load_spec(write_spec(tmp_path, TINY_SPEC))
    assert raw["name"] == "tiny" and "detector" not in raw
    assert (spec.seed, spec.output_dir, str(resolve_output_dir(spec))) == (0, "runs/{name}",
                                                                           "runs/tiny")
    assert spec.budget.steps_per_iteration == 5000
    assert spec.detector.kind == "trie"
    assert (spec.detector.min_length, spec.detector.max_length) == (2, 5)
    assert (spec.detector.min_count, spec.detector.min_f_score) == (10, 2.0)
    assert (spec.decision_rule.kind, spec.decision_rule.factor) == ("f_score_jump", 1.5)
    assert (spec.reward.kind, spec.reward.eps) == ("hypercube", 0.1)
    assert (spec.stop_function.kind, spec.stop_function.eps) == ("end_region", 0.1)
    assert spec.integrator.kind == "start_obs_avg"
    assert spec.skill_training.kind == "sb3"
    assert spec.reference_skill is None
    assert (spec.skill_goal.dims, spec.skill_goal.max_change_rate) == ("all", 0.25)


def test_defaults_are_not_shared_between_specs(tmp_path):
    a, _ = load_spec(write_spec(tmp_path, TINY_SPEC))
    b, _ = load_spec(write_spec(tmp_path, TINY_SPEC))
    assert a.detector == b.detector and a.detector is not b.detector


def test_unknown_kind_says_did_you_mean_with_line(tmp_path):
    path = write_spec(tmp_path, TINY_SPEC + "detector:\n  kind: tri\n  min_count: 3\n")
    assert problems(path) == [
        (f"{path}:6 detector.kind: unknown detector kind 'tri'; did you mean 'trie'? "
        f"(known: {', '.join(get_registry().names('detector'))})")
    ]


def test_unknown_field_says_did_you_mean_with_line(tmp_path):
    path = write_spec(tmp_path, TINY_SPEC + "reward:\n  kind: hypercube\n  epz: 0.2\n")
    assert problems(path) == [
        f"{path}:7 reward.epz: unknown field 'epz'; did you mean 'eps'? (allowed: kind, eps)"
    ]
    path = write_spec(tmp_path, TINY_SPEC + "sede: 3\n")
    [line] = problems(path)
    assert line.startswith(f"{path}:5 sede: unknown field 'sede'; did you mean 'seed'?")


def test_wrong_type_names_field_line_and_value(tmp_path):
    path = write_spec(tmp_path, TINY_SPEC.replace("{iterations: 3}", "\n  iterations: lots"))
    [line] = problems(path)
    assert line == f"{path}:5 budget.iterations: Input should be a valid integer (got 'lots')"


def test_several_problems_are_sorted_by_line(tmp_path):
    path = write_spec(tmp_path, """\
        name: tiny
        seed: -1
        env: {kind: asa/CoinGatherer-v0}
        adapter: {kind: hippo}
        budget: {iterations: 3}
        detector: {kind: trie, min_count: 0}
        decision_rule: {factor: 2}
        """)
    lines = problems(path)
    assert [line.split(" ", 1)[0] for line in lines] == [f"{path}:2", f"{path}:6", f"{path}:7"]
    assert lines[0].startswith(f"{path}:2 seed: Input should be greater than or equal to 0")
    assert lines[1].startswith(f"{path}:6 detector.min_count: Input should be greater than")
    assert lines[2].startswith(f"{path}:7 decision_rule: missing 'kind'; you must name one of:")


def test_missing_required_fields(tmp_path):
    path = write_spec(tmp_path, "env: {kind: asa/CoinGatherer-v0}\nadapter: {kind: hippo}\n")
    lines = problems(path)
    assert f"{path}:1 name: missing required field" in lines
    assert f"{path}:1 budget: missing required field" in lines
    path = write_spec(tmp_path, "name: x\nadapter: {kind: hippo}\nbudget: {iterations: 1}\n")
    [line] = problems(path)
    assert line.startswith(f"{path}:1 env: missing required section; you must add e.g. env: ")


def test_nested_stop_function_items_are_validated(tmp_path):
    path = write_spec(tmp_path, TINY_SPEC + textwrap.dedent("""\
        stop_function:
          kind: any_of
          items:
            - {kind: fixed_duration, n: 5}
            - kind: end_regon
            - kind: end_region
              t_maks: 3
        """))
    lines = problems(path)
    assert lines[0].startswith(f"{path}:9 stop_function.items.1.kind: unknown stop_function "
                               f"kind 'end_regon'; did you mean 'end_region'?")
    assert lines[1] == (f"{path}:11 stop_function.items.2.t_maks: unknown field 't_maks'; did "
                        f"you mean 't_max'? (allowed: kind, eps, t_max)")
    ok = write_spec(tmp_path, TINY_SPEC + "stop_function:\n  kind: all_of\n  items:\n"
               "    - {kind: fixed_duration}\n    - {kind: any_of, items: [{kind: end_region}]}\n")
    spec, _ = load_spec(ok)
    assert spec.stop_function.items[1].items[0].t_max == 150
    empty = write_spec(tmp_path, TINY_SPEC + "stop_function: {kind: any_of, items: []}\n")
    [line] = problems(empty)
    assert line.startswith(f"{empty}:5 stop_function.items: List should have at least 1 item")


def test_yaml_syntax_error_and_duplicate_keys_have_lines(tmp_path):
    path = write_spec(tmp_path, TINY_SPEC + "detector:\n  kind: trie\n    min_count: 3\n")
    [line] = problems(path)
    assert line.startswith(f"{path}:7 (column 14): YAML syntax error: ")
    path = write_spec(tmp_path, TINY_SPEC + "seed: 1\nseed: 2\n")
    assert problems(path) == [f"{path}:6 seed: duplicate key (first at line 5); keep only one"]


def test_not_a_mapping_and_missing_file(tmp_path):
    path = write_spec(tmp_path, "- a\n- b\n")
    [line] = problems(path)
    assert line.startswith(f"{path}:1 (top level): the spec must be a mapping") and "list" in line
    assert problems(tmp_path / "nope.yaml") == [(f"{tmp_path / 'nope.yaml'}: no such file; "
                                                "check the path")]


def test_overrides_merge_dotted_and_nested_and_replace_on_new_kind(tmp_path):
    path = write_spec(tmp_path, TINY_SPEC + "detector: {kind: trie, min_count: 3}\n")
    spec, raw = load_spec(path, overrides={"seed": 9, "budget": {"iterations": 7},
                                           "detector.max_length": 4})
    assert (spec.seed, spec.budget.iterations, spec.detector.max_length) == (9, 7, 4)
    assert spec.detector.min_count == 3  # merged, not replaced
    assert raw["budget"] == {"iterations": 7}
    spec, _ = load_spec(path, overrides={"detector": {"kind": "trie"}})
    assert spec.detector.min_count == 3
    spec, _ = load_spec(path, overrides={"decision_rule": {"kind": "manual", "iterations": [2]}})
    assert spec.decision_rule.iterations == [2]
    lines = problems(path, overrides={"budget": {"iterations": 0}})
    assert lines == [(f"{path} (override) budget.iterations: Input should be greater than or "
                     f"equal to 1 (got 0)")]


def test_dump_resolved_round_trips(tmp_path):
    path = write_spec(tmp_path, TINY_SPEC + "stop_function: {kind: any_of, items: "
                      "[{kind: end_region}, {kind: fixed_duration, n: 4}]}\n"
                      "reference_skill: {name: ideal, at_iteration: 2}\n")
    spec, _ = load_spec(path)
    text = dump_resolved(spec)
    assert "min_count: 10" in text and "kind: start_obs_avg" in text
    resolved = tmp_path / "resolved.yaml"
    resolved.write_text(text)
    again, _ = load_spec(resolved)
    assert again == spec
    assert again.reference_skill.name == "ideal"


def test_json_schema_lists_every_registered_kind():
    schema = spec_json_schema()
    text = json.dumps(schema)
    assert json.loads(text)["title"] == "AsaSpec"
    for role in ("detector", "reward", "stop_function"):
        for name in get_registry().names(role):
            assert f'"const": "{name}"' in text
    assert schema["additionalProperties"] is False


class LongParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    min_count: int = Field(5, description="minimal count")


class LongDetector:
    """Prefers long sequences."""

    def __init__(self, min_count: int = 5):
        self.min_count = min_count


class LongPlugin:
    @hookimpl
    def asa_register_detectors(self, register):
        register("longest", LongDetector, params=LongParams)


def test_third_party_strategy_validates_like_a_builtin(tmp_path):
    get_plugin_manager().register(LongPlugin(), name="long-plugin")
    registry = get_registry()
    path = write_spec(tmp_path, TINY_SPEC + "detector: {kind: longest, min_count: 8}\n")
    spec, _ = load_spec(path)
    assert registry.build("detector", spec.detector).min_count == 8
    bad = write_spec(tmp_path, TINY_SPEC + "detector: {kind: longest, min_cnt: 8}\n")
    [line] = problems(bad)
    assert line == (f"{bad}:5 detector.min_cnt: unknown field 'min_cnt'; did you mean "
                    f"'min_count'? (allowed: kind, min_count)")
    assert get_spec_model(registry) is get_spec_model(registry)


def test_skill_goal_is_validated_with_line_and_suggestion(tmp_path):
    path = write_spec(tmp_path, TINY_SPEC + "skill_goal: {dims: chnaged, max_chang_rate: 0.2}\n")
    assert problems(path) == [
        f"{path}:5 skill_goal.dims: Input should be 'all' or 'changed' (got 'chnaged')",
        (f"{path}:5 skill_goal.max_chang_rate: unknown field 'max_chang_rate'; did you mean "
         "'max_change_rate'? (allowed: dims, max_change_rate)"),
    ]
    spec, _ = load_spec(write_spec(tmp_path, TINY_SPEC + "skill_goal: {dims: changed}\n"))
    assert spec.skill_goal.dims == "changed"


def test_max_duration_t_max_is_resolved_when_the_spec_validates(tmp_path):
    """``detector.max_duration: t_max`` is the stop function's t_max once the spec validated
    (the resolved spec still says ``t_max``); a stop function without t_max is reported at the
    detector's line, before anything is built."""
    path = write_spec(tmp_path, TINY_SPEC + "detector: {kind: trie, max_duration: t_max}\n"
                 "stop_function: {kind: end_region, t_max: 40}\n")
    spec, _ = load_spec(path)
    assert spec.detector.max_duration == 40
    again, _ = load_spec(write_spec(tmp_path, dump_resolved(spec), "resolved.yaml"))
    assert "max_duration: t_max" in dump_resolved(spec) and again == spec
    symbolic, _ = load_spec(path, overrides={"stop_function": {"t_max": "skill_cap"}})
    assert symbolic.detector.max_duration == "skill_cap"  # the host fills in its skill cap
    with pytest.raises(SpecError) as info:
        load_spec(write_spec(tmp_path, TINY_SPEC + "detector: {kind: trie, max_duration: t_max}\n"
                        "stop_function: {kind: fixed_duration, n: 5}\n", "fixed.yaml"))
    assert info.value.problems == [(
        f"{tmp_path / 'fixed.yaml'}:5 detector.max_duration: is 't_max', but stop_function "
        "'fixed_duration' has no t_max; give max_duration in primitive steps, or use a stop "
        "function with t_max (end_region)")]
