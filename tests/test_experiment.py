"""`asa experiment`: conditions x seeds, dependent reference-skill runs, aggregation, skipping."""

from __future__ import annotations

import csv
import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml

from asa_plugin.experiment.aggregate import aggregate
from asa_plugin.experiment.command import run_experiment
from asa_plugin.experiment.grid import ExperimentError, load_experiment

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"

TINY = {
    "budget": {"iterations": 2, "steps_per_iteration": 300},
    "adapter": {"num_envs": 6, "horizon": 25},
    "detector": {"min_count": 3},
    "skill_training": {"iterations": 1, "steps_per_iteration": 256, "num_envs": 8, "horizon": 40},
    "checkpoint_every": 1,
}


def _finished_runs(tmp_path: Path, finals: dict[tuple[str, int], float]) -> None:
    """A finished one-iteration run per (condition, seed) whose avg_return is the value."""
    for (condition, seed), value in finals.items():
        run = tmp_path / "out" / "runs" / condition / f"seed{seed}"
        run.mkdir(parents=True)
        (run / "metrics.csv").write_text(f"iteration,avg_return,wall_time\n0,{value},1.0\n")
        (run / "DONE").write_text("finished\n")


def _experiment(tmp_path: Path, workers: int = 1) -> Path:
    for name in ("coin_gatherer.yaml", "coin_gatherer_base.yaml"):
        (tmp_path / name).write_text((EXAMPLES / name).read_text())
    spec = {
        "name": "tiny",
        "output_dir": str(tmp_path / "out"),
        "seeds": [0],
        "workers": workers,
        "final_window": 1,
        "overrides": TINY,
        "conditions": [
            {"name": "bad", "spec": "coin_gatherer_base.yaml",
             "reference_skill": {"name": "bad", "at_iteration": "asa"}},
            {"name": "base", "spec": "coin_gatherer_base.yaml"},
            {"name": "asa", "spec": "coin_gatherer.yaml",
             "overrides": {"decision_rule": {"kind": "manual", "iterations": [0]}}},
            {"name": "ideal", "spec": "coin_gatherer_base.yaml",
             "reference_skill": {"name": "ideal", "at_iteration": 1}},
        ],
        "quality": {"asa": "asa", "ideal": "ideal", "bad": "bad", "also": ["base"]},
    }
    path = tmp_path / "experiment.yaml"
    path.write_text(yaml.safe_dump(spec))
    return path


