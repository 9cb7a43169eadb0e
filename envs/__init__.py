"""NumPy-side environments, and their gymnasium ids.

``import envs`` registers every id with gymnasium; the entry points are strings, so no simulator
(homegrid, metaworld / MuJoCo, alfworld / textworld) is imported until ``gymnasium.make``:

    import gymnasium as gym
    import envs
    env = gym.make("ltdt/Messenger-v0")

The project itself builds environments through ``envs.registry.get_spec(name).make_env``; an id
makes the same class, with three differences: gymnasium's ``TimeLimit`` at the environment's own
cap (``max_episode_steps``, so both truncate at the same step), ``envs.gym_api.PlainInfo`` over
it (an ``info`` of plain values that ``gym.make_vec`` and Minari's ``DataCollector`` can stack),
and for ALFWorld the text in the observation (a ``Dict`` of the state vector and a ``Text``),
where the pipeline reads the vector and takes the text from ``info["observation_text"]``.
"""
from __future__ import annotations

import gymnasium
from gymnasium.envs.registration import WrapperSpec

# id -> (entry point, keyword arguments, max_episode_steps); one place for every environment's id.
# The caps are each package's ``SPEC.max_episode_steps`` (not imported here: that would import the
# simulators); tests/test_gym_registry.py checks that they agree.
GYM_IDS: dict[str, tuple[str, dict, int]] = {
    "ltdt/Toy-v0": ("envs.toy.env:ToyEnv", {}, 10),
    "ltdt/Messenger-v0": ("envs.messenger.env:MessengerEnv", {}, 50),
    "ltdt/HomeGrid-v0": ("envs.homegrid.env:HomeGridEnv", {}, 100),
    "ltdt/MetaWorld-assembly-v0": ("envs.metaworld.env:MetaWorldMacroEnv", {"task": "assembly", "max_macro_steps": 30}, 30),
    "ltdt/MetaWorld-hammer-v0": ("envs.metaworld.env:MetaWorldMacroEnv", {"task": "hammer", "max_macro_steps": 30}, 30),
    "ltdt/ALFWorld-v0": ("envs.alfworld.env:AlfworldEnv", {"text_observation": True}, 100),
}
PLAIN_INFO = WrapperSpec("PlainInfo", "envs.gym_api:PlainInfo", {})

# id -> the ``envs.registry`` name of the environment it makes.
ENV_OF_GYM_ID = {
    "ltdt/Toy-v0": "toy", "ltdt/Messenger-v0": "messenger", "ltdt/HomeGrid-v0": "homegrid",
    "ltdt/MetaWorld-assembly-v0": "metaworld", "ltdt/MetaWorld-hammer-v0": "metaworld",
    "ltdt/ALFWorld-v0": "alfworld",
}


def register_envs() -> None:
    """Register every id of ``GYM_IDS`` that gymnasium does not know yet (idempotent)."""
    for env_id, (entry_point, kwargs, max_steps) in GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, kwargs=dict(kwargs), max_episode_steps=max_steps,
                               additional_wrappers=(PLAIN_INFO,))


register_envs()
