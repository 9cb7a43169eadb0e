"""HomeGrid environment throughput and dataset memory.

    python benchmarks/homegrid_env.py [--episodes 300] [--steps 5000]

Prints, single process:
  * env steps/s with uniformly random actions (the simulator, the expert's replanning for
    ``info``, hindsight/foresight rules and the symbolic view all included);
  * the same with the image observation built by ``render_view`` and by the package itself;
  * reset/s with and without the expert-length rollout;
  * trajectories/s and steps/s of behaviour-policy rollouts (``SPEC.make_behaviour()``,
    10-20% reversals) as the data generator drives them, with their mean length, realised noise
    and success rate;
  * bytes per trajectory of the (3, 3) uint8 symbolic observation, and what a 6,432-trajectory
    dataset of 100-step trajectories takes as tile ids versus 96x96x3 images.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from envs.homegrid import SPEC  # noqa: E402
from envs.homegrid.env import HomeGridEnv  # noqa: E402
from envs.homegrid.render import IMAGE_SHAPE, render_view, sprite_atlas  # noqa: E402


def random_steps(env, steps: int, observe=None) -> float:
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    seed, start = 0, time.perf_counter()
    for _ in range(steps):
        obs, _, terminated, truncated, _ = env.step(int(rng.integers(10)))
        if observe is not None:
            observe(obs)
        if terminated or truncated:
            seed += 1
            obs, _ = env.reset(seed=seed)
    return steps / (time.perf_counter() - start)


def resets(env, n: int) -> float:
    start = time.perf_counter()
    for seed in range(n):
        env.reset(seed=seed)
    return n / (time.perf_counter() - start)


def behaviour_rollouts(episodes: int, task_set: str):
    env = SPEC.make_env(**SPEC.tasks[task_set].env_kwargs)
    policy = SPEC.make_behaviour()
    rng = np.random.default_rng(0)
    lengths, perturbed, successes, returns = [], [], [], []
    start = time.perf_counter()
    for seed in range(episodes):
        obs, info = env.reset(seed=seed)
        policy.reset(rng)
        views, total = [obs], 0.0
        while True:
            obs, reward, terminated, truncated, info = env.step(policy.act(env, info, rng))
            views.append(obs)
            total += reward
            if terminated or truncated:
                break
        lengths.append(policy.num_steps)
        perturbed.append(policy.num_perturbed)
        successes.append(info["success"])
        returns.append(total)
    seconds = time.perf_counter() - start
    return seconds, np.array(lengths), np.array(perturbed), np.array(successes), np.array(returns)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--episodes", type=int, default=300, help="behaviour rollouts per task set")
    parser.add_argument("--steps", type=int, default=5000, help="random-action steps")
    args = parser.parse_args()

    env = HomeGridEnv()
    print(f"random actions:           {random_steps(env, args.steps):9.0f} steps/s (symbolic obs)")
    sprite_atlas()
    print(f"  + render_view image:     {random_steps(env, args.steps, render_view):9.0f} steps/s")
    frames = max(args.steps // 10, 100)
    print(f"  + package's own image:   {random_steps(env, frames, lambda _: env.package_frame()):9.0f} steps/s")
    print(f"reset:                    {resets(env, 200):9.0f} /s with expert length, "
          f"{resets(HomeGridEnv(expert_length=False), 200):.0f} /s without")

    for task_set in ("rq1", "rq2_adapt"):
        seconds, lengths, perturbed, successes, returns = behaviour_rollouts(args.episodes, task_set)
        print(f"behaviour rollouts {task_set:9s}: {args.episodes / seconds:7.1f} trajectories/s, "
              f"{lengths.sum() / seconds:7.0f} steps/s; mean length {lengths.mean():.1f} "
              f"(max {lengths.max()}), noise {perturbed.sum() / lengths.sum():.3f} pooled / "
              f"{np.mean(perturbed / lengths):.3f} per trajectory, success {successes.mean():.3f}, "
              f"mean return {returns.mean():.3f}")

    per_step = int(np.prod(SPEC.state_shape)) * np.dtype(SPEC.state_dtype).itemsize
    image = int(np.prod(IMAGE_SHAPE))
    n, steps = 6432, 100
    print(f"symbolic observation: {per_step} B/step, {per_step * steps:,} B per 100-step trajectory "
          f"(image: {image:,} B/step, {image * steps:,} B)")
    print(f"6,432 x 100-step dataset: {n * steps * per_step / 2**20:.1f} MiB as tile ids vs "
          f"{n * steps * image / 2**30:.1f} GiB as images; atlas {sprite_atlas().nbytes / 2**10:.0f} KiB")


if __name__ == "__main__":
    main()
