"""`asa experiment --backend ray` on a local Ray instance with 2 CPUs: the local backend's
results for the same seeds, a worker killed mid-run retried by Ray to the same results, finished
runs skipped."""

from __future__ import annotations

import csv
import json
import os
import signal
import threading
import time
from pathlib import Path

import pytest
import yaml
from test_experiment import _experiment

from asa_plugin.experiment.command import run_experiment

pytestmark = pytest.mark.slow  # starts Ray

ray = pytest.importorskip("ray")

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.fixture(scope="module", autouse=True)
def ray_instance():
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    yield
    ray.shutdown()


TIMED = ("wall_time", "time_")  # columns no seed fixes


def untimed_rows(path: Path) -> list[dict[str, str]]:
    """A CSV's rows without the wall-clock columns."""
    with open(path, newline="") as f:
        return [{k: v for k, v in row.items() if not k.startswith(TIMED)}
                for row in csv.DictReader(f)]


def untimed_summary(path: Path) -> dict:
    summary = json.loads(path.read_text())
    for condition in summary["conditions"].values():
        for key in [k for k in condition if k.startswith(TIMED)]:
            del condition[key]
    return summary


def untimed_events(path: Path) -> list[dict]:
    return [{k: v for k, v in json.loads(line).items() if not k.endswith("seconds")}
            for line in path.read_text().splitlines()]


def with_backend(path: Path, **settings) -> Path:
    spec = yaml.safe_load(path.read_text())
    spec.update(settings)
    path.write_text(yaml.safe_dump(spec))
    return path


def test_ray_gives_the_local_backends_outputs_and_a_rerun_skips_finished_runs(tmp_path, capsys):
    local, on_ray = tmp_path / "local", tmp_path / "ray"
    local.mkdir()
    on_ray.mkdir()
    run_experiment(_experiment(local))
    # 2 CPUs per run on 2 CPUs: one run at a time, and bad still waits for asa's decision
    path = with_backend(_experiment(on_ray), backend="ray", cpus_per_run=2)
    capsys.readouterr()
    summary = run_experiment(path)
    out = capsys.readouterr().out
    assert {(c, st) for c, _, st in summary["statuses"]} == {
        (c, "done") for c in ("bad", "base", "asa", "ideal")}
    progress = [line for line in out.splitlines() if line.startswith("[experiment] queued")]
    assert progress[-1] == "[experiment] queued 0, running 0, done 4, failed 0"
    assert not any("running 2" in line for line in progress)  # the CPU request was honoured
    for name in ("aggregate.csv", "summary.csv"):
        assert untimed_rows(on_ray / "out" / name) == untimed_rows(local / "out" / name)
    assert untimed_summary(on_ray / "out/summary.json") == untimed_summary(local / "out/summary.json")
    for condition in ("bad", "base", "asa", "ideal"):
        run = f"out/runs/{condition}/seed0"
        assert untimed_rows(on_ray / run / "metrics.csv") == untimed_rows(local / run / "metrics.csv")
        assert untimed_events(on_ray / run / "events.jsonl") == untimed_events(
            local / run / "events.jsonl")
    for name in ("avg_return.png", "summary.md"):
        assert (on_ray / "out" / name).exists()

    again = run_experiment(path)
    assert {st for _, _, st in again["statuses"]} == {"skipped (finished)"}


def kill_grid(folder: Path, **settings) -> Path:
    folder.mkdir()
    path = folder / "e.yaml"
    path.write_text(yaml.safe_dump({
        "name": "kill", "output_dir": str(folder / "out"), "seeds": [0, 1], **settings,
        "overrides": {"budget": {"iterations": 20, "steps_per_iteration": 40},
                      "adapter": {"num_envs": 4}, "checkpoint_every": 3},
        "conditions": [{"name": "a", "spec": str(EXAMPLES / "coin_gatherer_base.yaml")}]}))
    return path


def kill_after_a_checkpoint(run_dir: Path, killed: list[int], timeout: float = 120.0) -> None:
    """SIGKILL the process that holds ``run_dir``'s lock once the run has a checkpoint and
    before it finishes; its pid goes to ``killed``."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not (run_dir / "DONE").exists():
        metrics = run_dir / "metrics.csv"
        if (run_dir / "checkpoint").exists() and len(metrics.read_text().splitlines()) > 4:
            pid = int((run_dir / ".lock").read_text().split()[1])
            assert pid != os.getpid()
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)
            return
        time.sleep(0.05)


def test_a_worker_killed_mid_run_is_retried_from_its_checkpoint_to_the_same_results(tmp_path):
    run_experiment(kill_grid(tmp_path / "whole"), workers=2)
    path = kill_grid(tmp_path / "killed", backend="ray")
    run_dir = tmp_path / "killed/out/runs/a/seed0"
    killed: list[int] = []
    killer = threading.Thread(target=kill_after_a_checkpoint, args=(run_dir, killed))
    killer.start()
    summary = run_experiment(path)
    killer.join()
    assert killed, "the run finished before its worker could be killed"
    assert {st for _, _, st in summary["statuses"]} == {"done"}
    holder = int((run_dir / ".lock").read_text().split()[1])
    assert holder != killed[0]  # another worker took the lock over and finished the run
    for seed in (0, 1):
        rows = untimed_rows(tmp_path / f"killed/out/runs/a/seed{seed}/metrics.csv")
        assert len(rows) == 20  # every iteration once
        assert rows == untimed_rows(tmp_path / f"whole/out/runs/a/seed{seed}/metrics.csv")
    assert untimed_rows(tmp_path / "killed/out/aggregate.csv") == untimed_rows(
        tmp_path / "whole/out/aggregate.csv")


HOLD = """
import sys, time
from asa_plugin.storage.files import lock_run_dir
lock_run_dir(sys.argv[1])
print("locked", flush=True)
time.sleep(float(sys.argv[2]))
"""


def test_a_task_waits_for_the_lock_a_dead_nodes_process_still_holds(tmp_path, monkeypatch):
    import subprocess
    import sys

    from asa_plugin.experiment import ray_backend as experiment_ray
    from asa_plugin.experiment.grid import load_experiment
    from asa_plugin.experiment.plan import RunPlan

    exp = load_experiment(_experiment(tmp_path))
    args = next(RunPlan(exp, tmp_path).startable())  # the first run that can start: base
    monkeypatch.setattr(experiment_ray, "LOCK_POLL", 0.1)
    holder = subprocess.Popen([sys.executable, "-c", HOLD, args[2], "1.5"],
                              stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "locked"
    monkeypatch.setattr(experiment_ray, "LOCK_WAIT", 0.0)  # no wait: the holder is named
    assert experiment_ray._run_task(args)[2].startswith(
        f"failed: {args[2]} is being written by another process (pid {holder.pid}")
    monkeypatch.setattr(experiment_ray, "LOCK_WAIT", 60.0)  # the lock lapses: the run goes on
    assert experiment_ray._run_task(args) == ("base", 0, "done")
    holder.wait(timeout=10)
