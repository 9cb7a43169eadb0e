"""Data-generation throughput: trajectories/s of ``ltdt_jax.generate.collect`` with 1 and 2
worker processes, and the cost of realising and embedding the language settings.

    python benchmarks/generate.py --env messenger --trajectories 400
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from ltdt_jax.generate import build_dataset, collect  # noqa: E402


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default="messenger")
    p.add_argument("--task-set", default="rq1")
    p.add_argument("--trajectories", type=int, default=200)
    p.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    p.add_argument("--settings", nargs="*", default=["template_hf", "pool_hf"],
                   help="settings to realise and embed after the rollouts (none: rollouts only)")
    p.add_argument("--ceiling", action="store_true",
                   help="also the machine's own two-process ceiling: half the trajectories in one process alone, "
                        "then the same in two independent processes at once (no pool, no pickling)")
    p.add_argument("--seed-offset", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--rollouts-only", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.rollouts_only:  # one of the --ceiling processes
        start = time.perf_counter()
        collect(args.env, args.task_set, range(args.seed_offset, args.seed_offset + args.trajectories), progress=False)
        print(time.perf_counter() - start)
        return
    print(f"# {args.env}/{args.task_set}, {args.trajectories} trajectories, load {os.getloadavg()[0]:.1f}")
    trajectories = None
    for workers in args.workers:
        start = time.perf_counter()
        trajectories = collect(args.env, args.task_set, range(args.trajectories), workers=workers, progress=False)
        elapsed = time.perf_counter() - start
        steps = sum(t.length for t in trajectories)
        print(f"collect, {workers} worker(s): {len(trajectories) / elapsed:8.1f} trajectories/s "
              f"{steps / elapsed:9.1f} steps/s ({elapsed:.1f} s, worker start-up included)")
    if args.ceiling:
        half = args.trajectories // 2
        child = [sys.executable, __file__, "--env", args.env, "--task-set", args.task_set, "--trajectories", str(half),
                 "--rollouts-only"]
        alone = float(subprocess.run(child, check=True, capture_output=True, text=True).stdout)
        procs = [subprocess.Popen(child + ["--seed-offset", str(i * half)], stdout=subprocess.PIPE, text=True)
                 for i in range(2)]
        together = [float(proc.communicate()[0]) for proc in procs]
        print(f"ceiling: {half} trajectories alone {alone:.1f} s, two such processes at once {together[0]:.1f} / "
              f"{together[1]:.1f} s: two processes do {2 * alone / max(together):.2f}x the work of one in the same time")
    if not args.settings:
        return
    from ltdt_jax.embedding import SentenceEncoder

    with tempfile.TemporaryDirectory() as cache:
        encoder = SentenceEncoder(cache_path=os.path.join(cache, "e.sqlite"))
        for setting in args.settings:
            for label in ("cold cache", "warm cache"):
                start = time.perf_counter()
                ds = build_dataset(trajectories, args.env, setting, encoder)
                print(f"build {setting:12s} ({label}): {time.perf_counter() - start:6.2f} s, "
                      f"{len(ds.sentences)} distinct sentences")


if __name__ == "__main__":
    main()
