"""The committed corpus of bad inputs (tests/bad_inputs/): every bad spec, experiment file and
flag is refused before any work starts, with exit status 2, ``file:LINE field: message``, no
traceback, nothing written, in under a second. (Bad trajectory files: test_bad_inputs_detect.)"""

from __future__ import annotations

import re
import time
from pathlib import Path

import pytest

from asa_plugin import cli

CORPUS = Path(__file__).resolve().parent / "bad_inputs"
SPECS = sorted((CORPUS / "specs").glob("*.yaml"))
EXPERIMENTS = sorted((CORPUS / "experiments").glob("*.yaml"))
EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def expectation(path: Path) -> str:
    first = path.read_text().splitlines()[0]
    assert first.startswith("# expect: "), f"{path.name}: the first line must be '# expect: RE'"
    return first[len("# expect: "):]


def refused(capsys, argv: list[str], path: Path | None = None, expect: str | None = None) -> str:
    started = time.perf_counter()
    try:
        status = cli.main(argv)
    except SystemExit as exc:  # argparse's own refusal of a malformed flag
        status = exc.code
    seconds = time.perf_counter() - started
    err = capsys.readouterr().err
    assert status == 2, f"{argv}: exit {status}, stderr:\n{err}"
    assert "Traceback" not in err, err
    if path is not None:
        assert re.search(re.escape(str(path)) + expect, err), f"{argv}:\n{err}\nwanted {expect}"
    assert seconds < 1.0, f"{argv}: refused after {seconds:.2f} s"
    return err


@pytest.fixture(scope="module", autouse=True)
def warm():
    """Plugins, models and torch imported once, so the timing is the refusal's own."""
    cli.main(["validate", str(EXAMPLES / "coin_gatherer_base.yaml")])


def test_the_corpus_is_there():
    assert len(SPECS) >= 30 and len(EXPERIMENTS) >= 12


@pytest.mark.parametrize("path", SPECS, ids=lambda p: p.stem)
def test_bad_specs_are_refused_by_validate_and_run(path, capsys, tmp_path):
    expect = expectation(path)
    refused(capsys, ["validate", str(path)], path, expect)
    out = tmp_path / "run"
    refused(capsys, ["run", str(path), "--out", str(out)], path, expect)
    assert not out.exists(), "a refused run must write nothing"


@pytest.mark.parametrize("path", EXPERIMENTS, ids=lambda p: p.stem)
def test_bad_experiment_files_are_refused_by_validate_and_experiment(path, capsys):
    expect = expectation(path)
    refused(capsys, ["validate", str(path)], path, expect)
    refused(capsys, ["experiment", str(path)], path, expect)


@pytest.mark.parametrize("argv, message", [
    (["run", "SPEC", "--set", "iterations=[1"], r"--set 'iterations=\[1': the value '\[1' is not valid YAML"),
    (["run", "SPEC", "--set", "=3"], r"'=3': you must write KEY=VALUE"),
    (["run", "SPEC", "--set", "adapter..num_envs=3"], r"is not a field path"),
    (["run", "SPEC", "--set", "adapter.num_envs=-1"], r"\(override\) adapter.num_envs: Input should be greater"),
    (["run", "SPEC", "--set", "iterations=1e30"], r"\(override\) budget.iterations: Input should be a valid integer"),
    (["run", "SPEC", "--seed", "-1"], r"\(override\) seed: Input should be greater than or equal to 0"),
    (["run", "--resume", "/nonexistent/run"], r"spec.yaml not found; is this an asa run directory"),
    (["run"], r"needs SPEC.yaml, or --resume DIR"),
    (["run", "/nonexistent/spec.yaml"], r"/nonexistent/spec.yaml: no such file"),
    (["experiment", "/nonexistent/e.yaml"], r"/nonexistent/e.yaml: no such file"),
    (["validate", "/nonexistent/spec.yaml"], r"/nonexistent/spec.yaml: no such file"),
    (["run", "EXPERIMENT"], r"is an experiment file; run it with `asa experiment"),
    (["experiment", "SPEC"], r"is a run spec, not an experiment file; run it with `asa run"),
])
def test_bad_flags_are_refused(argv, message, capsys, tmp_path):
    spec = str(EXAMPLES / "coin_gatherer_base.yaml")
    experiment = str(EXAMPLES / "coin_gatherer_experiment.yaml")
    argv = [spec if a == "SPEC" else experiment if a == "EXPERIMENT" else a for a in argv]
    if argv[0] == "run" and "--resume" not in argv and len(argv) > 1:
        argv += ["--out", str(tmp_path / "run")]
    err = refused(capsys, argv)
    assert re.search(message, err), err
    assert not (tmp_path / "run").exists()


def test_refused_resume_changes_leave_the_run_as_it_was(capsys, tmp_path):
    out = tmp_path / "run"
    assert cli.main(["run", str(EXAMPLES / "coin_gatherer_base.yaml"), "--out", str(out),
                     "--quiet", "--set", "iterations=2", "steps_per_iteration=40",
                     "adapter.num_envs=4"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()}
    capsys.readouterr()
    for argv in (["--seed", "3"], ["--set", "adapter.horizon=7"], ["--set", "iterations=1"]):
        refused(capsys, ["run", "--resume", str(out), *argv])
    assert {p.name: p.read_bytes() for p in out.iterdir() if p.is_file()} == before
