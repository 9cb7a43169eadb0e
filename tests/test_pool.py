"""Pool files: validation, the fixed train/validation/test split, realisation, and the CLI."""
from __future__ import annotations

import copy
import json
import subprocess
import sys

import numpy as np
import pytest

from envs.base import Feedback
from envs.pools import PoolError, SETTINGS, join_parts, load_pool, parse_pool, realise, split_bounds
from ltdt_jax import language as language_cli

# A small pool of our own: 20 paraphrases per template, built from openers x bodies.
_OPENERS = ("", "Okay, ", "Right, ", "Listen: ", "Hey, ")
_BODIES = {
    "on_track": ("you are doing fine.", "that was a good move.", "nice, keep it up.", "well played so far."),
    "wrong_move": (
        "going {action} was a mistake.",
        "{action} was the wrong call.",
        "you should not have gone {action}.",
        "that {action} step cost you.",
    ),
    "go": ("head {direction} next.", "now step {direction}.", "your next move is {direction}.", "try {direction} now."),
}
_KINDS = {"on_track": "hindsight", "wrong_move": "hindsight", "go": "foresight"}
_TEMPLATES = {"on_track": "You are doing well.", "wrong_move": "Moving {action} was wrong.", "go": "Move {direction}."}


def pool_dict() -> dict:
    templates = {}
    for key, bodies in _BODIES.items():
        sentences = [f"{o}{b}" if o else b[0].upper() + b[1:] for b in bodies for o in _OPENERS]
        templates[key] = {"kind": _KINDS[key], "template": _TEMPLATES[key], "paraphrases": sentences}
    return {"env": "dummy", "format_version": 1, "split": {"train": 0.8, "validation": 0.1, "test": 0.1}, "templates": templates}


@pytest.fixture
def pool_file(tmp_path):
    path = tmp_path / "pool.json"
    path.write_text(json.dumps(pool_dict(), indent=1))
    return path


def test_load_and_fixed_split(pool_file):
    pool = load_pool(pool_file)
    assert set(pool.keys("hindsight")) == {"on_track", "wrong_move"} and pool.keys("foresight") == ["go"]
    for template in pool.templates.values():
        assert len(template.paraphrases) == 20
        train, val, test = (template.part(s) for s in ("train", "validation", "test"))
        assert (len(train), len(val), len(test)) == (16, 2, 2)
        # Fixed index ranges: the parts are consecutive slices of the file's order, disjoint.
        assert train + val + test == template.paraphrases
        assert not (set(train) & set(test)) and not (set(train) & set(val)) and not (set(val) & set(test))


def test_split_bounds_sizes():
    assert split_bounds(10, {"train": 0.8, "validation": 0.1, "test": 0.1}) == {
        "train": (0, 8), "validation": (8, 9), "test": (9, 10)}
    assert split_bounds(70, {"train": 0.8, "validation": 0.1, "test": 0.1}) == {
        "train": (0, 56), "validation": (56, 63), "test": (63, 70)}
    assert split_bounds(180, {"train": 0.8, "validation": 0.1, "test": 0.1})["test"] == (162, 180)


def _mutate(raw: dict, what: str) -> dict:
    raw = copy.deepcopy(raw)
    t = raw["templates"]
    if what == "slot_differs":
        t["go"]["paraphrases"][3] = "Go towards the {target}."
    elif what == "slot_missing":
        t["wrong_move"]["paraphrases"][0] = "That was a mistake."
    elif what == "empty_list":
        t["go"]["paraphrases"] = []
    elif what == "unknown_kind":
        t["go"]["kind"] = "future"
    elif what == "duplicate_paraphrase":
        t["go"]["paraphrases"][5] = t["go"]["paraphrases"][4]
    elif what == "bad_split":
        raw["split"] = {"train": 0.8, "validation": 0.3, "test": 0.1}
    elif what == "split_not_numbers":
        raw["split"] = {"train": "most", "validation": 0.1, "test": 0.1}
    elif what == "bad_version":
        raw["format_version"] = 7
    elif what == "unbalanced_brace":
        t["go"]["paraphrases"][2] = "Move {direction now."
    elif what == "attribute_slot":
        t["go"]["paraphrases"][2] = "Move {obj[direction]}."
    elif what == "too_few":
        t["go"]["paraphrases"] = t["go"]["paraphrases"][:5]
    elif what == "no_templates":
        raw["templates"] = {}
    elif what == "empty_template":
        t["go"]["template"] = "  "
    return raw


