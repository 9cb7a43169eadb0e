"""Training-language options for generalising to a new voice (layer 1, NumPy/stdlib only).

Four ways to make training language less like one writer's, each applied by data generation
(``ltdt_jax.generate.build_dataset``, or the run directory's training pool) to the language
settings only:

* ``with_train_voices(pool, voices)``: a pool whose train part also holds every sentence of
  other writers' pools (``--train-voice FILE``): training on several voices.
* ``styled_pool(pool)``: a pool whose train part also holds rule-made restylings of every train
  sentence in other paraphrase *styles* (``STYLES``: terse, casual, question, indirect), built
  from lower-casing, contractions, dropping politeness words, question forms and
  imperative-only shortening. Written by code from the train part alone; the validation and
  test parts are unchanged.
* ``mix_parts(h, f, rng)``: where a step has both a hindsight and a foresight, word them in a
  varied order (F before H half of the time) and join (``JOINS``), or as one merged sentence.
* ``add_word_noise(text, p, rng)``: each word, with probability ``p``, is dropped, swapped with
  its neighbour, or misspelt by one character edit.
"""
from __future__ import annotations

import dataclasses
import re
from typing import Callable, Mapping, Sequence

import numpy as np

from envs.pools import Pool, slot_names

# ---------------------------------------------------------------------------------------------
# Small text helpers (slots such as "{direction}" are never changed)

_SLOT = re.compile(r"(\{[^{}]*\})")
_SENTENCE_END = re.compile(r"(?<=[.!?])\s+")
_CLAUSE = re.compile(r"\s*[,;:]\s+|\s+[\u2014\u2013-]\s+")
_END = ".!?;,:\u2014- "


def _outside_slots(text: str, fn: Callable[[str], str]) -> str:
    """``fn`` applied to the text between slots, the slots left as they are."""
    return "".join(chunk if _SLOT.fullmatch(chunk) else fn(chunk) for chunk in _SLOT.split(text))


def lower(text: str) -> str:
    """Lower-cased, except the slots and the word "I"."""
    return _outside_slots(text, lambda s: re.sub(r"\bi\b", "I", s.lower()))


def lower_first(text: str) -> str:
    """The first letter lower-cased when the text continues another ("Move" -> "move"); "I",
    "I'm" and acronyms stay."""
    first = text.split(" ", 1)[0]
    if len(first) > 1 and first[0].isupper() and (first[1:].islower() or "'" in first) and not first.startswith("I'"):
        return text[0].lower() + text[1:]
    return text


def upper_first(text: str) -> str:
    return text[:1].upper() + text[1:] if text and not text.startswith("{") else text


def strip_end(text: str) -> str:
    return text.strip().rstrip(_END)


def sentences(text: str) -> list[str]:
    return [s for s in _SENTENCE_END.split(text.strip()) if s]


# ---------------------------------------------------------------------------------------------
# Style rules

_CONTRACTIONS = [
    ("do not", "don't"), ("does not", "doesn't"), ("did not", "didn't"), ("is not", "isn't"),
    ("are not", "aren't"), ("was not", "wasn't"), ("cannot", "can't"), ("can not", "can't"),
    ("could not", "couldn't"), ("will not", "won't"), ("would not", "wouldn't"),
    ("should not", "shouldn't"), ("have not", "haven't"), ("you are", "you're"), ("you have", "you've"),
    ("you will", "you'll"), ("you would", "you'd"), ("it is", "it's"), ("that is", "that's"),
    ("there is", "there's"), ("here is", "here's"), ("what is", "what's"), ("let us", "let's"),
    ("we are", "we're"), ("I am", "I'm"), ("I would", "I'd"), ("I will", "I'll"),
]
_POLITENESS = [  # besides "please"
    "kindly", "go ahead and", "try to", "make sure to", "make sure you", "be sure to",
    "you should", "you need to", "you have to", "you must", "you may want to", "now", "just",
]
# Verbs that open an imperative in the pools' instructions (for the question and indirect forms).
_IMPERATIVE = frozenset("""
    go move head take try step turn walk pick grab get put place drop open close use find keep
    stay avoid reach approach run bring look push pull lift lower raise hold press set carry
    make follow aim continue start stop clean throw toss heat cool wash slice examine search
    navigate return come let dodge escape flee shift slide swing hit hammer insert grasp release
    pay watch mind be check wait
    """.split())
