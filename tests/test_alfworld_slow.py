"""Slow ALFWorld checks over all the games of the sample (``pytest -m slow``; about 10-30 minutes
on two cores the first time, seconds once the expert lengths are cached)."""
import numpy as np
import pytest

pytest.importorskip("textworld")
pytest.importorskip("alfworld")

from envs.alfworld import SPEC, data  # noqa: E402
from envs.alfworld.env import AlfworldEnv  # noqa: E402

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("task_type", data.PAPER_TASK_TYPES)
def test_the_expert_wins_at_least_90_percent_of_each_task_type(task_type):
    results = []
    for split in ("train", "eval"):
        env = AlfworldEnv(task_types=(task_type,), split=split, expert_length="compute")
        results += [env.expert_rollout(i, seed=0) for i in range(len(env.games))]
        env.close()
    wins = [length for won, length in results if won]
    print(f"{task_type}: expert won {len(wins)}/{len(results)}, mean length {np.mean(wins):.1f}")
    assert len(wins) >= 0.9 * len(results)
    assert max(wins) <= SPEC.max_episode_steps


def test_the_perturbed_expert_still_mostly_succeeds():
    env = SPEC.make_env(**SPEC.tasks["rq1"].env_kwargs, expert_length="off")
    policy = SPEC.make_behaviour()
    rng = np.random.default_rng(0)
    successes, perturbed, steps = 0, 0, 0
    for seed in range(30):
        _, info = env.reset(seed=seed)
        policy.reset(rng)
        while True:
            action = policy.act(env, info, rng)
            perturbed += policy.perturbed
            steps += 1
            _, reward, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                successes += bool(terminated)
                break
    env.close()
    print(f"perturbed expert: {successes}/30 successes, {perturbed / steps:.1%} perturbed steps")
    assert 0.05 <= perturbed / steps <= 0.25
    assert successes >= 24
