"""Structured ALFWorld actions: a text command <-> five categorical ids (NumPy, no simulator).

A command such as ``"heat mug 2 with microwave 1"`` is one row of five ints::

    [verb, object_1, index_1, object_2, index_2]  ->  [VERB["heat"], OBJ["mug"], 2, OBJ["microwave"], 1]

The vocabularies are fixed here, not read from the games, so that the action heads have the same
sizes for the sample and for the full ALFWorld data: ``OBJECT_TYPES`` holds every object and
receptacle class of ALFRED (the 108 classes of ``alfworld.gen.constants.OBJECTS`` plus the
``paintinghanger`` receptacle, lower-cased as the text games write them), with id 0 meaning "no
object"; an index is the number the game appends to a name (``cabinet 12``), with 0 meaning "no
number". ``VERBS`` covers every command template of the ALFWorld text grammar, old (``put X in/on Y``)
and new (``move X to Y``).
"""
from __future__ import annotations

import re
from typing import Iterable, Sequence

import numpy as np

# Every verb of the ALFWorld text grammar (alfworld 0.4 and the json_2.1.1 games), and the words that
# join its arguments. The number of arguments is fixed by the verb.
VERBS: tuple[str, ...] = (
    "look", "inventory", "help",                       # no argument
    "go", "open", "close", "examine", "use",           # one argument
    "take", "move", "put", "heat", "cool", "clean", "slice",  # two arguments
)
# verb -> (text before argument 1, text between arguments 1 and 2); None: the verb has no such argument.
_PATTERNS: dict[str, tuple[str | None, str | None]] = {
    "look": (None, None), "inventory": (None, None), "help": (None, None),
    "go": ("go to", None), "open": ("open", None), "close": ("close", None),
    "examine": ("examine", None), "use": ("use", None),
    "take": ("take", "from"), "move": ("move", "to"), "put": ("put", "in/on"),
    "heat": ("heat", "with"), "cool": ("cool", "with"), "clean": ("clean", "with"),
    "slice": ("slice", "with"),
}

NO_OBJECT = "<none>"
# ALFRED's object and receptacle classes as the text games name them (lower case, one word; the
# Demangler turns Sink|...|SinkBasin into "sinkbasin" and Bathtub|...|BathtubBasin into
# "bathtubbasin"). Sorted, so an id never depends on the order the classes were listed in.
OBJECT_TYPES: tuple[str, ...] = (NO_OBJECT,) + tuple(sorted({
    "alarmclock", "apple", "armchair", "baseballbat", "basketball", "bathtub", "bathtubbasin",
    "bed", "blinds", "book", "boots", "bowl", "box", "bread", "butterknife", "cabinet", "candle",
    "cart", "cd", "cellphone", "chair", "cloth", "coffeemachine", "coffeetable", "countertop",
    "creditcard", "cup", "curtains", "desk", "desklamp", "diningtable", "dishsponge", "drawer",
    "dresser", "egg", "floorlamp", "footstool", "fork", "fridge", "garbagecan", "glassbottle",
    "handtowel", "handtowelholder", "houseplant", "kettle", "keychain", "knife", "ladle", "laptop",
    "laundryhamper", "laundryhamperlid", "lettuce", "lightswitch", "microwave", "mirror", "mug",
    "newspaper", "ottoman", "painting", "paintinghanger", "pan", "papertowel", "papertowelroll",
    "pen", "pencil", "peppershaker", "pillow", "plate", "plunger", "poster", "pot", "potato",
    "remotecontrol", "safe", "saltshaker", "scrubbrush", "shelf", "showerdoor", "showerglass",
    "sidetable", "sink", "sinkbasin", "soapbar", "soapbottle", "sofa", "spatula", "spoon",
    "spraybottle", "statue", "stoveburner", "stoveknob", "teddybear", "television",
    "tennisracket", "tissuebox", "toaster", "toilet", "toiletpaper", "toiletpaperhanger",
    "toiletpaperroll", "tomato", "towel", "towelholder", "tvstand", "vase", "watch",
    "wateringcan", "window", "winebottle",
}))
# Index 0 is "no number"; ALFRED scenes number up to 27 instances of one class (cabinets, drawers),
# so 50 leaves room. The official code used 30 index classes.
MAX_INDEX = 49

VERB_ID = {verb: i for i, verb in enumerate(VERBS)}
OBJECT_ID = {name: i for i, name in enumerate(OBJECT_TYPES)}
ACTION_HEADS: tuple[int, ...] = (len(VERBS), len(OBJECT_TYPES), MAX_INDEX + 1, len(OBJECT_TYPES), MAX_INDEX + 1)
HEAD_NAMES = ("verb", "object_1", "index_1", "object_2", "index_2")

