"""Ends what is left of a local Ray instance once the process that started it is gone.

``python -m asa_plugin.experiment.ray_reaper DRIVER_PID TOKEN`` is started by ``asa experiment --backend
ray`` (:func:`asa_plugin.experiment.ray_backend._start_local`) before it starts a local Ray instance, with
a pipe on its standard input. The instance's processes carry ``ASA_RAY_INSTANCE=TOKEN`` in their
environment (the driver sets it while Ray starts them; Ray passes its environment on to its
workers and agents). The driver holds the pipe's other end: when it ends, however it ends
(``kill -9`` included), the kernel closes the pipe, and this process then ends every process of
that instance still running: SIGTERM, then SIGKILL after :data:`GRACE` seconds.

This is needed because Ray's own fate-sharing does not cover everything: with the driver
killed, the GCS server and the raylet go, but the dashboard and runtime-env agents stay,
orphaned, holding ports (measured with Ray 2.61, ``tests/test_reliability_crashes.py``).

While the driver lives, this process also notes, once a second, the driver's child processes
that carry the token and their descendants, so a process whose environment Ray rewrote (a
worker's process title can overwrite it) is still found. Standard library only, Linux ``/proc``
(elsewhere it ends without doing anything).
"""

from __future__ import annotations

import os
import select
import signal
import sys
import time
from pathlib import Path

#: the environment variable that marks the processes of one local Ray instance
TAG = "ASA_RAY_INSTANCE"
#: seconds the instance's processes get to end after SIGTERM before they are killed
GRACE = 2.0
#: seconds between two looks at the driver's processes
INTERVAL = 1.0

PROC = Path("/proc")


def _processes() -> dict[int, tuple[int, str]]:
    """Every process: pid -> (parent pid, start time in clock ticks since boot)."""
    found = {}
    for entry in PROC.iterdir():
        if not entry.name.isdigit():
            continue
        try:
            fields = (entry / "stat").read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        if fields[0] not in ("Z", "X"):
            found[int(entry.name)] = (int(fields[1]), fields[19])
    return found


def _tagged(pid: int, token: str) -> bool:
    try:
        environment = (PROC / str(pid) / "environ").read_bytes()
    except OSError:
        return False
    return f"{TAG}={token}".encode() in environment.split(b"\0")


def _descendants(roots: set[int], table: dict[int, tuple[int, str]]) -> set[int]:
    children: dict[int, list[int]] = {}
    for pid, (parent, _) in table.items():
        children.setdefault(parent, []).append(pid)
    found, todo = set(), list(roots)
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def instance_processes(driver: int, token: str, everywhere: bool = False) -> dict[int, str]:
    """The processes of the instance seen now: the driver's children that carry the token and
    their descendants; with ``everywhere``, also any other process that carries it (the
    orphans, once the driver is gone). pid -> start time."""
    table = _processes()
    roots = {pid for pid, (parent, _) in table.items()
             if (everywhere or parent == driver) and _tagged(pid, token)}
    members = roots | _descendants(roots, table)
    members -= {os.getpid(), driver}
    return {pid: table[pid][1] for pid in members}


def _signal_all(known: dict[int, str], signum: int) -> None:
    table = _processes()
    for pid, started in known.items():
        if table.get(pid, (None, None))[1] == started:  # the same process, not a reused pid
            try:
                os.kill(pid, signum)
            except OSError:
                pass


def reap(known: dict[int, str], driver: int, token: str) -> None:
    """End the processes in ``known`` and every process of the instance seen now."""
    known = {**known, **instance_processes(driver, token, everywhere=True)}
    _signal_all(known, signal.SIGTERM)
    deadline = time.monotonic() + GRACE
    while time.monotonic() < deadline:
        table = _processes()
        if not any(table.get(pid, (None, None))[1] == started for pid, started in known.items()):
            break
        time.sleep(0.1)
    known = {**known, **instance_processes(driver, token, everywhere=True)}  # started meanwhile
    _signal_all(known, signal.SIGKILL)


def main(argv: list[str]) -> int:
    if len(argv) != 2 or not argv[0].isdigit():
        print("usage: python -m asa_plugin.experiment.ray_reaper DRIVER_PID TOKEN", file=sys.stderr)
        return 2
    driver, token = int(argv[0]), argv[1]
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is for the driver, which shuts down
    if not PROC.is_dir():
        return 0
    known: dict[int, str] = {}
    while True:
        ready, _, _ = select.select([sys.stdin], [], [], INTERVAL)
        if ready and not os.read(sys.stdin.fileno(), 4096):
            break  # the driver closed the pipe: it shut Ray down, or it died
        known.update(instance_processes(driver, token))
    reap(known, driver, token)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
