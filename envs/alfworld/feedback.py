"""ALFWorld hindsight and foresight rules (LLF-Bench style) and the disturbed-feedback rule.

Pure functions of the commands involved, so they are tested on recorded steps without the game.

Hindsight at step t judges the action just taken, a_{t-1}, against the previous state:
    ``mistake_bad_action``     a sampled bad action (admissible, not the expert's) was taken;
    ``correct_bad_action``     ... it was avoided;
    ``correct_expert_action``  the expert's action was taken;
    ``mistake_expert_action``  ... it was not (the agent should have taken it).
Foresight guides the next action from the state just returned:
    ``follow_expert_action``   take the expert's next action;
    ``avoid_bad_action``       do not take a sampled bad action;
    ``start_expert_action``    the expert's first action (contextual style, right after reset);
    ``recover_expert_action``  the expert's action after a step that left the expert's path
                               (contextual style).

The paper's experiments (and the official code) use hindsight on the bad action plus foresight on
the expert's action, in the plain style: ``HINDSIGHT_DEFAULT`` / ``FORESIGHT_DEFAULT`` below.
"""
from __future__ import annotations

from typing import Sequence

import numpy as np

from envs.alfworld import codec
from envs.base import Feedback

HINDSIGHT_KEYS = ("mistake_bad_action", "correct_bad_action", "correct_expert_action", "mistake_expert_action")
FORESIGHT_KEYS = ("follow_expert_action", "avoid_bad_action", "start_expert_action", "recover_expert_action")

# What a step's hindsight is about: a sampled bad action, the expert's action, or either at random
# (one Feedback per step, as the protocol carries one).
HINDSIGHT_MODES = ("bad_action", "expert_action", "random")
FORESIGHT_MODES = ("expert_action", "bad_action", "random")
HINDSIGHT_DEFAULT = "bad_action"
FORESIGHT_DEFAULT = "expert_action"
# "uniform": the bad action is drawn uniformly from the other admissible commands, as LLF-Bench and
# the official code do (so after a perturbed step it is rarely the action taken). "taken": when the
# action taken was not the expert's and was admissible, it is the bad action named.
BAD_ACTION_SAMPLING = ("uniform", "taken")
# "plain": expert-action foresight always uses follow_expert_action (LLF-Bench, official code);
# "contextual": start_expert_action after reset and recover_expert_action after an off-path step.
FORESIGHT_STYLES = ("plain", "contextual")

# Praise <-> criticism, for the disturbed-feedback ablation.
_FLIPPED = {
    "mistake_bad_action": "correct_bad_action",
    "correct_bad_action": "mistake_bad_action",
    "correct_expert_action": "mistake_expert_action",
    "mistake_expert_action": "correct_expert_action",
    "follow_expert_action": "avoid_bad_action",
    "start_expert_action": "avoid_bad_action",
    "recover_expert_action": "avoid_bad_action",
    "avoid_bad_action": "follow_expert_action",
}
DISTURB_MODES = ("mixed", "flip", "wrong_action")


def _check_choice(name: str, value: str, choices: Sequence[str]) -> None:
    if value not in choices:
        raise ValueError(f"{name}={value!r} is not one of {tuple(choices)}")


def sample_bad_action(
    admissible: Sequence[str], expert: str, rng: np.random.Generator, exclude: Sequence[str] = ()
) -> str | None:
    """A uniformly drawn admissible command that is not the expert's (None if there is none)."""
    bad = [c for c in admissible if c != expert and c not in exclude]
    return bad[int(rng.integers(len(bad)))] if bad else None


def hindsight(
    taken: str,
    previous_expert: str,
    previous_admissible: Sequence[str],
    rng: np.random.Generator,
    mode: str = HINDSIGHT_DEFAULT,
    bad_action_sampling: str = "uniform",
) -> Feedback:
    """Feedback on the action ``taken`` at the previous state, whose expert action and admissible
    commands were ``previous_expert`` and ``previous_admissible``."""
    _check_choice("hindsight mode", mode, HINDSIGHT_MODES)
    _check_choice("bad_action_sampling", bad_action_sampling, BAD_ACTION_SAMPLING)
    if mode == "random":
        mode = ("bad_action", "expert_action")[int(rng.integers(2))]
    if mode == "bad_action":
        if bad_action_sampling == "taken" and taken != previous_expert and taken in previous_admissible:
            bad = taken
        else:
            bad = sample_bad_action(previous_admissible, previous_expert, rng)
        if bad is not None:
            key = "mistake_bad_action" if taken == bad else "correct_bad_action"
            return Feedback(key, {"action": bad})
        # Only the expert's action was admissible: no bad action to talk about, judge the expert's.
    key = "correct_expert_action" if taken == previous_expert else "mistake_expert_action"
    return Feedback(key, {"action": previous_expert})


