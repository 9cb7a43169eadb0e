"""Set up ALFWorld games for this project (also done lazily on first use).

    python -m envs.alfworld.setup_data                    # unpack + fix the sample (or check ALFWORLD_DATA)
    python -m envs.alfworld.setup_data --expert-lengths   # also cache the expert's episode length per game

The expert lengths (``info["expert_length"]``, the L* of the path-weighted return) cost one expert
episode per game (about 1-10 s each here); without this step they are computed on first use.
"""
from __future__ import annotations

import argparse
import sys
import time

from envs.alfworld import data


def cache_expert_lengths(split: str, task_types, max_games: int | None = None) -> list[tuple[str, bool, int]]:
    """Run the expert once on each game of ``split`` (cached ones are skipped); (game, won, length)."""
    from envs.alfworld.env import AlfworldEnv

    env = AlfworldEnv(task_types=task_types, split=split, expert_length="compute")
    count = len(env.games) if max_games is None else min(max_games, len(env.games))
    results = []
    for index in range(count):
        won, length = env.expert_rollout(index, seed=0)
        results.append((env.games[index].name, won, length))
    env.close()
    return results


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Set up the ALFWorld games (sample or ALFWORLD_DATA).")
    parser.add_argument("--expert-lengths", action="store_true", help="cache the expert's episode length per game")
    parser.add_argument("--splits", nargs="+", default=["train", "eval"], help="splits for --expert-lengths")
    parser.add_argument("--task-types", nargs="+", default=list(data.PAPER_TASK_TYPES))
    args = parser.parse_args(argv)
    try:
        root = data.find_data_root()
    except data.NoGamesError as err:
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(f"ALFWorld games under {root / 'json_2.1.1'}")
    task_types = data.normalise_task_types(args.task_types)
    for split in ("train", "valid_seen", "valid_unseen"):
        games = data.discover_games(root, split, task_types)
        counts = {t: sum(g.task_type == t for g in games) for t in task_types}
        print(f"  {split:12s} {len(games):5d} games  {counts}")
    if args.expert_lengths:
        for split in args.splits:
            start = time.time()
            results = cache_expert_lengths(split, task_types)
            print(f"expert on {split} ({time.time() - start:.0f} s):")
            for task_type in task_types:
                mine = [r for r in results if r[0].split("/")[1].startswith(task_type + "-")]
                won = [r[2] for r in mine if r[1]]
                mean = sum(won) / len(won) if won else float("nan")
                print(f"  {task_type:32s} won {len(won)}/{len(mine)}, mean length {mean:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
