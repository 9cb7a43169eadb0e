"""NumPy-side environments, and their gymnasium ids.

``import envs`` registers every id with gymnasium; the entry points are strings, so no simulator
(homegrid, metaworld / MuJoCo, alfworld / textworld) is imported until ``gymnasium.make``:

    import gymnasium as gym
    import envs
    env = gym.make("ltdt/Messenger-v0")

The project itself builds environments through ``envs.registry.get_spec(name).make_env``; an id
makes the same class. The one difference is ALFWorld: its id adds the text to the observation
(a ``Dict`` of the state vector and a ``Text``), where the pipeline reads the vector and takes
the text from ``info["observation_text"]``.
"""
from __future__ import annotations

import gymnasium

# id -> (entry point, keyword arguments); one place for every environment's id.
GYM_IDS: dict[str, tuple[str, dict]] = {
    "ltdt/Toy-v0": ("envs.toy.env:ToyEnv", {}),
    "ltdt/Messenger-v0": ("envs.messenger.env:MessengerEnv", {}),
    "ltdt/HomeGrid-v0": ("envs.homegrid.env:HomeGridEnv", {}),
    # MAX_MACRO_STEPS of envs.metaworld (not imported here: it would import the package).
    "ltdt/MetaWorld-assembly-v0": ("envs.metaworld.env:MetaWorldMacroEnv", {"task": "assembly", "max_macro_steps": 30}),
    "ltdt/MetaWorld-hammer-v0": ("envs.metaworld.env:MetaWorldMacroEnv", {"task": "hammer", "max_macro_steps": 30}),
    "ltdt/ALFWorld-v0": ("envs.alfworld.env:AlfworldEnv", {"text_observation": True}),
}

# id -> the ``envs.registry`` name of the environment it makes.
ENV_OF_GYM_ID = {
    "ltdt/Toy-v0": "toy", "ltdt/Messenger-v0": "messenger", "ltdt/HomeGrid-v0": "homegrid",
    "ltdt/MetaWorld-assembly-v0": "metaworld", "ltdt/MetaWorld-hammer-v0": "metaworld",
    "ltdt/ALFWorld-v0": "alfworld",
}


def register_envs() -> None:
    """Register every id of ``GYM_IDS`` that gymnasium does not know yet (idempotent)."""
    for env_id, (entry_point, kwargs) in GYM_IDS.items():
        if env_id not in gymnasium.registry:
            gymnasium.register(id=env_id, entry_point=entry_point, kwargs=dict(kwargs))


register_envs()
