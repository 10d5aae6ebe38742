"""Plugin manager and registry: built-ins, third-party plugins, errors, building strategies."""

from __future__ import annotations

import sys
import textwrap

import numpy as np
import pytest
from pydantic import BaseModel, ConfigDict, Field

import asa_plugin
from asa_plugin.plugins.hookspecs import ROLES, hookimpl
from asa_plugin.plugins.registry import (
    PluginError,
    RegistryError,
    get_plugin_manager,
    get_registry,
    reset_registry,
)
from asa_plugin.training.normalization import RunningNormalizer
from asa_plugin.training.stop_functions import StopFunctionContext

pytestmark = pytest.mark.usefixtures("fresh_registry")


class EchoParams(BaseModel):
    model_config = ConfigDict(extra="forbid")
    depth: int = Field(3, ge=1, description="how deep")


class EchoDetector:
    """Echo detector: remembers its depth."""

    def __init__(self, depth: int = 3):
        self.depth = depth

    def detect(self, batch):
        return []


class EchoPlugin:
    @hookimpl
    def asa_register_detectors(self, register):
        register("echo", EchoDetector, params=EchoParams)


def test_builtins_are_registered_with_their_distribution():
    registry = get_registry()
    assert set(registry.names("detector")) >= {"trie"}
    assert set(registry.names("reward")) >= {"hypercube", "l2_threshold", "shaped"}
    assert set(registry.names("stop_function")) >= {
        "fixed_duration", "end_region", "random_duration", "predicate", "any_of", "all_of"}
    assert set(registry.names("decision_rule")) >= {"f_score_jump", "threshold", "manual", "never"}
    trie = registry.get("detector", "trie")
    assert trie.plugin == "asa_plugin.builtins"
    assert (trie.distribution, trie.version) == ("asa-plugin", asa_plugin.__version__)
    assert trie.source == f"asa-plugin ({asa_plugin.__version__})"
    assert trie.description
    # every registration belongs to a known role and carries a pydantic model or None
    for reg in registry.registrations():
        assert reg.role in ROLES
        assert reg.params is None or issubclass(reg.params, BaseModel)


def test_build_from_dict_validates_params_and_passes_extra_kwargs():
    registry = get_registry()
    detector = registry.build("detector", {"kind": "trie", "min_count": 4})
    assert detector.params.min_count == 4 and detector.params.max_length == 5
    with pytest.raises(RegistryError, match=r"invalid parameters for detector 'trie'"):
        registry.build("detector", {"kind": "trie", "min_count": "many"})
    with pytest.raises(RegistryError, match=r"has no 'kind'; you must name one of: .*trie"):
        registry.build("detector", {"min_count": 4})


def test_unknown_kind_and_role_suggest_the_closest_name():
    registry = get_registry()
    with pytest.raises(RegistryError, match=r"unknown detector kind 'tri'; did you mean 'trie'\?"):
        registry.get("detector", "tri")
    with pytest.raises(RegistryError, match=r"unknown role 'detectr'; did you mean 'detector'\?"):
        registry.names("detectr")


def test_third_party_plugin_registers_and_builds_like_a_builtin():
    get_plugin_manager().register(EchoPlugin(), name="echo-plugin")
    registry = get_registry()  # rebuilt because the plugin set changed
    reg = registry.get("detector", "echo")
    assert reg.plugin == "echo-plugin" and reg.distribution == ""
    assert reg.source == "plugin echo-plugin"
    assert reg.description == "Echo detector: remembers its depth."
    assert registry.build("detector", {"kind": "echo", "depth": 7}).depth == 7
    assert registry.build("detector", {"kind": "echo"}).depth == 3


def test_duplicate_name_names_both_plugins():
    class Clash:
        @hookimpl
        def asa_register_detectors(self, register):
            register("trie", EchoDetector, params=EchoParams)

    get_plugin_manager().register(Clash(), name="clash-plugin")
    with pytest.raises(RegistryError) as info:
        get_registry()
    message = str(info.value)
    assert "detector 'trie' is registered twice" in message
    assert "'asa_plugin.builtins' (asa-plugin" in message and "'clash-plugin'" in message


def test_hook_that_raises_names_the_plugin():
    class Broken:
        @hookimpl
        def asa_register_rewards(self, register):
            raise RuntimeError("boom")

    get_plugin_manager().register(Broken(), name="broken-plugin")
    with pytest.raises(PluginError, match=r"Plugin 'broken-plugin' failed in hook "
                                          r"asa_register_rewards: RuntimeError: boom"):
        get_registry()


