"""The README's snippets work as written, and CI runs the README's test command."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
README = (ROOT / "README.md").read_text()


def _blocks(language: str) -> list[str]:
    return re.findall(rf"```{language}\n(.*?)```", README, flags=re.DOTALL)


def test_python_snippet_runs_and_finds_the_planted_sequence(monkeypatch, capsys):
    monkeypatch.chdir(ROOT)
    (snippet,) = _blocks("python")
    exec(compile(snippet, "README.md", "exec"), {})  # noqa: S102  (the README snippet itself)
    first = capsys.readouterr().out.splitlines()[0]
    assert first.startswith("(2, 2, 5, 8, 8)")  # the sample's planted sequence ranks first


@pytest.mark.slow  # a one-minute training run
def test_quick_look_command_detects_trains_and_integrates(tmp_path, capsys):
    """The README's quick look adds a skill (detection, training, integration) in a short run,
    and says so at its end, with the time report (kept by --quiet)."""
    import json
    import shlex

    from asa_plugin import cli

    (quick,) = _blocks("sh")
    argv = shlex.split(quick.replace("\\\n", " "))
    assert argv[:2] == ["asa", "run"]
    argv = [str(ROOT / a) if a.startswith("examples/") else a for a in argv[1:]]
    out = tmp_path / "quick"
    argv[argv.index("--out") + 1] = str(out)
    assert cli.main(argv + ["--quiet"]) == 0
    events = [json.loads(line) for line in (out / "events.jsonl").read_text().splitlines()]
    assert [e["event"] for e in events].count("skill_added") == 1
    printed, err = capsys.readouterr()
    assert err.startswith("where the time went:\n")
    assert "\nSkill asa_1 added after iteration 5, for the sequence [" in printed
    assert f"Where to look, in {out}: events.jsonl" in printed


def test_yaml_snippet_validates(tmp_path):
    from asa_plugin.spec.models import load_spec

    (snippet,) = _blocks("yaml")
    path = tmp_path / "spec.yaml"
    path.write_text(snippet)
    spec, _ = load_spec(path)
    assert spec.decision_rule.kind == "f_score_jump" and spec.budget.iterations == 300
    assert yaml.safe_load(snippet)["env"]["kind"] == "asa/CoinGatherer-v0"


def test_ci_runs_the_readme_test_command_and_fails_on_no_tests():
    bash = _blocks("bash")
    assert len(bash) == 2, "the README has exactly two set-up commands"
    main_job, tests = (b.strip() for b in bash)
    assert "asa run examples/coin_gatherer.yaml" in main_job
    assert tests.endswith("python -m pytest -q")
    ci = (ROOT / ".ci" / "run").read_text()
    assert "torch==2.13.0" in ci and '-e ".[dev]"' in ci and "python -m pytest -q" in ci
    # the README and CI install the same pinned versions
    assert "-c constraints.txt" in main_job and "-c constraints.txt" in tests
    assert "-c constraints.txt" in ci and (ROOT / "constraints.txt").exists()
    assert '"$rc" -eq 5' in ci  # pytest's "no tests collected" does not pass silently


#: where the code, the examples and the docs name result folders
_NAMING_RESULTS = ("asa_plugin", "adapters", "envs", "examples", "benchmarks", "docs",
                   "README.md", "results/README.md")
#: a folder or file under results/ (placeholders such as ``results/NAME`` are in capitals)
_RESULTS_PATH = re.compile(r"results/([a-z0-9_]+|[A-Z]+\.md)\b")


def _superseded_sets() -> set[str]:
    """The folders results/README.md lists as superseded (they left the tree)."""
    text = (ROOT / "results" / "README.md").read_text()
    section = text.split("## Superseded result sets", 1)[1]
    return set(re.findall(r"^\| `([A-Za-z0-9_]+)` \|", section, flags=re.MULTILINE))


def test_every_named_result_folder_exists_or_is_listed_as_superseded():
    """A result folder named in the code or the docs is in the tree, or results/README.md says
    which commit holds it (its superseded table), so no reference leads nowhere."""
    superseded = _superseded_sets()
    assert "maze_bot_backward" in superseded  # the table is read
    missing = []
    for top in _NAMING_RESULTS:
        path = ROOT / top
        files = [path] if path.is_file() else [
            p for p in path.rglob("*") if p.suffix in {".py", ".md", ".yaml", ".sh"}]
        for f in files:
            for name in _RESULTS_PATH.findall(f.read_text(errors="replace")):
                if not (ROOT / "results" / name).exists() and name not in superseded:
                    missing.append(f"{f.relative_to(ROOT)}: results/{name}")
    assert not missing, "result folders named but neither in the tree nor superseded: " + \
        ", ".join(sorted(set(missing)))
