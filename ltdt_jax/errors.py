"""The expected failures of a run, each reported to the user as one line (no JAX here, so the
command line can name them without importing it).

A message reads ``<what> in <file or flag>: <how to fix>``; the commands print it as
``error: <message>`` and exit with code 1 (``experiments.common.main_guard``).
"""
from __future__ import annotations


class RunError(RuntimeError):
    """A run failed for a reason the message states (a damaged file, a failing server, ...)."""


class CheckpointError(RunError):
    """A checkpoint is missing, unreadable, does not match its checksums or holds non-finite values."""


class TeacherError(RunError):
    """An evaluation teacher could not do its job (e.g. its server failed too often)."""


class PolicyError(RunError):
    """A policy produced non-finite outputs."""
