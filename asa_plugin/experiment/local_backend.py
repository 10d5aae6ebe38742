"""The local backend of ``asa experiment``: worker processes on this machine, one pipe each, a dead worker's run started again from its checkpoint (``WORKER_RETRIES``), workers that end with the experiment process however it ends."""

from __future__ import annotations

import multiprocessing as mp
import os
import signal
import time
from pathlib import Path
from typing import Any

from asa_plugin.experiment.grid import ExperimentSpec
from asa_plugin.experiment.job import exit_on_sigterm, run_job
from asa_plugin.experiment.plan import RunPlan

#: times the local backend starts a run again after its worker process died (Ray's backend
#: retries as often: ``experiment_ray.RETRIES``); the run resumes from its last checkpoint
WORKER_RETRIES = 3


#: seconds between two looks at the workers when none reports (a result or a death wakes the
#: scheduler at once)
POLL = 0.5


def _schedule(exp: ExperimentSpec, base_dir: Path, n_workers: int) -> list[tuple[str, int, str]]:
    """Run every unfinished (condition, seed) by the rules of :class:`RunPlan` in at most
    ``n_workers`` worker processes (in this process if 1), each running one run at a time and
    kept from one run to the next.

    Runs start only when a worker is free, in the file's order, so a run whose dependency just
    finished is not queued behind every independent run listed after it.

    A worker that dies (kill -9, the kernel's out-of-memory killer, a crash in native code)
    sends no result. Each worker has a pipe of its own to this process (:class:`_Worker`), so
    its death is seen at once (the pipe closes with no result) and leaves nothing locked for
    the others (a ``multiprocessing.Pool``'s shared task queue can be left locked by a killed
    worker, and the pool then waits forever). Its run is started again on a new worker,
    resuming from its last checkpoint, up to :data:`WORKER_RETRIES` times; then it fails, with
    a message naming it.
    """
    plan = RunPlan(exp, base_dir)
    plan.announce(f"with {n_workers} worker(s)")
    if n_workers <= 1:
        while plan.unfinished:
            for args in plan.startable():
                plan.report(run_job(args))
        return plan.statuses
    context = mp.get_context("spawn")
    idle: list[_Worker] = []
    busy: dict[tuple[str, int], _Worker] = {}
    deaths: dict[tuple[str, int], int] = {}
    again: list[tuple] = []  # jobs of runs whose worker died, started before new runs

    def start(args: tuple) -> None:
        worker = idle.pop() if idle else _Worker(context)
        if not worker.give(args):  # it died while idle: a new one takes the run
            worker.close()
            worker = _Worker(context)
            worker.give(args)
        busy[(args[3], args[4])] = worker

    previous = exit_on_sigterm()
    try:
        while plan.unfinished:
            while again and len(busy) < n_workers:
                start(again.pop(0))
            for args in plan.startable(lambda: len(busy) + len(again) < n_workers):
                start(args)
            if not busy:
                continue
            _wait_any([worker.conn for worker in busy.values()], POLL)
            for key, worker in list(busy.items()):
                status = worker.result()
                if status is None:
                    continue
                del busy[key]
                if status is not _DIED:
                    idle.append(worker)
                    plan.report(status)
                    continue
                worker.close()
                deaths[key] = deaths.get(key, 0) + 1
                how = _how_it_died(worker.process.exitcode)
                if deaths[key] > WORKER_RETRIES:
                    why = (f"failed: its worker process died {deaths[key]} times (the last, pid "
                           f"{worker.process.pid}, {how}); run the experiment again to resume it "
                           "from its last checkpoint")
                    plan.report((*key, why))
                    continue
                print(f"[experiment] {key[0]} seed {key[1]}: its worker process (pid "
                      f"{worker.process.pid}) {how}; starting it again from its last "
                      f"checkpoint (retry {deaths[key]} of {WORKER_RETRIES})", flush=True)
                again.append(worker.job)
    except BaseException:  # Ctrl-C or SIGTERM: stop the workers too (runs resume from checkpoints)
        for worker in busy.values():
            worker.process.terminate()
        raise
    finally:
        for worker in idle:
            worker.give(None)  # no more runs: it ends
        for worker in [*idle, *busy.values()]:
            worker.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return plan.statuses


