"""Sentence-embedding throughput, cold and cached.

    python benchmarks/embedding.py [--sentences 2000] [--model all-MiniLM-L6-v2] [--batch-size 256]
        [--model-batch-size 32] [--pools] [--threads N]

Prints sentences/s for: the model load; a cold encode (empty cache, model loaded); a cached
encode by a fresh encoder on the same cache file (the SQLite path of a new run); a repeat by
the same encoder (its in-memory memo); and an evaluator-like pattern, batches of 64 sentences
per step of which a few are new. The cache is a temporary file, so the user's cache is untouched.
``--pools`` takes the sentences from the shipped paraphrase pools instead, half of them single
sentences and half a hindsight and a foresight joined, as a teacher's H+F feedback is (mixed
lengths, which is where the forward pass size matters), and adds a last pattern, an ALFWorld
chunk's teacher: 20 calls of 125 new joined sentences (over 60 characters) each.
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


def pool_sentences(n: int, seed: int = 0) -> list[str]:
    """``n`` distinct sentences from the shipped pools: single ones and joined pairs, half each."""
    import json
    import random

    found: list[str] = []

    def walk(x) -> None:
        if isinstance(x, str):
            found.append(x.replace("{", "").replace("}", ""))
        elif isinstance(x, dict):
            for v in x.values():
                walk(v)
        elif isinstance(x, list):
            for v in x:
                walk(v)

    root = Path(__file__).resolve().parents[1] / "envs"
    for env in ("alfworld", "homegrid", "messenger", "metaworld"):
        walk(json.loads((root / env / "pool.json").read_text()))
    rng, out = random.Random(seed), {}
    while len(out) < n:
        text = rng.choice(found) if rng.random() < 0.5 else f"{rng.choice(found)} {rng.choice(found)}"
        out[text] = None
    return list(out)


def rate(n: int, seconds: float) -> str:
    return f"{n / seconds:>12,.0f} sentences/s  ({seconds * 1e3:8.1f} ms for {n})"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--sentences", type=int, default=2000)
    parser.add_argument("--model", default=DEFAULT_MODEL)
    parser.add_argument("--batch-size", type=int, default=256, help="sentences per model call")
    parser.add_argument("--model-batch-size", type=int, default=None,
                        help="sentences per forward pass (default: the encoder's)")
    parser.add_argument("--pools", action="store_true", help="sentences from the shipped pools (see above)")
    parser.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: torch's default)")
    args = parser.parse_args()
    make = pool_sentences if args.pools else sentences
    texts = make(args.sentences)
    assert len(set(texts)) == len(texts)
    pass_size = {} if args.model_batch_size is None else {"model_batch_size": args.model_batch_size}

    with tempfile.TemporaryDirectory() as tmp:
        cache = Path(tmp) / "embeddings.sqlite"
        encoder = SentenceEncoder(args.model, cache_path=cache, batch_size=args.batch_size, **pass_size)
        start = time.perf_counter()
        _ = encoder.model
        load = time.perf_counter() - start
        if args.threads:
            __import__("torch").set_num_threads(args.threads)
        model = encoder.model
        device = getattr(model, "device", "?")
        print(f"model {encoder.model_id} ({encoder.dim} dims) on {device}; torch threads: "
              f"{__import__('torch').get_num_threads()}; CPUs: {os.cpu_count()}; sentences per forward "
              f"pass: {getattr(encoder, 'model_batch_size', args.batch_size)}; mean length "
              f"{np.mean([len(t) for t in texts]):.0f} characters")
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
        novel = iter(make(args.sentences + steps * per_step)[args.sentences:])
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

        if args.pools:  # 125 environments of an evaluation chunk, each with a new joined H+F sentence
            joined = [t for t in pool_sentences(6000, seed=1) if len(t) > 60][:2500]
            start = time.perf_counter()
            for i in range(20):
                encoder.encode(joined[i * 125:(i + 1) * 125])
            print("chunk-like (20 calls x 125 new joined sentences):", rate(2500, time.perf_counter() - start))


if __name__ == "__main__":
    main()
