"""How far each evaluation voice is from the training pool: overlaps, sentence lengths, embedding distance.

    python benchmarks/voice_distance.py [--envs toy messenger ...] [--out results/voice-distance]
        [--model all-MiniLM-L6-v2] [--cache FILE]

Per environment and per voice (the training pool's own test split, the first voice
``pool_eval_voice.json`` and the second ``pool_eval_stranger.json``) it reports:

- the overlap rule's result (``envs.voice.overlaps``): how many (evaluation, training) sentence
  pairs break it, against every sentence of ``pool.json``, and for the second voice also against
  the first; it must be 0 for both voices (the own split is the training pool itself, so it has
  none of its own to report);
- sentence length in words (``envs.voice.normalise``: punctuation dropped, a slot one word):
  min / median / max, beside the training pool's;
- the cosine distance (1 - cosine similarity) under the project's encoder of each sentence an
  evaluation teacher draws (the voice's test part) to its nearest training sentence of the same
  template key (the template and the train part of ``pool.json``: every sentence an agent trains
  on), summarised as mean / median / 90th percentile over all the voice's sentences. Slots are
  filled with one fixed value each (``SLOT_VALUES``: words the environment itself fills them
  with), so the encoder reads the sentences as an agent does.

Writes ``voice_distance.json`` and ``voice_distance.md`` (the table) under ``--out``. The model
is loaded offline (the default one ships in a package); embeddings go through the project's cache.
"""
from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Mapping, Sequence

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from envs.pools import PoolError, Pool, load_pool  # noqa: E402
from envs.voice import normalise, overlaps, pool_sentences  # noqa: E402
from experiments.checked_files import write_atomic, write_json  # noqa: E402
from experiments.error_exit import UsageError, main_guard  # noqa: E402
from ltdt_jax.embedding import DEFAULT_MODEL, SentenceEncoder  # noqa: E402

ENVS_DIR = Path(__file__).resolve().parents[1] / "envs"
ENVS = ("toy", "messenger", "homegrid", "metaworld", "alfworld")
VOICES = {"first voice": "pool_eval_voice.json", "stranger": "pool_eval_stranger.json"}
OWN = "own split"

# One value per slot, as each environment fills it ("*": every key; a key's entry overrides).
SLOT_VALUES: Mapping[str, Mapping[str, Mapping[str, str]]] = {
    "toy": {"*": {"direction": "left"}},
    "messenger": {"*": {"direction": "left", "target": "goal queen", "enemy": "enemy ship"}},
    "homegrid": {
        "*": {"direction": "left", "object": "bottle", "bin": "recycling bin", "obstacle": "wall",
              "room": "kitchen", "target": "bottle", "action": "pedal", "thing": "wall"},
        "cannot_use_on": {"action": "lift", "thing": "sofa"},
        "unneeded_action": {"action": "pick up the bottle"},
    },
    "metaworld": {
        "*": {"tool": "wrench", "goal": "peg"},
        "hindsight_good": {"move": "move the gripper above the wrench"},
        "hindsight_bad": {"move": "close the gripper"},
    },
    "alfworld": {"*": {"action": "go to countertop 1"}},
}


def fill(env: str, key: str, sentence: str, slots: frozenset[str]) -> str:
    values = {**SLOT_VALUES[env]["*"], **SLOT_VALUES[env].get(key, {})}
    missing = sorted(set(slots) - set(values))
    if missing:
        raise UsageError(f"no value for slot(s) {missing} of template {key!r} in SLOT_VALUES['{env}'] of "
                         f"{Path(__file__).name}: add one the environment fills them with")
    return sentence.format_map({s: values[s] for s in slots})


def lengths(sentences: Sequence[str]) -> dict[str, float]:
    words = [len(normalise(s)) for s in sentences]
    return {"min": min(words), "median": float(statistics.median(words)), "max": max(words)}


def summary(values: Sequence[float]) -> dict[str, float]:
    a = np.asarray(values, dtype=np.float64)
    return {"n": int(a.size), "mean": float(a.mean()), "median": float(np.median(a)),
            "p90": float(np.percentile(a, 90))}


def nearest_distances(encoder: SentenceEncoder, env: str, train: Pool, evaluation: Pool,
                      split: str) -> list[float]:
    """For each sentence of ``split`` of every template of ``evaluation``, the cosine distance to
    the nearest of the template and train part of the same key in ``train``."""
    out: list[float] = []
    for key, template in train.templates.items():
        reference = [fill(env, key, s, template.slots) for s in (template.template, *template.part("train"))]
        drawn = [fill(env, key, s, template.slots) for s in evaluation.templates[key].part(split)]
        ref = _unit(encoder.encode(reference))
        ev = _unit(encoder.encode(drawn))
        out.extend((1.0 - (ev @ ref.T).max(axis=1)).tolist())
    return out


