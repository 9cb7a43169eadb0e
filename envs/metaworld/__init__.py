"""MetaWorld (assembly for RQ1 and RQ2 pre-training, hammer for RQ2 adaptation) behind the
macro-action layer of the official LTDT code; see ``env.py`` for the environment, ``expert.py``
for the recovering expert, ``perturbed.py`` for the disturbances and ``feedback.py`` for the
language rules.

``SPEC`` (what ``envs.registry.get_spec("metaworld")`` returns) is assembly-based; its task sets
reach hammer through ``env_kwargs={"task": "hammer"}``, so one spec serves pre-training and
adaptation with one action head. ``SPECS["hammer"]`` is the same environment with hammer as the
default task, for working on hammer alone. ``make_spec`` builds the variants (39-d observation,
the official shaped reward).

The gymnasium ids ``ltdt/MetaWorld-assembly-v0`` and ``ltdt/MetaWorld-hammer-v0`` are registered
by ``import envs``; MuJoCo and metaworld are imported only when an environment is made.
"""
from __future__ import annotations

import functools
from pathlib import Path

from envs.base import EnvSpec, TaskSet
from envs.metaworld import tasks as _tasks
from envs.metaworld.perturbed import make_behaviour
from envs.metaworld.env import FULL_OBS_DIM, REWARDS, STATE_DIM, MetaWorldMacroEnv
from envs.metaworld.feedback import disturb

POOL_PATH = Path(__file__).with_name("pool.json")
MAX_MACRO_STEPS = 30

ACTION_DESCRIPTION = (
    "Each action is a pair (position id, gripper level); a controller then moves the hand "
    "towards the chosen point for a few simulator steps. Position ids: 0 raise the gripper by "
    "10 cm; 1 keep the hand where it is; 2 go 10 cm above the tool's handle; 3 assembly: lower "
    "the wrench down over the peg, hammer: lift the hammer to the nail's height; 4 go down to "
    "the handle to grasp it; 5 assembly: raise the wrench to the peg's height, hammer: same as "
    "6; 6 assembly: carry the wrench over the peg, hammer: drive the hammer into the nail. "
    "Gripper levels: 0 open, 1 relax, 2 close."
)


def make_spec(task: str = "assembly", full_obs: bool = False, reward: str = "sparse") -> EnvSpec:
    """The ``EnvSpec`` with ``task`` as the default task.

    Args:
      task: the default task of ``make_env``; the task sets name their task explicitly.
      full_obs: the state is metaworld's 39-d observation instead of the compact 10-d vector.
      reward: ``"sparse"`` (1 on success, the paper) or ``"shaped"`` (the official code's).
    """
    _tasks.get_task(task)  # fail early on an unknown task name
    if reward not in REWARDS:
        raise ValueError(f"unknown reward {reward!r}; choose one of {REWARDS}")
    common = {"full_obs": full_obs, "reward": reward}
    if reward == "sparse":
        # The paper's reward is 1 on success and 0 otherwise, so every return-to-go is 0 or 1;
        # conditioning on 1 asks for success, and a scale of 1 keeps it in the unit range.
        target_return, return_scale = 1.0, 1.0
    else:
        # The paper's table (RTG 20, scale 10) belongs to the shaped reward: +20 on success.
        target_return, return_scale = 20.0, 10.0
    pretrain = TaskSet("assembly", {"task": "assembly", **common})
    adapt = TaskSet("hammer", {"task": "hammer", **common})
    task_sets = {
        "rq1": pretrain,
        "rq2_pretrain": pretrain,
        "rq2_adapt": adapt,
        # Evaluation with random disturbances forced over the agent's actions: the paper's
        # protocol ("we introduce random disturbances at random steps"), used by ``eval_tasks``.
        "rq1_disturbed": TaskSet("assembly", {"task": "assembly", "disturbances": True, **common}),
        "rq2_adapt_disturbed": TaskSet("hammer", {"task": "hammer", "disturbances": True, **common}),
    }
    return EnvSpec(
        name="metaworld" if task == "assembly" else f"metaworld-{task}",
        make_env=functools.partial(MetaWorldMacroEnv, task=task, max_macro_steps=MAX_MACRO_STEPS, **common),
        make_behaviour=functools.partial(make_behaviour, horizon=MAX_MACRO_STEPS),
        pool_path=POOL_PATH,
        disturb=disturb,
        action_heads=(_tasks.N_POSITION_IDS, _tasks.N_GRIPPER_LEVELS),
        state_shape=(FULL_OBS_DIM if full_obs else STATE_DIM,),
        state_dtype="float32",
        max_episode_steps=MAX_MACRO_STEPS,
        return_scale=return_scale,
        target_return=target_return,
        tasks=task_sets,
        action_description=ACTION_DESCRIPTION,
        # Paper, Appendix (MetaWorld): evaluation with random disturbances at random steps, which the
        # official evaluator forces over the model's actions (env_rules C.4); --no-disturbances: clean.
        eval_tasks={"rq1": "rq1_disturbed", "rq2_pretrain": "rq1_disturbed", "rq2_adapt": "rq2_adapt_disturbed"},
    )


SPEC = make_spec("assembly")
SPECS = {"assembly": SPEC, "hammer": make_spec("hammer")}

GYM_IDS = {"assembly": "ltdt/MetaWorld-assembly-v0", "hammer": "ltdt/MetaWorld-hammer-v0"}  # registered by ``import envs``

__all__ = ["SPEC", "SPECS", "GYM_IDS", "MetaWorldMacroEnv", "make_spec", "make_behaviour", "disturb"]
