"""Hindsight and foresight rules for MetaWorld, and the disturbed-feedback rule (NumPy only).

Foresight names the expert's next phase; the phase is read off the expert's position id (the
official code's "foresight id"). Seven templates cover both tasks, hammer uses six of them:

    position id      assembly          hammer
    0 raise          raise_gripper     raise_gripper
    1 hold           open_gripper      open_gripper   (the expert holds still to let it open)
    2 above tool     reach_tool        reach_tool
    3 aim            place_tool        lift_tool      (hammer: up to the nail's height)
    4 grasp height   grasp_tool        grasp_tool
    5 lift tool      lift_tool         move_to_goal   (hammer: alias of 6)
    6 to the goal    move_to_goal      move_to_goal

Hindsight compares the action just taken with the expert's action at the previous state:
``hindsight_good`` names the move when both heads match, ``hindsight_bad`` names the bad move
otherwise (the position move if the position differs, else the gripper move). The official code
instead keyed hindsight on a "this step was disturbed" flag and praised without naming the move;
comparing with the expert is what an evaluation-time teacher can do, and the paper's examples
("It's excellent to raise the gripper") name the move.
"""
from __future__ import annotations

import numpy as np

from envs.base import Feedback
from envs.metaworld import tasks as T

HINDSIGHT_KEYS = ("hindsight_good", "hindsight_bad")
FORESIGHT_KEYS = (
    "raise_gripper", "open_gripper", "reach_tool", "grasp_tool", "lift_tool", "move_to_goal",
    "place_tool",
)
# The slots each template fills (the pool's templates must agree; a test checks it).
TEMPLATE_SLOTS = {
    "hindsight_good": ("move",),
    "hindsight_bad": ("move",),
    "raise_gripper": (),
    "open_gripper": (),
    "reach_tool": ("tool",),
    "grasp_tool": ("tool",),
    "lift_tool": ("tool",),
    "move_to_goal": ("tool", "goal"),
    "place_tool": ("tool", "goal"),
}

_FORESIGHT_BY_POSITION = {
    "assembly": ("raise_gripper", "open_gripper", "reach_tool", "place_tool", "grasp_tool",
                 "lift_tool", "move_to_goal"),
    "hammer": ("raise_gripper", "open_gripper", "reach_tool", "lift_tool", "grasp_tool",
               "move_to_goal", "move_to_goal"),
}

# What each position move does, as an infinitive phrase ("It's excellent to <phrase>.").
_POSITION_PHRASES = {
    "assembly": (
        "raise the gripper",
        "keep the gripper where it is",
        "move the gripper above the wrench",
        "lower the wrench onto the peg",
        "go down to grasp the wrench",
        "lift the wrench",
        "carry the wrench over to the peg",
    ),
    "hammer": (
        "raise the gripper",
        "keep the gripper where it is",
        "move the gripper above the hammer",
        "lift the hammer up level with the nail",
        "go down to grasp the hammer",
        "drive the hammer into the nail",
        "drive the hammer into the nail",
    ),
}
_GRIPPER_PHRASES = ("open the gripper", "let the gripper go slack", "close the gripper")
ALL_MOVE_PHRASES = tuple(sorted(set(_POSITION_PHRASES["assembly"] + _POSITION_PHRASES["hammer"]
                                    + _GRIPPER_PHRASES)))
_OBJECT_WORDS = {"tool": ("wrench", "hammer"), "goal": ("peg", "nail")}


def phase_key(task: T.TaskConfig, position: int) -> str:
    """The foresight template key of the expert phase that position id ``position`` carries out."""
    return _FORESIGHT_BY_POSITION[task.name][int(position)]


def foresight(task: T.TaskConfig, expert_action: np.ndarray) -> Feedback:
    """Guidance for the next action, from the expert's action at the current state."""
    key = phase_key(task, int(expert_action[0]))
    values = {"tool": task.tool, "goal": task.goal}
    return Feedback(key, {slot: values[slot] for slot in TEMPLATE_SLOTS[key]})


def position_phrase(task: T.TaskConfig, position: int) -> str:
    return _POSITION_PHRASES[task.name][int(position)]


def gripper_phrase(gripper: int) -> str:
    return _GRIPPER_PHRASES[int(gripper)]


def move_phrase(task: T.TaskConfig, action: np.ndarray) -> str:
    """The whole macro-action in words. Holding still is about the gripper, so name that."""
    position, gripper = int(action[0]), int(action[1])
    if position == T.HOLD and gripper != T.GRIPPER_RELAX:
        return gripper_phrase(gripper)
    return position_phrase(task, position)


def same_action(task: T.TaskConfig, a: np.ndarray, b: np.ndarray) -> bool:
    """Both heads agree. Hammer's ids 5 and 6 are one move here; the official code compared raw ids."""
    return (T.canonical_position(task, int(a[0])) == T.canonical_position(task, int(b[0]))
            and int(a[1]) == int(b[1]))


def hindsight(task: T.TaskConfig, taken: np.ndarray, expert_before: np.ndarray) -> Feedback:
    """Comment on the action ``taken`` at a state where the expert would take ``expert_before``."""
    if same_action(task, taken, expert_before):
        return Feedback("hindsight_good", {"move": move_phrase(task, taken)})
    if T.canonical_position(task, int(taken[0])) != T.canonical_position(task, int(expert_before[0])):
        return Feedback("hindsight_bad", {"move": position_phrase(task, int(taken[0]))})
    return Feedback("hindsight_bad", {"move": gripper_phrase(int(taken[1]))})


def disturb(feedback: Feedback, rng: np.random.Generator) -> Feedback:
    """The disturbed-feedback ablation: misleading feedback in the same templates.

    Hindsight flips praise and criticism and, half of the time, names a different move.
    Foresight names a different phase and, half of the time, the wrong objects (the other task's
    tool and goal), so the advice points at a wrong action or a wrong object.
    """
    if feedback.key in HINDSIGHT_KEYS:
        flipped = "hindsight_bad" if feedback.key == "hindsight_good" else "hindsight_good"
        move = feedback.slots.get("move", "")
        if rng.random() < 0.5:
            others = [p for p in ALL_MOVE_PHRASES if p != move]
            move = others[int(rng.integers(len(others)))]
        return Feedback(flipped, {"move": move})
    if feedback.key in FORESIGHT_KEYS:
        others = [k for k in FORESIGHT_KEYS if k != feedback.key]
        key = others[int(rng.integers(len(others)))]
        wrong_objects = rng.random() < 0.5
        slots = {}
        for slot in TEMPLATE_SLOTS[key]:
            words = _OBJECT_WORDS[slot]
            value = feedback.slots.get(slot)
            if value is None:  # the original named no such object: pick one
                value = words[int(rng.integers(len(words)))]
            if wrong_objects:
                value = words[1 - words.index(value)] if value in words else value
            slots[slot] = value
        return Feedback(key, slots)
    raise ValueError(
        f"disturb got feedback with key {feedback.key!r}, which is not a MetaWorld template; "
        f"known keys: {HINDSIGHT_KEYS + FORESIGHT_KEYS}"
    )
