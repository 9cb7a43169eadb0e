"""Independent evaluation pools in a different voice, and the check that they owe nothing to training.

An environment may ship ``pool_eval_voice.json`` beside its ``pool.json``: a pool in the same
format (see ``envs.pools``) with the same template keys, kinds and slots, whose sentences are
all for evaluation (``split`` gives ``test`` 1.0) and are written by a different hand, so that an
agent trained on ``pool.json`` is evaluated on a speaker it never heard.

"Owes nothing to training" is made precise on normalised sentences (``normalise``): an evaluation
sentence must not

1. share any run of ``window`` (5) consecutive words with any training sentence, nor
2. be within one word edit (one word substituted, inserted or deleted) of any training sentence
   (this includes being identical to one).

The training side is every sentence of the training pool: the templates and all paraphrases of
every key and every split. NumPy/stdlib only.
"""
from __future__ import annotations

import re
import unicodedata
from pathlib import Path
from typing import Iterable, Sequence

from envs.pools import PoolError, load_pool

SLOT_TOKEN = "<slot>"
_SLOT = re.compile(r"\{[^{}]*\}")
_APOSTROPHES = {"\u2019": "'", "\u2018": "'", "\u02bc": "'"}
_WILD = None  # the wildcard of a substitution signature; no real word is None


def _keep(ch: str) -> bool:
    """False for punctuation (and symbols such as '<', '*', '+'), except the apostrophe."""
    if ch == "'":
        return True
    return not unicodedata.category(ch).startswith(("P", "S"))


def normalise(sentence: str) -> tuple[str, ...]:
    """Lower-case words of ``sentence`` with every ``{slot}`` as the token ``<slot>``.

    Punctuation other than apostrophes is removed (deleted, not replaced by a space, so
    "turn-around" is one word "turnaround"); curly apostrophes count as "'". A slot is always a
    word of its own: "the {bin}'s lid" gives ("the", "<slot>", "'s", "lid").
    """
    text = sentence.lower()
    for curly, plain in _APOSTROPHES.items():
        text = text.replace(curly, plain)
    marker = "\x00"
    text = _SLOT.sub(f" {marker} ", text)
    text = "".join(ch for ch in text if ch == marker or _keep(ch))
    return tuple(SLOT_TOKEN if w == marker else w for w in text.split())


def _windows(words: tuple[str, ...], window: int) -> Iterable[tuple[str, ...]]:
    return (words[i:i + window] for i in range(len(words) - window + 1))


def _wildcards(words: tuple[str, ...]) -> Iterable[tuple]:
    """``words`` with one position replaced by the wildcard, for every position."""
    return (words[:i] + (_WILD,) + words[i + 1:] for i in range(len(words)))


def _deletions(words: tuple[str, ...]) -> Iterable[tuple[str, ...]]:
    """``words`` with one word deleted, for every position."""
    return (words[:i] + words[i + 1:] for i in range(len(words)))


