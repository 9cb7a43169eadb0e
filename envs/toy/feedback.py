"""The toy world's language rules: hindsight on the step just taken, foresight from the expert's
next move, and the disturbed-feedback rule."""
from __future__ import annotations

import numpy as np

from envs.base import Feedback
from envs.toy.expert import ACTIONS


def hindsight(action: int, expert: int, closer: bool) -> Feedback:
    """Praise an expert move or any move that brought the agent closer; otherwise say it went away."""
    return Feedback("closer" if action == expert or closer else "away", {"direction": ACTIONS[action]})


def foresight(expert: int | None) -> Feedback | None:
    """The expert's next move in words (``None`` once the goal is reached)."""
    return None if expert is None else Feedback("move", {"direction": ACTIONS[expert]})


def disturb(feedback: Feedback, rng: np.random.Generator) -> Feedback:
    """Disturbed feedback: praise and criticism swapped, a wrong direction named."""
    wrong = str(rng.choice([d for d in ACTIONS if d != feedback.slots["direction"]]))
    key = {"closer": "away", "away": "closer"}.get(feedback.key, feedback.key)
    return Feedback(key, {"direction": wrong})
