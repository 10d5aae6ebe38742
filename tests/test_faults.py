"""Faults: nothing lost, nothing corrupted. A killed experiment's workers die with it and a
rerun ends as an uninterrupted one; damaged checkpoint files are named and an older complete
checkpoint is used; the window between the checkpoint renames; resume with a changed budget;
one writer per run directory."""

from __future__ import annotations

import csv
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest

from asa_plugin.run.failures import RunError
from asa_plugin.run.prepare import prepare_run
from asa_plugin.storage.files import RunLockedError, lock_run_dir, unlock_run_dir

pytestmark = pytest.mark.slow  # every test damages and resumes a run, several seconds each

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
TINY = ["iterations=12", "steps_per_iteration=40", "adapter.num_envs=4", "checkpoint_every=3",
        "decision_rule.kind=manual", "decision_rule.iterations=[4]", "detector.min_count=2",
        "skill_training.iterations=2", "skill_training.steps_per_iteration=256",
        "skill_training.num_envs=4", "skill_training.warm_start_epochs=5"]


def rows(path: Path) -> list[list[str]]:
    """metrics.csv without its wall-time column (the only one that differs between runs)."""
    with open(path, newline="") as f:
        return [r[:-1] for r in csv.reader(f)]


def run(out: Path, *, resume: bool = False, budget=TINY) -> Path:
    if resume:
        return prepare_run(None, resume=str(out), budget=None, show_progress=False).run(True)
    return prepare_run(EXAMPLES / "coin_gatherer.yaml", out=str(out), budget=list(budget),
                       show_progress=False).run()


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """An uninterrupted run of the tiny spec."""
    return run(tmp_path_factory.mktemp("reference") / "run")


def stopped_after(out: Path, iterations: int) -> Path:
    """The tiny run, stopped (as by a crash) after ``iterations`` iterations."""
    budget = [b for b in TINY if not b.startswith("iterations=")] + [f"iterations={iterations}"]
    run(out, budget=budget)
    set_budget(out, 12)  # as if the run had been started for 12 iterations
    return out


def set_budget(out: Path, iterations: int) -> str:
    import yaml

    spec = out / "spec.yaml"
    data = yaml.safe_load(spec.read_text())
    data["budget"]["iterations"] = iterations
    spec.write_text(yaml.safe_dump(data, sort_keys=False))
    return spec.read_text()


# -- damaged checkpoints ---------------------------------------------------------------------


DAMAGES = {"empty": b"", "garbage": b"\x00not JSON, npz or a zip\xff" * 3}


@pytest.mark.parametrize("damage", ["empty", "truncated", "garbage"])
@pytest.mark.parametrize("name", ["runner_state.json", "adapter/policy.pt", "adapter/state.npz",
                                  "adapter/skills.npz"])