def test_invalid_registrations_are_rejected():
    class WithKind(BaseModel):
        kind: str = "x"

    class Bad:
        @hookimpl
        def asa_register_detectors(self, register):
            register("bad", EchoDetector, params=WithKind)

    get_plugin_manager().register(Bad(), name="bad-plugin")
    with pytest.raises(RegistryError, match=r"must not declare a 'kind' field"):
        get_registry()


def test_unavailable_module_is_recorded_and_other_roles_keep_working(caplog):
    class Partial:
        @hookimpl
        def asa_register_adapters(self, register):
            register.unavailable("my_pkg.adapter", "ModuleNotFoundError: No module named 'x'")

    get_plugin_manager().register(Partial(), name="partial-plugin")
    registry = get_registry()
    assert "trie" in registry.names("detector")
    [entry] = [u for u in registry.unavailable if u.plugin == "partial-plugin"]
    assert (entry.role, entry.what) == ("adapter", "my_pkg.adapter")
    assert "partial-plugin" in caplog.text and "my_pkg.adapter" in caplog.text
    from asa_plugin.cli import plugins_table

    assert "unavailable: adapter my_pkg.adapter (plugin partial-plugin)" in plugins_table()


def test_entry_point_whose_import_fails_names_entry_point_and_distribution(tmp_path):
    dist_info = tmp_path / "asa_broken_example-0.3.dist-info"
    dist_info.mkdir()
    (dist_info / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: asa-broken-example\nVersion: 0.3\n")
    (dist_info / "entry_points.txt").write_text(textwrap.dedent("""\
        [asa_plugin]
        broken = asa_broken_example_missing_module.plugin
        """))
    sys.path.insert(0, str(tmp_path))
    try:
        reset_registry()
        with pytest.raises(PluginError) as info:
            get_plugin_manager()
    finally:
        sys.path.remove(str(tmp_path))
    message = str(info.value)
    assert "plugin 'broken'" in message
    assert "asa_broken_example_missing_module.plugin" in message
    assert "asa-broken-example 0.3" in message
    assert "pip uninstall asa-broken-example" in message


def test_lifecycle_hooks_reach_plugins():
    seen = []

    class Listener:
        @hookimpl
        def asa_iteration_end(self, iteration, metrics):
            seen.append((iteration, metrics["avg_return"]))

        @hookimpl
        def asa_skill_integrated(self, iteration, skill_index, candidate):
            seen.append(("integrated", skill_index))

    pm = get_plugin_manager()
    pm.register(Listener(), name="listener")
    pm.hook.asa_iteration_end(iteration=4, metrics={"avg_return": 1.5})
    pm.hook.asa_skill_integrated(iteration=4, skill_index=17, candidate=None)
    assert seen == [(4, 1.5), ("integrated", 17)]


def _context(end_observations):
    end = np.asarray(end_observations, dtype=np.float64)
    normalizer = RunningNormalizer.fit(np.array([[0.0, 0.0], [2.0, 2.0], [4.0, 4.0]]))
    return StopFunctionContext(end_observations=end, normalizer=normalizer,
                               predicates={"right_half": lambda obs: obs[:, 0] > 3.0})


def test_nested_stop_function_specs_are_built_recursively():
    registry = get_registry()
    spec = {
        "kind": "any_of",
        "items": [
            {"kind": "fixed_duration", "n": 4},
            {"kind": "all_of", "items": [{"kind": "predicate", "name": "right_half"},
                                          {"kind": "fixed_duration", "n": 2}]},
        ],
    }
    stop = registry.build("stop_function", spec, context=_context([[1.0, 1.0]]))
    stop.reset(3, np.random.default_rng(0))
    slots = np.arange(3)
    obs = np.array([[0.0, 0.0], [4.0, 0.0], [4.0, 0.0]])
    stop.begin(slots, obs)
    # slot 0: 4 steps -> fixed_duration(4); slot 1: right half and 2 steps -> all_of;
    # slot 2: right half but only 1 step -> neither
    fired = stop.should_stop(obs, np.array([4, 2, 1]), slots)
    assert fired.tolist() == [True, True, False]


def test_end_region_gets_the_candidate_from_the_context():
    registry = get_registry()
    stop = registry.build("stop_function", {"kind": "end_region", "eps": 0.1, "t_max": 50},
                          context=_context([[2.0, 2.0]]))
    stop.reset(2, np.random.default_rng(0))
    slots = np.arange(2)
    obs = np.array([[2.0, 2.0], [0.0, 0.0]])
    stop.begin(slots, obs)
    assert stop.should_stop(obs, np.array([1, 1]), slots).tolist() == [True, False]
    assert stop.should_stop(obs, np.array([1, 51]), slots).tolist() == [True, True]


def test_a_validated_spec_section_is_built_without_validating_it_again():
    from pydantic import field_validator

    from asa_plugin.spec.models import validate_spec

    calls = []

    class CountingParams(BaseModel):
        model_config = ConfigDict(extra="forbid")
        depth: int = 3

        @field_validator("depth")
        @classmethod
        def _count(cls, value):
            calls.append(value)
            return value

    class CountingPlugin:
        @hookimpl
        def asa_register_detectors(self, register):
            register("counting", EchoDetector, params=CountingParams)

    get_plugin_manager().register(CountingPlugin(), name="counting-plugin")
    registry = get_registry()
    spec = validate_spec({"name": "x", "env": {"kind": "asa/CoinGatherer-v0"},
                          "budget": {"iterations": 1},
                          "detector": {"kind": "counting", "depth": 7}}, registry=registry)
    assert calls == [7]
    detector = registry.build("detector", spec.detector)
    assert detector.depth == 7 and calls == [7]  # the spec's validation was the only one
    registry.build("detector", {"kind": "counting", "depth": 5})  # a plain mapping is validated
    assert calls == [7, 5]


FAULTY_PLUGIN = """
from asa_plugin.plugins.hookspecs import hookimpl


class RaisingDetector:
    def __init__(self):
        pass

    def detect(self, batch):
        raise ZeroDivisionError("boom in detect")


class WrongRule:
    def decide(self, iteration, candidates, n_added):
        return "not a candidate"

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


@hookimpl
def asa_register_detectors(register):
    register("raising", RaisingDetector)


@hookimpl
def asa_register_decision_rules(register):
    register("wrong", WrongRule)


class Hooks:
    @hookimpl
    def asa_iteration_end(self, iteration, metrics):
        raise RuntimeError("boom in a hook")
"""


@pytest.fixture()
def faulty(tmp_path, monkeypatch):
    (tmp_path / "faulty_plugin.py").write_text(FAULTY_PLUGIN)
    monkeypatch.syspath_prepend(str(tmp_path))
    import importlib

    module = importlib.import_module("faulty_plugin")
    get_plugin_manager().register(module, name="faulty-plugin")
    yield module
    sys.modules.pop("faulty_plugin", None)


def _tiny_run(tmp_path, **sections):
    from pathlib import Path

    from asa_plugin.run.loop import Run
    from asa_plugin.spec.models import load_spec

    examples = Path(__file__).resolve().parents[1] / "examples"
    overrides = {"budget": {"iterations": 2, "steps_per_iteration": 40},
                 "adapter": {"num_envs": 4}, **sections}
    spec, _ = load_spec(examples / "coin_gatherer_base.yaml", overrides=overrides)
    return Run(spec, tmp_path / "run", show_progress=False)


def test_a_plugin_that_raises_at_run_time_is_named(faulty, tmp_path):
    run = _tiny_run(tmp_path, detector={"kind": "raising"})
    with pytest.raises(PluginError) as info:
        run.run()
    text = str(info.value)
    assert "plugin 'faulty-plugin'" in text and "detector 'raising'" in text
    assert "ZeroDivisionError: boom in detect" in text and "in detect()" in text
    assert "faulty_plugin.py:" in text


def test_a_strategy_returning_the_wrong_type_is_named(faulty, tmp_path):
    run = _tiny_run(tmp_path, decision_rule={"kind": "wrong"})
    with pytest.raises(PluginError, match=r"decision_rule 'wrong' of plugin 'faulty-plugin' "
                                          r"\(plugin faulty-plugin\) returned str"):
        run.run()


def test_a_lifecycle_hook_that_raises_is_named(faulty, tmp_path):
    get_plugin_manager().register(faulty.Hooks(), name="faulty-hooks")
    run = _tiny_run(tmp_path)
    with pytest.raises(PluginError, match=r"plugin 'faulty-hooks'.*boom in a hook.*lifecycle "
                                          r"hook asa_iteration_end"):
        run.run()