@pytest.mark.parametrize(
    "what, expected",
    [
        ("slot_differs", "every paraphrase must keep the template's slots"),
        ("slot_missing", "has slots [] but the template has ['action']"),
        ("empty_list", "'paraphrases' is empty"),
        ("unknown_kind", "unknown kind 'future'"),
        ("duplicate_paraphrase", "appears more than once"),
        ("bad_split", "'split' must give non-negative fractions"),
        ("split_not_numbers", "'split' must give non-negative fractions"),
        ("bad_version", "format_version 7 is not supported"),
        ("unbalanced_brace", "paraphrase 2"),
        ("attribute_slot", "is not a plain name"),
        ("too_few", "add paraphrases"),
        ("no_templates", "'templates' must be a non-empty object"),
        ("empty_template", "'template' must be a non-empty sentence"),
    ],
)
def test_validation_errors_name_the_problem(tmp_path, what, expected):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps(_mutate(pool_dict(), what)))
    with pytest.raises(PoolError) as err:
        load_pool(path)
    message = str(err.value)
    assert expected in message and str(path) in message
    if what not in ("bad_split", "split_not_numbers", "bad_version", "no_templates"):
        assert "'go'" in message or "'wrong_move'" in message  # names the template


def test_duplicate_template_key_is_refused(tmp_path):
    text = json.dumps(pool_dict())
    # Splice a second "go" entry into the templates object (plain json would keep the last one).
    go = json.dumps({"go": pool_dict()["templates"]["go"]})[1:-1]
    text = text.replace('"templates": {', '"templates": {' + go + ", ", 1)
    path = tmp_path / "dup.json"
    path.write_text(text)
    with pytest.raises(PoolError, match=r"key 'go' appears more than once"):
        load_pool(path)


def test_unreadable_files(tmp_path):
    with pytest.raises(PoolError, match="does not exist"):
        load_pool(tmp_path / "missing.json")
    (tmp_path / "broken.json").write_text("{not json")
    with pytest.raises(PoolError, match="is not valid JSON"):
        load_pool(tmp_path / "broken.json")
    with pytest.raises(PoolError, match="is a directory"):
        load_pool(tmp_path)
    (tmp_path / "latin1.json").write_bytes('{"env": "caf\xe9"}'.encode("latin-1"))
    with pytest.raises(PoolError, match="not UTF-8"):
        load_pool(tmp_path / "latin1.json")


def test_feedback_must_match_the_pool(pool_file):
    pool = load_pool(pool_file)
    rng = np.random.default_rng(0)
    with pytest.raises(KeyError, match="'jump' is not in the pool"):
        pool.template_text(Feedback("jump"))
    with pytest.raises(ValueError, match=r"fills slots \['target'\] but the template has \['direction'\]"):
        pool.sample_text(Feedback("go", {"target": "queen"}), rng)
    with pytest.raises(ValueError, match="unknown split"):
        pool.sample_text(Feedback("go", {"direction": "up"}), rng, split="dev")


def test_zero_fraction_split_gives_a_clear_error():
    raw = pool_dict()
    raw["split"] = {"train": 0.9, "validation": 0.1, "test": 0.0}
    pool = parse_pool(raw)
    with pytest.raises(ValueError, match="test part of template 'go'.*is empty"):
        pool.sample_text(Feedback("go", {"direction": "up"}), np.random.default_rng(0), split="test")


