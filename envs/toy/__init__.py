"""A tiny grid world where language matters: the goal is hidden from the state.

The agent sees only its own position on a 7x7 grid; the goal square is drawn per episode and is
not in the observation. Without language an agent can only guess a direction; the foresight
("go left") and hindsight ("that took you away") tell it where the goal is. The episode cap is
tight (10 steps, the goal lies 3 to 6 steps away), so wandering rarely finds it.

It exists to run the whole pipeline (generate, embed, train, evaluate) in tests within seconds.
"""
from pathlib import Path

from envs.base import EnvSpec, TaskSet
from envs.toy.env import MAX_STEPS, ToyEnv
from envs.toy.expert import ACTIONS
from envs.toy.feedback import disturb
from envs.toy.perturbed import ToyBehaviour

SPEC = EnvSpec(
    name="toy",
    make_env=ToyEnv,
    make_behaviour=ToyBehaviour,
    pool_path=Path(__file__).with_name("pool.json"),
    disturb=disturb,
    action_heads=(len(ACTIONS),),
    state_shape=(2,),
    state_dtype="float32",
    max_episode_steps=MAX_STEPS,
    return_scale=1.0,
    target_return=1.0,
    tasks={name: TaskSet(name) for name in ("rq1", "rq2_pretrain", "rq2_adapt")},
    action_description="0 up, 1 down, 2 left, 3 right (one grid cell; walls stop the move)",
)

__all__ = ["SPEC", "ToyEnv", "ToyBehaviour"]
