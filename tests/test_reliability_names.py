"""Names and paths (docs/reliability.md, "Names, paths and crashes"): experiment, condition,
figure and metric names and a run spec's ``name`` hold only [A-Za-z0-9_.-] (``file:LINE field:
message`` with a safe name to use instead); every path built from a name lies inside its folder,
for models changed in code too; symbolic links planted where the package writes its own folders
are refused, never written or deleted through; an unknown ``{placeholder}`` in an experiment's
``output_dir`` is one line, not a KeyError."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

from asa_plugin import cli
from asa_plugin.errors import AsaError
from asa_plugin.experiment.command import run_experiment
from asa_plugin.experiment.grid import ExperimentError, load_experiment, run_dir_of
from asa_plugin.spec.models import SpecError, load_spec, resolve_output_dir

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TINY = {"budget": {"iterations": 2, "steps_per_iteration": 40}, "adapter": {"num_envs": 4},
        "checkpoint_every": 1}

#: an experiment file; each line a test may replace is named by its first word (line numbers
#: are 1-based)
EXPERIMENT = """\
name: grid
output_dir: {out}
seeds: [0]
workers: 1
metrics: [avg_return]
overrides: {tiny}
conditions:
  - name: a
    spec: coin_gatherer_base.yaml
figures:
  - name: main
    conditions: [a]
