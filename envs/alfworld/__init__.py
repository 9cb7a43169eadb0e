"""ALFWorld (issue 7): real ALFWorld text games, the hand-coded expert, structured actions, and
LLF-style hindsight / foresight. ``SPEC`` tells the rest of the project how to use it.

    from envs.alfworld import SPEC
    env = SPEC.make_env(**SPEC.tasks["rq1"].env_kwargs, split="eval")

Importing this package is cheap: textworld and alfworld are imported when an env is made. The
gymnasium id ``ltdt/ALFWorld-v0`` makes the same env with the text in the observation
(``AlfworldEnv(text_observation=True)``: ``{"state": flags, "text": str}``).
Games: ``$ALFWORLD_DATA`` (real data) or the project's sample (see ``envs.alfworld.data``).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from envs.alfworld import codec, feedback
from envs.alfworld.codec import ACTION_HEADS, decode_action, encode_command, encode_commands
from envs.alfworld.data import PAPER_TASK_TYPES, TASK_TYPES
from envs.alfworld.env import DEFAULT_STATE_FLAGS, MAX_EPISODE_STEPS, STATE_FLAGS, AlfworldEnv
from envs.alfworld.perturbed import PerturbedExpert, make_behaviour
from envs.base import EnvSpec, Feedback, TaskSet

GYM_ID = "ltdt/ALFWorld-v0"  # registered by ``import envs``; its observation carries the text
POOL_PATH = Path(__file__).with_name("pool.json")

PICK, CLEAN, HEAT = TASK_TYPES[1], TASK_TYPES[3], TASK_TYPES[4]


def make_env(**kwargs) -> AlfworldEnv:
    """``AlfworldEnv(**kwargs)``; pass ``split="eval"`` for evaluation games (default "train")."""
    return AlfworldEnv(**kwargs)


def disturb(feedback_: Feedback, rng: np.random.Generator, mode: str = "mixed") -> Feedback:
    """The disturbed-feedback ablation's rule (``feedback.disturb``; mode "mixed" by default,
    ``feedback.DISTURB_MODES`` the others)."""
    return feedback.disturb(feedback_, rng, mode)


ACTION_DESCRIPTION = (
    "A text command, given as five ids (verb, object, its number, second object, its number). "
    "Commands: look; inventory; go to <receptacle>; open/close <receptacle>; examine <thing>; "
    "take <object> from <receptacle>; move <object> to <receptacle>; heat <object> with microwave; "
    "clean <object> with sinkbasin; cool <object> with fridge; use <lamp>; slice <object> with <knife>. "
    "Only the admissible commands of the current state have an effect."
)


def make_spec(state_flags: tuple[str, ...] = DEFAULT_STATE_FLAGS) -> EnvSpec:
    """The spec, for a choice of state flags (``SPEC`` uses the official three); pass the same
    ``state_flags`` to ``make_env``."""
    return EnvSpec(
        name="alfworld",
        make_env=make_env,
        make_behaviour=make_behaviour,
        pool_path=POOL_PATH,
        disturb=disturb,
        action_heads=ACTION_HEADS,
        state_shape=(len(state_flags),),
        state_dtype="float32",
        max_episode_steps=MAX_EPISODE_STEPS,
        return_scale=1000.0,  # official code
        target_return=1.5,    # the paper's table; the official code conditions on 1 (paper wins)
        tasks={
            "rq1": TaskSet("rq1", {"task_types": (PICK, CLEAN, HEAT), "state_flags": state_flags}),
            "rq2_pretrain": TaskSet("rq2_pretrain", {"task_types": (PICK, CLEAN), "state_flags": state_flags}),
            "rq2_adapt": TaskSet("rq2_adapt", {"task_types": (HEAT,), "state_flags": state_flags}),
        },
        action_description=ACTION_DESCRIPTION,
        observation_text=True,
        disturb_modes=feedback.DISTURB_MODES,
    )


SPEC = make_spec()

__all__ = [
    "SPEC", "GYM_ID", "POOL_PATH", "AlfworldEnv", "PerturbedExpert", "make_env", "make_behaviour",
    "make_spec", "disturb", "encode_command", "encode_commands", "decode_action", "ACTION_HEADS",
    "STATE_FLAGS", "DEFAULT_STATE_FLAGS", "PAPER_TASK_TYPES", "TASK_TYPES", "codec", "feedback",
]
