"""Crashes and concurrency, with real kills (docs/reliability.md, "Names, paths and crashes"):
a run killed before its first checkpoint starts over on the same command, removing only what
it wrote; a second run on a busy folder is refused before it writes anything; ``asa
experiment`` with a worker killed (kill -9) retries the run from its checkpoint, or fails it,
and ends within a stated time; a local Ray instance listens on 127.0.0.1 only and leaves no
process behind when its driver is killed.

The faults come from a small plugin written by the ``fault_plugin`` fixture: at a lifecycle
hook it kills its own process (``kill``: once, marked by a file; ``kill-always``) or waits for
the test (``pause``), configured through ``ASA_TEST_FAULT``.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import signal
import socket
import struct
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import yaml

from asa_plugin.errors import AsaError
from asa_plugin.experiment.command import run_experiment
from asa_plugin.run.failures import RunError
from asa_plugin.run.prepare import prepare_run
from asa_plugin.storage.files import lock_run_dir, unlock_run_dir

pytestmark = pytest.mark.slow  # every test runs asa in a subprocess (a run killed, Ray, workers)

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"
BASE = EXAMPLES / "coin_gatherer_base.yaml"
TINY = ["iterations=3", "steps_per_iteration=40", "adapter.num_envs=4", "checkpoint_every=1"]
TINY_OVERRIDES = {"budget": {"iterations": 3, "steps_per_iteration": 40},
                  "adapter": {"num_envs": 4}, "checkpoint_every": 1}
#: the bound stated in docs/reliability.md for an experiment whose worker is killed
KILLED_WORKER_BOUND = 120.0

FAULT_PLUGIN = textwrap.dedent('''
    """Faults for the tests: ASA_TEST_FAULT is ';'-separated HOOK,ITERATION,ACTION,MARK,WHERE
    items. At hook HOOK of iteration ITERATION of a run whose folder holds WHERE in its path,
    ACTION: kill (SIGKILL this process, once: MARK is created first), kill-always, or pause
    (create MARK, then wait until MARK.go exists)."""
    import os
    import signal
    import time

    from asa_plugin.storage import files
    from asa_plugin.plugins.hookspecs import hookimpl


    def _act(hook, iteration):
        for item in filter(None, os.environ.get("ASA_TEST_FAULT", "").split(";")):
            name, at, action, mark, where = item.split(",")
            if name != hook or int(at) != iteration:
                continue
            if where and not any(where in held for held in files._held):
                continue
            if action == "kill-always":
                os.kill(os.getpid(), signal.SIGKILL)
            try:
                os.close(os.open(mark, os.O_CREAT | os.O_EXCL | os.O_WRONLY))
            except FileExistsError:
                continue  # done once already
            if action == "kill":
                os.kill(os.getpid(), signal.SIGKILL)
            while action == "pause" and not os.path.exists(mark + ".go"):
                time.sleep(0.05)


    @hookimpl
    def asa_candidate_found(iteration, candidates):
        _act("candidate_found", iteration)


    @hookimpl
    def asa_iteration_end(iteration, metrics):
        _act("iteration_end", iteration)
''')


@pytest.fixture(scope="module")
def fault_plugin(tmp_path_factory) -> Path:
    """A folder holding the fault plugin as an installed distribution (its entry point in the
    ``asa_plugin`` group); put it on PYTHONPATH of a subprocess (:func:`fault_env`)."""
    site = tmp_path_factory.mktemp("fault_plugin")
    (site / "asa_test_fault.py").write_text(FAULT_PLUGIN)
    info = site / "asa_test_fault-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: asa-test-fault\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[asa_plugin]\nasa_test_fault = asa_test_fault\n")
    return site


def fault_env(site: Path, *faults: str) -> dict[str, str]:
    path = os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH")) if p)
    return {**os.environ, "PYTHONPATH": path, "MPLBACKEND": "Agg",
            "ASA_TEST_FAULT": ";".join(faults)}


def asa(*argv: str, env: dict[str, str], timeout: float = 120.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "asa_plugin.cli", *argv], env=env, check=False,
                          capture_output=True, text=True, timeout=timeout)


def iterations(run_dir: Path) -> list[int]:
    with open(run_dir / "metrics.csv", newline="") as f:
        return [int(row["iteration"]) for row in csv.DictReader(f)]


def wait_for(path: Path, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while not path.exists():
        assert proc.poll() is None, proc.communicate()
        assert time.monotonic() < deadline, f"{path} never appeared"
        time.sleep(0.05)


@pytest.fixture(scope="module")
def stopped_run(fault_plugin, tmp_path_factory) -> Path:
    """The folder of a real ``asa run`` killed (SIGKILL) at the end of its first iteration,
    before its first checkpoint: spec.yaml, a metrics row, events, provenance, TensorBoard."""
    out = tmp_path_factory.mktemp("stopped") / "run"
    mark = out.parent / "killed"
    done = asa("run", str(BASE), "--out", str(out), "--quiet", "--set", *TINY,
               env=fault_env(fault_plugin, f"iteration_end,0,kill,{mark},"))
    assert done.returncode == -signal.SIGKILL, done.stderr
    assert iterations(out) == [0] and not (out / "checkpoint").exists()
    return out


def copy_of(run_dir: Path, to: Path) -> Path:
    to.parent.mkdir(parents=True, exist_ok=True)
    shutil.copytree(run_dir, to, symlinks=True)
    return to


def run_files(folder: Path) -> dict[str, bytes]:
    """The files at the top of a run folder with their bytes, and the names below it (what a
    live run paused in a hook keeps as it is; its TensorBoard writer may flush meanwhile)."""
    found = {str(p.relative_to(folder)): b"" for p in folder.rglob("*")}
    found.update({p.name: p.read_bytes() for p in folder.iterdir() if p.is_file()})
    return found


def tree(folder: Path) -> dict[str, bytes | str]:
    """Every entry below ``folder`` (links as their target, not followed) with its bytes, but
    the run lock's file (which names the last process that took it)."""
    found: dict[str, bytes | str] = {}
    for path in sorted(folder.rglob("*")):
        key = str(path.relative_to(folder))
        if key == ".lock":
            continue
        if path.is_symlink():
            found[key] = "-> " + os.readlink(path)
        elif path.is_file():
            found[key] = path.read_bytes()
    return found


