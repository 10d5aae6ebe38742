"""The quick ``asa`` commands import no heavy library, and the registry's lazy factories.

``asa validate`` of a spec with a wrong field, ``asa plugins``, ``asa schema`` and
``asa detect --sample`` run in a fresh interpreter each (the way the console script starts)
and must leave torch, stable-baselines3, sb3-contrib, MuJoCo and minigrid (with pygame) out
of ``sys.modules``; the first three need no numpy or gymnasium either (they read only
parameter models), and ``asa detect`` no pydantic. Their times are measured side by side in ``benchmarks/bench_cli.py``,
not here.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import yaml
from pydantic import BaseModel, ConfigDict

from asa_plugin.plugins.hookspecs import hookimpl
from asa_plugin.plugins.registry import (
    PluginError,
    RegistryError,
    get_plugin_manager,
    get_registry,
)

pytestmark = [pytest.mark.slow,  # each test starts a fresh interpreter
              pytest.mark.usefixtures("fresh_registry")]

ROOT = Path(__file__).resolve().parents[1]
HEAVY = ("torch", "stable_baselines3", "sb3_contrib", "mujoco", "minigrid", "pygame")
NUMERIC = ("numpy", "gymnasium", "numba")
MODELS = ("pydantic",)

#: run ``asa ARGS`` like the console script, then print the exit status and loaded modules
PROBE = textwrap.dedent("""\
    import contextlib, io, json, sys
    from asa_plugin.cli import main
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        status = main(sys.argv[1:])
    names = {names!r}
    print(json.dumps({{"status": status, "err": err.getvalue(),
                      "loaded": [m for m in names if m in sys.modules]}}))
