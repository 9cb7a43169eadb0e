"""ALFWorld's step alone: the mean time of ``AlfworldEnv.step`` over seeded random admissible
commands on the first N games of a split (resets outside the timing).

    python benchmarks/alfworld_step.py [--games 12] [--steps 40] [--split valid_seen]

It times textworld's step (admissible commands, facts), the hand-coded expert that words the
feedback, and our state read-out, with ``envs/alfworld/speedups.py`` installed as the env installs
it (``LTDT_ALFWORLD_SPEEDUPS=0`` for textworld unmodified). ``alfworld_speedups.py`` times whole
rollouts with their resets and checks that the trajectories are unchanged.
"""
from __future__ import annotations

import argparse
import os
import random
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None):
    from envs.alfworld import codec, data
    from envs.alfworld.env import AlfworldEnv

    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--games", type=int, default=12)
    parser.add_argument("--steps", type=int, default=40, help="at most this many steps per game")
    parser.add_argument("--split", default="valid_seen")
    args = parser.parse_args(argv)
    root = data.find_data_root()
    games = sorted(data.discover_games(root, args.split, data.PAPER_TASK_TYPES), key=lambda g: g.name)
    env = AlfworldEnv(games=[g.path for g in games[: args.games]], data_root=root, expert_length="off")
    rng, seconds, steps = random.Random(0), 0.0, 0
    for episode in range(min(args.games, len(games))):
        _, info = env.reset(seed=episode)
        for _ in range(args.steps):
            action = codec.encode_command(rng.choice(info["admissible_commands"]))
            start = time.perf_counter()
            _, _, terminated, truncated, info = env.step(action)
            seconds += time.perf_counter() - start
            steps += 1
            if terminated or truncated:
                break
    print(f"{steps} steps of {min(args.games, len(games))} {args.split} games: {1e3 * seconds / steps:.1f} ms per step")


if __name__ == "__main__":
    main()
