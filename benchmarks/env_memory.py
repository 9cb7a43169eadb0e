"""Memory held by environments that were made and closed, as an evaluation does chunk by chunk.

    python benchmarks/env_memory.py --env alfworld --envs 10 --rounds 4

Each round makes ``--envs`` environments of the RQ1 task set as the evaluator does in its process
(``SequentialEnvs`` with the evaluation's keyword arguments), resets each once, closes them all and
collects garbage, then prints the process's resident memory and (ALFWorld) how many copies of fast-downward's
library are mapped: memory that keeps growing from round to round is held by closed environments.
"""
from __future__ import annotations

import argparse
import gc
import os
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def resident_mb() -> float:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE") / 2**20


def main(argv=None):
    from envs.registry import KNOWN_ENVS, get_spec
    from envs.vector import SequentialEnvs
    from experiments.presets import EVAL_ENV_KWARGS

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="alfworld", help=f"one of: {', '.join(KNOWN_ENVS)}")
    p.add_argument("--envs", type=int, default=10, help="environments made and closed per round")
    p.add_argument("--rounds", type=int, default=4)
    args = p.parse_args(argv)
    spec = get_spec(args.env)
    env_kwargs = {**spec.tasks["rq1"].env_kwargs, **EVAL_ENV_KWARGS.get(args.env, {})}
    for round_ in range(args.rounds):
        envs = SequentialEnvs(spec, args.envs, env_kwargs)
        envs.reset([1_000_000 + i for i in range(args.envs)])
        envs.close()
        del envs
        gc.collect()
        copies = ""
        if args.env == "alfworld":
            from envs.alfworld.env import planner_library_copies

            copies = f", {planner_library_copies()} copies of fast-downward's library mapped"
        print(f"round {round_}: {resident_mb():.0f} MB resident{copies}", flush=True)


if __name__ == "__main__":
    main()