_DECLARATIVE_OPENERS = frozenset("good nice great well yes yep ok okay oops hmm no nope not right correct wrong careful".split())


def contract(text: str) -> str:
    for full, short in _CONTRACTIONS:
        def repl(m, short=short):
            return upper_first(short) if m.group(0)[0].isupper() else short
        text = _outside_slots(text, lambda s, full=full, repl=repl: re.sub(rf"\b{full}\b", repl, s, flags=re.I))
    return text


def drop_politeness(text: str) -> str:
    """Politeness and hedging words removed, spacing and the first capital repaired."""
    capital = text[:1].isupper()

    def clean(s: str) -> str:
        s = re.sub(r",?\s*\bplease\b,?", "", s, flags=re.I)  # "please" wherever it is
        for phrase in _POLITENESS:  # the others only where a clause starts ("..., just go")
            s = re.sub(rf"(^|[,;:.!?]\s+)({phrase})\b,?\s*", r"\1", s, flags=re.I)
        return s

    out = _outside_slots(text, clean)
    out = re.sub(r"\s+([,.;:!?])", r"\1", re.sub(r"\s{2,}", " ", out)).strip()
    out = re.sub(r"^[,;:]\s*", "", out)
    return upper_first(out) if capital else out


def shorten_imperative(text: str) -> str:
    """Only what carries the content: the sentences holding the slots (or, with no slot, the
    last sentence), and within one sentence the clause holding all its slots."""
    slots = slot_names(text)
    parts = sentences(text)
    keep = [s for s in parts if slot_names(s)] if slots else parts[-1:]
    if len(keep) == 1:
        clauses = [c for c in _CLAUSE.split(keep[0]) if c.strip()]
        if slots:
            whole = [c for c in clauses if slot_names(c) == slots]
            if whole and len(clauses) > 1:
                keep = [whole[-1]]
        elif len(clauses) > 1:
            keep = [max(clauses[1:], key=len)]  # the clause after an opener such as "Good,"
    return " ".join(strip_end(s) for s in keep)


def _is_imperative(sentence: str) -> bool:
    first = re.sub(r"[^a-z']", "", sentence.split(" ", 1)[0].lower())
    return first in _IMPERATIVE


def _drop_opener(sentence: str) -> str:
    """"Nice, that step ..." -> "that step ...": a one- or two-word opener clause dropped."""
    m = re.match(r"^([A-Za-z' ]{1,20})[,:!]\s+(.+)$", sentence)
    if m and len(m.group(1).split()) <= 2 and m.group(1).split()[0].lower() in _DECLARATIVE_OPENERS:
        return m.group(2)
    return sentence


def terse(text: str) -> str:
    """"Good move, now head {direction}." -> "head {direction}"."""
    return lower(strip_end(drop_politeness(shorten_imperative(text))))


def casual(text: str) -> str:
    """Contractions, lower case, no full stop at the end."""
    return lower(strip_end(contract(text)) if text.rstrip().endswith(".") else contract(text))


def _imperative_core(sentence: str) -> str | None:
    """The bare command of a sentence ("Good, now please go {direction}." -> "go {direction}"),
    or None when it is not one."""
    core = strip_end(drop_politeness(_drop_opener(sentence)))
    return lower_first(core) if _is_imperative(core) else None


def question(text: str) -> str:
    """The last sentence as a question: "Could you move {direction}?" or "..., right?"."""
    parts = sentences(text)
    command = _imperative_core(parts[-1])
    last = f"Could you {command}?" if command else f"{strip_end(parts[-1])}, right?"
    return " ".join([*parts[:-1], last])


