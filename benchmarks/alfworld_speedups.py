"""ALFWorld rollouts with textworld's speed-ups on and off: the same trajectories, and their time.

    LTDT_ALFWORLD_SPEEDUPS=1 python benchmarks/alfworld_speedups.py --games 12
    LTDT_ALFWORLD_SPEEDUPS=0 python benchmarks/alfworld_speedups.py --games 12

Each run rolls out the perturbed expert on eval games 0..N-1 (seed = game) and prints the wall
time and a SHA-256 of the observations, feedback, actions, rewards, expert lengths and outcomes
(their repr, so equal values give equal digests): two runs played the same episodes exactly when
the digests match. The first game's load (and, on a new machine, the PDDL translations that
``envs/alfworld/speedups.py`` caches on disk) is outside the timing.
"""
from __future__ import annotations

import argparse
import hashlib
import os
import sys
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--games", type=int, default=12)
    p.add_argument("--max-steps", type=int, default=50)
    args = p.parse_args(argv)
    from envs.alfworld import SPEC, speedups
    from ltdt_jax.generate import rollout

    env, behaviour = SPEC.make_env(split="eval"), SPEC.make_behaviour()
    env.reset(seed=0)
    start, played, steps = time.perf_counter(), [], 0
    for seed in range(args.games):
        t = rollout(env, behaviour, seed, args.max_steps, True)
        played.append((t.obs_texts, t.hindsight, t.foresight, t.actions.tolist(), t.rewards.tolist(),
                       t.expert_length, t.success))
        steps += len(t.actions)
    elapsed = time.perf_counter() - start
    digest = hashlib.sha256(repr(played).encode()).hexdigest()[:16]
    print(f"speed-ups {'on' if speedups.enabled() else 'off'}: {args.games} games, {steps} steps in "
          f"{elapsed:.1f} s ({steps / elapsed:.1f} steps/s); trajectories {digest}")


if __name__ == "__main__":
    main()
