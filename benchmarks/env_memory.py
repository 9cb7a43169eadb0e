"""Memory held by environments that were made and closed, as an evaluation does chunk by chunk.

    python benchmarks/env_memory.py --env alfworld --envs 10 --rounds 4

Each round makes ``--envs`` environments, resets each once, closes them all and collects garbage,
then prints the process's resident memory and (ALFWorld) how many copies of fast-downward's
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


def planner_library_copies() -> int:
    with open("/proc/self/maps") as maps:
        return len({line.split()[4] for line in maps if "libdownward" in line})


def main(argv=None):
    from envs.registry import KNOWN_ENVS, get_spec

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="alfworld", help=f"one of: {', '.join(KNOWN_ENVS)}")
    p.add_argument("--envs", type=int, default=10, help="environments made and closed per round")
    p.add_argument("--rounds", type=int, default=4)
    args = p.parse_args(argv)
    spec = get_spec(args.env)
    for round_ in range(args.rounds):
        envs = [spec.make_env(split="eval") if args.env == "alfworld" else spec.make_env() for _ in range(args.envs)]
        for i, env in enumerate(envs):
            env.reset(seed=1_000_000 + i)
        for env in envs:
            env.close()
        del envs
        gc.collect()
        copies = f", {planner_library_copies()} copies of fast-downward's library mapped" if args.env == "alfworld" else ""
        print(f"round {round_}: {resident_mb():.0f} MB resident{copies}", flush=True)


if __name__ == "__main__":
    main()
