"""docs/writing_a_plugin.md is true: the package its code blocks make installs, registers one
strategy of each role through the entry point, and a run of the page's spec uses them all."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
from example_packages import installed_package

from asa_plugin.plugins.registry import get_registry

pytestmark = pytest.mark.slow  # installs the page's package with pip

PAGE = Path(__file__).resolve().parents[1] / "docs" / "writing_a_plugin.md"


def page_files() -> dict[str, str]:
    """The page's code blocks that start with ``# file: NAME``."""
    blocks = re.findall(r"```[a-z]*\n(.*?)```", PAGE.read_text(), flags=re.DOTALL)
    files = {}
    for block in blocks:
        first, _, rest = block.partition("\n")
        match = re.fullmatch(r"# file: (\S+)", first.strip())
        if match:
            files[match.group(1)] = rest
    return files


@pytest.fixture(scope="module")
def installed(tmp_path_factory):
    root = tmp_path_factory.mktemp("plugin_page")
    source = root / "asa-my-strategies"
    source.mkdir()
    files = page_files()
    for name in ("pyproject.toml", "my_strategies.py"):
        (source / name).write_text(files[name])
    try:
        with installed_package(source, root / "site", "my_strategies"):
            yield root, files
    finally:
        shutil.rmtree(root, ignore_errors=True)


def test_every_role_registers_through_the_entry_point(installed):
    registry = get_registry()
    expected = {"detector": "shortest_first", "decision_rule": "from_iteration",
                "reward": "manhattan", "stop_function": "still_or_n",
                "integrator": "copy_first", "skill_factory": "quick_sb3"}
    for role, name in expected.items():
        reg = registry.get(role, name)
        assert (reg.distribution, reg.version, reg.plugin) == \
            ("asa-my-strategies", "0.1.0", "my_strategies")


def test_the_pages_spec_runs_with_every_strategy(installed, tmp_path):
    from asa_plugin.run.prepare import prepare_run

    _, files = installed
    spec = tmp_path / "my_spec.yaml"
    spec.write_text(files["my_spec.yaml"])
    run = prepare_run(spec, out=str(tmp_path / "run"), show_progress=False)
    assert type(run.detector).__name__ == "ShortestFirst"
    run.run()
    events = [json.loads(line) for line in (tmp_path / "run" / "events.jsonl").read_text().splitlines()]
    added = [e for e in events if e["event"] == "skill_added"]
    assert len(added) == 1 and added[0]["source"] == "asa" and added[0]["iteration"] >= 1
    assert run.decision_rule.state_dict() == {"done": True}
    skill = run.adapter.skills[-1]
    assert type(skill.stop_function).__name__ == "StillOrN"
    assert len(added[0]["curve"]) == 2  # quick_sb3's two iterations


def test_asa_check_passes_the_pages_strategies(installed, tmp_path, capsys):
    """`asa check` on the page's spec is green, and its Python block of checkers runs."""
    from asa_plugin.cli import main

    _, files = installed
    spec = tmp_path / "my_spec.yaml"
    spec.write_text(files["my_spec.yaml"])
    assert main(["check", str(spec)]) == 0, capsys.readouterr().out
    out = capsys.readouterr().out
    for role, kind in [("detector", "shortest_first"), ("decision_rule", "from_iteration"),
                       ("reward", "manhattan"), ("stop_function", "still_or_n"),
                       ("integrator", "copy_first"), ("skill_factory", "quick_sb3")]:
        assert re.search(rf"^{role} +{kind} ", out, flags=re.MULTILINE), (role, kind)
    assert re.search(r"^detector +shortest_first +ranked best first +passed$", out,
                     flags=re.MULTILINE)
    (block,) = [b for b in re.findall(r"```python\n(.*?)```", PAGE.read_text(), flags=re.DOTALL)
                if "from asa_plugin.checks import" in b]
    exec(compile(block, "writing_a_plugin.md", "exec"), {})  # noqa: S102 - the page's own block