# -- a run killed before its first checkpoint --------------------------------------------------


def test_a_run_killed_before_its_first_checkpoint_starts_over_on_the_same_command(
        stopped_run, fault_plugin, tmp_path):
    out = copy_of(stopped_run, tmp_path / "run")
    again = asa("run", str(BASE), "--out", str(out), "--quiet", "--set", *TINY,
                env=fault_env(fault_plugin))
    assert again.returncode == 0, again.stderr
    assert iterations(out) == [0, 1, 2]  # started over: iteration 0 once
    events = [json.loads(line)["iteration"] for line in
              (out / "events.jsonl").read_text().splitlines()]
    assert events.count(0) == events.count(1) == events.count(2) > 0
    assert len(list((out / "tensorboard").iterdir())) == 1  # the first run's log was removed
    from asa_plugin.run.folder import CHECKPOINTS, LOCK, RUN_FILES, TENSORBOARD

    known = RUN_FILES | {LOCK, TENSORBOARD, *CHECKPOINTS}  # what a start-over may find
    assert {p.name for p in out.iterdir()} <= known, "a run writes a file run_folder omits"
    other = copy_of(stopped_run, tmp_path / "other")  # --resume says which command to use
    with pytest.raises(RunError, match=f"start it over with `asa run SPEC --out {other}`"):
        prepare_run(None, resume=str(other), show_progress=False).run(resume=True)


def test_a_restart_removes_nothing_the_package_did_not_write(stopped_run, tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "data.csv").write_text("precious\n")
    for planted in ("thesis.tex", "notes/", "tensorboard/mine.txt", "link"):
        out = copy_of(stopped_run, tmp_path / planted.replace("/", "_") / "run")
        if planted == "link":  # a link, named as a file a run writes or not: never followed
            (out / "link").symlink_to(elsewhere)
            (out / "curve.png").symlink_to(elsewhere / "data.csv")
        elif planted.endswith("/"):
            (out / planted).mkdir()
            (out / planted / "draft.txt").write_text("mine\n")
        else:
            (out / planted).write_text("mine\n")
        before = tree(out)
        with pytest.raises(AsaError) as refused:
            prepare_run(BASE, out=str(out), budget=TINY, show_progress=False)
        line = str(refused.value)
        assert "\n" not in line and "did not write" in line and "Nothing was removed" in line
        assert planted.rstrip("/").split("/")[-1] in line, line
        assert tree(out) == before  # not a file removed, the planted ones included
        lock_run_dir(out)  # prepare_run released the lock it took
        unlock_run_dir(out)
    assert tree(elsewhere) == {"data.csv": b"precious\n"}


