"""Messenger speed: env steps/s for one environment and for a batch, and trajectories/s of data
generation (the behaviour policy driving the env as the data generator does), single process.

    python benchmarks/messenger_env.py            # about a minute on one core
    python benchmarks/messenger_env.py --quick    # a few seconds
"""
from __future__ import annotations

import argparse
import json
import time

import numpy as np

from envs.pools import load_pool, realise
from envs.messenger import SPEC
from envs.messenger.env import MessengerBatch


def single_env_steps(steps: int, **env_kwargs) -> float:
    """Steps/s of one env under uniformly random actions (resetting when an episode ends)."""
    env = SPEC.make_env(**env_kwargs)
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    episodes = 1
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(int(rng.integers(5)))
        if terminated or truncated:
            env.reset(seed=episodes)
            episodes += 1
    return steps / (time.perf_counter() - start)


def batch_steps(num_envs: int, steps: int, feedback: bool) -> tuple[float, float, float]:
    """Batch steps/s, live game-steps/s and resets/s (games) of a batch under random actions.

    The batch is reset (new seeds) every 50 steps or once every game has ended; only ``step``
    calls are timed for the step rates. A batch step steps all ``num_envs`` games; live
    game-steps count only the games still running.
    """
    batch = MessengerBatch(num_envs, feedback=feedback)
    rng = np.random.default_rng(0)
    live, resets, stepping, resetting = 0, 0, 0.0, 0.0
    for t in range(steps):
        if t % SPEC.max_episode_steps == 0 or batch.ended.all():
            start = time.perf_counter()
            batch.reset(range(resets * num_envs, (resets + 1) * num_envs))
            resetting += time.perf_counter() - start
            resets += 1
        live += int((~batch.ended).sum())
        actions = rng.integers(5, size=num_envs)
        start = time.perf_counter()
        batch.step(actions)
        stepping += time.perf_counter() - start
    return steps / stepping, live / stepping, resets * num_envs / resetting


def data_generation(trajectories: int, words: bool) -> tuple[float, float]:
    """Trajectories/s and steps/s of the behaviour policy driving the env like the generator:
    reset(seed), policy.reset, act/step until the end; optionally wording each step's feedback
    for every training-language setting from the pool."""
    env = SPEC.make_env(**SPEC.tasks["rq1"].env_kwargs)
    policy = SPEC.make_behaviour()
    pool = load_pool(SPEC.pool_path)
    rng = np.random.default_rng(0)
    steps = 0
    start = time.perf_counter()
    for seed in range(trajectories):
        obs, info = env.reset(seed=seed)
        policy.reset(rng)
        while True:
            if words:
                for setting in ("template_hf", "pool_hf"):
                    realise(pool, info["hindsight"], info["foresight"], setting, rng)
            obs, reward, terminated, truncated, info = env.step(policy.act(env, info, rng))
            steps += 1
            if terminated or truncated:
                break
    elapsed = time.perf_counter() - start
    return trajectories / elapsed, steps / elapsed


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a few seconds instead of a minute")
    args = parser.parse_args()
    scale = 0.1 if args.quick else 1.0
    results = {
        "single_env_steps_per_s (expert, feedback, summary)": single_env_steps(int(3000 * scale)),
        "single_env_steps_per_s (no expert_length, no summary)": single_env_steps(
            int(3000 * scale), expert_length=False, summary=False),
    }
    for feedback, label in ((False, "dynamics only"), (True, "with expert and feedback")):
        per_batch, live, resets = batch_steps(500, int((400 if not feedback else 100) * scale),
                                              feedback)
        results[f"batch500_batch_steps_per_s ({label})"] = per_batch
        results[f"batch500_game_steps_per_s ({label})"] = 500 * per_batch
        results[f"batch500_live_game_steps_per_s ({label})"] = live
        results[f"batch500_game_resets_per_s ({label})"] = resets
    trajectories_per_s, steps_per_s = data_generation(int(300 * scale), words=True)
    results["data_generation_trajectories_per_s"] = trajectories_per_s
    results["data_generation_steps_per_s"] = steps_per_s
    print(json.dumps({k: round(v, 1) for k, v in results.items()}, indent=2))


if __name__ == "__main__":
    main()
