"""ALFWorld environment throughput: steps/s and trajectories/s of the data-collection loop
(perturbed expert, feedback computed) with 1 and 2 worker processes.

    python benchmarks/alfworld_env.py                      # 12 trajectories per run, workers 1 and 2
    python benchmarks/alfworld_env.py --trajectories 40 --workers 1 2 4 --task rq1 --split train

Each worker makes its own env and plays seeds ``w, w + W, w + 2W, ...`` (so with W workers a worker
sees every W-th game). Reported per run: wall time, steps/s and trajectories/s over all workers,
the mean reset and step times inside a worker, and the success rate. A game met for the first time
has its PDDL translated (1-5 s); that is cached on disk (envs/alfworld/speedups.py), so a second
run is "warm". --cold clears that cache before each run.
"""
from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import shutil
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def worker(args: tuple) -> dict:
    worker_id, n_workers, n_trajectories, task, split = args
    import numpy as np

    from envs.alfworld import SPEC

    start = time.perf_counter()
    env = SPEC.make_env(**SPEC.tasks[task].env_kwargs, split=split, expert_length="off")
    policy = SPEC.make_behaviour()
    rng = np.random.default_rng(worker_id)
    made = time.perf_counter() - start
    reset_time = step_time = 0.0
    steps = successes = trajectories = 0
    for seed in range(worker_id, n_trajectories, n_workers):
        t0 = time.perf_counter()
        _, info = env.reset(seed=seed)
        reset_time += time.perf_counter() - t0
        policy.reset(rng)
        while True:
            action = policy.act(env, info, rng)
            t0 = time.perf_counter()
            _, reward, terminated, truncated, info = env.step(action)
            step_time += time.perf_counter() - t0
            steps += 1
            if terminated or truncated:
                successes += bool(terminated)
                break
        trajectories += 1
    env.close()
    return dict(steps=steps, trajectories=trajectories, successes=successes, reset_time=reset_time,
                step_time=step_time, make_time=made)


def run(n_workers: int, n_trajectories: int, task: str, split: str) -> dict:
    jobs = [(w, n_workers, n_trajectories, task, split) for w in range(n_workers)]
    start = time.perf_counter()
    if n_workers == 1:
        results = [worker(jobs[0])]
    else:
        with mp.get_context("spawn").Pool(n_workers) as pool:
            results = pool.map(worker, jobs)
    wall = time.perf_counter() - start
    total = {k: sum(r[k] for r in results) for k in results[0]}
    return dict(workers=n_workers, wall=wall, **total)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trajectories", type=int, default=12, help="trajectories per run (all workers)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--task", default="rq1", choices=["rq1", "rq2_pretrain", "rq2_adapt"])
    parser.add_argument("--split", default="train", choices=["train", "eval"])
    parser.add_argument("--cold", action="store_true", help="clear the on-disk PDDL translation cache before each run")
    args = parser.parse_args()
    from envs.alfworld import data
    print(f"ALFWorld {args.task}/{args.split}, {args.trajectories} trajectories per run, "
          f"{os.cpu_count()} CPUs, speedups={'off' if os.environ.get('LTDT_ALFWORLD_SPEEDUPS') == '0' else 'on'}")
    print(f"{'workers':>7} {'wall s':>8} {'steps':>6} {'steps/s':>8} {'traj/s':>7} "
          f"{'reset s':>8} {'step s':>7} {'success':>8}")
    for n_workers in args.workers:
        if args.cold:
            shutil.rmtree(data.cache_dir() / "translations", ignore_errors=True)
        r = run(n_workers, args.trajectories, args.task, args.split)
        print(f"{r['workers']:>7} {r['wall']:>8.1f} {r['steps']:>6} {r['steps'] / r['wall']:>8.2f} "
              f"{r['trajectories'] / r['wall']:>7.3f} {r['reset_time'] / r['trajectories']:>8.2f} "
              f"{r['step_time'] / r['steps']:>7.3f} {r['successes'] / r['trajectories']:>8.0%}", flush=True)


if __name__ == "__main__":
    main()