def test_experiment_again_starts_over_a_stopped_run_and_keeps_planted_files(
        stopped_run, tmp_path):
    for name in ("coin_gatherer_base.yaml",):
        (tmp_path / name).write_text((EXAMPLES / name).read_text())
    path = tmp_path / "e.yaml"
    path.write_text(yaml.safe_dump({
        "name": "restart", "output_dir": str(tmp_path / "out"), "seeds": [0], "workers": 1,
        "metrics": ["avg_return"], "overrides": TINY_OVERRIDES,
        "conditions": [{"name": "a", "spec": "coin_gatherer_base.yaml"},
                       {"name": "b", "spec": "coin_gatherer_base.yaml"}]}))
    runs = tmp_path / "out" / "runs"
    copy_of(stopped_run, runs / "a" / "seed0")
    copy_of(stopped_run, runs / "b" / "seed0")
    (runs / "b" / "seed0" / "thesis.tex").write_text("four years\n")
    before = tree(runs / "b" / "seed0")
    summary = run_experiment(path)
    statuses = {c: st for c, _, st in summary["statuses"]}
    assert statuses["a"] == "done" and iterations(runs / "a" / "seed0") == [0, 1, 2]
    assert statuses["b"].startswith("failed") and "thesis.tex" in statuses["b"]
    assert tree(runs / "b" / "seed0") == before


# -- the run lock ------------------------------------------------------------------------------


