"""Evaluation pools in a different voice: the independence checker, and every shipped pool_eval_voice.json."""
from __future__ import annotations

import json
from pathlib import Path

import pytest

from envs.voice import check_eval_pool, normalise, overlaps

ENVS_DIR = Path(__file__).resolve().parents[1] / "envs"
EVAL_POOLS = sorted(ENVS_DIR.glob("*/pool_eval_voice.json"))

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
