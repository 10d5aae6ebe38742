"""The layout's rules: the core (``asa_plugin/``) imports nothing from the bundled adapters or
envs, neither statically nor by a string, and the bundled plugins come through entry points;
the core's subpackages stand on floors (:data:`FLOORS`), a module imports only from its own
floor or a lower one and no modules import each other in a circle; no core module is longer
than :data:`MAX_MODULE_LINES` lines, no class than :data:`MAX_CLASS_LINES`; the core probes
no member that no contract declares (:func:`undeclared_probes`: ``getattr``/``hasattr``/
``optional_member`` of a name outside ``asa_plugin/contracts/``'s protocols), but for the
third-party objects of :data:`THIRD_PARTY_PROBES`.

The checks are functions of a folder, so that each is shown to fail on a small broken tree."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

import asa_plugin

CORE = Path(asa_plugin.__file__).resolve().parent
FORBIDDEN = ("asa_plugin.adapters", "asa_plugin.envs")

#: the core's subpackages and top-level modules, lowest floor first: a module imports only
#: from its own floor or a lower one (``asa_plugin/__init__.py``, the package's face, is on
#: none: it exports the records, and every module may read its ``__version__``)
FLOORS = ["errors", "lazy", "storage", "contracts", "plugins", "spec", "detection", "sampling",
          "training", "integration", "adapter_kit", "builtins", "run", "checks", "experiment",
          "cli"]
MAX_MODULE_LINES = 500
MAX_CLASS_LINES = 300

#: the contracts' modules: every member of a class there (protocols, optional protocols, the
#: contexts the host passes) is declared
CONTRACTS = ("contracts/protocols.py", "contracts/optional.py")

#: (core module, probed name) -> why the core may probe it: members of objects that are not
#: the contracts' (Python's, the standard library's, torch's, SB3's, Ray's, PyYAML's)
THIRD_PARTY_PROBES: dict[tuple[str, str], str] = {
    ("storage/files.py", "O_NOFOLLOW"): "os: the flag exists on POSIX systems only",
    ("storage/plain_decode.py", "__setstate__"): "Python's object protocol",
    ("contracts/boundary.py", "__dict__"): "Python objects of any class (slots have none)",
    ("checks/adapter.py", "__dict__"): "Python objects of any class (slots have none)",
    ("plugins/registration.py", "__module__"): "a registered factory: any Python callable",
    ("plugins/registry.py", "__doc__"): "a registered factory: any Python callable",
    ("plugins/registry.py", "dist"): "importlib.metadata.EntryPoint (no dist before 3.10)",
    ("run/failures.py", "__name__"): "a pluggy plugin: a module or any object",
    ("run/prepare.py", "problem"): "yaml.YAMLError: only its marked subclasses have one",
    ("training/stop_functions.py", "__name__"): "a suite's predicate: any Python callable",
    ("sampling/skill_runner.py", "shape"): "a gymnasium space (Discrete's shape is ())",
    ("sampling/numpy_policy.py", "pi_features_extractor"): "SB3 policy, share_features_extractor",
    ("sampling/numpy_policy.py", "vf_features_extractor"): "SB3 policy, share_features_extractor",
    ("sampling/numpy_policy.py", "policy_net"): "SB3 MlpExtractor (older versions: none)",
    ("sampling/numpy_policy.py", "value_net"): "SB3 MlpExtractor (older versions: none)",
    ("training/demonstrations.py", "value_net"): "SB3 MlpExtractor (older versions: none)",
    ("training/trpo.py", "log_std"): "SB3 policy: Gaussian actions only",
    ("training/trpo_fisher.py", "log_std"): "SB3 policy: Gaussian actions only",
    ("experiment/ray_backend.py", "dashboard_url"): "Ray's context (versions differ)",
    ("experiment/ray_backend.py", "address_info"): "Ray's context (versions differ)",
    ("experiment/ray_backend.py", "_private"): "Ray's internals (versions differ)",
    ("experiment/ray_backend.py", "ray_constants"): "Ray's internals (versions differ)",
    ("experiment/ray_backend.py", "ENABLE_RAY_CLUSTER"): "Ray's internals (versions differ)",
}


def _docstrings(tree: ast.AST) -> set[int]:
    """ids of the docstring nodes (a docstring may *mention* an adapter)."""
    out = set()
    for node in ast.walk(tree):
        if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef)):
            body = getattr(node, "body", [])
            if body and isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                out.add(id(body[0].value))
    return out


def _modules(root: Path) -> list[Path]:
    """Every module of the package in ``root``, in every subpackage (``__pycache__`` aside)."""
    return sorted(p for p in root.rglob("*.py") if "__pycache__" not in p.parts)


def _dotted(root: Path, path: Path) -> str:
    """``asa_plugin.run.loop`` for ``root/run/loop.py`` (``root`` is the package ``asa_plugin``)."""
    parts = path.relative_to(root).with_suffix("").parts
    parts = parts[:-1] if parts[-1] == "__init__" else parts
    return ".".join((root.name, *parts))


def forbidden_imports(root: Path) -> list[str]:
    """``file:line: name`` for each import of the bundled adapters or envs below ``root``, by
    an import statement or by a string (importlib, entry points, ...)."""
    problems = []
    for path in _modules(root):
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
                    problems.append(f"{path.relative_to(root)}:{node.lineno}: {name}")
    return problems


def import_arrows(root: Path) -> list[tuple[str, int, str, str]]:
    """``(file, line, importer, imported)`` for every import of one module of the package in
    ``root`` by another, at the top or inside a function (both tie the two modules);
    ``from pkg import name`` counts as an import of ``pkg.name`` where that is a module."""
    package = root.name
    known = {_dotted(root, p) for p in _modules(root)}
    arrows = []
    for path in _modules(root):
        importer = _dotted(root, path)
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            targets = []
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [f"{node.module}.{a.name}" if f"{node.module}.{a.name}" in known
                           else node.module for a in node.names]
            for target in targets:
                while target not in known and "." in target:
                    target = target.rpartition(".")[0]
                if target in known and target != importer and target.startswith(package):
                    arrows.append((str(path.relative_to(root)), node.lineno, importer, target))
    return arrows


def _floor(root: Path, module: str) -> str | None:
    """The floor of a module: its subpackage, or its own name at the top (None: the package)."""
    parts = module.split(".")[1:]
    return parts[0] if parts else None


def floor_problems(root: Path, floors: list[str]) -> list[str]:
    """Every module on no floor, and every import that runs back up (a module importing from a
    higher floor than its own), as ``file:line: ...``. Imports run only down or within a floor
    when this is empty, so there is no circle between floors."""
    problems = []
    for path in _modules(root):
        floor = _floor(root, _dotted(root, path))
        if floor is not None and floor not in floors:
            problems.append(f"{path.relative_to(root)}: on no floor of {floors}")
    for file, line, importer, imported in import_arrows(root):
        low, high = _floor(root, importer), _floor(root, imported)
        if None in (low, high) or low not in floors or high not in floors:
            continue
        if floors.index(high) > floors.index(low):
            problems.append(f"{file}:{line}: {importer} ({low}) imports {imported} ({high}), "
                            "a higher floor")
    return problems


def module_circles(root: Path) -> list[list[str]]:
    """The circles of modules that import each other (directly or through others), each as
    its sorted list of modules: strongly connected components of the import graph."""
    graph: dict[str, set[str]] = {}
    for _, _, importer, imported in import_arrows(root):
        graph.setdefault(importer, set()).add(imported)
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    circles = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        for nxt in graph.get(node, ()):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return circles


def size_problems(root: Path, max_module: int = MAX_MODULE_LINES,
                  max_class: int = MAX_CLASS_LINES) -> list[str]:
    """Every module longer than ``max_module`` lines and every class longer than
    ``max_class`` lines below ``root``."""
    problems = []
    for path in _modules(root):
        text = path.read_text()
        lines = len(text.splitlines())
        if lines > max_module:
            problems.append(f"{path.relative_to(root)}: {lines} lines (at most {max_module})")
        for node in ast.walk(ast.parse(text, filename=str(path))):
            if isinstance(node, ast.ClassDef):
                length = node.end_lineno - node.lineno + 1
                if length > max_class:
                    problems.append(f"{path.relative_to(root)}:{node.lineno}: class "
                                    f"{node.name} has {length} lines (at most {max_class})")
    return problems


def declared_members(root: Path, contracts: tuple[str, ...] = CONTRACTS) -> set[str]:
    """Every member of every class in the contracts' modules: methods, properties, annotated
    attributes (protocols' members, optional protocols', the contexts' fields)."""
    names: set[str] = set()
    for file in contracts:
        for node in ast.walk(ast.parse((root / file).read_text())):
            if isinstance(node, ast.ClassDef):
                for item in node.body:
                    if isinstance(item, (ast.FunctionDef, ast.AsyncFunctionDef)):
                        names.add(item.name)
                    elif isinstance(item, ast.AnnAssign) and isinstance(item.target, ast.Name):
                        names.add(item.target.id)
    return names


def _probes(root: Path, declared: set[str], optional: set[str]) -> list[tuple[str, int, str, str]]:
    """``(file, line, function, name)`` of each ``getattr``/``hasattr`` of a name not in
    ``declared`` and each ``optional_member`` of one not in ``optional``, below ``root``."""
    found = []
    for path in _modules(root):
        file = path.relative_to(root).as_posix()
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if not (isinstance(node, ast.Call) and len(node.args) >= 2
                    and isinstance(node.args[1], ast.Constant)
                    and isinstance(node.args[1].value, str)):
                continue
            func = node.func
            called = func.id if isinstance(func, ast.Name) else (
                func.attr if isinstance(func, ast.Attribute) else "")
            name = node.args[1].value
            if called in ("getattr", "hasattr"):
                known = name in declared
            elif called == "optional_member":
                known = name in optional
            else:
                continue
            if not known:
                found.append((file, node.lineno, called, name))
    return sorted(found)


def undeclared_probes(root: Path, declared: set[str], optional: set[str],
                      allowed: dict[tuple[str, str], str]) -> list[str]:
    """``file:line: probe`` for each ``getattr(x, "name", ...)`` or ``hasattr(x, "name")`` of
    a name not in ``declared`` and each ``optional_member(x, "name", ...)`` of one not in
    ``optional``, below ``root``, but for the ``(file, name)`` pairs of ``allowed``."""
    return [f"{file}:{line}: {called}(..., {name!r})"
            for file, line, called, name in _probes(root, declared, optional)
            if (file, name) not in allowed]


def test_the_core_probes_only_declared_members():
    from asa_plugin.contracts.optional import OPTIONAL_MEMBERS

    optional = {name for members in OPTIONAL_MEMBERS.values() for name in members}
    probes = _probes(CORE, declared_members(CORE), optional)
    problems = [f"{file}:{line}: {called}(..., {name!r})" for file, line, called, name in probes
                if (file, name) not in THIRD_PARTY_PROBES]
    assert not problems, ("probes of members no contract declares (declare them in "
                          "asa_plugin/contracts/optional.py):\n" + "\n".join(problems))
    unused = sorted(set(THIRD_PARTY_PROBES) - {(file, name) for file, _, _, name in probes})
    assert not unused, f"allowed probes the core no longer makes: {unused}"


def test_the_probe_count_fails_on_an_undeclared_probe(tmp_path):
    root = _fake_core(tmp_path, {
        "contracts/__init__.py": "",
        "contracts/protocols.py": ("class Skill:\n    name: str\n\n"
                                   "    def act(self): ...\n"),
        "contracts/optional.py": "class RunsToEnd:\n    def run(self): ...\n",
        "run/__init__.py": "",
        "run/loop.py": ("def f(skill, torch_policy):\n"
                        "    a = getattr(skill, 'name', None), hasattr(skill, 'act')\n"
                        "    b = getattr(skill, 'secret', None)\n"
                        "    c = hasattr(skill, 'other') or optional_member(skill, 'run')\n"
                        "    d = optional_member(skill, 'act', 'Skill')\n"
                        "    return getattr(torch_policy, 'log_std', None)\n"),
    })
    declared = declared_members(root)
    assert declared == {"name", "act", "run"}
    assert undeclared_probes(root, declared, {"run"}, {("run/loop.py", "log_std"): "torch"}) == [
        "run/loop.py:3: getattr(..., 'secret')", "run/loop.py:4: hasattr(..., 'other')",
        "run/loop.py:5: optional_member(..., 'act')"]
    assert len(undeclared_probes(root, declared, {"run"}, {})) == 4


def test_the_core_imports_nothing_from_adapters_or_envs():
    problems = forbidden_imports(CORE)
    assert not problems, "the core must not import adapters or envs:\n" + "\n".join(problems)


def test_the_core_floors_hold_and_no_modules_import_each_other_in_a_circle():
    problems = floor_problems(CORE, FLOORS)
    assert not problems, "imports that run back up:\n" + "\n".join(problems)
    circles = module_circles(CORE)
    assert not circles, f"modules that import each other in a circle: {circles}"


def test_no_core_module_or_class_is_too_long():
    problems = size_problems(CORE)
    assert not problems, "split these:\n" + "\n".join(problems)


def _fake_core(tmp_path: Path, files: dict[str, str]) -> Path:
    """A package ``asa_plugin`` of the given modules (relative path -> source) in tmp_path."""
    root = tmp_path / "asa_plugin"
    for name, source in {"__init__.py": "", **files}.items():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        (root / name).write_text(source)
    return root


LAYERED = {"low/__init__.py": "", "low/a.py": "X = 1\n",
           "high/__init__.py": "", "high/b.py": "from asa_plugin.low.a import X\n"}


def test_the_checks_pass_a_layered_tree_and_fail_a_broken_one(tmp_path):
    good = _fake_core(tmp_path / "good", LAYERED)
    assert floor_problems(good, ["low", "high"]) == [] and module_circles(good) == []
    assert forbidden_imports(good) == [] and size_problems(good) == []

    up = _fake_core(tmp_path / "up", {**LAYERED, "low/c.py": (
        "def late():\n    from asa_plugin.high import b\n    return b\n")})
    assert floor_problems(up, ["low", "high"]) == [
        "low/c.py:2: asa_plugin.low.c (low) imports asa_plugin.high.b (high), a higher floor"]
    assert floor_problems(up, ["low"]) == ["high/__init__.py: on no floor of ['low']",
                                           "high/b.py: on no floor of ['low']"]

    circle = _fake_core(tmp_path / "circle", {**LAYERED, "low/a.py": (
        "X = 1\n\n\ndef f():\n    from asa_plugin.low.d import Y\n    return Y\n"),
        "low/d.py": "from asa_plugin.low.a import X\nY = X\n"})
    assert floor_problems(circle, ["low", "high"]) == []  # within one floor
    assert module_circles(circle) == [["asa_plugin.low.a", "asa_plugin.low.d"]]

    near = _fake_core(tmp_path / "near", {**LAYERED, "low/e.py": (
        "import importlib\nM = importlib.import_module('asa_plugin.envs.maze_bot')\n"),
        "high/f.py": "from asa_plugin.adapters import options\n"})
    assert forbidden_imports(near) == ["high/f.py:1: asa_plugin.adapters",
                                       "high/f.py:1: asa_plugin.adapters.options",
                                       "low/e.py:2: asa_plugin.envs.maze_bot"]

    long = _fake_core(tmp_path / "long", {**LAYERED, "low/g.py": "x = 1\n" * 501,
                                          "low/h.py": "class C:\n" + "    x = 1\n" * 300})
    assert size_problems(long) == ["low/g.py: 501 lines (at most 500)",
                                   "low/h.py:1: class C has 301 lines (at most 300)"]


@pytest.mark.slow  # a fresh interpreter
def test_every_core_module_imports_with_adapters_and_envs_blocked():
    modules = [_dotted(CORE, p) for p in _modules(CORE) if p.stem != "__main__"]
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
    modules = [p.relative_to(root).as_posix() for folder in ("asa_plugin", "adapters", "envs")
               for p in sorted((root / folder).rglob("*.py")) if p.name != "__init__.py"]
    missing = [m for m in modules if f"`{m}`" not in page]
    assert not missing, f"docs/architecture.md does not place: {missing}"
