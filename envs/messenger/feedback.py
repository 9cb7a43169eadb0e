"""Messenger's hindsight and foresight rules, the disturbed-feedback rule, and the state summary.

The rules follow the official code's engineered rules (env_rules A.11), expressed as our own
templates. Directions compare an action with the 8-way compass direction of a sprite: an action
"heads towards" a sprite when its word is part of that direction ("up" heads towards "up-left").
An enemy is "nearby" within Manhattan distance 3, and the goal counts as an enemy until the
message is held (the message, in the reversed task).

Foresight, from the expert's action at the state just returned:
  towards the target, no enemy nearby        -> foresight_approach      {direction} {target}
  towards the target, an enemy nearby        -> foresight_approach_wary {direction} {target} {enemy}
  not towards the target, an enemy nearby    -> foresight_dodge         {direction} {enemy}
  not towards the target, no enemy nearby    -> foresight_detour        {direction} {target}

Hindsight, on the move just made (read from the avatar's displacement, so bumping the edge is
"nowhere"), against the expert's action at the previous state and the previous positions:
  died                                       -> hindsight_died          {direction} {enemy}
  same as the expert:
    it headed towards the target             -> hindsight_closer        {direction} {target}
    else it moved off the nearest enemy      -> hindsight_evaded        {direction} {enemy}
    else (a detour the rules cannot credit)  -> hindsight_good_detour   {direction} {target}
  different from the expert, first that applies:
    stayed or headed towards an enemy within 2 cells -> hindsight_exposed  {direction} {enemy}
    did not head towards the target                  -> hindsight_farther  {direction} {target}
    stayed or headed towards an enemy within 3 cells -> hindsight_exposed  {direction} {enemy}
    otherwise                                        -> hindsight_closer   {direction} {target}
This is the official priority order. Deliberate differences: the official code examines only
the first-listed nearby enemy (and says nothing when it is not the nearest); we take the nearest.
Its "no enemies around" and generic praise become hindsight_good_detour, and each of its two
foresight cases (direct, indirect) is split by whether an enemy is nearby.
"""
from __future__ import annotations

import numpy as np

from envs.base import Feedback
from envs.messenger.engine import (
    DOWN, LEFT, RIGHT, STAY, UP, Scene, compass, manhattan,
)

DIRECTION_WORDS = ("up", "down", "left", "right", "nowhere")  # by action id; stay is "nowhere"
MOVE_WORDS = DIRECTION_WORDS[:4]
NEARBY = 3       # Manhattan cells within which an enemy is commented on
VERY_NEAR = 2    # an enemy this close outranks the target comment in criticism

HINDSIGHT_KEYS = ("hindsight_closer", "hindsight_farther", "hindsight_evaded",
                  "hindsight_exposed", "hindsight_good_detour", "hindsight_died")
FORESIGHT_KEYS = ("foresight_approach", "foresight_approach_wary", "foresight_dodge",
                  "foresight_detour")
TEMPLATE_SLOTS = {
    "hindsight_closer": {"direction", "target"},
    "hindsight_farther": {"direction", "target"},
    "hindsight_evaded": {"direction", "enemy"},
    "hindsight_exposed": {"direction", "enemy"},
    "hindsight_good_detour": {"direction", "target"},
    "hindsight_died": {"direction", "enemy"},
    "foresight_approach": {"direction", "target"},
    "foresight_approach_wary": {"direction", "target", "enemy"},
    "foresight_dodge": {"direction", "enemy"},
    "foresight_detour": {"direction", "target"},
}
# Praise <-> criticism, for the disturbed-feedback ablation (slots stay the same).
FLIPPED = {
    "hindsight_closer": "hindsight_farther",
    "hindsight_good_detour": "hindsight_farther",
    "hindsight_farther": "hindsight_closer",
    "hindsight_evaded": "hindsight_exposed",
    "hindsight_exposed": "hindsight_evaded",
}


def effective_action(before: tuple[int, int], after: tuple[int, int]) -> int:
    """The action that explains the avatar's cell displacement (``STAY`` if it did not move)."""
    return {(-1, 0): UP, (1, 0): DOWN, (0, -1): LEFT, (0, 1): RIGHT}.get(
        (after[0] - before[0], after[1] - before[1]), STAY)


def heads_towards(action: int, origin: tuple[int, int], cell: tuple[int, int]) -> bool:
    """The action's direction is part of the compass direction from ``origin`` to ``cell``."""
    return action != STAY and DIRECTION_WORDS[action] in compass(origin, cell).split("-")


