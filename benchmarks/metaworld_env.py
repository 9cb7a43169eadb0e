"""MetaWorld macro-environment throughput: one environment, and parallel workers.

    python benchmarks/metaworld_env.py [--task assembly] [--episodes 20] [--workers 2]

Prints, for the chosen task:
  * macro steps/s of one environment driven by the clean expert (each macro step is up to 7
    (assembly) or 4 (hammer) MuJoCo steps plus metaworld's reward code);
  * macro steps/s of gymnasium's AsyncVectorEnv with ``--workers`` processes (expert actions
    read from the vector infos; steps that only reset an env are not counted);
  * trajectories/s of data collection (environment + disturbed expert, whole episodes) in one
    process and in a pool of ``--workers`` processes, and the share that succeeded.
MuJoCo cannot be vectorised in NumPy, so parallelism is across processes; on a machine with
other jobs running, the wall-clock figures are lower bounds (the CPU-second rate is not).
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import sys
import time
from pathlib import Path

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from envs.metaworld.perturbed import make_behaviour  # noqa: E402
from envs.metaworld.env import MetaWorldMacroEnv  # noqa: E402


def single_env_steps(task: str, episodes: int) -> tuple[float, float, int]:
    """(macro steps per wall second, per CPU second of this process, steps), resets included."""
    env = MetaWorldMacroEnv(task=task)
    steps = 0
    start, start_cpu = time.perf_counter(), time.process_time()
    for seed in range(episodes):
        _, info = env.reset(seed=seed)
        while True:
            _, _, terminated, truncated, info = env.step(info["expert_action"])
            steps += 1
            if terminated or truncated:
                break
    return steps / (time.perf_counter() - start), steps / (time.process_time() - start_cpu), steps


def vector_env_steps(task: str, workers: int, total_steps: int) -> float:
    envs = gym.vector.AsyncVectorEnv(
        [lambda: MetaWorldMacroEnv(task=task)] * workers,
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    try:
        _, infos = envs.reset(seed=list(range(workers)))
        steps = 0
        start = time.perf_counter()
        while steps < total_steps:
            # SAME_STEP autoreset: a finished env is reset inside the step, and infos hold the
            # new episode's expert action, so every step counted here is a real macro step.
            _, _, _, _, infos = envs.step(np.stack(infos["expert_action"]))
            steps += workers
        return steps / (time.perf_counter() - start)
    finally:
        envs.close()


def collect(args: tuple[str, list[int]]) -> tuple[int, int]:
    """Run data-collection episodes for ``seeds``; returns (episodes, successes)."""
    task, seeds = args
    env = MetaWorldMacroEnv(task=task)
    policy = make_behaviour()
    successes = 0
    for seed in seeds:
        rng = np.random.default_rng(seed)
        _, info = env.reset(seed=seed)
        policy.reset(rng)
        while True:
            _, _, terminated, truncated, info = env.step(policy.act(env, info, rng))
            if terminated or truncated:
                break
        successes += bool(info["success"])
    return len(seeds), successes


def trajectories(task: str, episodes: int, workers: int) -> tuple[float, float]:
    seeds = list(range(1000, 1000 + episodes))
    start = time.perf_counter()
    if workers == 1:
        results = [collect((task, seeds))]
    else:
        with mp.get_context("fork").Pool(workers) as pool:
            results = pool.map(collect, [(task, seeds[i::workers]) for i in range(workers)])
    elapsed = time.perf_counter() - start  # includes worker start-up and env construction
    done = sum(n for n, _ in results)
    return done / elapsed, sum(s for _, s in results) / done


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--task", default="assembly", choices=["assembly", "hammer"])
    parser.add_argument("--episodes", type=int, default=20, help="episodes per measurement")
    parser.add_argument("--workers", type=int, default=2, help="processes for the parallel runs")
    args = parser.parse_args()
    rate, cpu_rate, steps = single_env_steps(args.task, args.episodes)
    print(f"{args.task}: single env, clean expert: {rate:.0f} macro steps/s ({steps} steps; "
          f"{cpu_rate:.0f} per CPU-second, the rate on an idle core)")
    rate = vector_env_steps(args.task, args.workers, total_steps=steps)
    print(f"{args.task}: AsyncVectorEnv x{args.workers}: {rate:.0f} macro steps/s")
    for workers in (1, args.workers):
        rate, success = trajectories(args.task, args.episodes, workers)
        print(f"{args.task}: data collection, {workers} worker(s): {rate:.2f} trajectories/s "
              f"(disturbed expert, {success:.0%} succeeded)")


if __name__ == "__main__":
    main()
