"""End-to-end evaluation speed by how the environments step: one after another in this process
(the evaluator before envs/vector.py) against the default layer (Messenger's batched stepper;
worker processes for the others), alternating A, B, A, ... in one process.

    python benchmarks/eval_envs.py --envs messenger homegrid --episodes 50 --steps 50 --reps 2

The policy is a freshly initialised medium-preset LTDT (2 layers, 96 wide, context 6) for 2 seeds,
the teacher the aligned pool-H+F one (every step has feedback to embed), the sentence cache warm
(one untimed run first). Prints env-steps/s per layer and the ratio; the episodes of every run
must be identical (checked).
"""
from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import ltdt_jax.evaluate as E  # noqa: E402
from envs.registry import get_spec  # noqa: E402
from envs.vector import SequentialEnvs, default_workers, make_vector_env  # noqa: E402
from experiments.presets import SIZES  # noqa: E402
from ltdt_jax import model as ltdt_model  # noqa: E402
from ltdt_jax.config import make_configs  # noqa: E402
from ltdt_jax.embedding import SentenceEncoder  # noqa: E402
from ltdt_jax.teachers import make_teacher  # noqa: E402


def policy_for(env: str, num_agents: int, lang_dim: int):
    spec = get_spec(env)
    obs, _ = spec.make_env(**dict(spec.tasks["rq1"].env_kwargs)).reset(seed=0)
    sizes = SIZES[("medium", env)]
    overrides = dict(sizes.model_overrides)
    if spec.observation_text:
        overrides.setdefault("obs_text", True)
    model_cfg, _ = make_configs(sizes.model_preset, state_shape=tuple(np.shape(obs)), action_heads=spec.action_heads,
                                lang_dim=lang_dim, max_timestep=spec.max_episode_steps + 1, model_overrides=overrides)
    params = jax.vmap(lambda k: ltdt_model.init_params(jax.random.key(k), model_cfg))(np.arange(num_agents))
    size = int(np.prod(np.shape(obs)))
    stats = {"mean": np.zeros(np.shape(obs), np.float32), "std": np.ones(np.shape(obs), np.float32)} if size else {}
    return E.ModelPolicy(model_cfg, params, stats), model_cfg


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--envs", nargs="+", default=["messenger", "homegrid"])
    p.add_argument("--episodes", type=int, default=50, help="episodes per agent (2 agents)")
    p.add_argument("--steps", type=int, default=50, help="steps per episode at most")
    p.add_argument("--reps", type=int, default=2, help="timed runs per layer, alternating")
    p.add_argument("--workers", type=int, default=None, help="worker processes (default: one per core)")
    args = p.parse_args(argv)
    cache = Path(tempfile.gettempdir()) / "ltdt-bench-eval-envs.sqlite"
    encoder = SentenceEncoder(cache_path=cache)
    print(f"cores available: {default_workers()}, load average {os.getloadavg()[0]:.2f}", flush=True)
    for env in args.envs:
        spec = get_spec(env)
        policy, cfg = policy_for(env, 2, encoder.dim)
        seeds = list(range(1_000_000, 1_000_000 + args.episodes))
        layers = {
            "sequential": lambda spec, n, kw, workers: SequentialEnvs(spec, n, kw),
            "vector": lambda spec, n, kw, workers: make_vector_env(spec, n, kw, args.workers),
        }
        results = {}

        def run(layer):
            E.make_vector_env = layers[layer]
            start = time.perf_counter()
            report = E.evaluate(env, policy, seeds, encoder, teacher=make_teacher("aligned", spec, setting="pool_hf"),
                                env_kwargs=dict(spec.tasks["rq1"].env_kwargs), target_return=spec.target_return,
                                return_scale=spec.return_scale, context_len=cfg.context_len, max_steps=args.steps,
                                progress=False)
            seconds = time.perf_counter() - start
            steps = sum(e["length"] for e in report.episodes)
            if layer in results:
                assert repr(results[layer][0]) == repr(report.episodes)
            results.setdefault(layer, (report.episodes, []))[1].append(steps / seconds)
            return steps

        steps = run("sequential")  # untimed warm-up: compiles, fills the sentence cache
        results.clear()
        order = ["sequential", "vector"] * args.reps + ["sequential"]
        for layer in order:
            run(layer)
        assert repr(results["sequential"][0]) == repr(results["vector"][0]), "the layers gave different episodes"
        seq, vec = (float(np.median(results[k][1])) for k in ("sequential", "vector"))
        print(f"{env}: {2 * args.episodes} episodes, {steps} env steps; sequential "
              f"{', '.join(f'{r:.0f}' for r in results['sequential'][1])} env-steps/s, vector "
              f"{', '.join(f'{r:.0f}' for r in results['vector'][1])}; median ratio {vec / seq:.2f}x "
              f"(order {' '.join(order)}; load average {os.getloadavg()[0]:.2f})", flush=True)


if __name__ == "__main__":
    main()
