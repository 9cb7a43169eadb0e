"""Sentence-embedding throughput, cold and cached.

    python benchmarks/embedding.py [--sentences 2000] [--model all-MiniLM-L6-v2] [--batch-size 256] [--threads N]

Prints sentences/s for: the model load; a cold encode (empty cache, model loaded); a cached
encode by a fresh encoder on the same cache file (the SQLite path of a new run); a repeat by
the same encoder (its in-memory memo); and an evaluator-like pattern, batches of 64 sentences
per step of which a few are new. The cache is a temporary file, so the user's cache is untouched.
"""
from __future__ import annotations

import argparse
import itertools
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from ltdt_jax.embedding import DEFAULT_MODEL, SentenceEncoder  # noqa: E402

# Distinct feedback-like sentences from parts of our own: 8 x 6 x 7 x 8 = 2,688 combinations.
_OPENERS = ("", "Okay, ", "Careful, ", "Nice, ", "Hmm, ", "Right, ", "Listen, ", "Good, ")
_VERBS = ("move", "head", "step", "go", "turn", "walk")
_WHERE = ("up", "down", "left", "right", "towards the key", "away from the ghost", "to the door")
_ENDS = (".", " now.", " next.", " for a bit.", ", then stop.", " and wait.", " quickly.", " twice.")


def sentences(n: int) -> list[str]:
    combos = itertools.product(_OPENERS, _VERBS, _WHERE, _ENDS)
    out = [f"{o}{v} {w}{e}" for o, v, w, e in combos]
    out = [s[0].upper() + s[1:] for s in out]
    if n > len(out):
        out += [f"{s} (variant {i})" for i, s in enumerate(out * (n // len(out)))]
    return out[:n]


def rate(n: int, seconds: float) -> str:
    return f"{n / seconds:>12,.0f} sentences/s  ({seconds * 1e3:8.1f} ms for {n})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sentences", type=int, default=2000)
    parser.add_argument("--model", default=DEFAULT_MODEL)
    parser.add_argument("--batch-size", type=int, default=256)
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    args = parser.parse_args()
    texts = sentences(args.sentences)
    assert len(set(texts)) == len(texts)

    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "embeddings.sqlite"
        encoder = SentenceEncoder(args.model, cache_path=cache, batch_size=args.batch_size)
        start = time.perf_counter()
        _ = encoder.model
        load = time.perf_counter() - start
        if args.threads:
            __import__("torch").set_num_threads(args.threads)
        model = encoder.model
        device = getattr(model, "device", "?")
        print(f"model {encoder.model_id} ({encoder.dim} dims) on {device}; torch threads: "
              f"{__import__('torch').get_num_threads()}; CPUs: {os.cpu_count()}")
        print(f"model load:            {load:8.2f} s")

        start = time.perf_counter()
        cold = encoder.encode(texts)
        print("cold (model, + cache writes):", rate(len(texts), time.perf_counter() - start))

        fresh = SentenceEncoder(args.model, cache_path=cache)
        start = time.perf_counter()
        cached = fresh.encode(texts)
        print("cached, fresh encoder (SQLite):", rate(len(texts), time.perf_counter() - start))
        assert fresh.model_calls == 0 and np.array_equal(cached, cold)

        start = time.perf_counter()
        fresh.encode(texts)
        print("cached, same encoder (memory):", rate(len(texts), time.perf_counter() - start))

        # Evaluator-like: 64 environments per step, one batch per step; ~5% of sentences are new.
        steps, per_step = 100, 64
        rng = np.random.default_rng(0)
        novel = iter(sentences(args.sentences + steps * per_step)[args.sentences:])
        batches = []
        for _ in range(steps):
            batch = [texts[i] for i in rng.integers(len(texts), size=per_step)]
            for j in np.flatnonzero(rng.random(per_step) < 0.05):
                batch[j] = next(novel)
            batches.append(batch)
        calls = encoder.model_calls
        start = time.perf_counter()
        for batch in batches:
            encoder.encode(batch)
        seconds = time.perf_counter() - start
        print(f"eval-like ({steps} steps x {per_step}, ~5% new, {encoder.model_calls - calls} model calls):",
              rate(steps * per_step, seconds))


if __name__ == "__main__":
    main()