""").format(names=HEAVY + NUMERIC + MODELS)


def run_asa(*args: str) -> dict:
    done = subprocess.run([sys.executable, "-c", PROBE, *args], cwd=ROOT, capture_output=True,
                          text=True, check=True, timeout=120)
    return json.loads(done.stdout.strip().splitlines()[-1])


def one_field_wrong(tmp_path: Path) -> Path:
    """The bundled Coin-gatherer ASA spec with ``reward.eps: -0.1``."""
    raw = yaml.safe_load((ROOT / "examples" / "coin_gatherer.yaml").read_text())
    assert raw["reward"]["kind"] == "hypercube"
    raw["reward"]["eps"] = -0.1
    path = tmp_path / "one_field_wrong.yaml"
    path.write_text(yaml.safe_dump(raw, sort_keys=False))
    return path


@pytest.mark.parametrize("command", ["validate", "plugins", "schema"])
def test_validate_plugins_schema_read_only_parameter_models(command, tmp_path):
    args = [command, str(one_field_wrong(tmp_path))] if command == "validate" else [command]
    result = run_asa(*args)
    assert result["status"] == (2 if command == "validate" else 0), result["err"]
    if command == "validate":
        assert "reward.eps: Input should be greater than 0" in result["err"]
    assert set(result["loaded"]) <= set(MODELS), f"asa {command} imported {result['loaded']}"


def test_detect_sample_imports_no_learning_library_and_no_pydantic():
    result = run_asa("detect", "--sample")
    assert result["status"] == 0, result["err"]
    assert set(result["loaded"]) <= {"numpy"}, f"asa detect imported {result['loaded']}"


def test_importing_the_envs_registers_the_gymnasium_ids_when_gymnasium_loads():
    probe = textwrap.dedent("""\
        import sys
        import asa_plugin.envs
        assert "gymnasium" not in sys.modules
        import gymnasium as gym
        assert gym.__spec__.loader is gym.__loader__ and type(gym.__loader__).__module__ != \\
            "asa_plugin.envs"
        print(sorted(i for i in gym.registry if i.startswith("asa/")))
    """)
    done = subprocess.run([sys.executable, "-c", probe], cwd=ROOT, capture_output=True,
                          text=True, check=True, timeout=120)
    assert done.stdout.split("\n")[0] == \
        "['asa/CoinGatherer-v0', 'asa/MazeBot-v0', 'asa/MiniGridDoorKey-v0']"


# ---- the built-ins' lazy registrations ------------------------------------------------------


def test_every_builtin_is_registered_by_path_and_its_module_reexports_its_params():
    registry = get_registry()
    for reg in registry.registrations():
        if reg.distribution != "asa-plugin":
            continue
        assert reg.lazy, f"{reg.role} {reg.name} is registered eagerly"
        module = sys.modules.get(reg.module) or __import__(reg.module, fromlist=["_"])
        assert callable(reg.factory) and reg.factory.__module__ == reg.module
        if reg.params is not None:  # the old import path of the params model still works
            assert getattr(module, reg.params.__name__) is reg.params, (reg.role, reg.name)


def test_integrator_descriptions_are_the_class_docstrings():
    from asa_plugin.builtins import INTEGRATOR_CLASSES
    from asa_plugin.integration.integrators import INTEGRATOR_PARAMS, INTEGRATORS

    assert {k: INTEGRATORS[k].__name__ for k in INTEGRATORS} == INTEGRATOR_CLASSES
    registry = get_registry()
    for kind, cls in INTEGRATORS.items():
        reg = registry.get("integrator", kind)
        assert reg.description == cls.__doc__.strip().splitlines()[0]
        assert reg.factory is cls and reg.params is INTEGRATOR_PARAMS[kind]


def test_stop_function_paths_are_the_factories_of_stop_functions():
    from asa_plugin.training.stop_functions import STOP_FUNCTION_FACTORIES

    registry = get_registry()
    for kind, (factory, params) in STOP_FUNCTION_FACTORIES.items():
        reg = registry.get("stop_function", kind)
        assert reg.factory is factory and reg.params is params


def test_maze_bot_skill_names_are_the_commands():
    from typing import get_args

    from asa_plugin.envs.maze_bot_params import DEFAULT_SKILLS, SkillName
    from asa_plugin.envs.maze_bot_suite import COMMANDS

    assert set(get_args(SkillName)) == set(COMMANDS) and set(DEFAULT_SKILLS) <= set(COMMANDS)


# ---- lazy third-party registrations -----------------------------------------------------------


class Size(BaseModel):
    model_config = ConfigDict(extra="forbid")
    size: int = 1


def register_plugin(name: str, **paths: str) -> None:
    class Plugin:
        @hookimpl
        def asa_register_detectors(self, register):
            for kind, path in paths.items():
                register(kind, path, params=Size, description=f"{kind} by path")

    get_plugin_manager().register(Plugin(), name=name)


def test_a_factory_path_is_imported_only_when_built(tmp_path, monkeypatch):
    (tmp_path / "asa_lazy_probe.py").write_text(textwrap.dedent("""\
        class Probe:
            def __init__(self, size=1):
                self.size = size
    """))
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.delitem(sys.modules, "asa_lazy_probe", raising=False)
    register_plugin("lazy-plugin", probe="asa_lazy_probe:Probe")
    reg = get_registry().get("detector", "probe")
    assert reg.lazy and reg.module == "asa_lazy_probe" and reg.description == "probe by path"
    assert "asa_lazy_probe" not in sys.modules
    with pytest.raises(RegistryError, match=r"detector\.size"):  # validated before importing
        get_registry().build("detector", {"kind": "probe", "size": "x"})
    assert "asa_lazy_probe" not in sys.modules
    built = get_registry().build("detector", {"kind": "probe", "size": 3})
    assert type(built).__module__ == "asa_lazy_probe" and built.size == 3
    assert reg.factory is sys.modules["asa_lazy_probe"].Probe


def test_a_factory_path_that_fails_names_the_plugin_the_path_and_the_cause(tmp_path,
                                                                          monkeypatch):
    (tmp_path / "asa_lazy_flat.py").write_text("VALUE = 3\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    register_plugin("broken-lazy", gone="asa_lazy_missing_module:Thing",
                    noattr="asa_lazy_flat:Thing", notcallable="asa_lazy_flat:VALUE")
    registry = get_registry()
    with pytest.raises(PluginError) as info:
        registry.build("detector", {"kind": "gone"})
    message = str(info.value)
    assert "plugin 'broken-lazy'" in message and "'asa_lazy_missing_module:Thing'" in message
    assert "ModuleNotFoundError" in message and "Install what the module needs" in message
    with pytest.raises(PluginError, match=r"asa_lazy_flat has no attribute 'Thing'; fix the path"):
        registry.build("detector", {"kind": "noattr"})
    with pytest.raises(PluginError, match=r"asa_lazy_flat:VALUE is a int, not a callable"):
        registry.build("detector", {"kind": "notcallable"})


@pytest.mark.parametrize("path", ["no_colon", "a.b:", ":Thing", "a b:C", "pkg.mod:Class:x"])
def test_a_malformed_factory_path_is_refused_when_registered(path):
    register_plugin("malformed", bad=path)
    with pytest.raises(RegistryError, match=r"must read 'package\.module:attr'"):
        get_registry()
