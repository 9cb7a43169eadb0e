"""The data-collection agent for ALFWorld: the hand-coded expert with random admissible actions at
10-20% of the steps, the expert recovering from them (it is told every command actually taken).

The paper says it used the LLF-Bench expert "as both the expert agent and the agent for the data
collection" for ALFWorld, and 10-20% random noise per trajectory as its sub-optimal policy in
general; we follow the general rule (issue 7). ``noise=(0, 0)`` gives the clean expert.
"""
from __future__ import annotations

from typing import Any, Mapping

import numpy as np


class PerturbedExpert:
    """Expert actions, with a random admissible non-expert action at a rate drawn per trajectory.

    Args:
      noise: (low, high): each trajectory's perturbation rate is drawn uniformly from it.
    """

    def __init__(self, noise: tuple[float, float] = (0.1, 0.2)):
        low, high = (float(v) for v in noise)
        if not 0.0 <= low <= high <= 1.0:
            raise ValueError(f"PerturbedExpert: noise={noise!r} must be (low, high) with 0 <= low <= high <= 1")
        self.noise = (low, high)
        self.rate = low
        self.perturbed = False

    def reset(self, rng: np.random.Generator) -> None:
        self.rate = float(rng.uniform(*self.noise)) if self.noise[1] > self.noise[0] else self.noise[0]
        self.perturbed = False

    def act(self, env: Any, info: Mapping[str, Any], rng: np.random.Generator) -> np.ndarray:
        expert = np.asarray(info["expert_action"])
        self.perturbed = False
        if self.rate > 0 and rng.random() < self.rate:
            admissible = np.asarray(info["admissible"])
            others = admissible[np.any(admissible != expert, axis=1)]
            if len(others):
                self.perturbed = True
                return others[int(rng.integers(len(others)))].copy()
        return expert.copy()


def make_behaviour(noise: tuple[float, float] = (0.1, 0.2)) -> PerturbedExpert:
    return PerturbedExpert(noise=noise)
