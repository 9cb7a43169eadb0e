"""The toy world's data-collection agent: the expert with random wrong steps."""
from __future__ import annotations

import numpy as np

from envs.toy.expert import ACTIONS


class ToyBehaviour:
    """The expert, except that with probability ``noise`` a step takes a random other action."""

    def __init__(self, noise: float = 0.15):
        if not 0 <= noise <= 1:
            raise ValueError(f"noise must be in [0, 1], got {noise}")
        self.noise = noise
        self.perturbed = False

    def reset(self, rng: np.random.Generator) -> None:
        self.perturbed = False

    def act(self, env, info, rng: np.random.Generator) -> int:
        expert = info["expert_action"]
        self.perturbed = bool(rng.random() < self.noise)
        if self.perturbed:
            return int(rng.choice([a for a in range(len(ACTIONS)) if a != expert]))
        return int(expert)
