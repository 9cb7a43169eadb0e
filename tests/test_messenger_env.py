"""The Messenger environment against the project's protocol: SPEC, registry, gymnasium, info keys,
the manual, truncation, reward modes, the RQ2 task sets and the text views."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from envs.base import EnvSpec, Feedback
from envs.messenger import SPEC, engine, state_statistics
from envs.messenger.engine import (
    AVATAR, DECOY_GOAL, ENEMY, GOAL, MESSAGE, RIGHT, STAY, UP, MessengerConfig, custom_state,
)
from envs.messenger.env import ENV_ID, MessengerBatch, MessengerEnv, official_reward
from envs.messenger.manual import TASK_SENTENCES
from envs.registry import get_spec

RESET_KEYS = {"task", "expert_action", "hindsight", "foresight", "success", "expert_length",
              "summary"}


def test_registry_returns_the_spec():
    spec = get_spec("messenger")
    assert spec is SPEC and isinstance(spec, EnvSpec)
    assert spec.action_heads == (5,) and spec.state_shape == (18,)
    assert spec.max_episode_steps == 50 and spec.target_return == 1.5 and spec.return_scale == 1.0
    assert set(spec.tasks) >= {"rq1", "rq2_pretrain", "rq2_adapt"}
    assert spec.pool_path.exists()


def test_gymnasium_make_and_env_checker():
    env = gym.make(ENV_ID)
    obs, info = env.reset(seed=0)
    assert obs.shape == (18,) and obs.dtype == np.float32
    check_env(MessengerEnv(expert_length=False), skip_render_check=True)
    reversed_env = gym.make(ENV_ID, task_order="goal_first")
    assert reversed_env.reset(seed=0)[1]["task"].startswith(TASK_SENTENCES["goal_first"])


def test_driver_loop_meets_the_protocol():
    """Drive the env exactly as the data generator does, and check every info."""
    env = SPEC.make_env(**SPEC.tasks["rq1"].env_kwargs)
    policy = SPEC.make_behaviour()
    rng = np.random.default_rng(0)
    for seed in range(5):
        obs, info = env.reset(seed=seed)
        policy.reset(rng)
        assert RESET_KEYS <= set(info)
        assert obs.shape == SPEC.state_shape and obs.dtype == np.dtype(SPEC.state_dtype)
        assert info["hindsight"] is None and isinstance(info["foresight"], Feedback)
        assert info["expert_action"] in range(5) and isinstance(info["task"], str)
        assert info["expert_length"] is None or 1 <= info["expert_length"] <= 50
        steps = 0
        while True:
            action = policy.act(env, info, rng)
            obs, reward, terminated, truncated, info = env.step(action)
            steps += 1
            assert obs.shape == SPEC.state_shape and obs.dtype == np.dtype(SPEC.state_dtype)
            assert isinstance(info["hindsight"], Feedback)
            assert set(info) >= RESET_KEYS - {"expert_length"}
            assert info["last_action_text"] == env.action_text(action)
            if terminated or truncated:
                assert info["expert_action"] is None and info["foresight"] is None
                break
            assert isinstance(info["foresight"], Feedback) and info["expert_action"] in range(5)
        assert steps <= SPEC.max_episode_steps
        assert info["success"] == (terminated and reward > 0)


def test_expert_length_is_the_experts_episode():
    env = MessengerEnv()
    for seed in range(6):
        obs, info = env.reset(seed=seed)
        steps = 0
        while True:
            obs, reward, terminated, truncated, info = env.step(info["expert_action"])
            steps += 1
            if terminated or truncated:
                break
        expected = steps if info["success"] else None
        assert env.reset(seed=seed)[1]["expert_length"] == expected


def test_truncation_at_the_cap_and_steps_after_the_end():
    env = MessengerEnv(max_steps=3, expert_length=False)
    env.set_state(custom_state(env.config, {MESSAGE: (0, 0), GOAL: (0, 18), ENEMY: (18, 0),
                                            AVATAR: (10, 10)}))
    results = [env.step(STAY) for _ in range(3)]
    assert [r[3] for r in results] == [False, False, True]
    assert not any(r[2] for r in results)
    obs, reward, terminated, truncated, info = env.step(UP)
    assert reward == 0.0 and truncated and (obs == results[-1][0]).all()
    assert info["hindsight"] is None and info["expert_action"] is None


def test_manual_is_the_task_token():
    env = MessengerEnv(expert_length=False, shuffle_entities=False)
    task = env.reset(seed=4)[1]["task"]
    assert task.startswith(TASK_SENTENCES["message_first"])
    assert task.count(".") == 6                      # task sentence + 5 descriptions
    assert env.reset(seed=4)[1]["task"] == task      # seeded
    assert len({env.reset(seed=s)[1]["task"] for s in range(20)}) > 10
    upstream = MessengerEnv(manual_style="upstream", expert_length=False).reset(seed=4)[1]["task"]
    assert upstream.count(".") == 7                  # plus the distractor
    stage2 = MessengerEnv(stage=2, game=None, expert_length=False).reset(seed=4)[1]["task"]
    assert stage2.count(".") == 4


def test_rq2_adapt_changes_rules_and_text():
    adapt = SPEC.make_env(**SPEC.tasks["rq2_adapt"].env_kwargs, expert_length=False)
    pretrain = SPEC.make_env(**SPEC.tasks["rq2_pretrain"].env_kwargs, expert_length=False)
    assert adapt.reset(seed=1)[1]["task"].startswith(TASK_SENTENCES["goal_first"])
    assert pretrain.reset(seed=1)[1]["task"].startswith(TASK_SENTENCES["message_first"])
    layout = {GOAL: (8, 10), MESSAGE: (0, 0), ENEMY: (18, 0), AVATAR: (8, 8)}
    for env, expect_alive in ((adapt, True), (pretrain, False)):
        _, info = env.set_state(custom_state(env.config, layout))
        target = "goal queen" if expect_alive else "message scientist"
        assert info["foresight"].slots.get("target") == target
        obs, reward, terminated, *_ = env.step(RIGHT)
        assert terminated != expect_alive
        assert reward == (0.5 if expect_alive else -1.0)


def test_reward_modes():
    layout = {MESSAGE: (8, 10), GOAL: (8, 14), DECOY_GOAL: (18, 0), AVATAR: (8, 8)}
    returns = {}
    for mode in ("game", "sparse", "official"):
        env = MessengerEnv(reward_mode=mode, expert_length=False)
        env.set_state(custom_state(env.config, layout))
        returns[mode] = [env.step(RIGHT)[1] for _ in range(3)]
    assert returns["game"] == [0.5, 0.0, 1.0]
    assert returns["sparse"] == [0.0, 0.0, 1.0]
    # 100 x game reward + 5/d_target - 1/d_enemy, distances in cells after the move.
    assert returns["official"][0] == pytest.approx(50 + 5 / 2 - 1 / 10)
    assert returns["official"][2] == pytest.approx(100 + 5 / 10000 - 1 / 12)


def test_summary_render_and_action_text():
    env = MessengerEnv(expert_length=False)
    _, info = env.set_state(custom_state(env.config, {MESSAGE: (2, 4), GOAL: (12, 16),
                                                      ENEMY: (8, 4), AVATAR: (8, 8)}))
    summary = info["summary"]
    assert "row 4, column 4" in summary and "message scientist" in summary
    assert "goal queen" in summary and "enemy ship" in summary and "kills you" in summary
    picture = env.render_text()
    rows = picture.splitlines()
    assert rows[1 + 4].split()[1:] == [".", ".", "E", ".", "@", ".", ".", ".", ".", "."]
    assert "M message scientist" in picture
    assert env.action_text(0) == "move up" and env.action_text(4) == "stay in place"
    assert env.render() == picture


def test_state_statistics():
    batch = MessengerBatch(64, feedback=False)
    obs, _ = batch.reset(range(64))
    frames = [obs]
    for _ in range(10):
        obs, *_ = batch.step(np.random.default_rng(0).integers(5, size=64))
        frames.append(obs)
    mean, std = state_statistics(np.concatenate(frames))
    assert mean.shape == std.shape == (18,) and (std > 0).all()
    assert 7 < mean[0] < 12                          # NPC entity ids are 7, 9 and 12
    first_mean, _ = state_statistics(frames[0])
    assert first_mean[15] == 15                      # at reset the avatar is the sixth triple
    with pytest.raises(ValueError, match="18"):
        state_statistics(np.zeros((3, 12)))


def test_batch_with_feedback_matches_single_env_infos():
    seeds = [5, 6, 7]
    batch = MessengerBatch(3, feedback=True)
    _, batch_infos = batch.reset(seeds)
    singles = [MessengerEnv(expert_length=False, summary=False) for _ in seeds]
    single_infos = [env.reset(seed=s)[1] for env, s in zip(singles, seeds)]
    rng = np.random.default_rng(2)
    compared = 0
    while not batch.ended.all():
        running = ~batch.ended
        actions = rng.integers(5, size=3)
        _, _, _, _, batch_infos = batch.step(actions)
        for i in np.flatnonzero(running):
            single_infos[i] = singles[i].step(int(actions[i]))[4]
            for key in ("hindsight", "foresight", "expert_action", "success", "task"):
                assert batch_infos[i][key] == single_infos[i][key]
            compared += 1
    assert compared > 10


def test_official_reward_is_zero_shaping_when_dead():
    cfg = MessengerConfig()
    state = custom_state(cfg, {ENEMY: (8, 8), AVATAR: (8, 8)})
    state.present[0, AVATAR] = False
    assert official_reward(-1.0, engine.scene(cfg, state)) == -100.0
