"""Gymnasium conventions: ``import envs`` registers every id without importing a simulator, each
id is made by ``gymnasium.make`` after that one import, and each passes gymnasium's env checker
with no warning beyond the ones listed (and no unclosed file)."""
import subprocess
import sys
import warnings

import gymnasium as gym
import pytest
from gymnasium.utils.env_checker import check_env

import envs
from conftest import small_alfworld_kwargs

SIMULATORS = ("metaworld", "mujoco", "homegrid", "alfworld", "textworld", "fast_downward")
# Warnings the checker gives that are true of the environment: MetaWorld's state holds positions
# with no natural bound.
ACCEPTED_WARNINGS = {"ltdt/MetaWorld-assembly-v0": ("minimum value is -infinity", "maximum value is infinity"),
                     "ltdt/MetaWorld-hammer-v0": ("minimum value is -infinity", "maximum value is infinity")}


def _run(code: str) -> str:
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    return done.stdout


def test_import_envs_registers_every_id_lazily():
    out = _run(
        "import sys, gymnasium, envs\n"
        f"sims = {SIMULATORS!r}\n"
        "loaded = sorted(m for m in sys.modules if m.split('.')[0] in sims or m.startswith('envs.'))\n"
        "print(loaded)\n"
        "print(all(i in gymnasium.registry for i in envs.GYM_IDS))\n"
        "print(all(isinstance(gymnasium.spec(i).entry_point, str) for i in envs.GYM_IDS))\n"
    )
    assert out.split("\n")[:3] == ["[]", "True", "True"], out


def test_make_after_import_envs_alone():
    out = _run(
        "import gymnasium as gym, envs\n"
        "for i in ('ltdt/Toy-v0', 'ltdt/Messenger-v0'):\n"
        "    env = gym.make(i)\n"
        "    obs, info = env.reset(seed=0)\n"
        "    print(i, env.observation_space.contains(obs), isinstance(info['task'], str))\n"
    )
    assert out.split("\n")[:2] == ["ltdt/Toy-v0 True True", "ltdt/Messenger-v0 True True"], out


def test_ids_agree_with_the_packages():
    from envs.homegrid import GYM_ID as HOMEGRID_ID
    from envs.messenger import ENV_ID as MESSENGER_ID
    from envs.metaworld import GYM_IDS as METAWORLD_IDS
    from envs.metaworld import MAX_MACRO_STEPS

    from envs.alfworld import GYM_ID as ALFWORLD_ID

    ids = {HOMEGRID_ID, MESSENGER_ID, ALFWORLD_ID, "ltdt/Toy-v0", *METAWORLD_IDS.values()}
    assert ids == set(envs.GYM_IDS)
    for task, env_id in METAWORLD_IDS.items():
        assert gym.spec(env_id).kwargs == {"task": task, "max_macro_steps": MAX_MACRO_STEPS}


@pytest.mark.parametrize("env_id", list(envs.GYM_IDS))
def test_env_checker_passes(env_id):
    kwargs = small_alfworld_kwargs() if env_id == "ltdt/ALFWorld-v0" else {}
    env = gym.make(env_id, **kwargs)
    try:
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")  # ResourceWarning (an unclosed file) included
            check_env(env.unwrapped)
    finally:
        env.close()
    accepted = ACCEPTED_WARNINGS.get(env_id, ())
    unexpected = [f"{w.category.__name__}: {w.message}" for w in caught
                  if not any(a in str(w.message) for a in accepted)]
    assert not unexpected, unexpected


def test_alfworld_observation_carries_its_text():
    kwargs = small_alfworld_kwargs()
    env = gym.make("ltdt/ALFWorld-v0", **kwargs)
    try:
        space = env.observation_space
        assert isinstance(space, gym.spaces.Dict) and set(space.spaces) == {"state", "text"}
        assert isinstance(space["text"], gym.spaces.Text) and space["state"].shape == (3,)
        obs, info = env.reset(seed=0)
        assert obs["text"] == info["observation_text"] and "Your task is to" in obs["text"]
        obs, _, terminated, _, info = env.step(info["expert_action"])
        assert space.contains(obs) and obs["text"] == info["observation_text"] and not terminated
    finally:
        env.close()
    # The pipeline's env (the spec's) keeps the vector observation; the text stays in info.
    from envs.alfworld import SPEC

    plain = SPEC.make_env(**kwargs)
    try:
        obs, info = plain.reset(seed=0)
        assert obs.shape == (3,) and info["observation_text"]
    finally:
        plain.close()
