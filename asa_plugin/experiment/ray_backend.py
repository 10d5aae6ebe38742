"""``asa experiment --backend ray``: the runs of a grid as Ray tasks, on a local Ray instance or
on a cluster (``docs/ray.md``).

The plan is the local backend's (:class:`asa_plugin.experiment.plan.RunPlan`: the same runs
skipped, in the same order, waiting for the same ASA runs) and each run is the same job
(:func:`asa_plugin.experiment.job.run_job`), in a Ray task that reserves ``cpus_per_run`` CPUs. Runs
are handed to Ray only when the cluster has room for them, so a run whose ASA run just finished
is not queued behind every independent run.

The run folders are the contract between the tasks and this process (the driver): a task
writes only its run folder, holding the folder's lock (``.lock``, ``flock``); the driver reads
``DONE``, ``events.jsonl`` and ``metrics.csv``. The output folder must therefore be on storage
every node sees at the same path. A task whose worker process or node dies is retried by Ray
(``RETRIES`` times) and resumes the run from its last checkpoint. Ray is imported only here,
and only when a grid runs on it.

A local Ray instance (no ``--address``, no ``RAY_ADDRESS``) listens on 127.0.0.1 only: Ray's
GCS, raylet and workers take no authentication, so on an address other machines reach anyone
there could run code as this user. Its processes end with the driver, however the driver ends
(:mod:`asa_plugin.experiment.ray_reaper`).
"""

from __future__ import annotations

import os
import secrets
import signal
import subprocess
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

from asa_plugin.experiment.grid import ExperimentError, ExperimentSpec, run_dir_problem
from asa_plugin.experiment.job import exit_on_sigterm, run_job
from asa_plugin.experiment.plan import RunPlan
from asa_plugin.storage.files import RunLockedError, lock_run_dir, unlock_run_dir

#: times Ray starts a run's task again after its worker process or node died
RETRIES = 3
#: seconds a task waits for its run folder's lock: the lock of a process on a node that died
#: stays held on NFS until the server's lease expires (90 s by default)
LOCK_WAIT = 120.0
LOCK_POLL = 5.0  # seconds between two tries

INSTALL = 'You must install Ray to use --backend ray: pip install "asa-plugin[ray]"'


def import_ray() -> Any:
    """The ``ray`` module, or an :class:`ExperimentError` saying how to install it."""
    try:
        import ray
    except ImportError:
        raise ExperimentError(INSTALL) from None
    return ray


def schedule_on_ray(exp: ExperimentSpec, base_dir: Path, address: str | None = None,
                    max_running: int | None = None) -> list[tuple[str, int, str]]:
    """Run every unfinished (condition, seed) by the rules of :class:`RunPlan`, one Ray task per
    run. Returns the statuses, as the local backend does.

    ``address``: the cluster to join (default ``RAY_ADDRESS``, else a new local Ray instance,
    shut down at the end); a Ray already initialised in this process is used as it is.
    ``max_running``: at most this many runs at a time (default: as many as the cluster's CPUs
    hold, ``CPUs // cpus_per_run``, checked again as nodes join or leave).
    """
    ray = import_ray()
    # workers on other nodes have other working directories: give them absolute paths
    exp = exp.model_copy(update={"output_dir": str(Path(exp.output_dir).resolve())})
    plan = RunPlan(exp, base_dir.resolve())
    if not plan.unfinished:  # every run finished: no need to start Ray
        plan.announce("on Ray")
        return plan.statuses
    started, dashboard, reaper = _connect(ray, address)
    task = ray.remote(num_cpus=exp.cpus_per_run, max_retries=RETRIES)(_run_task)
    refs: dict[Any, tuple[str, int]] = {}
    shown = ""

    def show_progress() -> None:
        nonlocal shown
        line = progress_line(plan)
        if line != shown:
            print(line, flush=True)
            shown = line

    previous = exit_on_sigterm()
    try:
        plan.announce(f"on Ray ({_cpus(ray):g} CPUs, {exp.cpus_per_run:g} per run)")
        if dashboard:
            print(f"[experiment] Ray dashboard: {dashboard}", flush=True)
        while plan.unfinished:
            room = _room(ray, exp.cpus_per_run, max_running)
            for args in plan.startable(lambda room=room: len(refs) < room):
                refs[task.remote(args)] = (args[3], args[4])
            show_progress()
            if refs:
                ready, _ = ray.wait(list(refs), num_returns=1, timeout=5.0)
                for ref in ready:
                    plan.report(_outcome(ray, ref, refs.pop(ref)))
                show_progress()
    except BaseException:  # Ctrl-C or SIGTERM: stop the tasks too (runs resume from checkpoints)
        for ref in refs:
            ray.cancel(ref, force=True)
        raise
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
        if started:
            ray.shutdown()
        if reaper is not None:
            _stop_reaper(reaper)
    return plan.statuses


def progress_line(plan: RunPlan) -> str:
    """``queued / running / done / failed`` counts of the runs (``not run`` when some are):
    queued runs wait for room on the cluster or for their ASA run, running ones are Ray's."""
    states = Counter("done" if status == "done" or status.startswith("skipped") else
                     "failed" if status.startswith("failed") else "not run"
                     for _, _, status in plan.statuses)
    line = (f"[experiment] queued {len(plan.pending)}, running {len(plan.running)}, done "
            f"{states['done']}, failed {states['failed']}")
    return line + (f", not run {states['not run']}" if states["not run"] else "")


#: the address a local Ray instance listens on: this machine only
LOCAL_HOST = "127.0.0.1"


