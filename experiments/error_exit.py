"""How a command ends on an expected failure: one line ``error: <what> in <where>: <fix>``, exit
code 2 for bad input (``UsageError``) and 1 for a failed run."""
from __future__ import annotations

import sys
import traceback
from pathlib import Path
from typing import Any, Callable, Sequence

from envs.alfworld.data import NoGamesError
from envs.pools import PoolError
from ltdt_jax.data import DatasetError
from ltdt_jax.embedding import EncoderError
from ltdt_jax.embedding_cache import default_cache_dir
from ltdt_jax.errors import RunError, disk_full


class UsageError(ValueError):
    """Bad command-line input, reported before any work starts."""


_run_dirs: list[Path] = []  # the run directories of this process's commands, for a full disk's message


def remember_run_dir(run_dir: Path) -> None:
    """Name ``run_dir`` in the message of a full disk that names no file (``disk_full_message``)."""
    _run_dirs.append(run_dir)


def expected_errors() -> tuple[type[BaseException], ...]:
    """The failures a command reports in one line (exit code 1): their messages say what is wrong,
    where, and how to fix it. Anything else is a bug and keeps its traceback."""
    return PoolError, DatasetError, EncoderError, RunError, NoGamesError


def main_guard(run: Callable[[Sequence[str] | None], Any], argv=None):
    """Run a command; an expected failure ends in one line ``error: <what> in <where>: <fix>``,
    with exit code 2 for bad input (``UsageError``) and 1 for a failed run; ``--debug`` raises it
    with its traceback instead."""
    debug = "--debug" in (sys.argv[1:] if argv is None else list(argv))
    try:
        return run(argv)
    except Exception as err:
        code = 2 if isinstance(err, UsageError) else 1 if isinstance(err, expected_errors()) else None
        full = disk_full(err) if code is None else None  # the expected errors say it their own way
        if code is None and full is None:
            raise
        if debug:
            traceback.print_exc()
        print(f"error: {as_one_line(err) if full is None else disk_full_message(full, err)}", file=sys.stderr)
        raise SystemExit(code or 1)


def disk_full_message(path: str, err: BaseException) -> str:
    """The line for a run stopped by a full disk (``ltdt_jax.errors.disk_full``): the file, else
    the folders the run writes in."""
    where = path or f"the run directory {_run_dirs[-1] if _run_dirs else 'runs/'} or the caches in {default_cache_dir()}"
    detail = err.strerror if isinstance(err, OSError) and err.strerror else f"{type(err).__name__}: {as_one_line(err)[:200]}"
    return (f"disk full writing {where} ({detail}): free space on that disk (or set LTDT_CACHE_DIR / --run-dir to "
            "another one), then run the same command again: finished work is kept")


def as_one_line(err: BaseException) -> str:
    return " ".join(str(err).split())