_DIED = ("", 0, "died")  # what _Worker.result gives for a worker that ended without a result


class _Worker:
    """A worker process of the local backend with a duplex pipe of its own: it runs the jobs
    sent to it (:func:`run_job`), one at a time, and sends back each run's status."""

    def __init__(self, context: Any):
        self.conn, theirs = context.Pipe()
        self.process = context.Process(target=_worker_loop, args=(theirs, os.getpid()),
                                       name="asa-experiment-worker", daemon=True)
        self.process.start()  # from this thread: see _die_with_parent
        theirs.close()  # the worker holds the only other end: its death closes the pipe
        self.job: tuple | None = None

    def give(self, job: tuple | None) -> bool:
        """Send ``job`` (None: end); False if the worker is gone."""
        self.job = job
        try:
            self.conn.send(job)
        except OSError:  # BrokenPipeError, ConnectionResetError: it died
            return False
        return True

    def result(self) -> tuple[str, int, str] | None:
        """The status the worker sent, :data:`_DIED` if it ended without sending one, or None
        while it runs."""
        if not self.conn.poll():  # true on a status, and on the closed pipe of a dead worker
            return None
        try:
            return self.conn.recv()
        except (EOFError, OSError):
            return _DIED

    def close(self, timeout: float = 30.0) -> None:
        """Wait for the process to end (killing it after ``timeout`` s), then close the pipe."""
        self.process.join(timeout)
        if self.process.is_alive():
            self.process.kill()
            self.process.join()
        self.conn.close()


def _worker_loop(conn: Any, parent: int) -> None:
    """A worker process: run each job it is sent and send back its status, until it is sent
    None or the experiment process is gone. Ctrl-C is left to the experiment process, which
    stops its workers."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _die_with_parent(parent)
    while True:
        try:
            job = conn.recv()
        except (EOFError, OSError):
            return
        if job is None:
            return
        conn.send(run_job(job))


def _wait_any(conns: list[Any], timeout: float) -> None:
    """Until a worker sends a status or dies (its pipe then closes), or ``timeout`` s."""
    from multiprocessing.connection import wait

    wait(conns, timeout)


def _how_it_died(exitcode: int | None) -> str:
    """``was killed by SIGKILL (kill -9, or out of memory?)``, ``ended with exit status 1``."""
    if exitcode is not None and exitcode < 0:
        try:
            name = signal.Signals(-exitcode).name
        except ValueError:
            name = f"signal {-exitcode}"
        return f"was killed by {name}" + (" (kill -9, or out of memory?)" if name == "SIGKILL"
                                          else "")
    return f"ended with exit status {exitcode} before it sent the run's status"


def _die_with_parent(parent: int) -> None:
    """In a worker, first: end it when the experiment process ends, however it ends.

    A worker of a killed experiment (kill -9 leaves no chance to stop the workers) would go
    on training and write a run that a rerun writes too. On Linux the kernel sends SIGKILL on
    the parent's death (``PR_SET_PDEATHSIG``: strictly, when the thread that started the worker
    ends, which is why each worker is started by the scheduling thread itself, never by a
    helper thread); everywhere a watchdog thread exits once the worker has been re-parented.
    """
    import ctypes
    import threading

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL)  # PR_SET_PDEATHSIG = 1
    except (OSError, AttributeError):
        pass
    if os.getppid() != parent:  # the parent died before the request took effect
        os._exit(1)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(1.0)
        os._exit(1)

    threading.Thread(target=watch, name="die-with-parent", daemon=True).start()