def _connect(ray: Any, address: str | None) -> tuple[bool, str | None, Any]:
    """Join the cluster at ``address`` or ``RAY_ADDRESS``, else start a local Ray instance.
    Returns (whether this call started Ray, the dashboard's URL if Ray runs one, the reaper
    process that ends the local instance's processes after the driver, or None)."""
    if ray.is_initialized():
        return False, None, None
    address = address or os.environ.get("RAY_ADDRESS") or "local"
    reaper = None
    try:
        if address == "local":
            context, reaper = _start_local(ray)
        else:
            context = ray.init(address=address, logging_level="WARNING")
    except ConnectionError as exc:
        raise ExperimentError(
            f"cannot join the Ray cluster at {address}: {exc}. Start its head with `ray start "
            "--head` (docs/ray.md), or leave out --address and RAY_ADDRESS to run on a local "
            "Ray instance") from None
    url = getattr(context, "dashboard_url", None)
    return True, (url if not url or "://" in url else f"http://{url}"), reaper


def _start_local(ray: Any) -> tuple[Any, Any]:
    """``ray.init`` of a local instance bound to :data:`LOCAL_HOST`, its processes marked for
    the reaper, which is started first. Returns (Ray's context, the reaper process).

    Ray, on Linux, replaces a node address of 127.0.0.1 by the machine's outward address unless
    ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER`` is 0 (its switch for single-machine instances, read
    by the ``ray_constants`` module when imported): that switch is set for the instance's
    processes (environment) and for this process (the module's constant) while Ray starts, and
    put back afterwards. The instance's servers then bind to 127.0.0.1 (the dashboard already
    does by default). If Ray still reports another address, the instance is shut down and the
    grid refused rather than served on a reachable address.
    """
    from asa_plugin.experiment.ray_reaper import TAG

    token = secrets.token_hex(8)
    reaper = subprocess.Popen(
        [sys.executable, "-m", "asa_plugin.experiment.ray_reaper", str(os.getpid()), token],
        stdin=subprocess.PIPE, env={k: v for k, v in os.environ.items() if k != TAG},
        start_new_session=True)  # Ctrl-C in a terminal is for this process, not the reaper
    switch = "RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER"
    saved = {name: os.environ.get(name) for name in (switch, TAG)}
    constants = getattr(getattr(ray, "_private", None), "ray_constants", None)
    saved_constant = getattr(constants, "ENABLE_RAY_CLUSTER", None)
    os.environ[switch], os.environ[TAG] = "0", token
    if constants is not None:
        constants.ENABLE_RAY_CLUSTER = False
    try:
        context = ray.init(address="local", logging_level="WARNING",
                           _node_ip_address=LOCAL_HOST, dashboard_host=LOCAL_HOST)
    except BaseException:
        _stop_reaper(reaper)
        raise
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value
        if constants is not None:
            constants.ENABLE_RAY_CLUSTER = saved_constant
    node = getattr(context, "address_info", {}).get("node_ip_address", LOCAL_HOST)
    if node != LOCAL_HOST:
        ray.shutdown()
        _stop_reaper(reaper)
        raise ExperimentError(
            f"the local Ray instance came up on {node}, not on {LOCAL_HOST} only; Ray has no "
            "authentication, so it would take work from anyone who reaches that address. "
            f"Start a head bound to this machine yourself (`ray start --head --node-ip-address "
            f"{LOCAL_HOST}`) and pass its address with --address, or use --backend local")
    return context, reaper


def _stop_reaper(reaper: Any, timeout: float = 30.0) -> None:
    """Close the reaper's pipe (it then ends what is left of the local instance) and wait for
    it."""
    try:
        reaper.stdin.close()
    except OSError:
        pass
    try:
        reaper.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        reaper.kill()
        reaper.wait()


def _cpus(ray: Any) -> float:
    return float(ray.cluster_resources().get("CPU", 0))


def _room(ray: Any, cpus_per_run: float, max_running: int | None) -> int:
    """Runs at a time: what the cluster's CPUs hold now (at least one, so that Ray, or its
    autoscaler, sees the request), capped by ``max_running``."""
    room = max(1, int(_cpus(ray) // cpus_per_run))
    return min(room, max_running) if max_running else room


def _outcome(ray: Any, ref: Any, key: tuple[str, int]) -> tuple[str, int, str]:
    """A finished task's status; a task that raised, or whose every attempt died, is a failed
    run."""
    try:
        return ray.get(ref)
    except ray.exceptions.RayTaskError as exc:
        return (*key, f"failed: {type(exc.cause).__name__}: {exc.cause}")
    except ray.exceptions.RayError as exc:
        reason = (str(exc).strip().splitlines() or [""])[0]
        return (*key, f"failed: {type(exc).__name__} (after {RETRIES} retries): {reason}")


def _run_task(args: tuple) -> tuple[str, int, str]:
    """A run's Ray task: the local backend's job, once this process holds the run folder's lock
    (waiting up to ``LOCK_WAIT`` seconds for the lock of a dead node's process to lapse)."""
    run_dir = args[2]
    problem = run_dir_problem(run_dir)
    if problem is not None:  # before the lock, which would create folders through the link
        return args[3], args[4], f"failed: {problem}"
    deadline = time.monotonic() + LOCK_WAIT
    while True:
        try:
            lock_run_dir(run_dir)  # the job takes it again (a no-op in this process)
            break
        except RunLockedError:
            if time.monotonic() > deadline:
                break  # the job reports who holds it
            time.sleep(LOCK_POLL)
    try:
        return run_job(args)
    finally:
        unlock_run_dir(run_dir)  # the job has released it already, unless it failed to start
