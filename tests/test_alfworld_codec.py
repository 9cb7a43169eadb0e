"""ALFWorld structured actions: the fixed vocabulary and the command <-> ids codec (no simulator)."""
import numpy as np
import pytest

from envs.alfworld import SPEC, codec
from envs.alfworld.codec import CommandError, decode_action, encode_command, encode_commands

EVERY_FORM = [
    "look", "inventory", "help",
    "go to cabinet 12", "open fridge 1", "close drawer 3", "examine sofa 1", "use desklamp 1",
    "take mug 2 from countertop 1", "move mug 2 to coffeemachine 1", "put mug 2 in/on coffeemachine 1",
    "heat potato 1 with microwave 1", "cool apple 3 with fridge 1", "clean cloth 1 with sinkbasin 2",
    "slice bread 1 with knife 1", "examine tvstand",
]


@pytest.mark.parametrize("command", EVERY_FORM)
def test_every_command_form_round_trips(command):
    row = encode_command(command)
    assert row.shape == (5,) and row.dtype == np.int64
    assert decode_action(row) == command


def test_ids_are_the_fields_in_order():
    row = encode_command("heat mug 2 with microwave 1")
    assert row.tolist() == [codec.VERB_ID["heat"], codec.OBJECT_ID["mug"], 2, codec.OBJECT_ID["microwave"], 1]
    assert encode_command("look").tolist() == [codec.VERB_ID["look"], 0, 0, 0, 0]
    # Unused fields are ignored on decoding.
    assert decode_action([codec.VERB_ID["look"], 5, 5, 5, 5]) == "look"
    assert decode_action([codec.VERB_ID["go"], codec.OBJECT_ID["bed"], 1, 7, 7]) == "go to bed 1"


def test_encoding_normalises_case_and_spaces():
    assert decode_action(encode_command("  Go  to   Cabinet 3 ")) == "go to cabinet 3"


def test_heads_match_the_spec_and_vocabulary():
    assert SPEC.action_heads == codec.ACTION_HEADS
    assert codec.ACTION_HEADS == (len(codec.VERBS), len(codec.OBJECT_TYPES), codec.MAX_INDEX + 1,
                                  len(codec.OBJECT_TYPES), codec.MAX_INDEX + 1)
    assert codec.OBJECT_TYPES[0] == codec.NO_OBJECT
    assert len(set(codec.OBJECT_TYPES)) == len(codec.OBJECT_TYPES) == 110  # 109 ALFRED classes + none


def test_vocabulary_covers_every_alfred_class():
    constants = pytest.importorskip("alfworld.gen.constants")
    classes = {c.lower() for c in constants.OBJECTS} | {c.lower() for c in constants.RECEPTACLES}
    missing = classes - set(codec.OBJECT_TYPES)
    assert not missing, f"classes missing from codec.OBJECT_TYPES: {sorted(missing)}"


def test_encode_many():
    rows = encode_commands(["look", "go to bed 1"])
    assert rows.shape == (2, 5)
    assert encode_commands([]).shape == (0, 5)


@pytest.mark.parametrize("command, words", [
    ("go to spaceship 1", "spaceship"),
    ("dance with cabinet 1", "no ALFWorld command template"),
    ("go to cabinet 99", "MAX_INDEX"),
])
def test_bad_commands_name_the_problem(command, words):
    with pytest.raises(CommandError, match=words):
        encode_command(command)


def test_bad_rows_name_the_head_and_range():
    with pytest.raises(CommandError, match="object_1 = 999"):
        decode_action([3, 999, 1, 0, 0])
    with pytest.raises(CommandError, match="shape"):
        decode_action([3, 1, 1])
    with pytest.raises(CommandError, match="int array"):
        decode_action(np.zeros(5, dtype=np.float32))
    with pytest.raises(CommandError, match="needs an object in object_2"):
        decode_action([codec.VERB_ID["take"], codec.OBJECT_ID["mug"], 1, 0, 0])
    # Lenient decoding writes what it can; the game answers such a command "Nothing happens."
    assert decode_action([codec.VERB_ID["take"], codec.OBJECT_ID["mug"], 1, 0, 0], strict=False) == "take mug 1 from"


def test_random_rows_decode_to_commands_that_encode_back():
    rng = np.random.default_rng(0)
    for _ in range(500):
        row = np.array([rng.integers(n) for n in codec.ACTION_HEADS])
        row[1] = max(row[1], 1)
        row[3] = max(row[3], 1)
        text = decode_action(row)
        again = encode_command(text)
        assert decode_action(again) == text


def test_importing_the_package_loads_no_simulator_and_no_jax():
    import subprocess
    import sys

    code = ("import sys, envs.alfworld; from envs.registry import get_spec; get_spec('alfworld'); "
            "print(sorted(m for m in ('textworld', 'alfworld', 'jax', 'flax') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"
