"""MetaWorld against the project's protocol: SPEC and registry, gymnasium, info keys, the
macro-action controller, rewards, evaluation disturbances, errors and parallel stepping."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from envs.base import EnvSpec, Feedback
from envs.pools import load_pool, realise
from envs.metaworld import GYM_IDS, SPEC, SPECS, make_spec
from envs.metaworld import feedback as F
from envs.metaworld import tasks as T
from envs.metaworld.env import MetaWorldMacroEnv
from envs.registry import get_spec

RESET_KEYS = {"task", "expert_action", "hindsight", "foresight", "success", "expert_length", "summary"}
STEP_KEYS = {"task", "expert_action", "hindsight", "foresight", "success", "executed_action",
             "disturbed", "summary"}


@pytest.fixture(scope="module")
def assembly():
    return MetaWorldMacroEnv(task="assembly")


@pytest.fixture(scope="module")
def hammer():
    return MetaWorldMacroEnv(task="hammer")


def run_expert(env, seed):
    """Run the clean expert; returns the list of (reward, info) per step."""
    _, info = env.reset(seed=seed)
    out = []
    while True:
        _, reward, terminated, truncated, info = env.step(info["expert_action"])
        out.append((reward, info))
        if terminated or truncated:
            return out


def test_registry_and_specs():
    spec = get_spec("metaworld")
    assert spec is SPEC and isinstance(spec, EnvSpec)
    assert spec.action_heads == (7, 3) and spec.state_shape == (10,) and spec.state_dtype == "float32"
    assert spec.max_episode_steps == 30 and (spec.target_return, spec.return_scale) == (1.0, 1.0)
    assert spec.tasks["rq1"].env_kwargs["task"] == "assembly"
    assert spec.tasks["rq2_pretrain"].env_kwargs["task"] == "assembly"
    assert spec.tasks["rq2_adapt"].env_kwargs["task"] == "hammer"
    assert spec.tasks["rq1_disturbed"].env_kwargs["disturbances"] is True
    assert spec.pool_path.exists() and spec.action_description
    assert SPECS["assembly"] is SPEC and SPECS["hammer"].action_heads == (7, 3)
    assert make_spec(full_obs=True).state_shape == (39,)
    shaped = make_spec("hammer", reward="shaped")
    assert (shaped.target_return, shaped.return_scale) == (20.0, 10.0)
    with pytest.raises(ValueError, match="unknown MetaWorld task 'drawer'"):
        make_spec("drawer")
    with pytest.raises(ValueError, match="unknown reward"):
        make_spec(reward="dense")


@pytest.mark.filterwarnings("ignore:.*Box observation space m")  # positions are unbounded
def test_gymnasium_ids_and_env_checker():
    for task, env_id in GYM_IDS.items():
        env = gym.make(env_id)
        obs, info = env.reset(seed=0)
        assert obs.shape == (10,) and obs.dtype == np.float32 and info["task"] == task
        env.close()
    check_env(MetaWorldMacroEnv(task="hammer"), skip_render_check=True)


def test_driver_loop_meets_the_protocol():
    """Drive the adaptation task exactly as the data generator does, and check every info."""
    spec = SPEC
    env = spec.make_env(**spec.tasks["rq2_adapt"].env_kwargs)
    policy = spec.make_behaviour()
    pool = load_pool(spec.pool_path)
    rng = np.random.default_rng(0)
    obs, info = env.reset(seed=4)
    policy.reset(rng)
    assert set(info) >= RESET_KEYS and info["hindsight"] is None and info["task"] == "hammer"
    assert isinstance(info["foresight"], Feedback) and info["expert_action"].shape == (2,)
    steps = 0
    while True:
        assert obs.shape == spec.state_shape and obs.dtype == np.dtype(spec.state_dtype)
        action = policy.act(env, info, rng)
        obs, reward, terminated, truncated, info = env.step(action)
        steps += 1
        assert set(info) >= STEP_KEYS and isinstance(info["hindsight"], Feedback)
        hind, fore = realise(pool, info["hindsight"], info["foresight"], "pool_hf", rng)
        assert hind and "{" not in hind and (fore or terminated or truncated)
        if terminated or truncated:
            break
    assert steps <= spec.max_episode_steps
    assert info["expert_action"] is None and info["foresight"] is None
    assert terminated == info["success"]


def test_reset_is_seeded_and_compact_state_layout(assembly):
    obs_c, _ = assembly.reset(seed=8)
    obs_b, info_b = assembly.reset(seed=7)
    obs_a, info_a = assembly.reset(seed=7)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert np.array_equal(info_a["expert_action"], info_b["expert_action"])
    assert not np.allclose(obs_a[7:10], obs_c[7:10])  # a new seed moves the peg
    full = assembly._obs
    np.testing.assert_allclose(obs_a[0:4], full[0:4], atol=1e-6)  # hand xyz, gripper opening
    np.testing.assert_allclose(obs_a[4:7], full[4:7], atol=1e-6)  # the wrench
    np.testing.assert_allclose(obs_a[7:10], full[36:39], atol=1e-6)  # the peg's top
    assert -0.1 <= obs_a[7] <= 0.1 and 0.75 <= obs_a[8] <= 0.85  # metaworld's peg range


def test_full_obs_and_official_hammer_state():
    env = MetaWorldMacroEnv(task="hammer", full_obs=True)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (39,) and obs.dtype == np.float32
    official = MetaWorldMacroEnv(task="hammer", goal_in_state=False)
    obs, _ = official.reset(seed=0)
    assert np.all(obs[7:10] == 0)


def test_controller_reaches_a_fixed_point(assembly, hammer):
    """A fixed target (above the wrench; hammer's strike point) is reached within a few steps."""
    assembly.reset(seed=0)
    target = T.target_point(assembly.task, T.ABOVE_TOOL, assembly._obs)
    for _ in range(8):
        before = assembly._obs[0:3].copy()
        assembly.step(np.array([T.ABOVE_TOOL, T.GRIPPER_RELAX]))
        # One macro step moves each axis at most substeps x 1 cm (mocap limit), plus lag.
        assert np.max(np.abs(assembly._obs[0:3] - before)) <= 0.075
    assert np.linalg.norm(assembly._obs[0:3] - target) < 0.005
    hammer.reset(seed=0)
    for _ in range(14):
        hammer.step(np.array([T.TO_GOAL, T.GRIPPER_RELAX]))
    assert np.linalg.norm(hammer._obs[0:3] - T.HAMMER_STRIKE_POINT) < 0.01


def test_controller_relative_points(assembly):
    """Raise goes straight up; hold stays put while the fingers move."""
    assembly.reset(seed=1)
    start = assembly._obs[0:3].copy()
    assembly.step(np.array([T.RAISE_GRIPPER, T.GRIPPER_RELAX]))
    moved = assembly._obs[0:3] - start
    assert moved[2] > 0.03 and np.max(np.abs(moved[:2])) < 0.005
    assembly.reset(seed=1)
    start = assembly._obs[0:4].copy()
    assembly.step(np.array([T.HOLD, T.GRIPPER_CLOSE]))
    assert np.linalg.norm(assembly._obs[0:3] - start[0:3]) < 0.005  # settling after reset
    assert assembly._obs[3] < start[3] - 0.02  # the hold step still ran: the fingers closed


def test_hindsight_and_foresight_in_step_infos(assembly):
    """Hindsight compares the action with the expert's at the previous state; foresight is from
    the expert's action at the state returned."""
    _, info = assembly.reset(seed=2)
    expert = info["expert_action"]
    assert info["foresight"] == F.foresight(assembly.task, expert)
    _, _, _, _, info = assembly.step(expert)
    assert info["hindsight"] == Feedback("hindsight_good", {"move": F.move_phrase(assembly.task, expert)})
    assert info["foresight"] == F.foresight(assembly.task, info["expert_action"])
    expert = info["expert_action"]
    wrong_position = np.array([(expert[0] + 3) % 7, expert[1]])
    _, _, _, _, info = assembly.step(wrong_position)
    assert info["hindsight"] == Feedback(
        "hindsight_bad", {"move": F.position_phrase(assembly.task, wrong_position[0])})
    expert = info["expert_action"]
    wrong_gripper = np.array([expert[0], (expert[1] + 1) % 3])
    _, _, _, _, info = assembly.step(wrong_gripper)
    assert info["hindsight"] == Feedback("hindsight_bad", {"move": F.gripper_phrase(wrong_gripper[1])})


def test_sparse_and_shaped_rewards():
    steps = run_expert(MetaWorldMacroEnv(task="hammer"), seed=3)
    rewards = [r for r, _ in steps]
    assert steps[-1][1]["success"] and rewards[-1] == 1.0 and sum(rewards) == 1.0
    shaped = MetaWorldMacroEnv(task="hammer", reward="shaped")
    steps = run_expert(shaped, seed=3)
    assert [r for r, _ in steps] == [0.5] * (len(steps) - 1) + [20.5]
    _, info = shaped.reset(seed=3)
    wrong = np.array([(info["expert_action"][0] + 2) % 5, info["expert_action"][1]])
    assert shaped.step(wrong)[1] == -0.5


def test_truncation_at_30_macro_steps(assembly):
    assembly.reset(seed=0)
    for t in range(30):
        _, _, terminated, truncated, info = assembly.step(np.array([T.HOLD, T.GRIPPER_RELAX]))
        assert not terminated and truncated == (t == 29)
    assert info["expert_action"] is None
    with pytest.raises(RuntimeError, match="reset"):
        assembly.step(np.array([0, 0]))


def test_evaluation_disturbances_override_actions():
    env = MetaWorldMacroEnv(task="assembly", disturbances=True)

    def run(seed):
        _, info = env.reset(seed=seed)
        log = []
        while True:
            action = info["expert_action"]
            _, _, terminated, truncated, info = env.step(action)
            log.append((action, info["executed_action"], info["disturbed"]))
            if terminated or truncated:
                return log

    log = run(5)
    disturbed = [t for t, (_, _, d) in enumerate(log) if d]
    assert disturbed and 2 <= disturbed[0] <= 6
    for t, (given, executed, was_disturbed) in enumerate(log):
        if not was_disturbed:
            assert np.array_equal(given, executed)
        else:  # the gripper keeps the level of the step before
            assert executed[1] == log[t - 1][1][1]
    assert [d for *_, d in run(5)] == [d for *_, d in log]  # same seed, same disturbances


def test_expert_length(hammer):
    env = MetaWorldMacroEnv(task="hammer", with_expert_length=True)
    _, info = env.reset(seed=6)
    assert info["expert_length"] == len(run_expert(hammer, seed=6))
    _, info = hammer.reset(seed=6)
    assert info["expert_length"] is None  # not asked for
    # what `difficulty` passes to its MetaWorld evaluations, for the path-weighted return
    from experiments.presets import EXPERT_LENGTH_ENV_KWARGS

    _, info = MetaWorldMacroEnv(task="hammer", **EXPERT_LENGTH_ENV_KWARGS["metaworld"]).reset(seed=6)
    assert info["expert_length"] == len(run_expert(hammer, seed=6))


def test_bad_input_errors(assembly):
    with pytest.raises(ValueError, match="unknown MetaWorld task"):
        MetaWorldMacroEnv(task="hammering")
    with pytest.raises(ValueError, match="unknown reward"):
        MetaWorldMacroEnv(reward="dense")
    with pytest.raises(ValueError, match="500-step"):
        MetaWorldMacroEnv(max_macro_steps=100)
    assembly.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        assembly.step(3)
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        assembly.step(np.array([1.0, 2.0]))
    with pytest.raises(ValueError, match="out of range"):
        assembly.step(np.array([7, 0]))
    assert assembly.action_text(np.array([5, 2])) == "lift the wrench (gripper: close)"
    assert "wrench" in assembly.summary() and "peg" in assembly.render_text()


def test_async_vector_env_steps_two_workers():
    envs = gym.vector.AsyncVectorEnv([lambda: MetaWorldMacroEnv(task="assembly")] * 2)
    try:
        obs, infos = envs.reset(seed=[0, 1])
        assert obs.shape == (2, 10)
        single = MetaWorldMacroEnv(task="assembly")
        single_obs, _ = single.reset(seed=1)
        np.testing.assert_array_equal(obs[1], single_obs)
        for _ in range(3):
            actions = np.stack(infos["expert_action"])
            obs, rewards, terminated, truncated, infos = envs.step(actions)
            single_obs, *_ = single.step(actions[1])
        np.testing.assert_array_equal(obs[1], single_obs)  # worker 1 is the same env as a local one
        assert all(isinstance(h, Feedback) for h in infos["hindsight"])
    finally:
        envs.close()
