"""HomeGrid (Lin et al. 2023) for LTDT: the PyPI ``homegrid==0.1.1`` simulator behind our protocol.

``SPEC`` describes it to the rest of the project; ``HomeGridEnv`` is also registered with
gymnasium as ``ltdt/HomeGrid-v0``. Images: ``envs.homegrid.render.sprite_atlas()`` and
``render_view``. The hindsight study: ``envs.homegrid.perturbed.inject_mistake``.
"""
from __future__ import annotations

from pathlib import Path

from envs.base import EnvSpec, TaskSet
from envs.homegrid.perturbed import make_behaviour
from envs.homegrid.env import MAX_EPISODE_STEPS, HomeGridEnv
from envs.homegrid.feedback import disturb
from envs.homegrid.tiles import VIEW_SHAPE
from envs.homegrid.world import TASK_TYPES

GYM_ID = "ltdt/HomeGrid-v0"  # registered by ``import envs``

SEEN_TASK_TYPES = ("find", "get", "rearrange", "open")  # RQ1, and RQ2 pre-training
ACTION_DESCRIPTION = (
    "10 discrete actions: 0 left, 1 right, 2 up, 3 down (each turns the robot to face that way and "
    "steps forward if the cell is free; facing an object needs a move toward it); 4 pick up the "
    "object in front; 5 drop the carried object in front (into an open, empty bin in front); 6 get: "
    "take the object out of the open bin in front; 7 pedal, 8 grasp, 9 lift: the three ways to open "
    "a closed bin in front (each bin opens with one of them; a wrong one breaks it for a while). "
    "The robot can only use what is in one of the four cells next to it, and only when facing it."
)

SPEC = EnvSpec(
    name="homegrid",
    make_env=HomeGridEnv,
    make_behaviour=make_behaviour,
    pool_path=Path(__file__).with_name("pool.json"),
    disturb=disturb,
    action_heads=(10,),
    state_shape=VIEW_SHAPE,
    state_dtype="uint8",
    # The official evaluation loop runs to 100 steps (it ignores its env's 50-step truncation).
    max_episode_steps=MAX_EPISODE_STEPS,
    # The paper gives no scale. The official code divides by 1000 (DT's MuJoCo default), which
    # leaves an RTG input of at most 0.0015, almost a constant. Returns here are at most 1.5
    # already, so we use 1.0, like the core's presets; pass 1000 for the official behaviour.
    return_scale=1.0,
    target_return=1.5,  # paper: RTG conditioning 1.5 (completion 1 + sub-goal 0.5)
    tasks={
        "rq1": TaskSet("rq1", {"task_types": SEEN_TASK_TYPES}),
        "rq2_pretrain": TaskSet("rq2_pretrain", {"task_types": SEEN_TASK_TYPES}),
        "rq2_adapt": TaskSet("rq2_adapt", {"task_types": ("cleanup",)}),
        "all": TaskSet("all", {"task_types": TASK_TYPES}),
        **{kind: TaskSet(kind, {"task_types": (kind,)}) for kind in TASK_TYPES},
    },
    action_description=ACTION_DESCRIPTION,
)

__all__ = ["SPEC", "GYM_ID", "HomeGridEnv"]