def indirect(text: str) -> str:
    """A hint rather than an order: "You might want to move {direction}." / "I think ..."."""
    parts = sentences(text)
    command = _imperative_core(parts[-1])
    last = (f"You might want to {command}." if command
            else f"I think {lower_first(strip_end(_drop_opener(parts[-1])))}.")
    return " ".join([*parts[:-1], last])


STYLES: dict[str, Callable[[str], str]] = {"terse": terse, "casual": casual, "question": question,
                                           "indirect": indirect}
MIN_WORDS = 2  # a restyling shorter than this ("{direction}") says too little to be a sentence


def restyle(sentence: str) -> list[str]:
    """The sentence in each style of ``STYLES`` that changes it, keeping its slots; in order,
    without duplicates."""
    slots = slot_names(sentence)
    out = []
    for rule in STYLES.values():
        styled = " ".join(rule(sentence).split())
        if (styled and styled != sentence and styled not in out and slot_names(styled) == slots
                and len(styled.split()) >= MIN_WORDS):
            out.append(styled)
    return out


def styled_pool(pool: Pool, avoid: Sequence[str] = ()) -> tuple[Pool, int]:
    """``pool`` with every template's train part extended by the restylings (``restyle``) of its
    train sentences; the validation and test parts, the templates and the split are the same.
    Returns (pool, restylings left out).

    ``avoid``: sentences the restylings must owe nothing to, by ``envs.voice.overlaps`` (the
    evaluation pools in a different voice): a restyling that overlaps one is left out, as a
    training corpus is decontaminated of near-copies of a test set. Nothing is taken from them.
    Deterministic: the rules draw nothing. The path says "+styles" so a dataset's meta names it.
    """
    from envs.voice import overlaps  # the checker lives beside the evaluation pools it checks

    extra: dict[str, list[str]] = {}
    for key, t in pool.templates.items():
        seen, extra[key] = set(t.paraphrases), []
        for sentence in t.part("train"):
            for styled in restyle(sentence):
                if styled not in seen:
                    seen.add(styled)
                    extra[key].append(styled)
    banned = {train for _, train, _ in overlaps(list(avoid), [s for v in extra.values() for s in v])}
    kept = {key: [s for s in added if s not in banned] for key, added in extra.items()}
    left_out = sum(len(extra[key]) - len(kept[key]) for key in extra)
    return extend_train(pool, kept, f"{pool.path}+styles"), left_out


def with_train_voices(pool: Pool, voices: Sequence[Pool]) -> Pool:
    """``pool`` with every template's train part extended by all the sentences (every split) of
    the same template in each of ``voices`` (other writers' pools with the same keys and slots:
    training on several voices), repeats dropped; the validation and test parts, the templates
    and the split are the same. The path names the voices so a dataset's meta says them."""
    extra: dict[str, list[str]] = {}
    for key, t in pool.templates.items():
        seen, extra[key] = set(t.paraphrases), []
        for voice in voices:
            for sentence in voice.templates[key].paraphrases:
                if sentence not in seen:
                    seen.add(sentence)
                    extra[key].append(sentence)
    return extend_train(pool, extra, "+".join([pool.path, *(v.path for v in voices)]))


def extend_train(pool: Pool, extra: Mapping[str, Sequence[str]], path: str) -> Pool:
    """``pool`` with ``extra[key]`` appended to template ``key``'s train part (the other parts'
    index ranges shifted after it), under the name ``path``."""
    templates = {}
    for key, t in pool.templates.items():
        added = tuple(extra.get(key, ()))
        train_end, shift = t.bounds["train"][1], len(added)
        bounds = {"train": (0, train_end + shift),
                  "validation": tuple(i + shift for i in t.bounds["validation"]),
                  "test": tuple(i + shift for i in t.bounds["test"])}
        paraphrases = t.paraphrases[:train_end] + added + t.paraphrases[train_end:]
        templates[key] = dataclasses.replace(t, paraphrases=paraphrases, bounds=bounds)
    return dataclasses.replace(pool, path=path, templates=templates)


