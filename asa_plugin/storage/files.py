"""Writing files so that a crash never leaves half of one: write a temporary file next to the
target, then rename it into place (``os.replace`` is atomic on one file system)."""

from __future__ import annotations

import errno
import os
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from pathlib import Path


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path next to ``path``; on success rename it onto ``path``.

    The caller writes the temporary file (``tmp.write_text``, ``model.save(tmp)``,
    ``torch.save(obj, tmp)``...). If the block raises, the temporary file is removed and
    ``path`` keeps its old content.

    A write that fails for lack of room or rights (``OSError`` such as ENOSPC or EROFS, which
    ``write`` raises without a file name) is given ``path`` as its ``filename``, so the message
    names the file; removing the temporary file after such a failure may fail too (a read-only
    file system), and that second error is dropped: the first one is what the user must fix.
    """
    path = Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException as exc:
        with suppress(OSError):
            tmp.unlink(missing_ok=True)
        if isinstance(exc, OSError):
            name_path(exc, path)
        raise


def name_path(exc: OSError, path: str | Path) -> OSError:
    """``exc`` with ``filename`` set to ``path`` if it names no file (``write`` and ``close``
    raise ENOSPC without one); returns ``exc``."""
    if exc.filename is None:
        exc.filename = str(path)
    return exc


def atomic_write_text(path: str | Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    with atomic_path(path) as tmp:
        tmp.write_text(text)


class RunLockedError(OSError):
    """Another live process holds the lock of a run directory."""


_held: dict[str, int] = {}  # run directory -> file descriptor of the lock this process holds


def lock_run_dir(run_dir: str | Path) -> bool:
    """Take the lock of ``run_dir`` for this process (one writer per run directory); True if
    this call took it, False if this process held it already.

    An exclusive ``flock`` on ``run_dir/.lock``; the kernel releases it when the process ends,
    however it ends (kill -9 included), so a lock left by a dead process is taken over at
    once. The file records the holder's pid for the message. Raises :class:`RunLockedError`
    naming the pid when a live process holds it; taking it again in the same process is a
    no-op. (On shared storage, ``flock`` must be supported by the file system: local disks
    and NFSv4 do.)
    """
    import fcntl

    run_dir = Path(run_dir)
    key = str(run_dir.resolve())
    if key in _held:
        return False
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / ".lock"
    try:  # O_NOFOLLOW: a planted link would have the lock truncate the file it points to
        fd = os.open(path, os.O_RDWR | os.O_CREAT | getattr(os, "O_NOFOLLOW", 0), 0o644)
    except OSError as exc:
        if exc.errno != errno.ELOOP:
            raise
        from asa_plugin.storage.names import PathEscapeError

        raise PathEscapeError(
            f"{path} is a symbolic link (to {os.readlink(path)}); a run's lock file is the "
            "package's own and is never written through a link: remove the link") from None
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        holder = os.pread(fd, 100, 0).decode(errors="replace").strip() or "?"
        os.close(fd)
        raise RunLockedError(
            f"{run_dir} is being written by another process ({holder}); a run directory has "
            "one writer at a time. Wait for it to finish, or stop that process and resume "
            f"with `asa run --resume {run_dir}`"
        ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"pid {os.getpid()} on {os.uname().nodename}\n".encode(), 0)
    _held[key] = fd
    return True


def unlock_run_dir(run_dir: str | Path) -> None:
    """Release the lock :func:`lock_run_dir` took (no-op if this process holds none)."""
    import fcntl

    fd = _held.pop(str(Path(run_dir).resolve()), None)
    if fd is not None:
        fcntl.flock(fd, fcntl.LOCK_UN)
        os.close(fd)


class DamagedFileError(OSError):
    """A file a run wrote cannot be read back; the message names it."""


def read_back(path: str | Path, load):
    """``load(path)``, with any failure but a missing file reported as a damaged ``path``."""
    try:
        return load(path)
    except FileNotFoundError:
        raise
    except Exception as exc:
        raise DamagedFileError(
            f"{path}: cannot be read back ({type(exc).__name__}: {exc}); the file is damaged "
            "(truncated, empty or overwritten) or was not written by this run"
        ) from exc


#: errno values of a machine that cannot take a write (or read): no room, no rights, read-only
RESOURCE_ERRNOS = {
    errno.ENOSPC: "free space on its file system (or write elsewhere, e.g. --out DIR)",
    errno.EDQUOT: "free space within your disk quota (or write elsewhere, e.g. --out DIR)",
    errno.EFBIG: "write to a file system that takes larger files (e.g. --out DIR)",
    errno.EROFS: "write to a writable file system instead (e.g. --out DIR)",
    errno.EACCES: "give yourself the rights to that path, or write elsewhere (e.g. --out DIR)",
    errno.EPERM: "give yourself the rights to that path, or write elsewhere (e.g. --out DIR)",
}


class OutOfMemoryError(MemoryError):
    """A ``MemoryError`` whose message already names what ran out and what to do (``asa``
    prints it as it is; see :func:`resource_fault_message`)."""


def is_resource_fault(exc: BaseException) -> bool:
    """``exc`` is the machine refusing (disk full, read-only, no rights, out of memory), not a
    bug: ``asa`` reports it as one line naming the path and what to do."""
    return isinstance(exc, MemoryError) or (
        isinstance(exc, OSError) and exc.errno in RESOURCE_ERRNOS)


def resource_fault_message(exc: BaseException) -> str:
    """The one line ``asa`` prints for a :func:`is_resource_fault` error."""
    if isinstance(exc, OutOfMemoryError):
        return str(exc)
    if isinstance(exc, MemoryError):  # numpy's says what it could not allocate: kept
        return (f"out of memory ({str(exc) or 'MemoryError'}); the process needs more memory "
                "than the machine gave it: close other programs or use a machine with more "
                "memory, or make the job smaller (fewer env copies, a smaller file)")
    path = exc.filename2 or exc.filename  # os.replace(tmp, target): the target
    code = errno.errorcode.get(exc.errno, str(exc.errno))
    where = f"{path}: " if path else ""
    return (f"{where}{exc.strerror or os.strerror(exc.errno)} ({code}); "
            f"{RESOURCE_ERRNOS[exc.errno]}, then run the command again (a run continues from its "
            "last checkpoint with `asa run --resume DIR`)")
