"""A tiny grid world where language matters: the goal is hidden from the state.

The agent sees only its own position on a 7x7 grid; the goal square is drawn per episode and is
not in the observation. Without language an agent can only guess a direction; the foresight
("go left") and hindsight ("that took you away") tell it where the goal is. The episode cap is
tight (10 steps, the goal lies 3 to 6 steps away), so wandering rarely finds it.

It exists to run the whole pipeline (generate, embed, train, evaluate) in tests within seconds.
"""
from envs.toy.env import SPEC, ToyEnv, ToyBehaviour

__all__ = ["SPEC", "ToyEnv", "ToyBehaviour"]