def foresight(
    expert: str,
    admissible: Sequence[str],
    rng: np.random.Generator,
    mode: str = FORESIGHT_DEFAULT,
    style: str = "plain",
    first_step: bool = False,
    left_expert_path: bool = False,
) -> Feedback:
    """Guidance for the next action, from the expert's action ``expert`` at the current state.

    ``first_step``: the state is the one ``reset`` returned; ``left_expert_path``: the action just
    taken was not the expert's (both only matter in the contextual style)."""
    _check_choice("foresight mode", mode, FORESIGHT_MODES)
    _check_choice("foresight style", style, FORESIGHT_STYLES)
    if mode == "random":
        mode = ("expert_action", "bad_action")[int(rng.integers(2))]
    if mode == "bad_action":
        bad = sample_bad_action(admissible, expert, rng)
        if bad is not None:
            return Feedback("avoid_bad_action", {"action": bad})
    key = "follow_expert_action"
    if style == "contextual":
        if first_step:
            key = "start_expert_action"
        elif left_expert_path:
            key = "recover_expert_action"
    return Feedback(key, {"action": expert})


def wrong_action(command: str, rng: np.random.Generator) -> str:
    """A different, plausible command: one argument of ``command`` swapped for another object or
    number (or, for a command without arguments, another argument-free verb)."""
    row = codec.encode_command(command)
    verb = codec.VERBS[int(row[0])]
    n_args = codec.n_arguments(verb)
    if n_args == 0:
        others = [v for v in codec.VERBS if codec.n_arguments(v) == 0 and v != verb]
        return others[int(rng.integers(len(others)))]
    slot = 1 + 2 * int(rng.integers(n_args))       # object_1 or object_2
    if rng.random() < 0.5 and row[slot + 1] > 0:
        # Another instance of the same class: "cabinet 3" -> "cabinet 5".
        choices = [i for i in range(1, 10) if i != row[slot + 1]]
        row[slot + 1] = choices[int(rng.integers(len(choices)))]
    else:
        # Another class: "microwave 1" -> "fridge 1".
        choices = [i for i in range(1, len(codec.OBJECT_TYPES)) if i != row[slot]]
        row[slot] = choices[int(rng.integers(len(choices)))]
        row[slot + 1] = max(int(row[slot + 1]), 1)
    return codec.decode_action(row)


def disturb(feedback: Feedback, rng: np.random.Generator, mode: str = "mixed") -> Feedback:
    """The disturbed-feedback ablation: make one piece of feedback wrong.

    ``flip``: praise and criticism swapped, the action kept ("you were right to take X" becomes
    "you should have taken X"; "take X next" becomes "do not take X next"). ``wrong_action``: the
    same sentence about a wrong action. ``mixed`` (default): hindsight is flipped (as the official
    code does); expert-action foresight is flipped or names a wrong action, half and half; bad-action
    foresight is flipped (it then recommends the bad action)."""
    _check_choice("disturb mode", mode, DISTURB_MODES)
    if feedback.key not in _FLIPPED:
        raise KeyError(f"disturb: unknown ALFWorld feedback key {feedback.key!r}; known: {sorted(_FLIPPED)}")
    action = feedback.slots["action"]
    if mode == "mixed":
        wrong = feedback.key in ("follow_expert_action", "start_expert_action", "recover_expert_action")
        mode = "wrong_action" if wrong and rng.random() < 0.5 else "flip"
    if mode == "flip":
        return Feedback(_FLIPPED[feedback.key], {"action": action})
    return Feedback(feedback.key, {"action": wrong_action(action, rng)})
