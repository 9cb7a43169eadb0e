"""HomeGrid hindsight and foresight rules, and the disturbed-feedback rule (no JAX).

Hindsight at step t comments on the action just taken, a_{t-1}, by comparing it with the
expert's action a*_{t-1} at the previous state (the paper's method). The official code instead
reported the simulator's action-failure message; we keep those reasons as the wording of the
"what went wrong" cases, but the choice of comment comes from the comparison. Foresight at step t
words the expert's action a*_t at the state just returned.

Hindsight templates (20):
    on_track              a_{t-1} equals a*_{t-1}, or is a move just as short (an equally good path)
    wrong_way             a move that did not bring the agent closer to the current sub-goal
    bumped                a move into something that blocks it (the agent only turned)
    missed_pickup / missed_drop / missed_open / missed_get
                          the expert would have used the object in front; the agent did not
    pick_instead_of_drop / drop_instead_of_pick
                          the pick/drop mistake of the paper's hindsight study
    wrong_bin_action      a wrong one of pedal/grasp/lift on a closed bin (it breaks)
    bin_already_open, bin_broken, bin_closed, bin_full, bin_empty
                          a bin action that could not work because of the bin's state
    nothing_to_use        pickup/get/pedal/grasp/lift with nothing (or only furniture) in front
    cannot_use_on         an action the thing in front does not allow (pick up a bin, lift a wall)
    hands_full            pickup or get while already carrying something
    nothing_to_drop       drop with empty hands
    unneeded_action       an action that worked but was not what the task needed
Foresight templates (9):
    turn_back             the expert's move undoes the agent's last move
    go_to_room            carrying the object of a rearrange task, outside the target room
    target_in_room        the sub-goal's object or bin is in another room
    step_toward           the next move toward the sub-goal's object in this room
    face_target           the next move only turns the agent to face it
    pick_up, drop, open_bin, take_out
                          the expert's interaction with what is in front
"""
from __future__ import annotations

import numpy as np

from envs.base import Feedback
from envs.homegrid.expert import Plan
from envs.homegrid.world import (
    ACTION_NAMES, BIN_NAMES, DROP, GET, GRASP, LIFT, MOVE_DIR, OPEN_ACTIONS, OPENING_ACTIONS,
    OPPOSITE_MOVE, PEDAL, PICKUP, ROOM_CODES, ROOM_NAMES, ROOM_OF, TRASH_NAMES, World, step_cell,
)

HINDSIGHT_KEYS = (
    "on_track", "wrong_way", "bumped", "missed_pickup", "missed_drop", "missed_open", "missed_get",
    "pick_instead_of_drop", "drop_instead_of_pick", "wrong_bin_action", "bin_already_open",
    "bin_broken", "bin_closed", "bin_full", "bin_empty", "nothing_to_use", "cannot_use_on",
    "hands_full", "nothing_to_drop", "unneeded_action",
)
FORESIGHT_KEYS = (
    "turn_back", "go_to_room", "target_in_room", "step_toward", "face_target", "pick_up", "drop",
    "open_bin", "take_out",
)
DIRECTION_WORDS = {0: "left", 1: "right", 2: "up", 3: "down"}  # move action -> word
FREE_SPOT = "free spot"  # the target word when the expert looks for somewhere to put a thing down
ROOM_WORDS = tuple(ROOM_NAMES[c] for c in ROOM_CODES)
# What `cannot_use_on` says the agent tried, per action; each reads "... to {action} the {thing}".
CANNOT_VERBS = {PICKUP: "pick up", DROP: "put things on", GET: "take things out of",
                PEDAL: "pedal", GRASP: "grasp", LIFT: "lift"}


def _fb(key: str, **slots: str) -> Feedback:
    return Feedback(key, slots)


def hindsight(before: World, action: int, after: World, expert: Plan, replan: Plan | None,
              success: bool) -> Feedback:
    """The comment on ``action`` taken at ``before`` (where the expert planned ``expert``).

    ``after`` is the state it led to and ``replan`` the expert's plan there (None once the
    episode has ended); ``success``: the action completed the task.
    """
    if action == expert.action or success:
        return _fb("on_track")
    front = before.front
    front_thing = before.at(front)
    e = expert.action

    if action in MOVE_DIR:
        if e in MOVE_DIR:
            if replan is not None and replan.key == expert.key and replan.cost == expert.cost - 1:
                return _fb("on_track")  # a different but equally short path
            if after.agent_pos == before.agent_pos:
                ahead = step_cell(before.agent_pos, MOVE_DIR[action])
                return _fb("bumped", obstacle=before.describe_cell(ahead)[1])
            return _fb("wrong_way")
        return _missed(before, expert)

    # `action` is an interaction.
    if e == DROP and action == PICKUP:
        return _fb("pick_instead_of_drop", object=before.carrying)
    if e == PICKUP and action == DROP:
        return _fb("drop_instead_of_pick", object=front_thing.name)
    failure = _failure(before, action)
    if failure is not None:
        return failure
    if e not in MOVE_DIR:
        return _missed(before, expert)
    return _fb("unneeded_action", action=_deed(before, action))


def _missed(before: World, expert: Plan) -> Feedback:
    """The expert would have interacted with the thing in front; the agent did something else."""
    e, front_thing = expert.action, before.at(before.front)
    if e == PICKUP:
        return _fb("missed_pickup", object=front_thing.name)
    if e == DROP:
        return _fb("missed_drop", object=before.carrying)
    if e == GET:
        return _fb("missed_get", object=front_thing.contents[0], bin=front_thing.name)
    return _fb("missed_open", bin=front_thing.name)