def test_a_damaged_checkpoint_file_falls_back_to_the_previous_checkpoint(
        tmp_path, reference, name, damage):
    out = stopped_after(tmp_path / "run", 9)  # checkpoints after iterations 6 (old) and 9
    target = out / "checkpoint" / name
    data = target.read_bytes()
    target.write_bytes(data[: len(data) // 2] if damage == "truncated" else DAMAGES[damage])
    run(out, resume=True)
    assert rows(out / "metrics.csv") == rows(reference / "metrics.csv")  # nothing lost


def test_damaged_files_without_an_older_checkpoint_are_named(tmp_path):
    out = stopped_after(tmp_path / "run", 9)
    for path in (out / "checkpoint" / "runner_state.json", out / "checkpoint.old" / "runner_state.json"):
        path.write_bytes(b"garbage")
    with pytest.raises(RunError) as info:
        run(out, resume=True)
    text = str(info.value)
    assert "no loadable checkpoint" in text and "runner_state.json" in text
    assert "checkpoint.old" in text and "Traceback" not in text


def test_damaged_log_lines_are_dropped_and_reported(tmp_path, reference, capsys):
    out = stopped_after(tmp_path / "run", 9)
    with open(out / "events.jsonl", "a") as f:
        f.write('{"event": "candidates", "iter')  # a crash in the middle of a line
    with open(out / "metrics.csv", "a") as f:
        f.write("garbage,\n")
    prepare_run(None, resume=str(out), show_progress=True).run(True)
    err = capsys.readouterr().err
    assert "events.jsonl:" in err and "metrics.csv:" in err and "damaged line dropped" in err
    assert rows(out / "metrics.csv") == rows(reference / "metrics.csv")


def test_a_crash_between_the_checkpoint_renames_is_recovered(tmp_path, reference):
    """Only checkpoint.old and a complete checkpoint.tmp are left: resume uses the newer."""
    out = stopped_after(tmp_path / "run", 9)
    os.replace(out / "checkpoint", out / "checkpoint.tmp")  # the moment between the renames
    with pytest.raises(RunError, match="already holds a run"):
        run(out)  # a new run must not overwrite it
    run(out, resume=True)
    assert rows(out / "metrics.csv") == rows(reference / "metrics.csv")


# -- resume with changes ---------------------------------------------------------------------


def test_resume_with_a_longer_budget_is_kept_and_other_changes_are_refused(tmp_path, reference):
    out = stopped_after(tmp_path / "run", 9)
    spec_before = set_budget(out, 9)
    with pytest.raises(RunError, match="seed cannot change when a run is resumed"):
        prepare_run(None, resume=str(out), seed=9, show_progress=False)
    with pytest.raises(RunError, match="adapter.num_envs cannot change"):
        prepare_run(None, resume=str(out), budget=["adapter.num_envs=8"], show_progress=False)
    with pytest.raises(RunError, match="below the 9 iterations the run has done"):
        prepare_run(None, resume=str(out), budget=["iterations=5"], show_progress=False)
    assert (out / "spec.yaml").read_text() == spec_before  # nothing written by refusals
    prepare_run(None, resume=str(out), budget=["iterations=12"], show_progress=False).run(True)
    import yaml

    spec_after = yaml.safe_load((out / "spec.yaml").read_text())
    assert spec_after["budget"]["iterations"] == 12  # a later plain resume keeps it
    assert rows(out / "metrics.csv") == rows(reference / "metrics.csv")


# -- one writer per run directory ------------------------------------------------------------


HOLD = textwrap.dedent("""
    import sys, time
    from asa_plugin.storage.files import lock_run_dir
    lock_run_dir(sys.argv[1])
    print("locked", flush=True)
    time.sleep(60)
""")


def test_a_run_directory_has_one_writer_and_a_dead_writers_lock_is_taken_over(tmp_path):
    holder = subprocess.Popen([sys.executable, "-c", HOLD, str(tmp_path)],
                              stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(RunLockedError, match=f"pid {holder.pid}"):
            lock_run_dir(tmp_path)
        holder.send_signal(signal.SIGKILL)
        holder.wait(timeout=10)
        lock_run_dir(tmp_path)  # the kernel released the dead process's lock
        unlock_run_dir(tmp_path)
    finally:
        holder.kill()


# -- a killed experiment ---------------------------------------------------------------------


def children_of(pid: int) -> list[int]:
    found = []
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                stat = (entry / "stat").read_text()
            except OSError:
                continue
            if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
                found.append(int(entry.name))
    return found


def alive(pid: int) -> bool:
    try:
        stat = (Path("/proc") / str(pid) / "stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@pytest.mark.skipif(not Path("/proc").exists(), reason="needs /proc to find the workers")
def test_a_killed_experiments_workers_die_and_a_rerun_ends_as_an_uninterrupted_one(tmp_path):
    overrides = {"budget": {"iterations": 30, "steps_per_iteration": 40},
                 "adapter": {"num_envs": 4}, "checkpoint_every": 3}
    experiment = tmp_path / "e.yaml"

    def write(out: Path) -> None:
        import yaml

        experiment.write_text(yaml.safe_dump({
            "name": "kill", "output_dir": str(out), "seeds": [0], "workers": 2,
            "overrides": overrides,
            "conditions": [{"name": "a", "spec": str(EXAMPLES / "coin_gatherer_base.yaml")},
                           {"name": "b", "spec": str(EXAMPLES / "coin_gatherer_base.yaml"),
                            "overrides": {"adapter": {"horizon": 20}}}]}))

    write(tmp_path / "killed")
    env = {**os.environ, "MPLBACKEND": "Agg"}
    proc = subprocess.Popen([sys.executable, "-m", "asa_plugin.cli", "experiment", str(experiment)],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
    metrics = [tmp_path / "killed" / "runs" / c / "seed0" / "metrics.csv" for c in "ab"]
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not all(
            m.exists() and len(m.read_text().splitlines()) > 5 for m in metrics):
        time.sleep(0.2)
    workers = children_of(proc.pid)
    assert workers, "the experiment started no worker processes"
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=10)
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline and any(alive(w) for w in workers):
        time.sleep(0.2)
    assert not any(alive(w) for w in workers), "workers outlived the killed experiment"
    subprocess.run([sys.executable, "-m", "asa_plugin.cli", "experiment", str(experiment)],
                   check=True, capture_output=True, env=env)
    write(tmp_path / "whole")
    subprocess.run([sys.executable, "-m", "asa_plugin.cli", "experiment", str(experiment)],
                   check=True, capture_output=True, env=env)
    for c in "ab":
        killed = rows(tmp_path / "killed" / "runs" / c / "seed0" / "metrics.csv")
        assert len(killed) == 31  # header + 30 iterations, none twice
        assert killed == rows(tmp_path / "whole" / "runs" / c / "seed0" / "metrics.csv")
