"""The Messenger data-collection agent: the expert (``expert.py``) with bursts of random actions.

The behaviour policy that collects the training data is the expert with bursts of random actions
(the official code's scheme): in each chunk, with probability 0.4 and at most 5 times per episode,
take 2 uniformly random actions followed by 6 expert steps; otherwise take 3 expert steps. That
perturbs about 10-20% of the steps of a trajectory (Algorithm 1 of the paper).
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np

from envs.messenger.engine import NUM_ACTIONS


class PerturbedExpert:
    """The data-collection agent: the expert, with bursts of uniformly random actions.

    Each chunk of steps is either a burst (with ``burst_probability``, at most ``max_bursts``
    times per episode): ``burst_length`` random actions (stay included) then ``recovery_steps``
    expert steps; or ``chunk_steps`` expert steps. The defaults are the official code's and
    perturb about 10-20% of the steps; raise ``burst_probability`` or ``burst_length`` for more.
    ``perturbed`` tells whether the last action came from a burst. (The official code also stops
    after 20 chunks; with at least 3 steps a chunk, that lies beyond the 50-step cap, so we drop it.)
    """

    def __init__(self, burst_probability: float = 0.4, burst_length: int = 2,
                 recovery_steps: int = 6, chunk_steps: int = 3, max_bursts: int = 5):
        if not 0.0 <= burst_probability <= 1.0:
            raise ValueError(f"burst_probability={burst_probability!r}: use a probability in [0, 1]")
        for name, value, low in (("burst_length", burst_length, 1), ("recovery_steps", recovery_steps, 0),
                                 ("chunk_steps", chunk_steps, 1), ("max_bursts", max_bursts, 0)):
            if not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"{name}={value!r}: use an int >= {low}")
        self.burst_probability = burst_probability
        self.burst_length = int(burst_length)
        self.recovery_steps = int(recovery_steps)
        self.chunk_steps = int(chunk_steps)
        self.max_bursts = int(max_bursts)
        self.perturbed = False
        self._plan: list[bool] = []  # the rest of the current chunk: True = a random step
        self._bursts = 0

    def reset(self, rng: np.random.Generator) -> None:
        self.perturbed = False
        self._plan = []
        self._bursts = 0

    def act(self, env: Any, info: Mapping[str, Any], rng: np.random.Generator) -> int:
        if not self._plan:
            if self._bursts < self.max_bursts and rng.random() < self.burst_probability:
                self._bursts += 1
                self._plan = [True] * self.burst_length + [False] * self.recovery_steps
            else:
                self._plan = [False] * self.chunk_steps
        self.perturbed = self._plan.pop(0)
        if self.perturbed:
            return int(rng.integers(NUM_ACTIONS))
        action = info["expert_action"]
        if action is None:
            raise ValueError("info['expert_action'] is None: the episode has ended; reset the env "
                             "before asking the behaviour policy for an action")
        return int(action)


def make_behaviour(**kwargs) -> PerturbedExpert:
    """``SPEC.make_behaviour``: a ``PerturbedExpert`` with the given settings."""
    return PerturbedExpert(**kwargs)
