"""What a teaching session shows: the world as text or a picture, the agent's choice and its most
likely actions, and the expert's next action (``experiments/teaching_session.py``)."""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np


def expert_hint(env, info: Mapping, pool) -> str:
    expert = info.get("expert_action")
    if expert is None:
        return "The expert has no action here."
    hint = f"The expert's next action: {action_text(env, expert)}."
    foresight = info.get("foresight")
    if foresight is not None:
        try:
            hint += f' (Its template foresight: "{pool.template_text(foresight)}")'
        except (KeyError, ValueError) as err:  # the environment's bug: show it, keep the session going
            hint += f" (its foresight {foresight.key!r} has no usable template: {err})"
    return hint


def picture_text(env, obs, info: Mapping, done: bool = False) -> str:
    if done and type(env).__module__ == "envs.toy.env":
        return _toy_with_goal(env)
    if hasattr(env, "render_text"):
        return env.render_text()
    if info.get("observation_text"):
        return str(info["observation_text"])
    return np.array2string(np.asarray(obs), threshold=200)


def _toy_with_goal(env) -> str:
    """The toy grid once the episode is over, its hidden goal drawn as G (A where the agent stands on
    it): the person learns where the goal was, to teach the next episode better."""
    agent, goal = tuple(int(x) for x in env.agent), tuple(int(x) for x in env.goal)
    rows = [" ".join("A" if (r, c) == agent else "G" if (r, c) == goal else "." for c in range(env.size))
            for r in range(env.size)]
    legend = ("(A is on the hidden goal)" if agent == goal
              else "(G: the hidden goal, shown now that the episode is over)")
    return "\n".join(rows + [legend])


def image_of(env, obs) -> np.ndarray | None:
    """The environment as a picture, where it has one: HomeGrid's 3x3 tile view from its sprite
    atlas (96x96, shown 3x larger), Messenger's grid with its legend (``render_rgb``)."""
    module = type(env).__module__
    if module == "envs.messenger.env":
        return env.render_rgb()
    if module != "envs.homegrid.env":  # checked first: importing the renderer loads homegrid's sprites
        return None
    from envs.homegrid.render import render_view
    from envs.homegrid.tiles import VIEW_SHAPE

    if np.shape(obs) != VIEW_SHAPE:
        return None

    return np.repeat(np.repeat(render_view(np.asarray(obs, np.int64)), 3, axis=0), 3, axis=1)


def action_text(env, action) -> str:
    if hasattr(env, "action_text"):
        return env.action_text(action)
    return str(np.asarray(action).tolist())


def action_probabilities(head_logits: Any) -> list[np.ndarray]:
    """Per action head, the agent's action probabilities at the newest step: [n_classes] each."""
    heads = head_logits if isinstance(head_logits, (list, tuple)) else [head_logits]
    return [_softmax(np.asarray(h).reshape(-1, np.asarray(h).shape[-1])[0]) for h in heads]


def _softmax(logits: np.ndarray) -> np.ndarray:
    e = np.exp(logits - logits.max())
    return e / e.sum()


def top_actions(env, probs: list[np.ndarray], top: int) -> list[tuple[str, float]]:
    """The ``top`` most likely actions in words with their probabilities; none for several heads
    (their joint is scored over admissible rows, not a product of heads)."""
    if top <= 0 or len(probs) != 1:
        return []
    p = probs[0]
    return [(action_text(env, int(a)), float(p[a])) for a in np.argsort(-p)[:top]]
