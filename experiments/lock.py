"""One process per run directory: an ``fcntl`` lock on ``<run-dir>/.lock``.

Two commands started on the same run directory would both do all the work and read each other's
half-written checkpoints; the second one now stops at once with a message naming the holder.
The lock is held until the process exits (the kernel drops it then, even after SIGKILL), and a
process that already holds it may take it again, so the commands of one Python process (the
tests) can share a run directory. The processes of one multi-process run (``--coordinator``)
share their run directory by design and take no lock.
"""
from __future__ import annotations

import fcntl
import os
import socket
import time
from pathlib import Path

from ltdt_jax.errors import RunError

_HELD: dict[str, int] = {}  # lock file -> open descriptor, for the life of the process


class RunDirBusy(RunError):
    """Another process holds the run directory's lock."""


def lock_run_dir(run_dir: str | os.PathLike) -> Path:
    """Take the lock of ``run_dir`` (created beforehand) or raise ``RunDirBusy``; returns the lock file."""
    path = (Path(run_dir) / ".lock").resolve()
    if str(path) in _HELD:
        return path
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:  # BlockingIOError: another process holds it
        holder = os.pread(fd, 200, 0).decode("utf-8", errors="replace").strip() or "another process"
        os.close(fd)
        raise RunDirBusy(
            f"the run directory is in use by {holder} in {path}: wait for that command to finish, "
            "or pass another --run-dir"
        ) from None
    os.ftruncate(fd, 0)
    os.pwrite(fd, f"process {os.getpid()} on {socket.gethostname()} since {time.strftime('%H:%M:%S')}".encode(), 0)
    _HELD[str(path)] = fd
    return path
