"""Messenger (Hanjie, Zhong, Narasimhan, ICML 2021) as the LTDT paper uses it: a clean-room NumPy
reimplementation of the stage-3 game, its A* expert, the perturbed data-collection agent, and
hindsight/foresight language. ``SPEC`` is what the rest of the project uses.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from envs.base import EnvSpec, TaskSet
from envs.messenger.engine import NUM_ACTIONS, STATE_SIZE, MessengerConfig
from envs.messenger.env import ACTION_DESCRIPTION, ENV_ID, MessengerBatch, MessengerEnv, make_env
from envs.messenger.perturbed import PerturbedExpert, make_behaviour
from envs.messenger.feedback import disturb

POOL_PATH = Path(__file__).with_name("pool.json")


def state_statistics(observations: np.ndarray, min_std: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Per-dimension mean and std of state vectors, for normalising the model's input.

    Args:
      observations: [N, 18] state vectors (zero padding included, as the model sees them).
      min_std: a dimension with a smaller std (constant in the data) gets std 1, so normalising
        it subtracts the mean and does not blow up.
    Returns:
      mean [18] float32, std [18] float32.
    """
    observations = np.asarray(observations, dtype=np.float64)
    if observations.ndim != 2 or observations.shape[1] != STATE_SIZE or len(observations) == 0:
        raise ValueError(f"observations has shape {observations.shape}; give a non-empty "
                         f"[N, {STATE_SIZE}] array of Messenger state vectors")
    mean = observations.mean(0)
    std = observations.std(0)
    std = np.where(std < min_std, 1.0, std)
    return mean.astype(np.float32), std.astype(np.float32)


SPEC = EnvSpec(
    name="messenger",
    make_env=make_env,
    make_behaviour=make_behaviour,
    pool_path=POOL_PATH,
    disturb=disturb,
    action_heads=(NUM_ACTIONS,),
    state_shape=(STATE_SIZE,),
    state_dtype="float32",
    max_episode_steps=50,
    # Rewards are the game's (+0.5 message, +1 delivery, -1 death), so the best return is 1.5, the
    # paper's RTG conditioning. The official code stores 100 x reward + distance shaping and uses
    # scale 100 and target 200 (reward_mode="official").
    return_scale=1.0,
    target_return=1.5,
    tasks={
        "rq1": TaskSet("rq1", {}),
        "rq2_pretrain": TaskSet("rq2_pretrain", {"task_order": "message_first"}),
        "rq2_adapt": TaskSet("rq2_adapt", {"task_order": "goal_first"}),
    },
    action_description=ACTION_DESCRIPTION,
)

__all__ = ["SPEC", "POOL_PATH", "ENV_ID", "MessengerConfig", "MessengerEnv", "MessengerBatch",
           "PerturbedExpert", "make_env", "make_behaviour", "disturb", "state_statistics"]