def _unit(vectors: np.ndarray) -> np.ndarray:
    return vectors / np.linalg.norm(vectors, axis=1, keepdims=True)


def measure_env(encoder: SentenceEncoder, env: str) -> dict:
    folder = ENVS_DIR / env
    train = load_pool(folder / "pool.json")
    train_sentences = pool_sentences(train)
    voices = {name: load_pool(folder / file) for name, file in VOICES.items()}
    rows = {OWN: {"file": str((folder / "pool.json").relative_to(ENVS_DIR.parent)) + " (test part)",
                  "overlaps_with_training": None,
                  "lengths": lengths([s for t in train.templates.values() for s in t.part("test")]),
                  "distance": summary(nearest_distances(encoder, env, train, train, "test"))}}
    for name, pool in voices.items():
        sentences = pool_sentences(pool)
        row = {"file": str(Path(pool.path).relative_to(ENVS_DIR.parent)),
               "sentences": len(sentences),
               "overlaps_with_training": len(overlaps(sentences, train_sentences)),
               "lengths": lengths(sentences),
               "questions": sum("?" in s for s in sentences) / len(sentences),
               "distance": summary(nearest_distances(encoder, env, train, pool, "test"))}
        if name == "stranger":  # written after the first voice, so it must owe it nothing either
            row["overlaps_with_first_voice"] = len(overlaps(sentences, pool_sentences(voices["first voice"])))
        rows[name] = row
    return {"training_lengths": lengths(train_sentences), "training_sentences": len(train_sentences),
            "voices": rows}


HEADER = """# How far each evaluation voice is from the training pool

Written by `benchmarks/voice_distance.py` (its docstring defines every column). Overlaps: pairs that
break the overlap rule of `envs/voice.py` (must be 0). Words: per sentence, a slot one word, beside
the training pool's (all of `pool.json`). Distance: cosine distance under {model} of each sentence
the evaluation teacher draws (the voice's test part; for the own split, `pool.json`'s test part) to
its nearest training sentence of the same template key (the template and the train part), slots
filled with one fixed value each (`SLOT_VALUES`).

"""


def table(results: Mapping[str, dict]) -> str:
    lines = ["| env | voice | overlaps (training / first voice) | words min / median / max (training) "
             "| questions | distance mean / median / p90 |",
             "|---|---|---|---|---|---|"]
    for env, res in results.items():
        t = res["training_lengths"]
        for name, row in res["voices"].items():
            over = "-" if row["overlaps_with_training"] is None else str(row["overlaps_with_training"])
            if "overlaps_with_first_voice" in row:
                over += f" / {row['overlaps_with_first_voice']}"
            ln = row["lengths"]
            q = f"{row['questions']:.0%}" if "questions" in row else "-"
            d = row["distance"]
            lines.append(f"| {env} | {name} | {over} | {ln['min']} / {ln['median']:g} / {ln['max']} "
                         f"({t['min']} / {t['median']:g} / {t['max']}) | {q} "
                         f"| {d['mean']:.3f} / {d['median']:.3f} / {d['p90']:.3f} |")
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--envs", nargs="+", default=list(ENVS), metavar="ENV")
    p.add_argument("--out", type=Path, default=Path("results/voice-distance"))
    p.add_argument("--model", default=DEFAULT_MODEL, help="sentence-transformers model (default: the project's)")
    p.add_argument("--cache", default=None, metavar="FILE", help="embedding cache (default: the project's)")
    p.add_argument("--debug", action="store_true", help="show the traceback of an error")
    args = p.parse_args(argv)
    for env in args.envs:
        if env not in SLOT_VALUES:
            raise UsageError(f"unknown environment {env!r} in --envs: choose from {', '.join(ENVS)}")
        for file in ("pool.json", *VOICES.values()):
            if not (ENVS_DIR / env / file).is_file():
                raise UsageError(f"no {file} in envs/{env}/ for --envs {env}: leave {env} out or write the file")
    start = time.perf_counter()
    encoder = SentenceEncoder(args.model, cache_path=args.cache)
    try:
        results = {env: measure_env(encoder, env) for env in args.envs}
    except PoolError as err:
        raise UsageError(str(err)) from None
    out = {"model": encoder.model_id, "slot_values": SLOT_VALUES, "results": results,
           "seconds": round(time.perf_counter() - start, 1)}
    text = table(results)
    write_json(args.out / "voice_distance.json", out)
    write_atomic(args.out / "voice_distance.md", HEADER.format(model=encoder.model_id) + text)
    print(text, end="")
    return out


if __name__ == "__main__":
    main_guard(main)
