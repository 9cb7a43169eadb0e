"""Evaluation-time snapping of feedback onto the language an agent trained on (``--eval-snap K``).

A new speaker's sentence lands somewhere in embedding space that the agent never saw in training.
``SnappedEncoder`` wraps the evaluation encoder: each step's feedback embedding is replaced by the
mean of the ``k`` training sentences nearest to it (cosine similarity), so the agent reads a point
of its own training language. It uses only what the agent trained on (its datasets' sentence
tables), nothing of the evaluation pool. Silence (no hindsight and no foresight) is kept as it is,
and task descriptions and text observations are not touched.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np


def training_bank(lang_tables: Sequence[np.ndarray], silence_ids: Sequence[int]) -> np.ndarray:
    """The distinct non-silent rows of the given datasets' ``lang_table``s: [U, D] float32."""
    rows = [np.delete(np.asarray(t, np.float32), int(s), axis=0) for t, s in zip(lang_tables, silence_ids)]
    if not rows:
        return np.zeros((0, 0), np.float32)
    return np.unique(np.concatenate(rows), axis=0)


def snap(queries: np.ndarray, bank: np.ndarray, k: int) -> np.ndarray:
    """Each row of ``queries`` [n, D] replaced by the mean of its ``k`` most cosine-similar rows
    of ``bank`` [U, D] (all of them if U < k)."""
    if k < 1:
        raise ValueError(f"k={k!r}: snap to at least one training sentence")
    k = min(k, len(bank))
    unit = lambda x: x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-12)
    sims = unit(queries) @ unit(bank).T  # [n, U]
    nearest = np.argpartition(-sims, k - 1, axis=1)[:, :k]
    return bank[nearest].mean(axis=1).astype(np.float32)


class SnappedEncoder:
    """An encoder whose ``encode_parts`` snaps non-silent feedback onto ``bank``; everything else
    (``encode``, ``dim``, ...) is the wrapped encoder's."""

    def __init__(self, encoder, bank: np.ndarray, k: int):
        self._encoder, self.bank, self.k = encoder, np.asarray(bank, np.float32), int(k)

    def __getattr__(self, name):
        return getattr(self._encoder, name)

    def encode_parts(self, parts: Sequence[tuple[str, str]], combine: str = "join") -> np.ndarray:
        out = self._encoder.encode_parts(parts, combine=combine)
        spoken = np.array([bool(h or f) for h, f in parts], bool)
        if len(self.bank) and spoken.any():
            out = out.copy()
            out[spoken] = snap(out[spoken], self.bank, self.k)
        return out