def test_training_realisation_never_uses_test_wordings(pool_file):
    pool = load_pool(pool_file)
    rng = np.random.default_rng(1)
    hind, fore = Feedback("wrong_move", {"action": "left"}), Feedback("go", {"direction": "up"})
    fill = lambda key, slots, split: {s.format_map(slots) for s in pool.templates[key].part(split)}
    train_h, test_h = fill("wrong_move", hind.slots, "train"), fill("wrong_move", hind.slots, "test")
    train_f, test_f = fill("go", fore.slots, "train"), fill("go", fore.slots, "test")
    seen_h, seen_f = set(), set()
    for _ in range(2000):
        h, f = realise(pool, hind, fore, "pool_hf", rng)  # split defaults to train
        seen_h.add(h)
        seen_f.add(f)
    assert seen_h == train_h and seen_f == train_f  # every train wording is used, nothing else
    assert not (seen_h & test_h) and not (seen_f & test_f)
    test_draws = {realise(pool, hind, fore, "pool_h", rng, split="test")[0] for _ in range(200)}
    assert test_draws == test_h


def test_sampling_is_reproducible(pool_file):
    pool = load_pool(pool_file)
    hind, fore = Feedback("on_track"), Feedback("go", {"direction": "down"})

    def draws(seed):
        rng = np.random.default_rng(seed)
        return [realise(pool, hind, fore, "pool_hf", rng) for _ in range(50)]

    assert draws(3) == draws(3)
    assert draws(3) != draws(4)


def test_every_setting(pool_file):
    pool = load_pool(pool_file)
    rng = np.random.default_rng(0)
    hind, fore = Feedback("wrong_move", {"action": "left"}), Feedback("go", {"direction": "up"})
    assert realise(pool, hind, fore, "none", rng) == ("", "")
    assert realise(pool, hind, fore, "template_h", rng) == ("Moving left was wrong.", "")
    assert realise(pool, hind, fore, "template_f", rng) == ("", "Move up.")
    assert realise(pool, hind, fore, "template_hf", rng) == ("Moving left was wrong.", "Move up.")
    h, f = realise(pool, hind, fore, "pool_h", rng)
    assert "left" in h and f == ""
    h, f = realise(pool, hind, fore, "pool_f", rng)
    assert h == "" and "up" in f
    h, f = realise(pool, hind, fore, "pool_hf", rng)
    assert "left" in h and "up" in f
    # After reset there is no hindsight: that part is "" in every setting.
    for setting in SETTINGS:
        assert realise(pool, None, fore, setting, rng)[0] == ""
    with pytest.raises(ValueError, match="unknown language setting"):
        realise(pool, hind, fore, "gpt_hf", rng)
    assert join_parts("Good.", "Go up.") == "Good. Go up."
    assert join_parts("", "Go up.") == "Go up." and join_parts("Good.", "") == "Good." and join_parts("", "") == ""


def test_stats_command(pool_file, capsys):
    assert language_cli.main(["stats", str(pool_file)]) == 0
    out = capsys.readouterr().out
    assert "templates: 2 hindsight, 1 foresight" in out
    assert "paraphrases per template: min 20, median 20, max 20" in out
    assert "distinct words:" in out and "wrong_move" in out

    assert language_cli.main(["stats", "--json", str(pool_file)]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["templates"]["hindsight"]["templates"] == 2
    row = {r["key"]: r for r in stats["per_template"]}["go"]
    assert (row["train"], row["validation"], row["test"]) == (16, 2, 2)
    # Hand count over the go paraphrases, slots left out: head next now step your move is try,
    # plus the openers okay right listen hey.
    assert row["distinct_words"] == 12


def test_validate_command(pool_file, tmp_path, capsys):
    assert language_cli.main(["validate", str(pool_file)]) == 0
    assert "ok:" in capsys.readouterr().out
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(_mutate(pool_dict(), "unknown_kind")))
    assert language_cli.main(["validate", str(pool_file), str(bad)]) == 1
    assert "unknown kind 'future'" in capsys.readouterr().err


def test_module_runs_as_a_command(pool_file):
    result = subprocess.run(
        [sys.executable, "-m", "ltdt_jax.language", "validate", str(pool_file)],
        capture_output=True, text=True, timeout=60,
    )
    assert result.returncode == 0, result.stderr
    assert "3 templates, 60 paraphrases" in result.stdout
