"""The layout's rules: the core (``asa_plugin/``) imports nothing from the bundled adapters or
envs, neither statically nor by a string, and the bundled plugins come through entry points."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import asa_plugin

CORE = Path(asa_plugin.__file__).resolve().parent
FORBIDDEN = ("asa_plugin.adapters", "asa_plugin.envs")


def _docstrings(tree: ast.AST) -> set[int]:
    """ids of the docstring nodes (a docstring may *mention* an adapter)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = getattr(node, "body", [])
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def test_the_core_imports_nothing_from_adapters_or_envs():
    problems = []
    for path in sorted(CORE.glob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        docs = _docstrings(tree)
        for node in ast.walk(tree):
            names = []
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module:
                names = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            elif (isinstance(node, ast.Constant) and isinstance(node.value, str)
                  and id(node) not in docs):
                names = [node.value]  # an import by string (importlib, entry points, ...)
            for name in names:
                if any(name == f or name.startswith(f + ".") or f"{f}." in name or name.endswith(f)
                       for f in FORBIDDEN):
                    problems.append(f"{path.name}:{node.lineno}: {name}")
    assert not problems, "the core must not import adapters or envs:\n" + "\n".join(problems)


@pytest.mark.slow  # a fresh interpreter
def test_every_core_module_imports_with_adapters_and_envs_blocked():
    modules = [f"asa_plugin.{p.stem}" for p in sorted(CORE.glob("*.py")) if p.stem != "__main__"]
    code = f"""
import importlib, sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.startswith(("asa_plugin.adapters", "asa_plugin.envs")):
            raise ImportError("blocked by the architecture test: " + name)
        return None
sys.meta_path.insert(0, Block())
for module in {modules!r}:
    importlib.import_module(module)
print("ok", len({modules!r}))
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          check=False)
    assert proc.returncode == 0 and proc.stdout.startswith("ok"), proc.stderr[-3000:]


def test_bundled_adapters_and_envs_come_through_the_entry_point_group():
    from importlib.metadata import distribution

    from asa_plugin.plugins.registry import get_registry

    points = {ep.name: ep.value for ep in distribution("asa-plugin").entry_points
              if ep.group == "asa_plugin"}
    assert points == {"asa_plugin.builtins": "asa_plugin.builtins",
                      "asa_plugin.adapters": "asa_plugin.adapters.plugin",
                      "asa_plugin.envs": "asa_plugin.envs.plugin"}
    registry = get_registry()
    for role, name, plugin in [("adapter", "options", "asa_plugin.adapters"),
                               ("env", "asa/MazeBot-v0", "asa_plugin.envs"),
                               ("detector", "trie", "asa_plugin.builtins")]:
        reg = registry.get(role, name)
        assert (reg.plugin, reg.distribution) == (plugin, "asa-plugin")


@pytest.mark.slow  # builds every role, several seconds
def test_the_documented_factory_calls_are_the_ones_the_runner_makes(monkeypatch, tmp_path):
    """docs/architecture.md and hookspecs.py give each role's factory call; building a run
    makes exactly those calls (the host-supplied keyword arguments besides the params)."""
    import re

    from asa_plugin.plugins import hookspecs
    from asa_plugin.plugins.registry import Registry
    from asa_plugin.run.loop import Run
    from asa_plugin.spec.models import load_spec

    table = (Path(__file__).resolve().parents[1] / "docs" / "architecture.md").read_text()
    documented = {}
    for role, call in re.findall(r"^\| (\w+) \| `factory\((.*?)\)` \|", table, flags=re.MULTILINE):
        documented[role] = {part.split("=")[0].strip() for part in call.split(",")
                            if part.strip() and not part.strip().startswith("**")}
    assert set(documented) == set(hookspecs.ROLES)
    for role, hook in hookspecs.REGISTRATION_HOOKS.items():
        doc = " ".join(getattr(hookspecs, hook).__doc__.split())
        for name in documented[role]:
            assert f"{name}=" in doc, (role, name)

    made: dict[str, set] = {}
    original = Registry.build

    def recording(self, role, config, **extra):
        made.setdefault(role, set()).update(extra)
        return original(self, role, config, **extra)

    monkeypatch.setattr(Registry, "build", recording)
    examples = Path(__file__).resolve().parents[1] / "examples"
    spec, _ = load_spec(examples / "coin_gatherer.yaml",
                        overrides={"budget": {"iterations": 1}, "adapter": {"num_envs": 4}})
    run = Run(spec, tmp_path / "r", show_progress=False)
    import numpy as np

    from asa_plugin.contracts.protocols import StopFunctionContext
    from asa_plugin.training.normalization import RunningNormalizer

    run.registry.build("stop_function", spec.stop_function, context=StopFunctionContext(
        np.zeros((1, 9)), RunningNormalizer.fit(np.ones((2, 9))), skill_cap=150))  # as
    # _add_asa_skill does
    for role, names in documented.items():
        assert made.get(role, set()) == names, role


def test_the_architecture_page_maps_every_module():
    root = Path(__file__).resolve().parents[1]
    page = (root / "docs" / "architecture.md").read_text()
    modules = [f"{folder}/{p.name}" for folder in ("asa_plugin", "adapters", "envs")
               for p in sorted((root / folder).glob("*.py")) if p.name != "__init__.py"]
    missing = [m for m in modules if f"`{m}`" not in page]
    assert not missing, f"docs/architecture.md does not place: {missing}"
