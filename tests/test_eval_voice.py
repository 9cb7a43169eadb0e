"""Evaluation pools in a different voice: the independence checker, every shipped pool_eval_voice.json,
and the second voice pool_eval_stranger.json with the properties envs/voices.md claims for it."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from benchmarks.voice_distance import ENVS, SLOT_VALUES, fill
from envs.pools import load_pool
from envs.voice import SLOT_TOKEN, check_eval_pool, normalise, overlaps, pool_sentences
from experiments.error_exit import UsageError

ENVS_DIR = Path(__file__).resolve().parents[1] / "envs"
EVAL_POOLS = sorted(ENVS_DIR.glob("*/pool_eval_voice.json"))
STRANGER_POOLS = sorted(ENVS_DIR.glob("*/pool_eval_stranger.json"))

TRAIN = ["Move {direction} toward the {target} now.", "You are on the right track."]


def test_normalise():
    assert normalise("Ok, so the {bin}'s LID won't budge—try {action}!") == (
        "ok", "so", "the", "<slot>", "'s", "lid", "won't", "budgetry", "<slot>")
    assert normalise("{direction}.") == ("<slot>",)
    assert normalise("It\u2019s  fine ...") == ("it's", "fine")


def _reasons(eval_sentence, train=TRAIN):
    return [reason for _, _, reason in overlaps([eval_sentence], train)]


def test_overlaps_flags_copies_and_near_copies():
    assert _reasons("Move {direction} toward the {target} now.") == ["identical after normalisation"]
    assert _reasons("move {direction}, toward the {target} NOW") == ["identical after normalisation"]
    # a 5-word window shared inside an otherwise different sentence
    window = _reasons("Well, hey, you are on the right track, buddy, honestly.")
    assert len(window) == 1 and window[0].startswith("shares the 5-word window")
    assert _reasons("Move {direction} towards the {target} now.") == ["one word substituted"]
    assert _reasons("Move {direction} toward the {bin} now.") == ["identical after normalisation"]  # slot names too
    assert _reasons("Move {direction} right toward the {target} now.") == ["one word inserted"]
    assert _reasons("Move {direction} toward {target} now.") == ["one word deleted"]
    # sentences shorter than the window are still caught by the one-edit rule
    assert _reasons("Turn {direction}.", ["Go {direction}!"]) == ["one word substituted"]
    assert _reasons("{direction}.", ["Go {direction}!"]) == ["one word deleted"]
    assert _reasons("Go {direction}, ok?", ["Go {direction}!"]) == ["one word inserted"]


def test_overlaps_passes_a_different_sentence():
    assert _reasons("Scoot {direction}, the {target}'s over there.") == []
    assert _reasons("Nice, that works.") == []
    assert _reasons("On the right track.") == []  # two words fewer than a training sentence
    assert _reasons("Are you on the right track?") == []  # two words swapped: two edits, no 5-word window
    assert overlaps([], TRAIN) == [] and overlaps(["anything at all"], []) == []


def test_overlaps_reports_each_pair_once():
    found = overlaps(["Move {direction} toward the {target} now."] * 2, TRAIN)
    assert len(found) == 1


def _pool(path, templates, split=None, env="demo"):
    path.write_text(json.dumps({"env": env, "format_version": 1,
                                "split": split or {"train": 0.0, "validation": 0.0, "test": 1.0},
                                "templates": templates}), encoding="utf-8")
    return path


def test_check_eval_pool_reports_problems(tmp_path):
    train = _pool(tmp_path / "pool.json", {
        "go": {"kind": "foresight", "template": "Move {direction} toward the {target} now.",
               "paraphrases": ["Head {direction} to get to the {target}."]},
        "ok": {"kind": "hindsight", "template": "You are on the right track.", "paraphrases": ["Good job."]},
    }, split={"train": 1.0, "validation": 0.0, "test": 0.0})
    good = [f"Scoot {{direction}}, the {{target}} is {n} steps off." for n in range(3)]
    fine = _pool(tmp_path / "fine.json", {
        "go": {"kind": "foresight", "template": good[0], "paraphrases": good},
        "ok": {"kind": "hindsight", "template": "Nice.", "paraphrases": ["Nice.", "Yep, that works.", "Sure thing."]},
    })
    assert check_eval_pool(fine, train, min_per_template=3) == []
    assert any("at least 4" in p for p in check_eval_pool(fine, train, min_per_template=4))
    bad = _pool(tmp_path / "bad.json", {
        "go": {"kind": "hindsight", "template": "{direction}!", "paraphrases": ["{direction}!", "Good job!"][:1]},
        "extra": {"kind": "hindsight", "template": "Hm.", "paraphrases": ["Hm.", "Good job!"]},
    }, env="other")
    problems = check_eval_pool(bad, train, min_per_template=1)
    text = "\n".join(problems)
    for expected in ("env 'other'", "'ok' of the training pool is missing", "'extra' is not in the training pool",
                     "has kind 'hindsight'", "has slots ['direction']", "'Good job!' overlaps"):
        assert expected in text, (expected, problems)
    assert check_eval_pool(tmp_path / "missing.json", train)[0].startswith("evaluation pool does not load")


@pytest.mark.parametrize("path", EVAL_POOLS, ids=[p.parent.name for p in EVAL_POOLS])
def test_shipped_eval_pool_is_independent(path):
    assert check_eval_pool(path, path.parent / "pool.json") == []


# --- the second voice ("stranger") -----------------------------------------------------------------
# Where the overlap rule leaves room for a sentence shorter than every training sentence: elsewhere
# each shorter one is one word edit from a training or first-voice sentence (alfworld's "{action}?
# Don't.", homegrid's one-word "good.", toy's "Move {direction}." and "{direction}, please.").
SHORTER_THAN_TRAINING = {"messenger", "metaworld"}


def test_every_environment_has_a_stranger_voice():
    assert {p.parent.name for p in STRANGER_POOLS} >= {"toy", "messenger", "homegrid", "metaworld", "alfworld"}


def _stranger(path):
    return pool_sentences(load_pool(path)), pool_sentences(load_pool(path.parent / "pool.json"))


@pytest.mark.parametrize("path", STRANGER_POOLS, ids=[p.parent.name for p in STRANGER_POOLS])
def test_stranger_voice_owes_nothing_to_training_or_the_first_voice(path):
    assert check_eval_pool(path, path.parent / "pool.json") == []
    first_voice = pool_sentences(load_pool(path.parent / "pool_eval_voice.json"))
    assert overlaps(pool_sentences(load_pool(path)), first_voice) == []


@pytest.mark.parametrize("path", STRANGER_POOLS, ids=[p.parent.name for p in STRANGER_POOLS])
def test_stranger_voice_lengths_and_questions_leave_the_training_pools_range(path):
    stranger, train = _stranger(path)
    words, train_words = [len(normalise(s)) for s in stranger], [len(normalise(s)) for s in train]
    assert max(words) > max(train_words) + 10  # a rambling speaker
    assert sum(w > max(train_words) for w in words) >= 4
    if path.parent.name in SHORTER_THAN_TRAINING:
        assert min(words) < min(train_words)
    else:
        assert min(words) <= min(train_words) + 1
    questions = sum("?" in s for s in stranger) / len(stranger)
    assert questions >= 0.09 and questions > 3 * sum("?" in s for s in train) / len(train)


def _is_typo_of(typo: str, word: str) -> bool:
    """A dropped or doubled letter, or two neighbours swapped (the typos the pool claims)."""
    if len(typo) == len(word) - 1:
        return any(word[:i] + word[i + 1:] == typo for i in range(len(word)))
    if len(typo) == len(word) + 1:
        return any(typo[:i] + typo[i + 1:] == word and typo[i] in (typo[i - 1:i] + typo[i + 1:i + 2])
                   for i in range(len(typo)))
    return len(typo) == len(word) and typo != word and any(
        word[:i] + word[i + 1] + word[i] + word[i + 2:] == typo for i in range(len(word) - 1))


def test_is_typo_of():
    assert _is_typo_of("gonig", "going") and _is_typo_of("lenght", "length")  # swapped neighbours
    assert _is_typo_of("opeen", "open") and _is_typo_of("dont", "don't") and _is_typo_of("bck", "back")
    assert not _is_typo_of("opxn", "open") and not _is_typo_of("opena", "open") and not _is_typo_of("open", "open")
    assert not _is_typo_of("oepnn", "open")


@pytest.mark.parametrize("path", STRANGER_POOLS, ids=[p.parent.name for p in STRANGER_POOLS])
def test_stranger_voice_has_typos_at_a_realistic_rate(path):
    stranger, train = _stranger(path)
    typos = json.loads(path.read_text(encoding="utf-8"))["typos"]
    train_vocabulary = {w for s in train for w in normalise(s)}
    for typo, word in typos.items():
        assert _is_typo_of(typo, word), (typo, word)
        assert typo not in train_vocabulary, typo
    words = [w for s in stranger for w in normalise(s) if w != SLOT_TOKEN]
    assert set(typos) <= set(words)  # every listed typo is in the pool ...
    assert 1 / 40 <= sum(w in typos for w in words) / len(words) <= 1 / 22  # ... at about 1 word in 30


def test_voice_distance_fills_every_slot_of_every_pool():
    """benchmarks/voice_distance.py embeds sentences with their slots filled: it has a value for each."""
    assert set(SLOT_VALUES) == set(ENVS)
    for env in ENVS:
        for key, template in load_pool(ENVS_DIR / env / "pool.json").templates.items():
            assert "{" not in fill(env, key, template.template, template.slots)
    with pytest.raises(UsageError, match="no value for slot"):
        fill("toy", "move", "Go {somewhere}.", frozenset({"somewhere"}))
