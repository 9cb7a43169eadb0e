"""Where the committed result runs spent their time: each ``results/<name>/results.json``'s
``timings_s`` (rollouts, embedding, compile, training, evaluation, other), beside the wall time
and machine its ``command.txt`` records. Only runs that did all their own work are comparable as
a whole command; a run that reused another's agents or evaluations shows zeros for those phases.

    python benchmarks/phases.py                 # every rq1 run at the paper's 5 x 100
    python benchmarks/phases.py --prefix rq2-   # or any other results folder prefix
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

RESULTS = Path(__file__).resolve().parents[1] / "results"
PHASES = ("rollouts", "embedding", "compile", "training", "evaluation", "other")


def rows(prefix: str, protocol_only: bool) -> list[str]:
    out = ["| run | runs x episodes | " + " | ".join(PHASES) + " | total | wall (command.txt) |",
           "|---" * (len(PHASES) + 4) + "|"]
    for path in sorted(RESULTS.glob(f"{prefix}*/results.json")):
        results = json.loads(path.read_text())
        timings = results.get("timings_s")
        runs, episodes = len(results.get("seeds", [])), results.get("eval_episodes")
        if not timings or (protocol_only and (runs, episodes) != (5, 100)):
            continue
        command = (path.parent / "command.txt").read_text().splitlines()
        wall = command[1].removeprefix("wall ") if len(command) > 1 else ""
        cells = " | ".join(f"{timings.get(p, 0.0):,.0f} s" for p in PHASES)
        out.append(f"| {path.parent.name} | {runs} x {episodes} | {cells} | {timings['total']:,.0f} s | {wall} |")
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--prefix", default="rq1-", help="results folders whose name starts with this")
    p.add_argument("--all-sizes", action="store_true", help="also runs below the paper's 5 seeds x 100 episodes")
    args = p.parse_args(argv)
    print("\n".join(rows(args.prefix, not args.all_sizes)))


if __name__ == "__main__":
    main()