# ---------------------------------------------------------------------------------------------
# Mixed parts

JOINS = (" ", "; ", ", and ", " \u2014 ", "merged")


def mix_parts(hindsight: str, foresight: str, rng: np.random.Generator) -> tuple[str, str]:
    """Both parts as one text in a drawn order and join; a step missing a part is unchanged.

    F comes first with probability 1/2; the join is drawn uniformly from ``JOINS``: a space (the
    default H+F text when H is first), "; ", ", and ", a dash, or "merged" (every sentence of both
    parts run into one sentence with commas). The text sits in the hindsight slot, the
    foresight slot is "" (as a teacher's merged sentence, ``ltdt_jax.teachers``).
    """
    if not (hindsight and foresight):
        return hindsight, foresight
    first, second = (foresight, hindsight) if rng.random() < 0.5 else (hindsight, foresight)
    join = JOINS[int(rng.integers(len(JOINS)))]
    if join == " ":
        return f"{first.strip()} {second.strip()}", ""
    if join == "merged":
        pieces = [strip_end(s) for s in sentences(first) + sentences(second)]
        pieces = [pieces[0]] + [lower_first(p) for p in pieces[1:]]
        return ", ".join(p for p in pieces if p) + ".", ""
    return f"{strip_end(first)}{join}{lower_first(second.strip())}", ""


# ---------------------------------------------------------------------------------------------
# Word noise

_LETTERS = "abcdefghijklmnopqrstuvwxyz"


def misspell(word: str, rng: np.random.Generator) -> str:
    """One character edit on the letters of ``word``: delete, insert, substitute or swap two
    different neighbouring letters; a word of fewer than two letters gets a substitution or an
    insertion."""
    letters = [i for i, c in enumerate(word) if c.isalpha()]
    if not letters:
        return word
    op = int(rng.integers(4)) if len(letters) >= 2 else 1 + int(rng.integers(2))
    i = letters[int(rng.integers(len(letters)))]
    new = _LETTERS[int(rng.integers(26))]
    if op == 0:  # delete
        return word[:i] + word[i + 1:]
    if op == 1:  # insert
        return word[:i] + new + word[i:]
    if op == 2:  # substitute (by a different letter)
        return misspell_substitute(word, i, new)
    pairs = [k for k in letters if k + 1 < len(word) and word[k + 1].isalpha() and word[k] != word[k + 1]]
    if not pairs:  # nothing to swap ("it's", "ee"): substitute instead
        return misspell_substitute(word, i, new)
    a = pairs[int(rng.integers(len(pairs)))]
    return word[:a] + word[a + 1] + word[a] + word[a + 2:]


def misspell_substitute(word: str, i: int, new: str) -> str:
    new = new if new != word[i].lower() else _LETTERS[(_LETTERS.index(new) + 1) % 26]
    return word[:i] + new + word[i + 1:]


def add_word_noise(text: str, p: float, rng: np.random.Generator) -> tuple[str, int]:
    """``text`` with each word, with probability ``p``, dropped, swapped with its neighbour or
    misspelt (``misspell``), the three equally likely; returns (text, words changed).

    A drop that would leave nothing and a swap in a one-word text are skipped."""
    words = text.split()
    if p <= 0 or not words:
        return text, 0
    changed, i = 0, 0
    while i < len(words):
        if rng.random() < p:
            op = int(rng.integers(3))
            if op == 0 and len(words) > 1:
                del words[i]
                changed += 1
                continue
            if op == 1 and len(words) > 1:
                j = i + 1 if i + 1 < len(words) else i - 1
                words[i], words[j] = words[j], words[i]
                changed += 1
                i += 2 if j > i else 1  # the swapped neighbour is not drawn again
                continue
            if op == 2:
                spelt = misspell(words[i], rng)
                changed += spelt != words[i]
                words[i] = spelt
        i += 1
    return " ".join(words), changed