_ENTITY = r"([a-z]+)(?: (\d+))?"
_REGEXES: list[tuple[str, re.Pattern]] = []
for _verb, (_head, _join) in _PATTERNS.items():
    if _head is None:
        _REGEXES.append((_verb, re.compile(rf"^{_verb}$")))
    elif _join is None:
        _REGEXES.append((_verb, re.compile(rf"^{re.escape(_head)} {_ENTITY}$")))
    else:
        _REGEXES.append((_verb, re.compile(rf"^{re.escape(_head)} {_ENTITY} {re.escape(_join)} {_ENTITY}$")))


class CommandError(ValueError):
    """A command or action row that the codec cannot express; the message says why and what to do."""


def n_arguments(verb: str) -> int:
    head, join = _PATTERNS[verb]
    return 0 if head is None else (1 if join is None else 2)


def _entity_ids(name: str, number: str | None, command: str) -> tuple[int, int]:
    if name not in OBJECT_ID:
        raise CommandError(
            f"command {command!r} names the object {name!r}, which is not in envs.alfworld.codec."
            "OBJECT_TYPES; add the class there (it must be an ALFRED object or receptacle type)"
        )
    index = 0 if number is None else int(number)
    if not 0 <= index <= MAX_INDEX:
        raise CommandError(
            f"command {command!r} numbers {name!r} as {index}, above MAX_INDEX={MAX_INDEX}; "
            "raise envs.alfworld.codec.MAX_INDEX"
        )
    return OBJECT_ID[name], index


def encode_command(command: str) -> np.ndarray:
    """Encode one text command as an int64 array of shape (5,): [verb, obj1, idx1, obj2, idx2]."""
    text = " ".join(str(command).strip().lower().split())
    for verb, regex in _REGEXES:
        match = regex.match(text)
        if match is None:
            continue
        row = [VERB_ID[verb], 0, 0, 0, 0]
        groups = match.groups()
        if len(groups) >= 2:
            row[1], row[2] = _entity_ids(groups[0], groups[1], command)
        if len(groups) == 4:
            row[3], row[4] = _entity_ids(groups[2], groups[3], command)
        return np.asarray(row, dtype=np.int64)
    raise CommandError(
        f"command {command!r} matches no ALFWorld command template; expected one of: look, inventory, "
        "help, go to X, open/close/examine/use X, take X from Y, move X to Y, put X in/on Y, "
        "heat/cool/clean/slice X with Y"
    )


def encode_commands(commands: Iterable[str]) -> np.ndarray:
    """Encode many commands: int64 array (M, 5) (``(0, 5)`` for none)."""
    rows = [encode_command(c) for c in commands]
    return np.stack(rows) if rows else np.zeros((0, len(ACTION_HEADS)), dtype=np.int64)


def _check_row(action: Sequence[int] | np.ndarray) -> np.ndarray:
    row = np.asarray(action)
    if row.shape != (len(ACTION_HEADS),) or not np.issubdtype(row.dtype, np.integer):
        raise CommandError(
            f"an ALFWorld action is an int array of shape ({len(ACTION_HEADS)},) "
            f"[{', '.join(HEAD_NAMES)}]; got dtype {row.dtype} and shape {row.shape}"
        )
    for head, (value, size) in enumerate(zip(row.tolist(), ACTION_HEADS)):
        if not 0 <= value < size:
            raise CommandError(
                f"action {row.tolist()}: {HEAD_NAMES[head]} = {value} is outside [0, {size}); "
                "the head sizes are envs.alfworld.codec.ACTION_HEADS"
            )
    return row


def _entity_text(object_id: int, index: int) -> str:
    name = OBJECT_TYPES[object_id]
    return name if index == 0 else f"{name} {index}"


def decode_action(action: Sequence[int] | np.ndarray, strict: bool = True) -> str:
    """The text command of one action row (shape (5,)).

    Fields a verb does not use are ignored. With ``strict`` a verb whose object is "no object"
    raises ``CommandError``; without it the command is written with that argument left out (the game
    answers such a command with "Nothing happens.").
    """
    verb_id, object_1, index_1, object_2, index_2 = (int(v) for v in _check_row(action))
    verb = VERBS[verb_id]
    head, join = _PATTERNS[verb]
    if head is None:
        return verb
    arguments = [("object_1", object_1, index_1)]
    if join is not None:
        arguments.append(("object_2", object_2, index_2))
    words = {}
    for field, object_id, index in arguments:
        if object_id == 0:
            if strict:
                raise CommandError(
                    f"action {[verb_id, object_1, index_1, object_2, index_2]}: the verb {verb!r} "
                    f"needs an object in {field}, which is 0 (no object)"
                )
            words[field] = ""
        else:
            words[field] = _entity_text(object_id, index)
    parts = [head, words["object_1"]]
    if join is not None:
        parts += [join, words["object_2"]]
    return " ".join(p for p in parts if p)


def canonical(command: str) -> str:
    """A command as the codec writes it (lower case, single spaces)."""
    return decode_action(encode_command(command))