def _failure(before: World, action: int) -> Feedback | None:
    """Why an interaction could not work at ``before``; None if it had its effect."""
    front = before.front
    kind, words = before.describe_cell(front)
    thing = before.at(front)
    state = thing.ready_state if kind == "bin" else None
    if action == PICKUP:
        if before.carrying:
            return _fb("hands_full", object=before.carrying)
        if kind in ("floor", "furniture"):
            return _fb("nothing_to_use")
        if kind != "trash":
            return _fb("cannot_use_on", action=CANNOT_VERBS[action], thing=words)
        return None
    if action == DROP:
        if not before.carrying:
            return _fb("nothing_to_drop")
        if kind == "bin":
            if state == "broken":
                return _fb("bin_broken", bin=words)
            if state == "closed":
                return _fb("bin_closed", bin=words)
            if thing.contents:
                return _fb("bin_full", bin=words)
            return None
        if kind in ("wall", "trash"):
            return _fb("cannot_use_on", action=CANNOT_VERBS[action], thing=words)
        return None
    if action == GET:
        if before.carrying:
            return _fb("hands_full", object=before.carrying)
    if kind in ("floor", "furniture"):
        return _fb("nothing_to_use")
    if kind != "bin":
        return _fb("cannot_use_on", action=CANNOT_VERBS[action], thing=words)
    if state == "broken":
        return _fb("bin_broken", bin=words)
    if action == GET:
        if state == "closed":
            return _fb("bin_closed", bin=words)
        if not thing.contents:
            return _fb("bin_empty", bin=words)
        return None
    # pedal / grasp / lift
    if state == "open":
        return _fb("bin_already_open", bin=words)
    if ACTION_NAMES[action] != thing.action:
        return _fb("wrong_bin_action", action=ACTION_NAMES[action], bin=words)
    return None


def _deed(before: World, action: int) -> str:
    """An interaction that worked, in words that follow "to": "pick up the bottle"."""
    thing = before.at(before.front)
    if action == PICKUP:
        return f"pick up the {thing.name}"
    if action == DROP:
        if thing is not None:  # an open, empty bin
            return f"put the {before.carrying} into the {thing.name}"
        return f"put down the {before.carrying}"
    if action == GET:
        return f"take the {thing.contents[0]} out of the {thing.name}"
    return f"open the {thing.name}"


def foresight(world: World, plan: Plan, last_action: int | None = None, moved: bool = False) -> Feedback:
    """Guidance for the next action: the expert's ``plan`` at ``world`` in words.

    ``last_action`` / ``moved``: the action that led here and whether it moved the agent (for
    "turn back"); None / False after reset.
    """
    e = plan.action
    front_thing = world.at(world.front)
    if e == PICKUP:
        return _fb("pick_up", object=front_thing.name)
    if e == DROP:
        return _fb("drop", object=world.carrying)
    if e == GET:
        return _fb("take_out", object=front_thing.contents[0], bin=front_thing.name)
    if e in OPEN_ACTIONS:
        return _fb("open_bin", action=ACTION_NAMES[e], bin=front_thing.name)

    if moved and last_action in MOVE_DIR and e == OPPOSITE_MOVE[last_action]:
        return _fb("turn_back")
    here = ROOM_OF.get(world.agent_pos)
    if plan.phase == "drop_in_room":
        if here != plan.target:
            return _fb("go_to_room", room=ROOM_NAMES[plan.target])
        target = FREE_SPOT  # already in the room: any free cell ahead will do
    elif plan.phase == "drop_free":
        target = FREE_SPOT
    else:
        target = plan.target
        room = world.room_of(target)
        if room is not None and room != here:
            return _fb("target_in_room", target=target, room=ROOM_NAMES[room])
    direction = DIRECTION_WORDS[e]
    if not world.passable(step_cell(world.agent_pos, MOVE_DIR[e])):
        return _fb("face_target", direction=direction, target=target)
    return _fb("step_toward", direction=direction, target=target)


# --- the disturbed-feedback ablation -------------------------------------------------------------
_OTHER_VALUES = {
    "object": TRASH_NAMES, "bin": BIN_NAMES, "room": ROOM_WORDS, "action": OPENING_ACTIONS,
    "direction": tuple(DIRECTION_WORDS.values()),
}


def _other(values, current, rng: np.random.Generator):
    choices = [v for v in values if v != current]
    return choices[int(rng.integers(len(choices)))]


def disturb(feedback: Feedback, rng: np.random.Generator) -> Feedback:
    """Misleading feedback for the disturbed-language ablation.

    Hindsight: praise and criticism are flipped (on_track becomes wrong_way; any criticism
    becomes on_track). Foresight: the advice is made wrong: "turn back" becomes "go to" a random
    room; pick up and drop swap; the bin's opening action, the direction, the room or the
    object named is replaced by a different one.
    """
    key, slots = feedback.key, dict(feedback.slots)
    if key in HINDSIGHT_KEYS:
        return _fb("wrong_way") if key == "on_track" else _fb("on_track")
    if key not in FORESIGHT_KEYS:
        raise ValueError(f"disturb: {key!r} is not a HomeGrid feedback key; known: {HINDSIGHT_KEYS + FORESIGHT_KEYS}")
    if key == "turn_back":
        return _fb("go_to_room", room=ROOM_WORDS[int(rng.integers(len(ROOM_WORDS)))])
    if key == "pick_up":
        return _fb("drop", **slots)
    if key == "drop":
        return _fb("pick_up", **slots)
    if key == "target_in_room":
        return _fb(key, target=slots["target"], room=_other(ROOM_WORDS, slots["room"], rng))
    slot = {"go_to_room": "room", "step_toward": "direction", "face_target": "direction",
            "open_bin": "action", "take_out": "object"}[key]
    slots[slot] = _other(_OTHER_VALUES[slot], slots[slot], rng)
    return _fb(key, **slots)