@pytest.mark.slow  # worker processes
def test_grid_runs_dependencies_aggregates_and_skips_finished_runs(tmp_path):
    path = _experiment(tmp_path)
    summary = run_experiment(path)
    statuses = {(c, s): st for c, s, st in summary["statuses"]}
    assert statuses == {(c, 0): "done" for c in ("bad", "base", "asa", "ideal")}
    out = tmp_path / "out"
    # the bad skill was added at the iteration ASA chose in the same seed
    events = [json.loads(x) for x in (out / "runs/bad/seed0/events.jsonl").read_text().splitlines()]
    asa = [json.loads(x) for x in (out / "runs/asa/seed0/events.jsonl").read_text().splitlines()]
    added = [e["iteration"] for e in events if e["event"] == "skill_added"]
    assert added == [e["iteration"] for e in asa if e["event"] == "skill_added"] == [0]
    with open(out / "aggregate.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert {r["condition"] for r in rows} == {"bad", "base", "asa", "ideal"} and len(rows) == 8
    result = json.loads((out / "summary.json").read_text())
    assert set(result["skill_quality"]) == {"avg_return", "avg_discounted_return", "seeds",
                                            "ideal", "bad", "avg_return_gap",
                                            "avg_discounted_return_gap", "avg_return_per_seed",
                                            "avg_discounted_return_per_seed",
                                            "avg_return_per_seed_tiny_gap",
                                            "avg_discounted_return_per_seed_tiny_gap"}
    assert result["skill_quality"]["seeds"] == [0]
    assert result["skill_quality_by_condition"]["asa"] == result["skill_quality"]
    finals = {c: result["conditions"][c]["avg_discounted_return"]["mean"] for c in ("base", "ideal", "bad")}
    if finals["ideal"] != finals["bad"]:
        assert result["skill_quality_by_condition"]["base"]["avg_discounted_return"] == pytest.approx(
            (finals["base"] - finals["bad"]) / (finals["ideal"] - finals["bad"]))
    assert (out / "avg_return.png").stat().st_size > 1000
    table = (out / "summary.md").read_text()
    assert "| asa |" in table and "Skill quality (asa - bad) / (ideal - bad)" in table
    assert "Skill quality (base - bad) / (ideal - bad)" in table
    # what each run added: ASA's sequence by the skills' names, the references by source
    by_condition = {a["condition"]: a for a in result["skills_added"]}
    assert set(by_condition) == {"asa", "bad", "ideal"}
    chosen = next(e for e in asa if e["event"] == "skill_added")
    assert by_condition["asa"]["skills"] == chosen["skills"]
    names = by_condition["asa"]["skill_names"]
    assert len(names) == len(chosen["skills"]) and all(isinstance(n, str) for n in names)
    assert by_condition["asa"]["training_success_rate"] == chosen["curve"][-1]["success_rate"]
    assert by_condition["bad"]["source"] == "reference" and by_condition["bad"]["iteration"] == 0
    assert f"| asa | 0 | 0 | asa_1 | {', '.join(names)} | {chosen['count']} |" in table
    assert "| bad | 0 | 0 | bad | reference |" in table
    again = run_experiment(path)
    assert {st for _, _, st in again["statuses"]} == {"skipped (finished)"}
    (out / "summary.md").unlink()
    shutil.rmtree(out / "runs/bad/seed0")
    only = run_experiment(path, aggregate_only=True)
    assert {(c, st) for c, _, st in only["statuses"]} == {
        ("bad", "not run"), ("base", "finished"), ("asa", "finished"), ("ideal", "finished")}
    assert not (out / "runs/bad/seed0").exists()  # nothing was started
    assert "| bad |" not in (out / "summary.md").read_text()


@pytest.mark.slow  # worker processes
def test_parallel_workers_give_the_same_results(tmp_path):
    one = tmp_path / "one"
    two = tmp_path / "two"
    one.mkdir()
    two.mkdir()
    run_experiment(_experiment(one, workers=1))
    run_experiment(_experiment(two, workers=2))
    for condition in ("base", "asa", "bad"):
        a = (one / f"out/runs/{condition}/seed0/metrics.csv").read_text().splitlines()
        b = (two / f"out/runs/{condition}/seed0/metrics.csv").read_text().splitlines()
        strip = [line.rsplit(",", 1)[0] for line in a], [line.rsplit(",", 1)[0] for line in b]
        assert strip[0] == strip[1]  # equal but for the wall time column


def test_bad_experiment_files_name_the_field(tmp_path):
    path = tmp_path / "e.yaml"
    path.write_text("name: x\noutput_dir: o\nconditions:\n  - {name: a, spec: nope.yaml, sede: 3}\n")
    with pytest.raises(ExperimentError, match=r"conditions.0.sede: Extra inputs"):
        load_experiment(path)
    path.write_text("name: x\noutput_dir: o\nconditions:\n  - {name: a, spec: nope.yaml}\n")
    with pytest.raises(ExperimentError, match=r"e.yaml:4 conditions.0.spec: file .*nope.yaml not found"):
        run_experiment(path)


def _children(pid: int) -> set[int]:
    """Process ids whose parent is ``pid`` (Linux /proc)."""
    found = set()
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.add(int(stat.parent.name))
    return found


@pytest.mark.slow  # an experiment in a subprocess
@pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc")
def test_sigterm_stops_the_worker_processes_too(tmp_path):
    import signal
    import subprocess
    import sys
    import time

    path = _experiment(tmp_path, workers=2)
    spec = yaml.safe_load(path.read_text())
    spec["overrides"]["budget"]["iterations"] = 200  # long enough to be interrupted
    path.write_text(yaml.safe_dump(spec))
    proc = subprocess.Popen([sys.executable, "-m", "asa_plugin.cli", "experiment", str(path)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.time() + 120
        while not list((tmp_path / "out" / "runs").glob("*/seed0/metrics.csv")):
            assert time.time() < deadline and proc.poll() is None, "no run started"
            time.sleep(0.5)
        workers = {pid for child in _children(proc.pid) for pid in {child} | _children(child)}
        assert workers
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=60) != 0
        alive = workers
        for _ in range(40):  # terminated workers (and the resource tracker) exit within seconds
            alive = {pid for pid in alive if Path(f"/proc/{pid}/cmdline").exists()
                     and Path(f"/proc/{pid}/stat").read_text().split()[2] != "Z"}
            if not alive:
                break
            time.sleep(0.5)
        names = [Path(f"/proc/{pid}/cmdline").read_bytes()[:200] for pid in alive]
        assert not alive, f"worker processes {names} outlived the experiment"
    finally:
        if proc.poll() is None:
            proc.kill()


def test_skill_quality_uses_only_seeds_with_all_three_runs(tmp_path):
    exp = load_experiment(_experiment(tmp_path))
    exp.seeds, exp.metrics = [0, 1], ["avg_return"]
    finals = {("asa", 0): 3.0, ("asa", 1): 9.0, ("ideal", 0): 5.0, ("bad", 0): 1.0}
    _finished_runs(tmp_path, finals)  # ASA added no skill in seed 1: no ideal/bad
    summary = aggregate(exp)
    assert summary["conditions"]["asa"]["avg_return"]["seeds"] == [0, 1]
    quality = summary["skill_quality"]
    assert quality["seeds"] == [0] and quality["avg_return"] == pytest.approx(0.5)
    assert quality["avg_return_gap"] == {"ideal_minus_bad": 4.0, "seed_spread": 0.0}
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "seeds 0: avg_return 50.0% (ideal - bad = 4.000, seed spread 0.000)" in text


def test_skills_added_table_reads_old_and_new_events(tmp_path):
    """Runs logged before skill names were recorded show the sequence's indices."""
    exp = load_experiment(_experiment(tmp_path))
    exp.metrics = ["avg_return"]
    events = {
        "asa": {"event": "skill_added", "iteration": 7, "name": "asa_1", "source": "asa",
                "skills": [3, 3, 1], "count": 22, "null_count": 3.0, "f_score": 7.25,
                "curve": [{"success_rate": 0.5}, {"success_rate": 0.875}],
                "training_info": {"replay_success_rate": 1.0}},
        "ideal": {"event": "skill_added", "iteration": 7, "name": "ideal", "source": "reference"},
    }
    for condition in ("asa", "ideal", "base"):
        run = tmp_path / "out" / "runs" / condition / "seed0"
        run.mkdir(parents=True)
        (run / "metrics.csv").write_text("iteration,avg_return,wall_time\n0,1.0,1.0\n")
        (run / "DONE").write_text("finished\n")
        lines = [{"event": "candidates", "iteration": 0, "top": []}]
        lines += [events[condition]] if condition in events else []
        (run / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in lines))
    summary = aggregate(exp)
    assert [(a["condition"], a["iteration"]) for a in summary["skills_added"]] == [
        ("asa", 7), ("ideal", 7)]
    asa = summary["skills_added"][0]
    assert asa["skill_names"] is None and asa["training_success_rate"] == 0.875
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "| asa | 0 | 7 | asa_1 | 3, 3, 1 | 22 | 7.25 | 87.5% / 100.0% |" in text
    assert "| ideal | 0 | 7 | ideal | reference |  |  |  |" in text


def test_skills_added_table_names_old_events_by_the_runs_suite(tmp_path):
    """An event without names is named from the run's spec.yaml (its env suite's skills);
    a sequence with an index past the suite's skills (an added skill) keeps its indices, and so
    does a run whose high-level actions are not the suite's skills (its first added skill does
    not take index 17, as with HiPPO's latent skills). The success shown is the kept skill's
    (keep_best's restored iteration, else the last)."""
    exp = load_experiment(_experiment(tmp_path))
    exp.metrics = ["avg_return"]
    sequences = {"asa": ([3, 3, 15], 17), "ideal": ([3, 17], 17), "bad": ([1, 1], 3)}
    for condition, (skills, index) in sequences.items():
        run = tmp_path / "out" / "runs" / condition / "seed0"
        run.mkdir(parents=True)
        (run / "metrics.csv").write_text("iteration,avg_return,wall_time\n0,1.0,1.0\n")
        (run / "DONE").write_text("finished\n")
        (run / "spec.yaml").write_text("name: x\nenv: {kind: asa/CoinGatherer-v0, skill_cap: 150}\n")
        event = {"event": "skill_added", "iteration": 4, "name": "asa_1", "source": "asa",
                 "skill_index": index, "skills": skills, "count": 20, "f_score": 3.0,
                 "curve": [{"success_rate": 1.0}, {"success_rate": 0.25}]}
        if condition == "asa":  # keep_best restored its first iteration
            event["training_info"] = {"restored_iteration": 0, "restored_success_rate": 1.0}
        (run / "events.jsonl").write_text(json.dumps(event) + "\n")
    summary = aggregate(exp)
    names = {a["condition"]: a["skill_names"] for a in summary["skills_added"]}
    assert names == {"asa": ["region_4", "region_4", "step_S"], "ideal": None, "bad": None}
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "| asa | 0 | 4 | asa_1 | region_4, region_4, step_S | 20 | 3.00 | 100.0% |" in text
    assert "| ideal | 0 | 4 | asa_1 | 3, 17 | 20 | 3.00 | 25.0% |" in text


def test_several_quality_trios_and_a_gap_below_the_seed_spread(tmp_path):
    exp = load_experiment(_experiment(tmp_path))
    exp.seeds, exp.metrics = [0, 1], ["avg_return"]
    from asa_plugin.experiment.grid import QualityChoice

    exp.quality = [QualityChoice(asa="asa", ideal="ideal", bad="bad"),
                   QualityChoice(asa="base", ideal="ideal", bad="bad")]
    finals = {("asa", 0): 3.0, ("asa", 1): 4.0, ("ideal", 0): 5.0, ("ideal", 1): 1.0,
              ("bad", 0): 1.0, ("bad", 1): 4.0, ("base", 0): 2.0, ("base", 1): 2.0}
    _finished_runs(tmp_path, finals)
    summary = aggregate(exp)
    assert set(summary["skill_quality_by_condition"]) == {"asa", "base"}
    # ideal 3.0 vs bad 2.5 on average: a gap of 0.5 below the seed spread (2.0 / 1.5 / 0.5)
    assert summary["skill_quality"]["avg_return"] == pytest.approx((3.5 - 2.5) / 0.5)
    # seed by seed: (3 - 1) / (5 - 1) and (4 - 4) / (1 - 4); base (2 - 1) / 4 and (2 - 4) / -3
    assert summary["skill_quality"]["avg_return_per_seed"] == pytest.approx([0.5, 0.0])
    assert summary["skill_quality_by_condition"]["base"]["avg_return_per_seed"] == pytest.approx(
        [0.25, 2 / 3])
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "not meaningful" in text
    assert "per seed (avg_return) 50% / 0%" in text and "per seed (avg_return) 25% / 67%" in text


def test_per_seed_quality_is_none_where_ideal_equals_bad(tmp_path):
    exp = load_experiment(_experiment(tmp_path))
    exp.seeds, exp.metrics = [0, 1], ["avg_return"]
    finals = {("asa", 0): 3.0, ("asa", 1): 2.0, ("ideal", 0): 5.0, ("ideal", 1): 1.0,
              ("bad", 0): 1.0, ("bad", 1): 1.0}
    _finished_runs(tmp_path, finals)
    summary = aggregate(exp)
    assert summary["skill_quality"]["avg_return_per_seed"] == [pytest.approx(0.5), None]
    assert "per seed (avg_return) 50% / -" in (tmp_path / "out" / "summary.md").read_text()


def test_a_quality_over_ideal_and_bad_within_one_percent_is_flagged(tmp_path):
    """One seed has no spread; ideal -1.5000 and bad -1.4996 still make a ratio over ~0."""
    exp = load_experiment(_experiment(tmp_path))
    exp.metrics = ["avg_return"]
    for condition, value in (("asa", -1.5), ("ideal", -1.5), ("bad", -1.4996), ("base", -1.5)):
        run = tmp_path / "out" / "runs" / condition / "seed0"
        run.mkdir(parents=True)
        (run / "metrics.csv").write_text(f"iteration,avg_return,wall_time\n0,{value},1.0\n")
        (run / "DONE").write_text("finished\n")
    aggregate(exp)
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "ideal and bad score within 1% of each other, so this quality is not meaningful" in text
    for condition, value in (("ideal", -1.0), ("bad", -2.0)):  # a real gap: no warning
        (tmp_path / "out" / "runs" / condition / "seed0" / "metrics.csv").write_text(
            f"iteration,avg_return,wall_time\n0,{value},1.0\n")
    aggregate(exp)
    assert "not meaningful" not in (tmp_path / "out" / "summary.md").read_text()


def test_a_per_seed_quality_over_ideal_and_bad_within_one_percent_is_flagged(tmp_path):
    """Seed 1's ideal and bad differ by 0.0004 of 1.5: its ratio is reported as not meaningful."""
    exp = load_experiment(_experiment(tmp_path))
    exp.seeds, exp.metrics = [0, 1], ["avg_return"]
    finals = {("asa", 0): 3.0, ("asa", 1): -1.5, ("ideal", 0): 5.0, ("ideal", 1): -1.5,
              ("bad", 0): 1.0, ("bad", 1): -1.4996}
    _finished_runs(tmp_path, finals)
    quality = aggregate(exp)["skill_quality"]
    assert quality["avg_return_per_seed"] == pytest.approx([0.5, 1.0])  # the raw ratio is kept
    assert quality["avg_return_per_seed_tiny_gap"] == [False, True]
    text = (tmp_path / "out" / "summary.md").read_text()
    assert ("per seed (avg_return) 50% / n/m (n/m: ideal and bad within 1% of each other on that "
            "seed)") in text


def test_a_metric_a_condition_does_not_log_is_left_out_not_written_as_nan(tmp_path):
    """base's runs have an empty termination_rate column (an adapter that does not log it)."""
    exp = load_experiment(_experiment(tmp_path))
    exp.seeds, exp.metrics = [0, 1], ["avg_return", "termination_rate"]
    from asa_plugin.experiment.grid import GainChoice

    exp.gains = [GainChoice(condition="asa", over="base")]
    for (condition, seed), (ret, rate) in {("asa", 0): (3.0, "0.5"), ("asa", 1): (4.0, "0.25"),
                                           ("base", 0): (2.0, ""), ("base", 1): (2.5, ""),
                                           ("ideal", 0): (5.0, "1"), ("ideal", 1): (5.0, "1"),
                                           ("bad", 0): (1.0, "0"), ("bad", 1): (1.0, "0")}.items():
        run = tmp_path / "out" / "runs" / condition / f"seed{seed}"
        run.mkdir(parents=True)
        (run / "metrics.csv").write_text("iteration,avg_return,termination_rate,wall_time\n"
                                         f"0,{ret},{rate},1.0\n")
        (run / "DONE").write_text("finished\n")
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no "mean of empty slice"
        summary = aggregate(exp)
    assert summary["conditions"]["asa"]["termination_rate"]["mean"] == pytest.approx(0.375)
    assert "termination_rate" not in summary["conditions"]["base"]
    gain = summary["gains"][0]
    assert gain["avg_return"]["gain"] == pytest.approx(1.25) and "termination_rate" not in gain
    assert summary["skill_quality"]["termination_rate"] == pytest.approx((0.375 - 0) / 1)

    def no_nan(token):
        raise AssertionError(f"summary.json holds {token}")
    json.loads((tmp_path / "out" / "summary.json").read_text(), parse_constant=no_nan)
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "nan" not in text.lower() and "| base | 2.250 |  |" in text
    assert (tmp_path / "out" / "termination_rate.png").exists()


def test_a_run_starts_only_when_a_worker_is_free(tmp_path, monkeypatch):
    from asa_plugin.experiment import local_backend as experiment

    started: list[str] = []
    workers: list[object] = []

    class Conn:
        """The experiment's end of a worker's pipe: a run sent is done at once, its status
        comes one look later."""

        def __init__(self):
            self.status, self.polls = None, 0

        def send(self, job):
            if job is None:
                return
            assert self.status is None, "a run sent to a busy worker"
            _, _, run_dir, condition, seed = job
            Path(run_dir).mkdir(parents=True, exist_ok=True)
            (Path(run_dir) / "DONE").write_text("finished\n")
            (Path(run_dir) / "events.jsonl").write_text(
                json.dumps({"event": "skill_added", "iteration": 1}) + "\n")
            started.append(condition)
            self.status, self.polls = (condition, seed, "done"), 0

        def poll(self):
            self.polls += 1
            return self.status is not None and self.polls > 1

        def recv(self):
            status, self.status = self.status, None
            return status

        def close(self): ...

    class Process:
        pid, exitcode = 0, 0

        def __init__(self, target, args, name, daemon): ...

        def start(self):
            workers.append(self)
            assert len(workers) <= 2, "more worker processes than workers"

        def join(self, timeout=None): ...

        def is_alive(self):
            return False

    context = type("Context", (), {"Process": Process,
                                   "Pipe": staticmethod(lambda: (Conn(), Conn()))})
    monkeypatch.setattr(experiment.mp, "get_context", lambda _: context)
    monkeypatch.setattr(experiment, "_wait_any", lambda conns, timeout: None)
    exp = load_experiment(_experiment(tmp_path, workers=2))
    statuses = experiment._schedule(exp, tmp_path, 2)
    assert sorted(c for c, _, _ in statuses) == ["asa", "bad", "base", "ideal"]
    assert {st for _, _, st in statuses} == {"done"} and len(workers) == 2
    # bad (listed first) waits for asa; once asa is done it goes before the later-listed runs
    assert started.index("bad") < started.index("ideal")


def test_condition_names_in_quality_and_figures_are_checked_with_file_and_line(tmp_path):
    path = _experiment(tmp_path)
    spec = yaml.safe_load(path.read_text())
    spec["figures"] = [{"name": "main", "conditions": ["base", "assa"]}]
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    line = next(i for i, text in enumerate(path.read_text().splitlines(), 1) if "assa" in text)
    with pytest.raises(ExperimentError) as info:
        load_experiment(path)
    assert f"{path}:{line} figures.0.conditions.1: 'assa' is not a condition; did you mean 'asa'?" in str(info.value)
    spec["figures"] = []
    spec["quality"]["ideal"] = "idea1"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    with pytest.raises(ExperimentError, match=r"quality.ideal: 'idea1' is not a condition; did you mean 'ideal'"):
        load_experiment(path)
    spec["quality"]["ideal"] = "ideal"
    spec["conditions"][0]["reference_skill"]["at_iteration"] = "asa_"
    spec["conditions"][1]["name"] = "ideal"
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    with pytest.raises(ExperimentError) as info:
        load_experiment(path)
    assert "conditions.0.reference_skill.at_iteration: 'asa_' is not an iteration nor a condition; did you mean 'asa'?" in str(info.value)
    assert "conditions.3.name: 'ideal' is used twice" in str(info.value)


def test_figures_plot_only_their_conditions(tmp_path, monkeypatch):
    from asa_plugin.experiment import grid as experiment

    exp = load_experiment(_experiment(tmp_path))
    exp.metrics = ["avg_return"]
    exp.figures = [experiment.Figure(name="main", conditions=["asa", "base"])]
    for condition in ("asa", "base", "bad"):
        run = tmp_path / "out" / "runs" / condition / "seed0"
        run.mkdir(parents=True)
        (run / "metrics.csv").write_text("iteration,avg_return,wall_time\n0,1.0,1.0\n1,2.0,2.0\n")
        (run / "DONE").write_text("finished\n")
    drawn: dict[str, list[str]] = {}
    from asa_plugin.experiment import aggregate as aggregate_module

    monkeypatch.setattr(aggregate_module, "plot_conditions",
                        lambda curves, out, **kw: drawn.setdefault(Path(out).name, list(curves)))
    aggregate(exp)
    assert drawn == {"avg_return.png": ["bad", "base", "asa"], "main_avg_return.png": ["asa", "base"]}


def test_a_common_seeds_figure_draws_only_the_seeds_all_its_conditions_finished(tmp_path,
                                                                               monkeypatch):
    from asa_plugin.experiment import aggregate as aggregate_module
    from asa_plugin.experiment import grid as experiment

    exp = load_experiment(_experiment(tmp_path))
    exp.metrics, exp.seeds = ["avg_return"], [0, 1, 2]
    exp.figures = [experiment.Figure(name="paired", conditions=["asa", "bad"], common_seeds=True),
                   experiment.Figure(name="all", conditions=["asa", "bad"])]
    for condition, seeds in (("asa", [0, 1, 2]), ("bad", [0, 2])):  # bad did not run on seed 1
        for seed in seeds:
            run = tmp_path / "out" / "runs" / condition / f"seed{seed}"
            run.mkdir(parents=True)
            value = 10 * seed + (condition == "bad")
            (run / "metrics.csv").write_text(f"iteration,avg_return,wall_time\n0,{value},1.0\n")
            (run / "DONE").write_text("finished\n")
    drawn: dict[str, dict] = {}
    monkeypatch.setattr(aggregate_module, "plot_conditions",
                        lambda curves, out, **kw: drawn.setdefault(Path(out).name, curves))
    aggregate(exp)
    paired = drawn["paired_avg_return.png"]
    assert paired["asa"][:, 0].tolist() == [0.0, 20.0] and paired["bad"][:, 0].tolist() == [1.0, 21.0]
    assert drawn["all_avg_return.png"]["asa"][:, 0].tolist() == [0.0, 10.0, 20.0]


def test_a_condition_can_have_its_own_seeds(tmp_path):
    spec = tmp_path / "s.yaml"
    spec.write_text((Path(__file__).parent.parent / "examples" / "coin_gatherer_base.yaml").read_text())
    path = tmp_path / "e.yaml"
    path.write_text(f"name: x\noutput_dir: {tmp_path / 'out'}\nseeds: [0, 1, 2]\nconditions:\n"
                    "  - {name: a, spec: s.yaml}\n  - {name: b, spec: s.yaml, seeds: [1]}\n")
    summary = run_experiment(path, aggregate_only=True)
    assert sorted((c, s) for c, s, _ in summary["statuses"]) == [
        ("a", 0), ("a", 1), ("a", 2), ("b", 1)]


def test_seed_order_starts_every_condition_of_a_seed_first(tmp_path, monkeypatch):
    from asa_plugin.experiment import local_backend as experiment

    spec = tmp_path / "s.yaml"
    spec.write_text((Path(__file__).parent.parent / "examples" / "coin_gatherer_base.yaml").read_text())
    path = tmp_path / "e.yaml"
    path.write_text(f"name: x\noutput_dir: {tmp_path / 'out'}\nseeds: [0, 1]\norder: seed\n"
                    "conditions:\n  - {name: a, spec: s.yaml}\n  - {name: b, spec: s.yaml}\n")
    started = []
    monkeypatch.setattr(experiment, "run_job", lambda args: (started.append((args[3], args[4])),
                                                          (args[3], args[4], "done"))[1])
    experiment._schedule(load_experiment(path), tmp_path, n_workers=1)
    assert started == [("a", 0), ("b", 0), ("a", 1), ("b", 1)]


def test_backend_and_cpus_per_run_are_checked_with_file_and_line(tmp_path):
    path = _experiment(tmp_path)
    spec = yaml.safe_load(path.read_text())
    for key, value, problem in [("backend", "rey", "Input should be 'local' or 'ray'"),
                                ("cpus_per_run", 0, "Input should be greater than 0")]:
        path.write_text(yaml.safe_dump({**spec, key: value}, sort_keys=False))
        line = next(i for i, text in enumerate(path.read_text().splitlines(), 1)
                    if text.startswith(f"{key}:"))
        with pytest.raises(ExperimentError) as info:
            load_experiment(path)
        assert str(info.value) == f"{path}:{line} {key}: {problem}"


def test_the_ray_backend_without_ray_says_how_to_install_it_and_writes_nothing(
        tmp_path, monkeypatch, capsys):
    import sys

    from asa_plugin import cli

    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` fails as if Ray were absent
    path = _experiment(tmp_path)
    assert cli.main(["experiment", str(path), "--backend", "ray"]) == 2
    captured = capsys.readouterr()
    assert captured.err == ('You must install Ray to use --backend ray: pip install '
                            '"asa-plugin[ray]"\n')
    assert not (tmp_path / "out").exists()
    spec = yaml.safe_load(path.read_text())
    path.write_text(yaml.safe_dump({**spec, "backend": "ray"}))  # the file's backend
    assert cli.main(["experiment", str(path)]) == 2
    assert "You must install Ray" in capsys.readouterr().err
    assert cli.main(["experiment", str(path), "--backend", "local", "--address", "h:6379"]) == 2
    assert "--address h:6379 is the Ray cluster to join; it needs --backend ray" in (
        capsys.readouterr().err)
    assert not (tmp_path / "out").exists()


def test_sign_flip_p_is_the_share_of_sign_patterns_at_least_as_extreme():
    from asa_plugin.experiment.statistics import sign_flip_p

    assert sign_flip_p(np.ones(8)) == 2 / 256  # only all-plus and all-minus reach |8|
    assert sign_flip_p([1.0, 0.0]) == 1.0  # a zero difference flips to itself
    assert sign_flip_p([3.0, -1.0, 2.0]) == 4 / 8  # |sums| 6, 4, 2, 0 (each twice); 6 and 4 reach 4
    assert np.isnan(sign_flip_p([]))
    rng = np.random.default_rng(3)
    d = rng.normal(0.3, 1.0, size=10)
    estimate = sign_flip_p(d, exact_up_to=5, samples=200_000)  # Monte Carlo path
    assert estimate == sign_flip_p(d, exact_up_to=5, samples=200_000)  # seeded: reproducible
    assert abs(estimate - sign_flip_p(d)) < 0.01


def test_paired_gains_seed_by_seed_against_the_spread(tmp_path):
    """The gain is taken on the seeds both conditions finished (seed 2 of asa has no base), and
    called larger than the seed spread only when it is."""
    path = _experiment(tmp_path)
    spec = yaml.safe_load(path.read_text())
    spec["gains"] = [{"condition": "asa", "over": "base"}, {"condition": "ideal", "over": "base"}]
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    exp = load_experiment(path)
    exp.seeds, exp.metrics = [0, 1, 2], ["avg_return"]
    finals = {("asa", 0): 3.0, ("asa", 1): 5.0, ("asa", 2): 9.0, ("base", 0): 1.0, ("base", 1): 2.0,
              ("ideal", 0): 0.0, ("ideal", 1): 4.0}
    _finished_runs(tmp_path, finals)
    summary = aggregate(exp)
    asa, ideal = summary["gains"]
    # the final scores' percentile band over seeds is the plots' band (25-75 by default)
    assert summary["conditions"]["asa"]["avg_return"]["band"] == [4.0, 7.0]
    assert "| 25-75 percentile over seeds (avg_return) |" in (tmp_path / "out" / "summary.md").read_text()
    assert asa["seeds"] == [0, 1] and asa["avg_return"]["per_seed"] == [2.0, 3.0]
    # spreads: asa std(3, 5) = 1.0, base std(1, 2) = 0.5 -> 0.75 < gain 2.5
    assert asa["avg_return"]["gain"] == 2.5 and asa["avg_return"]["seed_spread"] == 0.75
    assert asa["avg_return"]["larger_than_spread"] and asa["avg_return"]["higher"] == 2
    # ideal: -1 and +2, gain 0.5 against a spread of (2.0 + 0.5) / 2
    assert ideal["avg_return"]["gain"] == 0.5 and not ideal["avg_return"]["larger_than_spread"]
    text = (tmp_path / "out" / "summary.md").read_text()
    assert ("Gain of asa over base, seed by seed (seeds 0, 1): avg_return +2.500 (per seed "
            "+2.000 / +3.000; higher on 2, lower on 0 of 2; larger than the seed spread 0.750 of the "
            "scores, larger than the spread 0.500 of the differences; paired sign-flip test "
            "p = 0.500)") in text  # sign patterns of (2, 3): sums 5, 1, -1, -5; two reach |5|
    assert asa["avg_return"]["sign_flip_p"] == 0.5
    # ideal: differences -1 and +2 (std 1.5) around 0.5: below both spreads
    assert "Gain of ideal over base" in text and "not larger than the seed spread 1.250" in text
    assert ideal["avg_return"]["paired_spread"] == 1.5
    assert not ideal["avg_return"]["larger_than_paired_spread"]
    exp.seeds = [0]  # one seed: no spread to compare with
    assert aggregate(exp)["gains"][0]["avg_return"]["larger_than_spread"] is None
    assert "one seed, no spread to compare with" in (tmp_path / "out" / "summary.md").read_text()
    spec["gains"] = [{"condition": "asa", "over": "bse"}]
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    with pytest.raises(ExperimentError, match=r"gains.0.over: 'bse' is not a condition; did you mean 'base'"):
        load_experiment(path)


def test_compare_gives_the_declared_gain_for_an_undeclared_pair(tmp_path):
    """`asa compare` on the written summary.json: for a pair the file declares, the same
    numbers as its `gains:` entry; for one it does not (ideal over asa), an answer as well."""
    from asa_plugin.experiment.compare import compare

    path = _experiment(tmp_path)
    spec = yaml.safe_load(path.read_text())
    spec["gains"] = [{"condition": "asa", "over": "base"}]
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    exp = load_experiment(path)
    exp.seeds, exp.metrics = [0, 1, 2], ["avg_return"]
    _finished_runs(tmp_path, {("asa", 0): 3.0, ("asa", 1): 5.0, ("asa", 2): 9.0,
                              ("base", 0): 1.0, ("base", 1): 2.0, ("ideal", 0): 0.0,
                              ("ideal", 1): 4.0, ("ideal", 2): 8.0})
    declared = aggregate(exp)["gains"][0]
    asked = compare(tmp_path / "out", "asa", "base")
    assert asked["seeds"] == declared["seeds"] == [0, 1]
    for key in ("gain", "per_seed", "higher", "lower", "seed_spread", "sign_flip_p"):
        assert asked["avg_return"][key] == declared["avg_return"][key]
    undeclared = compare(tmp_path / "out", "ideal", "asa")["avg_return"]
    assert undeclared["per_seed"] == [-3.0, -1.0, -1.0] and undeclared["lower"] == 3


def test_hypotheses_are_answered_on_all_their_seeds_and_not_before(tmp_path):
    path = _experiment(tmp_path)
    spec = yaml.safe_load(path.read_text())
    spec["seeds"] = [0, 1, 2, 3, 4]
    spec["metrics"] = ["avg_return"]
    spec["gains"] = [{"condition": "asa", "over": "base"}]
    spec["hypotheses"] = [
        {"name": "H1", "condition": "asa", "over": "base", "seeds": [1, 2, 3, 4]},
        {"name": "H2", "condition": "ideal", "over": "base"},
    ]
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    exp = load_experiment(path)
    finals = {("asa", s): 10.0 + s for s in range(5)}
    finals |= {("base", s): float(s) for s in range(5)}
    finals |= {("ideal", s): s + (1.0 if s % 2 else -1.0) for s in range(4)}  # seed 4 unfinished
    _finished_runs(tmp_path, finals)
    h1, h2 = aggregate(exp)["hypotheses"]
    # +10 on each of the 4 seeds: only 2 of the 16 sign patterns reach |40|, p = 0.125 >= 0.05
    assert h1["gain"] == 10.0 and h1["higher"] == 4 and h1["p"] == 0.125 and h1["held"] is False
    assert h1["seeds"] == [1, 2, 3, 4] and h1["missing_seeds"] == []
    assert h2["held"] is None and h2["missing_seeds"] == [4]  # no verdict on part of the seeds
    text = (tmp_path / "out" / "summary.md").read_text()
    assert "| H1 | asa over base | avg_return | 1, 2, 3, 4 | +10.000 | 4 / 0 | 0.1250 | **not held**" in text
    assert "| H2 | ideal over base | avg_return | 0, 1, 2, 3, 4 |" in text and "not yet: seeds 4" in text
    assert "| asa over base | avg_return | 5 | 12.000 | 2.000 | +10.000 | 5 / 0 | 0.062 |" in text
    # the comparisons come first, one row each, every metric side by side
    assert text.startswith("Each comparison in one row")
    assert "| asa over base | 0-4 | 12.000 vs 2.000: +10.000, 5 / 0, p 0.062 |" in text
    spec["hypotheses"] = [{"name": "H1", "condition": "asa", "over": "bas", "seeds": [9],
                           "metric": "coins"}]
    path.write_text(yaml.safe_dump(spec, sort_keys=False))
    with pytest.raises(ExperimentError) as err:
        load_experiment(path)
    text = str(err.value)
    assert "hypotheses.0.over: 'bas' is not a condition; did you mean 'base'" in text
    assert "hypotheses.0.metric: 'coins' is not one of the experiment's metrics" in text
    assert "hypotheses.0.seeds: 'asa' does not run seeds [9]" in text


def test_the_progress_line_gives_the_runs_own_time_and_the_time_elapsed(tmp_path, capsys):
    import re

    from asa_plugin.experiment.plan import RunPlan

    plan = RunPlan(load_experiment(_experiment(tmp_path)), tmp_path)
    name, seed = next(plan.startable())[3:]  # counted as running from here
    plan.report((name, seed, "done"))
    plan.report(("asa", 0, "not run: base seed 0 did not finish"))  # never started here
    lines = capsys.readouterr().out.splitlines()
    assert re.fullmatch(rf"\[experiment\] 1/\d+ {name} seed 0: done \(\d+\.\d min, \d+\.\d min "
                        r"elapsed\)", lines[0]), lines[0]
    assert re.fullmatch(r"\[experiment\] 2/\d+ asa seed 0: not run: base seed 0 did not finish "
                        r"\(\d+\.\d min elapsed\)", lines[1]), lines[1]
    assert not plan.running


def test_seed_ranges_are_compact():
    from asa_plugin.experiment.report import seed_ranges

    assert seed_ranges([0, 1, 2, 5, 7, 8]) == "0-2, 5, 7-8"
    assert seed_ranges([8, 9, 10, 11, 12, 13, 14, 15]) == "8-15"
    assert seed_ranges([3]) == "3" and seed_ranges([]) == ""
    assert seed_ranges([2, 0, 1]) == "0-2"


def test_skill_quality_line_says_when_ideal_and_bad_scored_the_same():
    """A metric whose ideal and bad runs scored the same has no skill quality (the ratio's
    denominator is 0): the summary says so instead of leaving the metric out."""
    from asa_plugin.experiment.report import summary_markdown

    quality = {"seeds": [0, 1], "ideal": "ideal", "bad": "bad",
               "avg_discounted_return": None, "avg_discounted_return_per_seed": [None, None],
               "avg_return": 0.5,
               "avg_return_gap": {"ideal_minus_bad": 2.0, "seed_spread": 0.1}}
    conditions = {c: {} for c in ("asa", "ideal", "bad")}
    summary = {"experiment": "e", "final_window": 5, "conditions": conditions,
               "skill_quality_by_condition": {"asa": quality}}
    text = summary_markdown(summary, ["avg_discounted_return", "avg_return"])
    (line,) = [x for x in text.splitlines() if x.startswith("Skill quality")]
    assert "avg_discounted_return n/m (ideal and bad scored the same)" in line
    assert "avg_return 50.0% (ideal - bad = 2.000" in line
    assert line.index("avg_discounted_return") < line.index("avg_return 50.0%")  # the metrics' order