def overlaps(eval_sentences: Sequence[str], train_sentences: Sequence[str],
             window: int = 5) -> list[tuple[str, str, str]]:
    """Every (evaluation sentence, training sentence, reason) that breaks independence.

    Reasons: "identical after normalisation", "shares the {window}-word window '...'",
    "one word substituted", "one word inserted" (the evaluation sentence has one word more),
    "one word deleted" (one word fewer). Each pair is reported once, with the first reason found
    in that order. Runs in time linear in the total number of words (times the sentence length
    for the signatures), using hashed window, wildcard and deletion signatures.
    """
    train_norm = [(s, normalise(s)) for s in train_sentences]
    full: dict[tuple, list[str]] = {}
    wins: dict[tuple, list[str]] = {}
    wild: dict[tuple, list[str]] = {}
    dele: dict[tuple, list[str]] = {}
    for s, words in train_norm:
        full.setdefault(words, []).append(s)
        for w in set(_windows(words, window)):
            wins.setdefault(w, []).append(s)
        for w in set(_wildcards(words)):
            wild.setdefault(w, []).append(s)
        for w in set(_deletions(words)):
            dele.setdefault(w, []).append(s)

    found: list[tuple[str, str, str]] = []
    for e in dict.fromkeys(eval_sentences):  # each distinct evaluation sentence once
        words = normalise(e)
        seen: set[str] = set()

        def report(train: str, reason: str) -> None:
            if train not in seen:
                seen.add(train)
                found.append((e, train, reason))

        for t in full.get(words, ()):
            report(t, "identical after normalisation")
        for w in dict.fromkeys(_windows(words, window)):
            for t in wins.get(w, ()):
                report(t, f"shares the {window}-word window {' '.join(w)!r}")
        for w in dict.fromkeys(_wildcards(words)):
            for t in wild.get(w, ()):
                report(t, "one word substituted")
        for w in dict.fromkeys(_deletions(words)):  # the evaluation sentence has one word more
            for t in full.get(w, ()):
                report(t, "one word inserted")
        for t in dele.get(words, ()):  # ... or one word fewer
            report(t, "one word deleted")
    return found


EVAL_VOICE_FILE = "pool_eval_voice.json"


def default_eval_voice_path(pool_path: str | Path) -> Path:
    """Where an environment's evaluation pool in a different voice lies: beside its pool.json."""
    return Path(pool_path).with_name(EVAL_VOICE_FILE)


def pool_sentences(pool) -> list[str]:
    """Every sentence of a loaded pool: each template and all its paraphrases, every split."""
    out: list[str] = []
    for template in pool.templates.values():
        out.append(template.template)
        out.extend(template.paraphrases)
    return out


def check_eval_pool(eval_pool_path: str | Path, train_pool_path: str | Path,
                    min_per_template: int = 40) -> list[str]:
    """Human-readable problems of an evaluation pool against its training pool; [] when fine.

    Checks: both files load; same env; the evaluation pool gives every sentence to ``test``; the
    same template keys, each with the same kind and slots; at least ``min_per_template``
    paraphrases per template; and no sentence (template or paraphrase) overlapping a training
    sentence (``overlaps``).
    """
    problems: list[str] = []
    try:
        train = load_pool(train_pool_path)
    except PoolError as err:
        return [f"training pool does not load: {err}"]
    try:
        ev = load_pool(eval_pool_path)
    except PoolError as err:
        return [f"evaluation pool does not load: {err}"]
    name = str(eval_pool_path)
    if ev.env != train.env:
        problems.append(f"{name}: env {ev.env!r} differs from the training pool's {train.env!r}")
    if ev.split.get("test") != 1.0:
        problems.append(f"{name}: split {dict(ev.split)!r} must give every sentence to test "
                        "(train 0.0, validation 0.0, test 1.0)")
    for key in sorted(set(train.templates) - set(ev.templates)):
        problems.append(f"{name}: template key {key!r} of the training pool is missing")
    for key in sorted(set(ev.templates) - set(train.templates)):
        problems.append(f"{name}: template key {key!r} is not in the training pool")
    for key in [k for k in ev.templates if k in train.templates]:
        e, t = ev.templates[key], train.templates[key]
        if e.kind != t.kind:
            problems.append(f"{name}: template {key!r} has kind {e.kind!r}, the training pool {t.kind!r}")
        if e.slots != t.slots:
            problems.append(f"{name}: template {key!r} has slots {sorted(e.slots)}, "
                            f"the training pool {sorted(t.slots)}")
        if len(e.paraphrases) < min_per_template:
            problems.append(f"{name}: template {key!r} has {len(e.paraphrases)} paraphrases; "
                            f"at least {min_per_template} are needed")
    for e_sentence, t_sentence, reason in overlaps(pool_sentences(ev), pool_sentences(train)):
        problems.append(f"{name}: {e_sentence!r} overlaps training sentence {t_sentence!r}: {reason}")
    return problems
