"""The toy environment, and the whole pipeline on it: language must matter there."""
import numpy as np
import pytest

from envs.base import Feedback
from envs.pools import load_pool
from envs.registry import get_spec
from envs.toy.env import ToyEnv
from envs.toy.feedback import disturb
from envs.toy.perturbed import ToyBehaviour


def test_reset_is_reproducible_and_the_goal_is_hidden():
    a, b = ToyEnv(), ToyEnv()
    obs_a, info_a = a.reset(seed=3)
    obs_b, info_b = b.reset(seed=3)
    np.testing.assert_array_equal(obs_a, obs_b)
    assert info_a["expert_length"] == info_b["expert_length"]
    assert obs_a.shape == (2,)  # the agent's position only
    assert info_a["hindsight"] is None and info_a["foresight"].key == "move"
    agent, goal = a.agent.tolist(), a.goal.tolist()
    assert info_a["summary"] == f"agent at ({agent[0]}, {agent[1]}), goal at ({goal[0]}, {goal[1]})"


def test_expert_reaches_the_goal_in_expert_length_steps():
    env = ToyEnv()
    for seed in range(200):
        _, info = env.reset(seed=seed)
        for t in range(env.max_steps):
            _, reward, terminated, truncated, info = env.step(info["expert_action"])
            if terminated:
                break
        assert reward == 1.0 and info["success"] and t + 1 == env.reset(seed=seed)[1]["expert_length"]


def test_hindsight_compares_the_action_with_the_expert():
    env = ToyEnv()
    _, info = env.reset(seed=0)
    good = info["expert_action"]
    _, _, _, _, after_good = env.step(good)
    assert after_good["hindsight"].key == "closer"
    env.reset(seed=0)
    bad = {0: 1, 1: 0, 2: 3, 3: 2}[good]
    _, _, _, _, after_bad = env.step(bad)
    assert after_bad["hindsight"] == Feedback("away", {"direction": ["up", "down", "left", "right"][bad]})


def test_behaviour_noise_rate_and_disturbance():
    rng = np.random.default_rng(0)
    behaviour = ToyBehaviour(noise=0.15)
    env = ToyEnv()
    _, info = env.reset(seed=1)
    flags = []
    for _ in range(4000):
        behaviour.act(env, info, rng)
        flags.append(behaviour.perturbed)
    assert abs(np.mean(flags) - 0.15) < 0.02
    flipped = disturb(Feedback("closer", {"direction": "up"}), rng)
    assert flipped.key == "away" and flipped.slots["direction"] != "up"


def test_pool_is_valid():
    pool = load_pool(get_spec("toy").pool_path)
    assert set(pool.keys("hindsight")) == {"closer", "away"} and pool.keys("foresight") == ["move"]


@pytest.mark.slow  # end to end: two agents trained to a result (CI's slow step)
def test_hindsight_foresight_agent_beats_the_no_language_agent(tmp_path, encoder):
    """Same trajectories, same seeds: only the language differs, and it must matter."""
    from ltdt_jax.config import make_configs
    from ltdt_jax.evaluate import ModelPolicy, evaluate
    from ltdt_jax.generate import build_dataset, collect
    from ltdt_jax.teachers import make_teacher
    from ltdt_jax.train import train

    trajectories = collect("toy", "rq1", range(300), progress=False)
    success = {}
    for setting in ("none", "template_hf"):
        dataset = build_dataset(trajectories, "toy", setting, encoder)
        model_cfg, train_cfg = make_configs(
            "tiny", state_shape=(2,), action_heads=(4,), lang_dim=encoder.dim, max_timestep=16,
            model_overrides=dict(embed_dim=64, dropout=0.1),
            train_overrides=dict(num_steps=200, batch_size=32, steps_per_call=100, checkpoint_every=200))
        # one seed, 200 steps: 0.15-0.16 against 1.00 for seeds 0 and 1 alike (75 s -> 20-48 s)
        result = train(model_cfg, train_cfg, dataset, tmp_path / setting, seeds=[0], progress=False)
        teacher = None if setting == "none" else make_teacher("aligned", get_spec("toy"), setting=setting)
        report = evaluate("toy", ModelPolicy(model_cfg, result.state["params"], result.stats),
                          list(range(10_000, 10_100)), encoder, teacher=teacher, target_return=1.0,
                          return_scale=1.0, context_len=model_cfg.context_len, progress=False)
        success[setting] = report.overall["success"]["mean"]
    assert success["template_hf"] > success["none"] + 0.3, success