"""
LINE = {"name": 1, "output_dir": 2, "metrics.0": 5, "conditions.0.name": 8, "figures.0.name": 11}
ESCAPES = {"../../../../victim": "victim", "/tmp/victim": "tmp_victim", "my run": "my_run",
           "..": "asa"}


def experiment_file(folder: Path, **changes: str) -> Path:
    """The experiment above in ``folder`` (its spec copied next to it), with lines replaced:
    ``condition='x'`` -> ``  - name: x`` and so on."""
    (folder / "coin_gatherer_base.yaml").write_text((EXAMPLES / "coin_gatherer_base.yaml")
                                                     .read_text())
    lines = EXPERIMENT.format(out=folder / "out", tiny=yaml.safe_dump(TINY, default_flow_style=True)
                              .strip()).splitlines()
    quoted = {key: json.dumps(value) for key, value in changes.items()}  # YAML's "..." too
    for key, value in quoted.items():
        index = LINE[{"condition": "conditions.0.name", "figure": "figures.0.name",
                      "metric": "metrics.0"}.get(key, key)] - 1
        prefix = {"condition": "  - name: ", "figure": "  - name: ", "name": "name: ",
                  "output_dir": "output_dir: "}.get(key)
        lines[index] = f"metrics: [{value}]" if key == "metric" else prefix + value
    path = folder / "e.yaml"
    path.write_text("\n".join(lines) + "\n")
    return path


def below(folder: Path) -> set[str]:
    return {str(p.relative_to(folder)) for p in folder.rglob("*")}


@pytest.mark.parametrize("field", ["name", "condition", "figure", "metric"])
@pytest.mark.parametrize("bad", list(ESCAPES), ids=lambda b: repr(b))
def test_an_unsafe_name_is_refused_with_its_line_and_a_safe_one(tmp_path, field, bad):
    work = tmp_path / "a" / "b" / "c" / "d"
    work.mkdir(parents=True)
    path = experiment_file(work, **{field: bad})
    before = below(tmp_path)
    with pytest.raises(ExperimentError) as refused:
        run_experiment(path)
    key = {"name": "name", "condition": "conditions.0.name", "figure": "figures.0.name",
           "metric": "metrics.0"}[field]
    message = str(refused.value)
    assert message.startswith(f"{path}:{LINE[key]} {key}: {bad!r} "), message
    assert f"e.g. {ESCAPES[bad]!r}" in message and "\n" not in message
    assert below(tmp_path) == before  # nothing written, outside or in


def test_a_spec_name_is_checked_with_its_line_and_nothing_is_written(tmp_path, monkeypatch,
                                                                     capsys):
    work = tmp_path / "work"
    work.mkdir()
    monkeypatch.chdir(work)
    spec = work / "s.yaml"
    text = (EXAMPLES / "coin_gatherer_base.yaml").read_text()
    spec.write_text(text.replace("name: coin_gatherer_base", "name: ../../escaped", 1))
    line = next(i for i, t in enumerate(spec.read_text().splitlines(), 1) if "escaped" in t)
    with pytest.raises(SpecError, match=rf"s.yaml:{line} name: '../../escaped' holds '/'.* "
                                        r"e\.g\. 'escaped'"):
        load_spec(spec)
    before = below(tmp_path)
    assert cli.main(["run", str(spec), "--quiet", "--set", "iterations=1",
                     "steps_per_iteration=40", "adapter.num_envs=4"]) == 2
    err = capsys.readouterr().err
    assert "name: '../../escaped' holds '/'" in err and err.count("\n") == 1
    assert below(tmp_path) == before  # runs/../../escaped was not created


def test_a_spec_name_changed_in_code_or_a_planted_link_cannot_leave_runs(tmp_path,
                                                                         monkeypatch):
    monkeypatch.chdir(tmp_path)
    spec, _ = load_spec(EXAMPLES / "coin_gatherer_base.yaml")
    assert resolve_output_dir(spec) == Path("runs/coin_gatherer_base/seed0")
    with pytest.raises(AsaError, match=r"name '\.\./\.\./x'.*may hold only"):
        resolve_output_dir(spec.model_copy(update={"name": "../../x"}))
    (tmp_path / "elsewhere").mkdir()
    (tmp_path / "runs").mkdir()
    (tmp_path / "runs" / "coin_gatherer_base").symlink_to(tmp_path / "elsewhere")
    with pytest.raises(AsaError, match=r"lies outside runs"):
        resolve_output_dir(spec)


def test_an_output_dir_with_an_unknown_placeholder_is_one_line(tmp_path, capsys):
    for template, problem in (("out/{foo}", "uses ['foo']"), ("out/{0}", "uses ['0']"),
                              ("out/{name!x}", "cannot be filled in"),
                              ("out/{name", "is not a valid template")):
        path = experiment_file(tmp_path, output_dir=template)
        assert cli.main(["experiment", str(path)]) == 2
        err = capsys.readouterr().err
        assert f"{path}:2 output_dir: {template!r} {problem}" in err, err
        assert err.count("\n") == 1 and "Traceback" not in err
    assert not (tmp_path / "out").exists()


def finished(exp, condition: str = "a") -> None:
    """A finished two-iteration run of ``condition`` (seed 0)."""
    run = run_dir_of(exp, condition, 0)
    run.mkdir(parents=True)
    (run / "metrics.csv").write_text("iteration,avg_return,wall_time\n0,1.0,1.0\n1,2.0,2.0\n")
    (run / "DONE").write_text("finished\n")


@pytest.mark.parametrize("what", ["figure", "metric", "condition"])
def test_names_changed_in_code_cannot_write_outside_the_output_folder(tmp_path, what):
    work = tmp_path / "x" / "y"  # out/../../escaped stays in tmp_path
    work.mkdir(parents=True)
    exp = load_experiment(experiment_file(work))
    finished(exp)
    if what == "figure":
        exp.figures[0].name = "../../escaped"
    elif what == "metric":
        exp.metrics = ["../../escaped"]
    else:
        exp.conditions[0].name = exp.figures[0].conditions[0] = "../../escaped"
    from asa_plugin.experiment.aggregate import aggregate

    before = below(tmp_path)
    with pytest.raises(AsaError, match=rf"{what} '\.\./\.\./escaped': .* holds '/'"):
        aggregate(exp)
    assert below(tmp_path) == before  # no plot, and not aggregate.csv either


@pytest.mark.parametrize("link", ["runs", "runs/a", "runs/a/seed0"])
def test_a_linked_run_or_condition_folder_is_refused_and_left_alone(tmp_path, link):
    path = experiment_file(tmp_path)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    for name in ("thesis.tex", "metrics.csv", "spec.yaml"):  # what a start-over deletes
        (elsewhere / name).write_text("mine\n")
    target = tmp_path / "out" / link
    target.parent.mkdir(parents=True, exist_ok=True)
    target.symlink_to(elsewhere)
    summary = run_experiment(path)
    (status,) = [s for _, _, s in summary["statuses"]]
    assert status.startswith("failed: run folder: ") and "is a symbolic link" in status, status
    assert f"{target} is a symbolic link (to {elsewhere})" in status
    assert below(elsewhere) == {"thesis.tex", "metrics.csv", "spec.yaml"}
    assert all((elsewhere / n).read_text() == "mine\n" for n in below(elsewhere))


def test_a_planted_lock_link_is_refused_and_its_target_kept(tmp_path):
    from asa_plugin.storage.files import lock_run_dir

    precious = tmp_path / "thesis.tex"
    precious.write_text("four years\n")
    run = tmp_path / "run"
    run.mkdir()
    (run / ".lock").symlink_to(precious)
    with pytest.raises(AsaError, match=r"\.lock is a symbolic link"):
        lock_run_dir(run)
    assert precious.read_text() == "four years\n"


@given(st.text(max_size=120))
def test_the_suggested_name_is_always_a_safe_one(name):
    from asa_plugin.storage.names import check_name, name_problem, safe_name

    suggestion = safe_name(name)
    assert name_problem(suggestion) is None
    if name_problem(name) is None:
        assert check_name(name) == name and os.sep not in name and name not in (".", "..")