def test_a_second_run_on_a_busy_folder_is_refused_before_it_reads_or_writes(fault_plugin,
                                                                           tmp_path):
    out = tmp_path / "run"
    first = subprocess.Popen(
        [sys.executable, "-m", "asa_plugin.cli", "run", str(BASE), "--out", str(out), "--quiet",
         "--set", *TINY],
        env=fault_env(fault_plugin, f"candidate_found,0,pause,{tmp_path / 'p1'},",
                      f"iteration_end,0,pause,{tmp_path / 'p2'},"),
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        for pause in ("p1", "p2"):  # before the first metrics row, then before the checkpoint
            wait_for(tmp_path / pause, first)
            before = run_files(out)
            with pytest.raises(RunError, match=f"being written by another process \\(pid "
                                               f"{first.pid}"):
                prepare_run(BASE, out=str(out), seed=9, budget=TINY, show_progress=False)
            assert run_files(out) == before  # spec.yaml (seed 0), the logs as they were
            assert yaml.safe_load((out / "spec.yaml").read_text())["seed"] == 0
            (tmp_path / f"{pause}.go").touch()
        _, err = first.communicate(timeout=120)
        assert first.returncode == 0, err
    finally:
        if first.poll() is None:
            first.kill()
    assert iterations(out) == [0, 1, 2]


# -- a killed worker ---------------------------------------------------------------------------


def test_an_experiment_with_a_killed_worker_retries_or_fails_the_run_in_bounded_time(
        fault_plugin, tmp_path):
    """A real pool of 2 workers: the worker of run a is killed once after its first checkpoint
    (the run resumes from it on a new worker); run b's worker is killed every time it reaches
    iteration 0 (the run fails after WORKER_RETRIES, set to 1 here, retries)."""
    path = tmp_path / "e.yaml"
    path.write_text(yaml.safe_dump({
        "name": "killed", "output_dir": str(tmp_path / "out"), "seeds": [0], "workers": 2,
        "metrics": ["avg_return"], "overrides": TINY_OVERRIDES,
        "conditions": [{"name": "a", "spec": str(BASE)}, {"name": "b", "spec": str(BASE)}]}))
    runs = tmp_path / "out" / "runs"
    env = fault_env(fault_plugin, f"iteration_end,1,kill,{tmp_path / 'killed_a'},/runs/a/",
                    "iteration_end,0,kill-always,-,/runs/b/")
    code = ("import sys; from asa_plugin import cli; "
            "from asa_plugin.experiment import local_backend as experiment; "
            "experiment.WORKER_RETRIES = 1; "
            "sys.exit(cli.main(sys.argv[1:]))")
    started = time.monotonic()
    proc = subprocess.Popen([sys.executable, "-c", code, "experiment", str(path)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            start_new_session=True)
    try:
        out, err = proc.communicate(timeout=KILLED_WORKER_BOUND)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, err = proc.communicate()
        pytest.fail(f"asa experiment with a killed worker ran over {KILLED_WORKER_BOUND} s:\n"
                    f"{out}\n{err}")
    elapsed = time.monotonic() - started
    assert proc.returncode == 1, err  # run b failed
    assert (tmp_path / "killed_a").exists()  # run a's worker was killed
    assert "a seed 0: its worker process (pid" in out and "retry 1 of 1" in out
    assert "b seed 0: failed: its worker process died 2 times" in out
    assert iterations(runs / "a" / "seed0") == [0, 1, 2]  # resumed: every iteration once
    assert (runs / "a" / "seed0" / "DONE").exists() and not (runs / "b" / "seed0" / "DONE").exists()
    assert elapsed < KILLED_WORKER_BOUND


# -- Ray ---------------------------------------------------------------------------------------

DRIVER = textwrap.dedent('''
    import os, sys, time
    import ray
    from asa_plugin.experiment.ray_backend import _connect

    started, *_, reaper = _connect(ray, None)
    assert started
    token = getattr(reaper, "args", ["-"])[-1]  # the token it marks the processes with
    print(ray.get(ray.remote(lambda: os.getpid()).remote()), token, flush=True)
    time.sleep(300)
''')


def _proc_table() -> dict[int, int]:
    """pid -> parent pid of every live process (not zombies)."""
    table = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if fields[0] not in ("Z", "X"):
                table[int(entry.name)] = int(fields[1])
    return table


def _descendants(pid: int) -> set[int]:
    table = _proc_table()
    found, todo = set(), [pid]
    while todo:
        parent = todo.pop()
        for child, its_parent in table.items():
            if its_parent == parent and child not in found:
                found.add(child)
                todo.append(child)
    return found


def _tagged(token: str) -> set[int]:
    """Live processes whose environment carries the instance's token."""
    found = set()
    for pid in _proc_table():
        try:
            environment = Path(f"/proc/{pid}/environ").read_bytes().split(b"\0")
        except OSError:
            continue
        if f"ASA_RAY_INSTANCE={token}".encode() in environment:
            found.add(pid)
    return found


def _listening() -> dict[int, tuple[str, int]]:
    """Socket inode -> (address, port) of every listening TCP socket (IPv4 and IPv6)."""
    found = {}
    for name, family in (("tcp", socket.AF_INET), ("tcp6", socket.AF_INET6)):
        path = Path("/proc/net") / name
        if not path.exists():
            continue
        for line in path.read_text().splitlines()[1:]:
            fields = line.split()
            if fields[3] != "0A":  # TCP_LISTEN
                continue
            address, port = fields[1].split(":")
            raw = b"".join(struct.pack("<I", int(address[i:i + 8], 16))
                           for i in range(0, len(address), 8))
            found[int(fields[9])] = (socket.inet_ntop(family, raw), int(port, 16))
    return found


def _sockets(pid: int) -> set[int]:
    inodes = set()
    try:
        for fd in Path(f"/proc/{pid}/fd").iterdir():
            try:
                target = os.readlink(fd)
            except OSError:
                continue
            if target.startswith("socket:["):
                inodes.add(int(target[8:-1]))
    except OSError:
        pass
    return inodes


@pytest.fixture(scope="module")
def ray_driver():
    """A driver process that started a local Ray instance the way ``asa experiment --backend
    ray`` does (``experiment_ray._connect``) and ran one task; yields (driver, token)."""
    pytest.importorskip("ray")
    if not Path("/proc/net/tcp").exists():
        pytest.skip("needs Linux /proc")
    env = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    driver = subprocess.Popen([sys.executable, "-c", DRIVER], env=env, text=True,
                              stdout=subprocess.PIPE, stderr=subprocess.DEVNULL)
    try:
        line = driver.stdout.readline().split()
        assert len(line) == 2, "the driver did not start Ray"
        yield driver, line[1]
    finally:
        if driver.poll() is None:
            driver.kill()
        driver.wait()


def test_a_local_ray_instance_listens_on_127_0_0_1_only(ray_driver):
    driver, token = ray_driver
    members = {driver.pid} | _descendants(driver.pid) | _tagged(token)
    listening = _listening()
    addresses = {listening[i] for pid in members for i in _sockets(pid) if i in listening}
    assert len(addresses) >= 3, addresses  # the GCS, the raylet, the driver, workers...
    loopback = {"127.0.0.1", "::ffff:127.0.0.1"}
    assert {address for address, _ in addresses} <= loopback, addresses


def test_no_ray_process_outlives_a_killed_driver(ray_driver):
    driver, token = ray_driver
    instance = _descendants(driver.pid) | _tagged(token)
    assert len(instance) >= 4  # the GCS, the raylet, the agents, the workers...
    driver.send_signal(signal.SIGKILL)
    driver.wait(timeout=10)
    deadline = time.monotonic() + 20
    survivors = instance
    while time.monotonic() < deadline:
        table = _proc_table()
        survivors = {pid for pid in instance if pid in table} | _tagged(token)
        if not survivors:
            break
        time.sleep(0.5)
    names = {pid: Path(f"/proc/{pid}/cmdline").read_bytes()[:80] for pid in survivors
             if Path(f"/proc/{pid}/cmdline").exists()}
    assert not survivors, f"left behind by the killed driver: {names}"
