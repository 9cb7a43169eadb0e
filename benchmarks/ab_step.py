"""Two or more versions of the train step timed in one process, their calls alternated (parts J, K).

    python benchmarks/ab_step.py --preset messenger --steps 6 --rounds 8
    taskset -c 0 python benchmarks/ab_step.py --preset metaworld --steps 3 --variants flax_dropout,committed
    taskset -c 0 python benchmarks/ab_step.py --preset messenger --size medium --steps 250 --rounds 10

Each variant is the project's train chunk (``ltdt_jax.train_step``'s ``lax.scan`` of ``--steps`` steps,
window sampling included, one seed) traced and compiled with one change to ``ltdt_jax.model`` in
place; the compiled chunks then run in rounds, each round calling every variant once (in reverse
order every other round), so a machine that slows down or speeds up mid-run shifts every variant
alike. It prints each variant's median steps/s, its ratio to the first variant's, and the median
over rounds of the ratio within a round (calls seconds apart), the steadier of the two. Separate
runs of ``compare.py`` cannot take out the machine's drift, which on a shared 2-core VM is as large
as the effects measured here (a few per cent).

Variants (``--variants``, comma-separated, the first is the baseline):
    committed     the code as it is
    autodiff      ``matmul_2d`` replaced by a plain ``x @ w``: autodiff's weight gradient
                  ``x.T @ g``, which XLA:CPU gives to Eigen (what ``nn.Dense`` does; before b8e822c)
    flax_dropout  the model's ``Dropout`` replaced by ``nn.Dropout`` (32 random bits per element)
"""
from __future__ import annotations

import argparse
import contextlib
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.append(str(Path(__file__).resolve().parent))
import train_step as TS  # noqa: E402  (puts the repository on sys.path)

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from ltdt_jax import model as M  # noqa: E402
from ltdt_jax import train_step as T  # noqa: E402
from ltdt_jax.config import make_configs  # noqa: E402


@contextlib.contextmanager
def _patched(name: str, value):
    original = getattr(M, name)
    setattr(M, name, value)
    try:
        yield
    finally:
        setattr(M, name, original)


VARIANTS = {
    "committed": contextlib.nullcontext,
    "autodiff": lambda: _patched("matmul_2d", lambda x, w: x @ w),
    "flax_dropout": lambda: _patched("Dropout", M.nn.Dropout),
}


def medium_configs(preset: str):
    """(model_cfg, train_cfg) of ``experiments --preset medium`` for an environment's shapes."""
    from experiments.presets import SIZES

    sizes, env = SIZES[("medium", preset)], TS.ENVS[preset]
    model_overrides = dict(sizes.model_overrides, obs_text=env.obs_text)
    return make_configs(sizes.model_preset, state_shape=env.state_shape, action_heads=env.action_heads,
                        lang_dim=TS.LANG_DIM, max_timestep=env.max_timestep, model_overrides=model_overrides,
                        train_overrides=dict(sizes.train_overrides))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="messenger", choices=TS.PRESETS)
    p.add_argument("--variants", default="autodiff,committed",
                   help=f"comma-separated, the first is the baseline; known: {', '.join(VARIANTS)}")
    p.add_argument("--size", default="paper", choices=("paper", "medium"),
                   help="the preset's paper model and batch, or the experiments' --preset medium ones")
    p.add_argument("--steps", type=int, default=6, help="train steps per call")
    p.add_argument("--rounds", type=int, default=8, help="calls of each variant")
    p.add_argument("--trajectories", type=int, default=1_000)
    p.add_argument("--json", help="also write the timings here")
    args = p.parse_args(argv)
    names = args.variants.split(",")
    unknown = [n for n in names if n not in VARIANTS]
    if unknown or len(names) < 2 or len(set(names)) != len(names):
        p.error(f"--variants {args.variants!r}: give two or more distinct names of {', '.join(VARIANTS)}")

    model_cfg, train_cfg = TS.preset_configs(args.preset) if args.size == "paper" else medium_configs(args.preset)
    dataset, atlas = TS.synthetic_dataset(args.preset, args.trajectories)
    data, stats = T.to_device(dataset, train_cfg.return_scale), TS.device_stats(dataset, atlas)
    seed = jnp.int32(0)
    compiled, states = {}, {}
    for name in names:
        state = T.init_train_state(jax.random.key(0), model_cfg, train_cfg)
        T._train_chunk_fn.cache_clear()  # each variant traced afresh, not the previous one's jit reused
        with VARIANTS[name]():  # the change is in place while the chunk is traced
            compiled[name], _ = TS.compile_chunk(model_cfg, train_cfg, args.steps, state, data, stats, seed)
        states[name], _ = TS.block(compiled[name](state, data, stats, seed))  # warm-up call
    seconds = {name: [] for name in names}
    for r in range(args.rounds):
        for name in names if r % 2 == 0 else names[::-1]:
            started = time.perf_counter()
            states[name], _ = TS.block(compiled[name](states[name], data, stats, seed))
            seconds[name].append((time.perf_counter() - started) / args.steps)

    base = seconds[names[0]]
    print(f"{args.preset} ({args.size}), {args.steps} steps per call, {args.rounds} rounds; {TS.machine_line(TS.machine_peak())}")
    rows = []
    for name in names:
        med = statistics.median(seconds[name])
        paired = statistics.median(b / s for b, s in zip(base, seconds[name]))  # the same round's calls
        rows.append({"variant": name, "steps_per_s": 1 / med, "best_steps_per_s": 1 / min(seconds[name]),
                     "ratio_to_first": statistics.median(base) / med, "paired_ratio_to_first": paired,
                     "seconds_per_step": seconds[name]})
        print(f"  {name:12s} {1 / med:7.3f} steps/s (median; best {1 / min(seconds[name]):.3f})  "
              f"{statistics.median(base) / med:.3f}x {names[0]}; median of the rounds' ratios {paired:.3f}x")
    if args.json:
        Path(args.json).write_text(json.dumps({"preset": args.preset, "size": args.size, "steps": args.steps,
                                               "rounds": args.rounds, "variants": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
