"""A gymnasium or Minari user's first calls on every id: ``gym.make_vec`` in sync and async mode
over whole episodes with autoreset, ``RecordEpisodeStatistics``, ``TimeLimit`` at the
environment's own cap, ``render_mode``, the task text in the observation, and Minari's
``DataCollector(record_infos=True)``."""
import json
import os
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.wrappers.vector import RecordEpisodeStatistics

import envs
from envs.gym_api import MAX_ADMISSIBLE, PlainInfo, TaskObservation
from envs.registry import get_spec
from conftest import small_alfworld_kwargs

STEPS = 200


def _kwargs(env_id):
    return small_alfworld_kwargs(2) if env_id == "ltdt/ALFWorld-v0" else {}


def _signature(value):
    """What must not change from step to step: the type, and an array's shape and dtype."""
    if isinstance(value, np.ndarray):
        return ("array", value.shape, value.dtype.str)
    return (type(value).__name__,)


def _act(space, infos, rng):
    """The expert's action where there is one, a random action one time in three."""
    actions = space.sample()
    for i, valid in enumerate(infos["expert_action_valid"]):
        if valid and rng.random() > 1 / 3:
            actions[i] = infos["expert_action"][i]
    return actions


# ALFWorld's and MetaWorld's async workers take 5 s each to start: their sync runs are in the
# default suite, their async ones in CI's slow step.
SLOW_TO_START = ("ltdt/ALFWorld", "ltdt/MetaWorld")


@pytest.mark.parametrize("env_id, mode", [
    pytest.param(env_id, mode, marks=pytest.mark.slow) if mode == "async" and env_id.startswith(SLOW_TO_START)
    else (env_id, mode) for env_id in envs.GYM_IDS for mode in ("sync", "async")])
def test_make_vec_runs_whole_episodes(env_id, mode):
    vec = RecordEpisodeStatistics(gym.make_vec(env_id, 2, vectorization_mode=mode, **_kwargs(env_id)))
    rng = np.random.default_rng(0)
    vec.action_space.seed(0)
    try:
        obs, infos = vec.reset(seed=0)
        keys = {k: _signature(v) for k, v in infos.items() if k != "episode"}
        episodes = []
        for _ in range(STEPS):
            obs, rewards, terminated, truncated, infos = vec.step(_act(vec.action_space, infos, rng))
            assert vec.observation_space.contains(obs)
            assert {k: _signature(v) for k, v in infos.items() if k not in ("episode", "_episode")} == keys
            if "episode" in infos:
                episodes += [int(n) for n, done in zip(infos["episode"]["l"], infos["_episode"]) if done]
    finally:
        vec.close()
    cap = gym.spec(env_id).max_episode_steps
    assert episodes and all(1 <= n <= cap for n in episodes), episodes
    assert len(vec.length_queue) == len(episodes)


@pytest.mark.parametrize("env_id", list(envs.GYM_IDS))
def test_time_limit_is_the_environments_own_cap(env_id):
    name = envs.ENV_OF_GYM_ID[env_id]
    assert gym.spec(env_id).max_episode_steps == get_spec(name).max_episode_steps
    assert envs.PLAIN_INFO in gym.spec(env_id).additional_wrappers


def test_time_limit_truncates_at_the_cap():
    env = gym.make("ltdt/Toy-v0", max_steps=100)  # the env's own cap lifted: TimeLimit's 10 ends it
    _, info = env.reset(seed=0)
    away = {0: 1, 1: 0, 2: 3, 3: 2}  # the opposite move never gets closer to the goal
    for t in range(1, 100):
        _, _, terminated, truncated, info = env.step(away[info["expert_action"]])
        if terminated or truncated:
            break
    assert truncated and not terminated and t == 10


def test_plain_info_keeps_what_the_protocol_says():
    """The plain values carry the protocol's: the expert's action (and whether there is one), the
    feedback's template key and slots, the expert length of the episode at every step."""
    raw = get_spec("toy").make_env()
    plain = gym.make("ltdt/Toy-v0")
    _, a = raw.reset(seed=3)
    _, b = plain.reset(seed=3)
    while True:
        assert b["expert_length"] == a.get("expert_length", b["expert_length"]) >= 1
        assert b["expert_action_valid"] == (a["expert_action"] is not None)
        assert b["expert_action"] == (-1 if a["expert_action"] is None else a["expert_action"])
        for key in ("hindsight", "foresight"):
            feedback = a[key]
            assert b[key] == ("" if feedback is None else feedback.key)
            assert json.loads(b[f"{key}_slots"]) == ({} if feedback is None else dict(feedback.slots))
        if a["expert_action"] is None:
            break
        _, _, _, _, a = raw.step(a["expert_action"])
        _, _, _, _, b = plain.step(b["expert_action"])
    assert b["success"] and b["executed_action_valid"]


