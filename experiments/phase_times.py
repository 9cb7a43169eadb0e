"""Wall seconds of a command by phase (results.json's ``timings_s``)."""
from __future__ import annotations

import contextlib
import sys
import time
from typing import Callable


PHASES = ("rollouts", "embedding", "compile", "training", "evaluation")


class PhaseTimes:
    """Wall seconds of a command by phase, summed over its stages (results.json's ``timings_s``).

    Phases do not overlap: ``embedding`` is every call of the sentence encoder, wherever it
    happens, and is taken out of the stage that made it; ``compile`` is the train chunks' first
    calls less their steps at the later calls' rate (``ltdt_jax.train.TrainResult``); the
    policy's compile is inside ``evaluation``; ``other`` is the rest (imports of environments,
    realising the language, writing files)."""

    def __init__(self, encoder_seconds: Callable[[], float]):
        self.seconds = dict.fromkeys(PHASES, 0.0)
        self.started = time.perf_counter()
        self._encoder_seconds = encoder_seconds

    @contextlib.contextmanager
    def __call__(self, phase: str):
        start, embedding = time.perf_counter(), self._encoder_seconds()
        try:
            yield
        finally:
            self.seconds[phase] += time.perf_counter() - start - (self._encoder_seconds() - embedding)

    def summary(self) -> dict[str, float]:
        seconds = dict(self.seconds, embedding=self._encoder_seconds())
        total = time.perf_counter() - self.started
        return {**{k: round(max(v, 0.0), 2) for k, v in seconds.items()},
                "other": round(max(total - sum(seconds.values()), 0.0), 2), "total": round(total, 2)}

    def report(self) -> dict[str, float]:
        """The summary, also printed on stderr."""
        s = self.summary()
        print("time by phase: " + ", ".join(f"{k} {v:.1f} s" for k, v in s.items()), file=sys.stderr, flush=True)
        return s