def foresight(scene: Scene, expert: int | None) -> Feedback | None:
    """Guidance for the next action, from the expert's action in ``scene``."""
    if expert is None or scene.avatar is None or scene.target is None:
        return None
    direction = DIRECTION_WORDS[expert]
    target = scene.labels[scene.target]
    enemy = scene.nearest_danger(within=NEARBY)
    if heads_towards(expert, scene.avatar, scene.cells[scene.target]):
        if enemy is None:
            return Feedback("foresight_approach", {"direction": direction, "target": target})
        return Feedback("foresight_approach_wary", {"direction": direction, "target": target,
                                                    "enemy": scene.labels[enemy]})
    if enemy is None:
        return Feedback("foresight_detour", {"direction": direction, "target": target})
    return Feedback("foresight_dodge", {"direction": direction, "enemy": scene.labels[enemy]})


def hindsight(before: Scene, action: int, expert: int, killer: int | None = None) -> Feedback:
    """The comment on ``action`` (the effective move made from ``before``).

    Args:
      before: the scene the action was taken in (not terminal).
      action: the effective action (``effective_action``), ``STAY`` if the avatar did not move.
      expert: the expert's action in ``before``.
      killer: the NPC slot that killed the avatar on this move, or ``None`` if it survived.
    """
    direction = DIRECTION_WORDS[action]
    if killer is not None:
        return Feedback("hindsight_died", {"direction": direction, "enemy": before.labels[killer]})
    target = before.labels[before.target]
    towards_target = heads_towards(action, before.avatar, before.cells[before.target])
    enemy = before.nearest_danger(within=NEARBY)
    enemy_bad = enemy is not None and (
        action == STAY or heads_towards(action, before.avatar, before.cells[enemy]))
    enemy_distance = manhattan(before.avatar, before.cells[enemy]) if enemy is not None else None

    def closer():
        return Feedback("hindsight_closer", {"direction": direction, "target": target})

    def exposed():
        return Feedback("hindsight_exposed", {"direction": direction, "enemy": before.labels[enemy]})

    if action == expert:
        if towards_target:
            return closer()
        if enemy is not None and not enemy_bad:
            return Feedback("hindsight_evaded", {"direction": direction,
                                                 "enemy": before.labels[enemy]})
        return Feedback("hindsight_good_detour", {"direction": direction, "target": target})
    if enemy_bad and enemy_distance <= VERY_NEAR:
        return exposed()
    if not towards_target:
        return Feedback("hindsight_farther", {"direction": direction, "target": target})
    if enemy_bad:
        return exposed()
    return closer()


def disturb(feedback: Feedback | None, rng: np.random.Generator) -> Feedback | None:
    """The disturbed-feedback ablation: wrong but fluent feedback.

    Hindsight with a praise/criticism counterpart is flipped (same slots) or, with probability
    1/2, keeps its judgement but names a wrong direction; other feedback (foresight, death, a
    detour) names a direction other than the right one.
    """
    if feedback is None:
        return None
    if feedback.key not in TEMPLATE_SLOTS:
        raise ValueError(f"disturb: unknown Messenger feedback key {feedback.key!r}; known keys: "
                         f"{sorted(TEMPLATE_SLOTS)}")
    if feedback.key in FLIPPED and rng.random() < 0.5:
        return Feedback(FLIPPED[feedback.key], dict(feedback.slots))
    wrong = [w for w in MOVE_WORDS if w != feedback.slots["direction"]]
    return Feedback(feedback.key, {**feedback.slots, "direction": wrong[int(rng.integers(len(wrong)))]})


# ----------------------------------------------------------------------------------------------
# The state in words, for a teacher
# ----------------------------------------------------------------------------------------------


def _where(origin: tuple[int, int], cell: tuple[int, int]) -> str:
    distance = manhattan(origin, cell)
    unit = "cell" if distance == 1 else "cells"
    return f"{distance} {unit} away ({compass(origin, cell)}; row {cell[0]}, column {cell[1]})"


def summary(scene: Scene, order_first: int, order_second: int) -> str:
    """The avatar, message, goal and nearest enemy in words (rows count from the top, from 0)."""
    if scene.avatar is None:
        return "You touched a deadly entity and died."
    if scene.target is None:
        return "You delivered the message and won."
    you = scene.avatar
    carry = "carrying the message" if scene.carrying else "not carrying the message yet"
    lines = [f"You are at row {you[0]}, column {you[1]}, {carry}."]
    for slot in (order_first, order_second):
        if slot not in scene.cells:
            continue
        text = f"The {scene.labels[slot]} ({scene.movement[slot]}) is {_where(you, scene.cells[slot])}"
        if slot == scene.target:
            text += "; reach it next"
        elif slot in scene.dangers:
            text += "; touching it now kills you"
        lines.append(text + ".")
    enemies = [s for s in scene.dangers if s not in (order_first, order_second)]
    if enemies:
        nearest = min(enemies, key=lambda s: (manhattan(you, scene.cells[s]), s))
        lines.append(f"The nearest enemy, the {scene.labels[nearest]} "
                     f"({scene.movement[nearest]}), is {_where(you, scene.cells[nearest])}.")
    return " ".join(lines)