def test_plain_info_refuses_a_key_it_does_not_know():
    class Odd(gym.Env):
        observation_space = gym.spaces.Discrete(2)
        action_space = gym.spaces.Discrete(2)

        def reset(self, *, seed=None, options=None):
            return 0, {"task": "t", "surprise": object()}

    with pytest.raises(KeyError, match="'surprise'.*envs.gym_api"):
        PlainInfo(Odd()).reset()


def test_alfworld_admissible_is_padded_with_a_count():
    kwargs = _kwargs("ltdt/ALFWorld-v0")
    env = gym.make("ltdt/ALFWorld-v0", **kwargs)
    try:
        _, info = env.reset(seed=0)
        raw = env.unwrapped._admissible_rows
        n = info["admissible_count"]
        assert info["admissible"].shape == (MAX_ADMISSIBLE, 5) and n == len(raw) > 0
        np.testing.assert_array_equal(info["admissible"][:n], raw)
        assert (info["admissible"][n:] == -1).all()
        assert info["admissible_commands"].split("\n") == env.unwrapped.admissible_commands
    finally:
        env.close()


@pytest.mark.parametrize("env_id", [i for i in envs.GYM_IDS if "MetaWorld" not in i])
def test_every_render_mode(env_id):
    kwargs = _kwargs(env_id)
    for mode in _render_modes(env_id):
        env = gym.make(env_id, render_mode=mode, **kwargs)
        try:
            env.reset(seed=0)
            frame = env.render()
        finally:
            env.close()
        if mode == "ansi":
            assert isinstance(frame, str) and frame.strip()
        else:
            assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3 and frame.std() > 0


def _render_modes(env_id):
    from gymnasium.envs.registration import load_env_creator

    modes = load_env_creator(gym.spec(env_id).entry_point).metadata["render_modes"]
    assert "ansi" in modes
    return modes


def test_metaworld_renders_offscreen():
    """MuJoCo's offscreen renderer, with no display and no MUJOCO_GL (the env then chooses EGL),
    in a fresh interpreter: a wrong choice of GL aborts the process."""
    pytest.importorskip("metaworld")
    code = ("import gymnasium as gym, envs\n"
            "for mode in ('ansi', 'rgb_array'):\n"
            "    env = gym.make('ltdt/MetaWorld-hammer-v0', render_mode=mode)\n"
            "    env.reset(seed=0)\n"
            "    a = env.render()\n"
            "    env.step(env.unwrapped._expert)\n"
            "    b = env.render()\n"
            "    env.close()\n"
            "    print(mode, type(a).__name__, getattr(a, 'shape', None), getattr(a, 'dtype', None),\n"
            "          bool(a.std() > 0 and (a != b).any()) if mode == 'rgb_array' else bool(a.strip()))\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
                          env={k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "DISPLAY")})
    assert done.returncode == 0, done.stderr[-3000:]
    assert done.stdout.split("\n")[:2] == ["ansi str None None True", "rgb_array ndarray (480, 480, 3) uint8 True"]


@pytest.mark.parametrize("env_id", ["ltdt/Toy-v0", "ltdt/ALFWorld-v0"])
def test_task_in_the_observation(env_id):
    kwargs = _kwargs(env_id)
    vec = gym.make_vec(env_id, 2, vectorization_mode="sync", wrappers=[TaskObservation], **kwargs)
    try:
        obs, infos = vec.reset(seed=0)
        assert list(obs["task"]) == list(infos["task"]) and all(obs["task"])
        assert vec.single_observation_space.contains({k: v[0] for k, v in obs.items()})
        if env_id == "ltdt/ALFWorld-v0":
            assert set(obs) == {"state", "text", "task"}
        else:
            assert set(obs) == {"state", "task"}
    finally:
        vec.close()


@pytest.mark.parametrize("env_id", list(envs.GYM_IDS))
def test_minari_data_collector_records_infos(env_id, tmp_path, monkeypatch):
    minari = pytest.importorskip("minari")
    from minari import DataCollector

    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path))
    env = DataCollector(gym.make(env_id, **_kwargs(env_id)), record_infos=True)
    try:
        for seed in (0, 1):
            _, info = env.reset(seed=seed)
            while True:
                action = info["expert_action"] if info["expert_action_valid"] else env.action_space.sample()
                _, _, terminated, truncated, info = env.step(action)
                if terminated or truncated:
                    break
        dataset = env.create_dataset("ltdt/collected-test-v0", algorithm_name="expert")
    finally:
        env.close()
        # minari 0.5.4's close deletes its TemporaryDirectory's folder but leaves the object's
        # finalizer armed, which warns "Implicitly cleaning up" inside whatever test runs when it is
        # collected (test_gym_registry's warning check); cleanup() disarms it (a missing folder is fine).
        env._tmp_dir.cleanup()
    episodes = list(minari.load_dataset("ltdt/collected-test-v0").iterate_episodes())
    assert len(episodes) == 2 and dataset.total_episodes == 2
    for episode in episodes:
        infos = episode.infos
        assert len(infos["task"]) == len(episode) + 1 and len(infos["expert_action_valid"]) == len(episode) + 1
        assert not infos["expert_action_valid"][-1] or not episode.terminations[-1]
