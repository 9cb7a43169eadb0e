"""The expected failures of a run, each reported to the user as one line (no JAX here, so the
command line can name them without importing it).

A message reads ``<what> in <file or flag>: <how to fix>``; the commands print it as
``error: <message>`` and exit with code 1 (``experiments.error_exit.main_guard``).
"""
from __future__ import annotations

import errno
import io
import re
from types import TracebackType


class RunError(RuntimeError):
    """A run failed for a reason the message states (a damaged file, a failing server, ...)."""


class CheckpointError(RunError):
    """A checkpoint is missing, unreadable, does not match its checksums or holds non-finite values."""


class TeacherError(RunError):
    """An evaluation teacher could not do its job (e.g. its server failed too often)."""


class PolicyError(RunError):
    """A policy produced non-finite outputs."""


_NO_SPACE_ERRNOS = (errno.ENOSPC, errno.EDQUOT)
# How a full disk reads where no errno comes with it: numpy's short write (``ndarray.tofile``),
# TensorStore's (Orbax) and SQLite's messages.
_NO_SPACE_TEXT = re.compile(r"No space left on device|Disk quota exceeded|\d+ requested and \d+ written|"
                            r"os_error_code='28'|database or disk is full")
_QUOTED_PATH = re.compile(r'"(/[^"]+)"')


def disk_full(err: BaseException) -> str | None:
    """Where a failure caused by a full disk was writing: the file, else "" when no file is known;
    None when ``err`` (or an exception it was raised from or during) is not a full disk. The file
    is the one the error names, else the innermost file open for writing in its traceback."""
    chain: list[BaseException] = []
    while err is not None and all(err is not seen for seen in chain):
        chain.append(err)
        err = err.__cause__ or err.__context__
    full = [e for e in chain if (isinstance(e, OSError) and e.errno in _NO_SPACE_ERRNOS) or _NO_SPACE_TEXT.search(str(e))]
    for e in full:
        if isinstance(e, OSError) and e.filename:
            return str(e.filename)
        paths = _QUOTED_PATH.findall(str(e))
        if paths:
            return paths[-1]
    return _file_being_written(full[0].__traceback__) if full else None


def _file_being_written(tb: TracebackType | None) -> str:
    frames = []
    while tb is not None:
        frames.append(tb.tb_frame)
        tb = tb.tb_next
    for frame in reversed(frames):  # innermost first; a module's globals are not what it was writing
        for value in ([] if frame.f_locals is frame.f_globals else frame.f_locals.values()):
            name = getattr(value, "name", None)
            if isinstance(value, io.IOBase) and isinstance(name, str) and getattr(value, "mode", "r") != "r":
                return name
    return ""
