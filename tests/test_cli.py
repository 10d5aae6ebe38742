"""The asa command line: exit codes, output, error lines, argument plumbing."""

from __future__ import annotations

import json

import pytest
from conftest import TINY_SPEC, write_spec

from asa_plugin import cli

pytestmark = pytest.mark.usefixtures("fresh_registry")


def test_validate_ok_and_problems(tmp_path, capsys):
    good = write_spec(tmp_path, TINY_SPEC, "good.yaml")
    assert cli.main(["validate", str(good)]) == 0
    assert capsys.readouterr().out == f"{good}: ok\n"
    bad = write_spec(tmp_path, TINY_SPEC + "detector: {kind: tri}\nreward: {kind: hypercube, "
                     "eps: -1}\n", "bad.yaml")
    assert cli.main(["validate", str(bad)]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 2
    assert err[0].startswith(f"{bad}:5 detector.kind: unknown detector kind 'tri'; did you mean")
    assert err[1].startswith(f"{bad}:6 reward.eps: ")


def test_schema_is_json_of_the_spec(capsys):
    assert cli.main(["schema"]) == 0
    schema = json.loads(capsys.readouterr().out)
    assert schema["title"] == "AsaSpec"
    assert {"name", "env", "budget", "detector", "stop_function"} <= set(schema["properties"])


def test_plugins_table_lists_builtins(capsys):
    assert cli.main(["plugins"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["ROLE", "NAME", "DISTRIBUTION", "DESCRIPTION"]
    [trie] = [line for line in lines if line.split()[:2] == ["detector", "trie"]]
    assert "asa-plugin (0.1.0)" in trie


def _log(tmp_path, lines):
    path = tmp_path / "log.jsonl"
    path.write_text("\n".join(json.dumps(r) for r in lines) + "\n")
    return path


def test_detect_prints_candidates_and_honours_options(tmp_path, capsys):
    rows = [{"skills": s, "observations": [[float(i)] for i in range(len(s) + 1)]}
            for s in ([2, 3, 0, 1, 1, 0, 0, 1], [2, 3, 1, 0, 0, 1, 1, 0],
                      [2, 3, 0, 0, 1, 1, 0, 1], [2, 3, 1, 1, 0, 0, 1, 0])]
    path = _log(tmp_path, rows)
    args = ["detect", str(path), "--min-count", "3", "--max-length", "3", "--min-f-score", "1",
            "--json"]
    assert cli.main(args + ["--top", "2"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert [c["skills"] for c in result] == [[2, 3], [0, 0, 1]]
    assert result[0]["count"] == 4 and result[0]["f_score"] == pytest.approx(4 / 0.4375)
    assert cli.main(args + ["--min-count", "5"]) == 0  # only [0, 1] and [1, 0] occur 6 times
    assert sorted(c["skills"] for c in json.loads(capsys.readouterr().out)) == [[0, 1], [1, 0]]
    assert cli.main(args + ["--min-count", "7"]) == 0
    assert json.loads(capsys.readouterr().out) == []


def test_detect_prints_a_table_by_default_one_line_per_candidate(tmp_path, capsys):
    rows = [{"skills": s, "observations": [[float(i)] for i in range(len(s) + 1)]}
            for s in ([2, 3, 0, 1, 1, 0, 0, 1], [2, 3, 1, 0, 0, 1, 1, 0],
                      [2, 3, 0, 0, 1, 1, 0, 1], [2, 3, 1, 1, 0, 0, 1, 0])]
    args = ["detect", str(_log(tmp_path, rows)), "--min-count", "3", "--max-length", "3",
            "--min-f-score", "1"]
    assert cli.main(args + ["--json"]) == 0
    found = json.loads(capsys.readouterr().out)
    assert cli.main(args) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0].split() == ["rank", "f-score", "count", "null", "count", "skills"]
    assert len(lines) == len(found) + 2
    for rank, (line, c) in enumerate(zip(lines[1:], found), 1):
        assert line.split() == [str(rank), f"{c['f_score']:.2f}", str(c["count"]),
                                f"{c['null_count']:.4g}", *map(str, c["skills"])]
    assert lines[-1] == f"{len(found)} candidate(s), best first (f-score = count / null count; " \
        "--json for the full output)"
    assert cli.main(args + ["--min-count", "7"]) == 0
    assert capsys.readouterr().out.startswith("no candidate: no skill sequence occurs at least "
                                              "--min-count times")


def test_run_prints_a_summary_and_quiet_keeps_the_time_report(tmp_path, monkeypatch, capsys):
    from asa_plugin.run import prepare as runner
    from asa_plugin.run.summary import format_timings

    (tmp_path / "spec.yaml").write_text("name: tiny\nseed: 0\nenv: {kind: me/Env-v0}\n"
                                        "budget: {iterations: 1}\ndecision_rule: {kind: never}\n")
    (tmp_path / "metrics.csv").write_text("iteration,avg_discounted_return,avg_return\n0,0.5,1\n")
    (tmp_path / "timings.json").write_text(json.dumps({"sampling": 3.0, "learner_update": 1.0}))

    class FakeRun:  # what a finished run leaves: the folder
        def run(self, resume=False):
            return tmp_path

    monkeypatch.setattr(runner, "prepare_run", lambda spec, **kwargs: FakeRun())
    assert cli.main(["run", "s.yaml", "--quiet"]) == 0
    out, err = capsys.readouterr()
    assert err.splitlines()[:4] == ["where the time went:", *format_timings(
        {"sampling": 3.0, "learner_update": 1.0}).splitlines()[:3]]
    assert out.splitlines()[0] == f"What happened in {tmp_path} (tiny, seed 0, env me/Env-v0): " \
        "1 of 1 iterations."
    assert "No skill added: the decision rule is 'never'" in out
    assert out.splitlines()[-1] == f"run written to {tmp_path}"
    assert cli.main(["run", "s.yaml"]) == 0  # the runner prints the report itself then
    out, err = capsys.readouterr()
    assert "where the time went" not in err and "What happened in" in out


def test_detect_bad_file_gives_file_line(tmp_path, capsys):
    path = tmp_path / "log.jsonl"
    path.write_text('{"skills": [0, 1], "observations": [[0], [1], [2]]}\nnot json\n')
    assert cli.main(["detect", str(path)]) == 2
    assert capsys.readouterr().err.startswith(f"asa detect: error: {path}:2:")
    assert cli.main(["detect", str(tmp_path / "missing.jsonl")]) == 2
    assert "missing.jsonl" in capsys.readouterr().err


def test_run_and_experiment_pass_their_arguments(tmp_path, monkeypatch):
    from asa_plugin.experiment import command as experiment
    from asa_plugin.run import prepare as runner

    seen = {}

    class FakeRun:
        def run(self, resume=False):
            seen["resume"] = resume
            return tmp_path

    def fake_prepare(spec, **kwargs):
        seen["run"] = (spec, kwargs)
        return FakeRun()

    def fake_experiment(path, workers=None, aggregate_only=False, out=None, backend=None,
                        address=None):
        seen["exp"] = (str(path), workers, aggregate_only, out)
        seen["ray"] = (backend, address)
        return {"statuses": []}

    monkeypatch.setattr(runner, "prepare_run", fake_prepare)
    monkeypatch.setattr(experiment, "run_experiment", fake_experiment)
    assert cli.main(["run", "s.yaml", "--seed", "4", "--out", "d", "--budget", "iterations=2",
                     "steps_per_iteration=50", "--quiet"]) == 0
    spec, kwargs = seen["run"]
    assert spec == "s.yaml" and seen["resume"] is False
    assert kwargs == {"seed": 4, "out": "d", "budget": ["iterations=2", "steps_per_iteration=50"],
                      "resume": None, "show_progress": False}
    assert cli.main(["run", "s.yaml", "--set", "adapter.num_envs=8"]) == 0
    assert seen["run"][1]["budget"] == ["adapter.num_envs=8"]  # --set and --budget are one
    assert cli.main(["experiment", "e.yaml", "--workers", "2"]) == 0
    assert seen["exp"] == ("e.yaml", 2, False, None)
    assert cli.main(["experiment", "e.yaml", "--aggregate-only", "--out", "r"]) == 0
    assert seen["exp"] == ("e.yaml", None, True, "r")
    assert seen["ray"] == (None, None)  # the file's backend
    assert cli.main(["experiment", "e.yaml", "--backend", "ray", "--address", "head:6379"]) == 0
    assert seen["ray"] == ("ray", "head:6379")


def test_run_errors_exit_2_and_write_nothing(tmp_path, capsys):
    assert cli.main(["run"]) == 2
    assert "needs SPEC.yaml, or --resume DIR" in capsys.readouterr().err
    bad = write_spec(tmp_path, TINY_SPEC + "detector: {kind: trie, min_count: -3}\n", "bad.yaml")
    out = tmp_path / "out"
    assert cli.main(["run", str(bad), "--out", str(out)]) == 2
    assert capsys.readouterr().err.startswith(f"{bad}:5 detector.min_count: ")
    assert not out.exists()
    with pytest.raises(SystemExit) as info:
        cli.main(["run", str(bad), "--budget", "iterations"])
    assert info.value.code == 2
    assert "you must write KEY=VALUE" in capsys.readouterr().err


@pytest.mark.slow  # a subprocess
def test_output_piped_into_a_reader_that_leaves_early_is_not_an_error():
    """``asa schema | head``: no BrokenPipeError traceback, exit status 0."""
    import subprocess
    import sys

    proc = subprocess.run(
        f"{sys.executable} -m asa_plugin.cli schema | head -c 20; exit ${{PIPESTATUS[0]}}",
        shell=True, capture_output=True, text=True, check=False, executable="/bin/bash",
    )
    assert proc.returncode == 0 and "Traceback" not in proc.stderr, proc.stderr


@pytest.mark.parametrize("command", [["schema"], ["plugins"]])
def test_a_closed_stdout_ends_listing_commands_quietly(command, monkeypatch):
    class Closed:
        def write(self, text):
            raise BrokenPipeError(32, "Broken pipe")

        def flush(self):
            raise BrokenPipeError(32, "Broken pipe")

    monkeypatch.setattr("sys.stdout", Closed())
    assert cli.main(command) == 0
