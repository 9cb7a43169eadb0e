"""ltdt_jax against the PyTorch reference, side by side on the same work (issue 9).

    python benchmarks/compare.py --quick                 # smoke check of every section, small sizes
    python benchmarks/compare.py                         # the issue's table (a quiet machine: ~30 min)
    python benchmarks/compare.py --presets homegrid --sections train,loop --reps 7 --json out.json

Both frameworks run in this process, alternating within every repetition (jax, torch, jax, ...),
so a change of machine load hits both; each figure is the median over ``--reps`` repetitions,
after one untimed warm-up, with compile time reported apart. The torch side is
``benchmarks/torch_ltdt.py`` with the same weights (copied from the Flax parameters) and the same
batches, so both compute the same loss. Per paper preset, on synthetic data of its shapes:

  train     train steps/s on one fixed batch (the step alone): fp32, and ltdt_jax with bf16 matrix
            products against torch fp32; forward and forward+backward alone (where time goes);
            FLOP rate from XLA's cost analysis as a fraction of this machine's fp32 peak.
  loop      the training loop, sampling included: ltdt_jax's jitted scan with on-device window
            sampling against the reference's host-side Python sampler + eager step.
  sample    batch sampling alone, batches/s.
  infer     a 500-row inference forward, forwards/s.
  eval      evaluation, model side: E episodes x L steps (default 100 x 50) of an environment with
            free steps, ltdt_jax's batched policy (one call per step for all episodes) against
            the reference's one episode at a time with a batch-1 forward per step.
  e2e       evaluation end to end on the real environment with a teacher (pool H+F, test split):
            ltdt_jax's ``evaluate`` with the embedding cache against the reference re-encoding
            every step's feedback with Sentence-BERT, as the official evaluator does.
  seeds     5 seeds trained together in one jit against 5 sequential runs, seed-steps/s.
  memory    peak memory of training on the largest paper dataset, built synthetically, each in
            its own process (HomeGrid 6,432 trajectories, ALFWorld 10,000, Messenger and
            MetaWorld 20,000), beside what the official per-step layout would need.
  rq1       wall time and peak memory of ``python -m experiments.rq1 --env E --preset smoke``.

On a machine with a GPU the same command runs unchanged: JAX uses the GPU, torch uses CUDA when
its build has it, and the FLOP fraction is of the GPU's fp32 peak.
"""
from __future__ import annotations

import argparse
import contextlib
import dataclasses
import functools
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))  # appended: an installed ltdt_jax keeps precedence

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import optax  # noqa: E402

from benchmarks.train_step import (ENVS, LANG_DIM, PRESETS, block, device_stats, flops_of, load_average,  # noqa: E402
                                   machine_line, machine_peak, matmul_dtypes, median, peak_for_jax,
                                   preset_configs, synthetic_dataset)
from ltdt_jax import model as ltdt_model  # noqa: E402
from ltdt_jax import train_step as T  # noqa: E402
from ltdt_jax.policy import ContextBuffer, ModelPolicy  # noqa: E402

SECTIONS = ("train", "loop", "sample", "infer", "eval", "e2e", "seeds", "memory", "rq1")

# -- measurement plumbing ----------------------------------------------------------------------


def alternate(measures: dict, reps: int, warmups: dict | None = None) -> dict[str, list[float]]:
    """Seconds of each measure per repetition, the measures taking turns, after one untimed
    warm-up of each (``warmups`` gives a cheaper one: compile and caches, not the full work)."""
    for name, fn in measures.items():
        (warmups or {}).get(name, fn)()
    seconds = {name: [] for name in measures}
    for _ in range(reps):
        for name, fn in measures.items():
            seconds[name].append(fn())
    return seconds


def timed(fn):
    def run():
        started = time.perf_counter()
        fn()
        return time.perf_counter() - started

    return run


class Table:
    """Rows of (preset, metric, jax, torch, unit) printed as they come and kept for --json."""

    def __init__(self):
        self.rows: list[dict] = []

    def add(self, preset, metric, jax_value, torch_value, unit, note="", **extra):
        ratio = jax_value / torch_value if jax_value and torch_value else None
        row = {"preset": preset, "metric": metric, "ltdt_jax": jax_value, "torch": torch_value, "unit": unit,
               "ratio": ratio, "note": note, **extra}
        self.rows.append(row)
        print(f"  {metric:<38} {fmt(jax_value):>10} {fmt(torch_value):>10} {unit:<14} "
              f"{'' if ratio is None else f'{ratio:6.2f}x':>7}  {note}", flush=True)
        return row

    def note(self, preset, metric, text):
        self.rows.append({"preset": preset, "metric": metric, "note": text})
        print(f"  {metric:<38} {text}", flush=True)

    def markdown(self) -> str:
        lines = ["| preset | measure | ltdt_jax | PyTorch reference | unit | ratio | note |",
                 "|---|---|---:|---:|---|---:|---|"]
        for r in self.rows:
            ratio = f"{r['ratio']:.2f}x" if r.get("ratio") else ""
            lines.append(f"| {r['preset']} | {r['metric']} | {fmt(r.get('ltdt_jax'))} | {fmt(r.get('torch'))} | "
                         f"{r.get('unit', '')} | {ratio} | {r.get('note', '')} |")
        return "\n".join(lines)


def fmt(x) -> str:
    if x is None:
        return "-"
    if isinstance(x, str):
        return x
    return f"{x:,.0f}" if abs(x) >= 1000 else f"{x:.3g}"


def failure(err: BaseException) -> str:
    return f"FAILED: {type(err).__name__}: {' '.join(str(err).split())[:240]}"


# -- the frameworks' pieces --------------------------------------------------------------------

class Setup:
    """One preset's configs, data, weights and batches, shared by the sections."""

    def __init__(self, preset: str, args, torch_device: str):
        import torch

        from benchmarks import torch_ltdt as R

        self.preset, self.args, self.torch_device = preset, args, torch_device
        self.env = ENVS[preset]
        overrides = {"batch_size": args.batch_size} if args.batch_size else {}
        # model_overrides: only accelerator.py's arguments have it (its --dry-run shrinks the model).
        self.model_cfg, self.train_cfg = preset_configs(preset, "float32", getattr(args, "model_overrides", None),
                                                        steps_per_call=args.steps, **overrides)
        self.dataset, self.atlas = synthetic_dataset(preset, args.trajectories)
        self.data = T.to_device(self.dataset, self.train_cfg.return_scale)
        self.stats = device_stats(self.dataset, self.atlas)
        self.params = ltdt_model.init_params(jax.random.key(0), self.model_cfg)
        B, K = self.train_cfg.batch_size, self.model_cfg.context_len
        self.batch = T.sample_windows(self.data, jax.random.key(1), B, K, self.model_cfg.obs_text)
        image_shape = self.stats["mean"].shape if self.model_cfg.state_encoder == "tiles" else None
        self.torch_model = R.TorchLTDT(self.model_cfg, image_shape=image_shape).to(torch_device)
        R.load_flax_params(self.torch_model, self.params)
        self.torch_stats = R.torch_stats({k: np.asarray(v) for k, v in self.stats.items()}, torch_device)
        self.torch_batch = R.torch_batch(self.batch, torch_device)
        self.R, self.torch = R, torch

    def reset_torch(self):
        """The torch model back to the Flax weights (a train section moves it)."""
        self.R.load_flax_params(self.torch_model, self.params)
        self.torch_model.to(self.torch_device)

    def sync(self):
        if self.torch_device.startswith("cuda"):
            self.torch.cuda.synchronize()

    def fresh_jax_state(self, cfg=None):
        cfg = cfg or self.model_cfg
        return T.init_train_state(jax.random.key(0), cfg, self.train_cfg, params=jax.tree_util.tree_map(jnp.copy, self.params))

    def fresh_torch_optimizer(self):
        return self.R.make_optimizer(self.torch_model, self.train_cfg)


@functools.lru_cache(maxsize=None)
def fixed_batch_chunk(model_cfg, train_cfg, num_steps: int):
    """jit(scan of ``num_steps`` train steps on one given batch): the step without sampling,
    the same loss, gradient and optimiser as ``ltdt_jax.train_step.train_step``."""
    optimizer = T.make_optimizer(train_cfg)

    def chunk(state, batch, stats, key):
        def body(state, _):
            dropout_key = jax.random.fold_in(key, state["step"])

            def loss_fn(params):
                outputs = ltdt_model.apply(params, model_cfg, batch, stats, train=True, dropout_key=dropout_key)
                return ltdt_model.action_loss(model_cfg, outputs, batch)

            loss, grads = jax.value_and_grad(loss_fn)(state["params"])
            updates, opt_state = optimizer.update(grads, state["opt_state"], state["params"])
            params = optax.apply_updates(state["params"], updates)
            return {"step": state["step"] + 1, "params": params, "opt_state": opt_state}, loss

        return jax.lax.scan(body, state, None, length=num_steps)

    return jax.jit(chunk, donate_argnums=(0,))


def compile_timed(jitted, *args):
    started = time.perf_counter()
    compiled = jitted.lower(*args).compile()
    return compiled, time.perf_counter() - started


# -- sections ----------------------------------------------------------------------------------

def section_train(s: Setup, table: Table, peak: dict):
    args, n = s.args, s.args.steps
    s.reset_torch()
    key = jax.random.key(2)
    results = {}
    fp32_flops = None
    for dtype in args.dtypes:
        cfg = s.model_cfg if dtype == "float32" else dataclasses.replace(s.model_cfg, compute_dtype=dtype)
        jit_chunk = fixed_batch_chunk(cfg, s.train_cfg, n)
        compiled, compile_s = compile_timed(jit_chunk, s.fresh_jax_state(cfg), s.batch, s.stats, key)
        one_step, _ = compile_timed(fixed_batch_chunk(cfg, s.train_cfg, 1), s.fresh_jax_state(cfg), s.batch, s.stats, key)
        flops = flops_of(one_step)
        if dtype == "float32":
            fp32_flops = flops
        holder = {"state": s.fresh_jax_state(cfg)}

        def jax_run(compiled=compiled, holder=holder):
            holder["state"], loss = block(compiled(holder["state"], s.batch, s.stats, key))

        optimizer, scheduler = s.fresh_torch_optimizer()

        def torch_run():
            for _ in range(n):
                loss = s.R.train_step(s.torch_model, optimizer, scheduler, s.torch_batch, s.torch_stats, s.train_cfg)
            loss.item()  # one synchronisation per repetition, as the official loop's logging does
            s.sync()

        secs = alternate({"jax": timed(jax_run), "torch": timed(torch_run)}, args.reps)
        jax_rate, torch_rate = n / median(secs["jax"]), n / median(secs["torch"])
        results[dtype] = (jax_rate, torch_rate)
        label = "train step, fixed batch" + ("" if dtype == "float32" else f" (jax {dtype})")
        table.add(s.preset, label, jax_rate, torch_rate, "steps/s", f"jax compile {compile_s:.1f} s",
                  compile_s=compile_s, gflop_per_step=flops / 1e9, matmuls=matmul_dtypes(compiled), dtype=dtype)
        if dtype != "float32":
            print(f"  {'':<38} matrix products XLA emitted for {dtype}: {matmul_dtypes(compiled)}", flush=True)
    if fp32_flops and "float32" in results:
        peak_flops, what = peak_for_jax(peak)
        jr, tr = results["float32"]
        if peak_flops:
            table.add(s.preset, "train step FLOP rate (fp32)", fp32_flops * jr / 1e9, fp32_flops * tr / 1e9, "GFLOP/s",
                      f"{fp32_flops / 1e9:.1f} GFLOP/step (XLA cost analysis); {100 * fp32_flops * jr / peak_flops:.1f}% vs "
                      f"{100 * fp32_flops * tr / peak_flops:.1f}% of {what}; of one core: "
                      f"{100 * fp32_flops * jr / peak['fp32_peak_per_core']:.0f}% vs {100 * fp32_flops * tr / peak['fp32_peak_per_core']:.0f}%")
    if args.breakdown:
        section_breakdown(s, table)


def section_breakdown(s: Setup, table: Table):
    """Forward (train mode, loss) and forward + backward (gradients), no optimiser, per call."""
    cfg, n = s.model_cfg, s.args.steps
    key = jax.random.key(3)

    def loss_fn(params, batch, key):
        out = ltdt_model.apply(params, cfg, batch, s.stats, train=True, dropout_key=key)
        return ltdt_model.action_loss(cfg, out, batch)

    forward = jax.jit(loss_fn)
    backward = jax.jit(jax.grad(loss_fn))
    torch_model, R = s.torch_model, s.R

    def torch_forward():
        torch_model.train()
        with s.torch.no_grad():
            for _ in range(n):
                loss = R.action_loss(cfg, torch_model(s.torch_batch, s.torch_stats), s.torch_batch)
        loss.item()

    def torch_backward():
        torch_model.train()
        for _ in range(n):
            torch_model.zero_grad(set_to_none=True)
            R.action_loss(cfg, torch_model(s.torch_batch, s.torch_stats), s.torch_batch).backward()
        s.sync()

    def jax_loop(fn):
        def run():
            out = None
            for i in range(n):
                out = fn(s.params, s.batch, jax.random.fold_in(key, i))
            block(out)
        return run

    for label, jfn, tfn in (("  forward only (train mode)", jax_loop(forward), torch_forward),
                            ("  forward + backward", jax_loop(backward), torch_backward)):
        secs = alternate({"jax": timed(jfn), "torch": timed(tfn)}, s.args.reps)
        table.add(s.preset, label, 1e3 * median(secs["jax"]) / n, 1e3 * median(secs["torch"]) / n, "ms/call",
                  "lower is faster: ratio < 1 means jax is faster")


def section_loop(s: Setup, table: Table):
    n = s.args.steps
    seed = jnp.asarray(0, jnp.int32)
    jit_chunk = T.train_chunk_fn(s.model_cfg, s.train_cfg, n, over_seeds="single")
    compiled, compile_s = compile_timed(jit_chunk, s.fresh_jax_state(), s.data, s.stats, seed)
    holder = {"state": s.fresh_jax_state()}

    def jax_run():
        holder["state"], metrics = block(compiled(holder["state"], s.data, s.stats, seed))

    sampler = s.R.ReferenceSampler(s.dataset, s.model_cfg.context_len, s.train_cfg.return_scale, seed=0,
                                   device=s.torch_device)
    optimizer, scheduler = s.fresh_torch_optimizer()

    def torch_run():
        for _ in range(n):
            batch = sampler.sample(s.train_cfg.batch_size)
            loss = s.R.train_step(s.torch_model, optimizer, scheduler, batch, s.torch_stats, s.train_cfg)
        loss.item()
        s.sync()

    secs = alternate({"jax": timed(jax_run), "torch": timed(torch_run)}, s.args.reps)
    table.add(s.preset, "training loop (sampling + step)", n / median(secs["jax"]), n / median(secs["torch"]),
              "steps/s", f"jax compile {compile_s:.1f} s", compile_s=compile_s)


def section_sample(s: Setup, table: Table):
    n = s.args.sample_batches
    B, K, obs_text = s.train_cfg.batch_size, s.model_cfg.context_len, s.model_cfg.obs_text
    sample = jax.jit(functools.partial(T.sample_windows, batch_size=B, context_len=K, obs_text=obs_text))
    keys = [jax.random.key(i) for i in range(n)]
    block(sample(s.data, keys[0]))

    def jax_run():
        out = None
        for k in keys:
            out = sample(s.data, k)
        block(out)

    sampler = s.R.ReferenceSampler(s.dataset, K, s.train_cfg.return_scale, seed=0, device=s.torch_device)

    def torch_run():
        for _ in range(n):
            sampler.sample(B)
        s.sync()

    secs = alternate({"jax": timed(jax_run), "torch": timed(torch_run)}, s.args.reps)
    table.add(s.preset, f"batch sampling (B={B})", n / median(secs["jax"]), n / median(secs["torch"]), "batches/s")


def section_infer(s: Setup, table: Table):
    s.reset_torch()
    n, rows = s.args.infer_calls, s.args.infer_rows
    cfg = s.model_cfg
    batch = T.sample_windows(s.data, jax.random.key(4), rows, cfg.context_len, cfg.obs_text)
    forward = jax.jit(lambda p, b: ltdt_model.apply(p, cfg, b, s.stats, train=False))
    started = time.perf_counter()
    block(forward(s.params, batch))
    compile_s = time.perf_counter() - started
    tb = s.R.torch_batch(batch, s.torch_device)

    def jax_run():
        out = None
        for _ in range(n):
            out = forward(s.params, batch)
        block(out)

    def torch_run():
        s.torch_model.eval()
        with s.torch.no_grad():
            for _ in range(n):
                out = s.torch_model(tb, s.torch_stats)
        s.sync()

    secs = alternate({"jax": timed(jax_run), "torch": timed(torch_run)}, s.args.reps)
    table.add(s.preset, f"inference forward ({rows} rows)", n / median(secs["jax"]), n / median(secs["torch"]),
              "forwards/s", f"jax compile (first call) {compile_s:.1f} s")


class SyntheticEnv:
    """An environment of a preset's observation shapes whose steps cost nothing: random states,
    no reward, no end; the protocol's info keys with no feedback. It isolates the policy side."""

    def __init__(self, preset: str):
        self.shapes = ENVS[preset]
        self.rng = np.random.default_rng(0)

    def _obs(self):
        e = self.shapes
        if e.num_tiles:
            return self.rng.integers(0, e.num_tiles, e.state_shape).astype(np.uint8)
        return self.rng.standard_normal(e.state_shape).astype(np.float32)

    def _info(self):
        return {"task": "synthetic task", "expert_action": 0, "hindsight": None, "foresight": None,
                "success": False, "expert_length": None, "observation_text": ""}

    def reset(self, seed=None):
        self.rng = np.random.default_rng(seed)
        return self._obs(), self._info()

    def step(self, action):
        return self._obs(), 0.0, False, False, self._info()


def batched_rollout(policy, envs, steps: int, context_len: int, lang_dim: int, obs_text: bool) -> int:
    """``ltdt_jax.evaluate.evaluate``'s loop without the registry, the teacher and the metrics:
    its K-step context buffer and one policy call per step for all environments (``envs`` holds
    the policy's agents one after another, E each, as the evaluator's slots)."""
    B, D = len(envs), lang_dim
    resets = [env.reset(seed=i) for i, env in enumerate(envs)]
    obs, infos = [o for o, _ in resets], [i for _, i in resets]
    A = len(policy.cfg.action_heads)
    buffer = ContextBuffer(B, context_len, obs[0], D, A, obs_text=obs_text)
    task, lang, text = np.zeros((B, D), np.float32), np.zeros((B, D), np.float32), np.zeros((B, D), np.float32)
    for t in range(steps):
        buffer.push(np.stack([np.asarray(o) for o in obs]), np.full(B, 1.5, np.float32), lang, t,
                    text if obs_text else None)
        actions = np.asarray(policy(buffer.context(task, policy.num_agents), infos)).reshape(B, A)
        buffer.record_actions(actions)
        for b, env in enumerate(envs):
            obs[b], _, _, _, infos[b] = env.step(actions[b] if A > 1 else int(actions[b, 0]))
    return B * steps


def stacked(params):
    return jax.tree_util.tree_map(lambda x: x[None], params)


def section_eval(s: Setup, table: Table):
    s.reset_torch()
    E, L, cfg = s.args.eval_episodes, s.args.eval_steps, s.model_cfg
    policy = ModelPolicy(cfg, stacked(s.params), {k: np.asarray(v) for k, v in s.stats.items()})
    started = time.perf_counter()
    batched_rollout(policy, [SyntheticEnv(s.preset) for _ in range(E)], 1, cfg.context_len, LANG_DIM, cfg.obs_text)
    compile_s = time.perf_counter() - started  # the first step: compile and one call
    zeros = np.zeros(LANG_DIM, np.float32)

    def jax_run(steps=L):
        batched_rollout(policy, [SyntheticEnv(s.preset) for _ in range(E)], steps, cfg.context_len, LANG_DIM, cfg.obs_text)

    def torch_run(episodes=E):
        s.R.evaluate_reference(lambda: SyntheticEnv(s.preset), range(episodes), s.torch_model, s.torch_stats,
                               encode=lambda text: zeros, target_return=1.5, return_scale=1.0, max_steps=L,
                               observation_text=cfg.obs_text, device=s.torch_device)

    secs = alternate({"jax": timed(jax_run), "torch": timed(torch_run)}, s.args.eval_reps,
                     warmups={"jax": lambda: jax_run(2), "torch": lambda: torch_run(1)})
    table.add(s.preset, f"eval, model side ({E} ep x {L} steps)", E * L / median(secs["jax"]), E * L / median(secs["torch"]),
              "env-steps/s", f"free env; jax compile {compile_s:.1f} s")


def section_e2e(s: Setup, table: Table):
    from envs.registry import get_spec
    from ltdt_jax.embedding import SentenceEncoder
    from ltdt_jax.evaluate import evaluate
    from ltdt_jax.teachers import make_teacher

    s.reset_torch()
    E, L, cfg = s.args.e2e_episodes, s.args.e2e_steps, s.model_cfg
    spec = get_spec(s.preset)
    env_kwargs = dict(spec.tasks["rq1"].env_kwargs)
    spec.make_env(**env_kwargs).reset(seed=0)  # fails here, with its own message, if the env cannot run
    stats_np = {k: np.asarray(v) for k, v in s.stats.items()}
    torch_stats = s.torch_stats
    if s.env.num_tiles:  # the real sprites: the model's weights do not depend on the atlas size
        from envs.homegrid.render import sprite_atlas

        stats_np["atlas"] = sprite_atlas()
        torch_stats = dict(torch_stats, atlas=s.torch.as_tensor(stats_np["atlas"], device=s.torch_device))
    cache = Path(s.args.workdir) / "embeddings.sqlite"
    encoder = SentenceEncoder(cache_path=cache)
    sbert = encoder.model
    policy = ModelPolicy(cfg, stacked(s.params), stats_np)
    counts = {}

    def jax_run(E=E):
        report = evaluate(s.preset, policy, list(range(E)), encoder,
                          teacher=make_teacher("aligned", spec, setting="pool_hf"), env_kwargs=env_kwargs,
                          target_return=spec.target_return, return_scale=spec.return_scale,
                          context_len=cfg.context_len, max_steps=L, progress=False)
        counts["jax"] = sum(e["length"] for e in report.episodes)

    def torch_run(E=E):
        out = s.R.evaluate_reference(lambda: spec.make_env(**env_kwargs), range(E), s.torch_model, torch_stats,
                                     encode=lambda text: sbert.encode([text], show_progress_bar=False)[0],
                                     target_return=spec.target_return, return_scale=spec.return_scale, max_steps=L,
                                     teacher=make_teacher("aligned", spec, setting="pool_hf"),
                                     observation_text=spec.observation_text, device=s.torch_device)
        counts["torch"], counts["torch_encode_s"], counts["torch_model_s"] = out["env_steps"], out["encode_seconds"], out["model_seconds"]

    # Warm-up: the policy's compile, the model load, and the cache filled with the episodes'
    # sentences as earlier runs would have left it (the reference has no cache to fill).
    cold = timed(jax_run)()  # an empty cache: every distinct sentence goes through the encoder once
    secs = alternate({"jax": timed(jax_run), "torch": timed(torch_run)}, s.args.eval_reps,
                     warmups={"jax": lambda: None, "torch": lambda: torch_run(1)})
    jax_rate, torch_rate = counts["jax"] / median(secs["jax"]), counts["torch"] / median(secs["torch"])
    share = counts["torch_encode_s"] / max(secs["torch"][-1], 1e-9)
    table.add(s.preset, f"eval, end to end ({E} ep x <={L} steps)", jax_rate, torch_rate, "env-steps/s",
              f"real env, pool H+F teacher; reference re-encodes with SBERT each step ({100 * share:.0f}% of its time); "
              f"env steps {counts['jax']} vs {counts['torch']}; jax with a cold cache "
              f"{counts['jax'] / cold:.0f} env-steps/s ({encoder.model_sentences} sentences encoded)",
              cold_cache_rate=counts["jax"] / cold)


def section_seeds(s: Setup, table: Table):
    """S seeds in one jit, both ways (vmap; lax.map, which ``train`` uses on CPU), against S
    separate runs of the single-seed chunk, one after another."""
    n, S = s.args.seed_steps, s.args.num_seeds
    train_cfg = s.train_cfg
    seeds = jnp.arange(S, dtype=jnp.int32)
    init = jax.jit(jax.vmap(lambda k: T.init_train_state(jax.random.key(k), s.model_cfg, train_cfg)))
    fns, compile_s = {}, {}
    modes = s.args.seed_modes
    for mode in modes:
        fns[mode], compile_s[mode] = compile_timed(T.train_chunk_fn(s.model_cfg, train_cfg, n, mode), init(seeds),
                                                   s.data, s.stats, seeds)
    single_state = T.init_train_state(jax.random.key(0), s.model_cfg, train_cfg)
    single, compile_s["single"] = compile_timed(T.train_chunk_fn(s.model_cfg, train_cfg, n, "single"), single_state,
                                                s.data, s.stats, seeds[0])
    holder = {**{mode: init(seeds) for mode in modes},
              "single": [T.init_train_state(jax.random.key(int(k)), s.model_cfg, train_cfg) for k in range(S)]}

    def stacked_run(mode):
        def run():
            holder[mode], _ = block(fns[mode](holder[mode], s.data, s.stats, seeds))
        return run

    def sequential_run():
        for i in range(S):
            holder["single"][i], _ = block(single(holder["single"][i], s.data, s.stats, seeds[i]))

    secs = alternate({**{mode: timed(stacked_run(mode)) for mode in modes}, "single": timed(sequential_run)},
                     s.args.reps)
    rate = {k: S * n / median(v) for k, v in secs.items()}
    auto = "sequence" if T.seeds_in_sequence() else "vmap"
    for mode, label in (("vmap", "vmap"), ("sequence", "lax.map")):
        if mode not in modes:
            continue
        row = table.add(s.preset, f"{S} seeds: one jit ({label}) vs {S} sequential runs", rate[mode], rate["single"],
                        "seed-steps/s", f"both ltdt_jax; compile {compile_s[mode]:.1f} s vs {compile_s['single']:.1f} s"
                        + ("; what train() uses here" if mode == auto else ""))
        row["columns"] = (f"one jit ({label})", "sequential")


# -- memory, in child processes ----------------------------------------------------------------

def reference_layout_bytes(preset: str, num_trajectories: int) -> int:
    """Bytes the official per-step layout needs for the same data: images (HomeGrid: 96x96x3 uint8
    per step), per-step float32 feedback embeddings (768-d TinyBERT in the official datasets) and
    the other per-step fields, at the same mean length as the synthetic data."""
    e = ENVS[preset]
    steps = num_trajectories * (e.max_length // 5 + e.max_length) / 2
    state = 96 * 96 * 3 if e.num_tiles else 4 * int(np.prod(e.state_shape))
    per_step = state + 768 * 4 * (2 if e.obs_text else 1) + 4 * (len(e.action_heads) + 3)
    return int(steps * per_step)


def memory_child(preset: str, num_trajectories: int, steps: int) -> None:
    """Runs in its own process: build the dataset, put it on the device, train ``steps`` steps;
    print the sizes as JSON (the parent reads this process's peak RSS from wait4)."""
    import resource

    model_cfg, train_cfg = preset_configs(preset, "float32", steps_per_call=steps)
    dataset, atlas = synthetic_dataset(preset, num_trajectories, num_sentences=10_000)
    host = sum(a.nbytes for a in dataset.arrays().values())
    data = T.to_device(dataset, train_cfg.return_scale)
    stats = device_stats(dataset, atlas)
    state = T.init_train_state(jax.random.key(0), model_cfg, train_cfg)
    seed = jnp.asarray(0, jnp.int32)
    state, metrics = block(T.train_chunk_fn(model_cfg, train_cfg, steps, over_seeds="single")(state, data, stats, seed))
    device_bytes = sum(x.nbytes for x in jax.tree_util.tree_leaves(data))
    out = {"dataset_host_bytes": host, "dataset_device_bytes": device_bytes,
           "self_maxrss_bytes": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024,
           "loss": float(np.asarray(metrics["loss"])[-1])}
    dev = jax.devices()[0]
    if dev.platform != "cpu" and hasattr(dev, "memory_stats"):
        out["device_peak_bytes"] = (dev.memory_stats() or {}).get("peak_bytes_in_use")
    print("MEMORY" + json.dumps(out), flush=True)


# A small process between this one and the measured command: a child's peak RSS counts the
# memory of the process it was forked from (Linux keeps the pre-exec high-water mark), so the
# measured command is forked from this small wrapper, not from the benchmark's large process.
_WRAPPER = """
import resource, subprocess, sys
code = subprocess.call(sys.argv[1:])
print("RUSAGE_MAXRSS_KB", resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, file=sys.stderr)
sys.exit(code)
"""


def run_measured(cmd: list[str], timeout: float, env=None, cwd=None) -> tuple[int, float, int, str, str]:
    """(return code, wall seconds, peak RSS bytes, stdout, stderr) of a command."""
    started = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-c", _WRAPPER, *cmd], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            env=env, cwd=cwd, text=True, start_new_session=True)
    try:
        out, err = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, 9)  # the wrapper and the command: this session holds only them
        out, err = proc.communicate()
        err += f"\ntimed out after {timeout:.0f} s"
    wall = time.perf_counter() - started
    rss = 0
    for line in err.splitlines():
        if line.startswith("RUSAGE_MAXRSS_KB"):
            rss = int(line.split()[1]) * 1024
    return proc.returncode, wall, rss, out, err


def section_memory(preset: str, args, table: Table):
    n = args.memory_trajectories or ENVS[preset].paper_trajectories
    cmd = [sys.executable, str(Path(__file__).resolve()), "--memory-child", preset, "--memory-child-trajectories",
           str(n), "--memory-child-steps", str(args.memory_steps)]
    rc, wall, rss, out, err = run_measured(cmd, timeout=args.memory_timeout)
    if rc != 0:
        table.note(preset, f"memory, {n:,} trajectories", f"FAILED (rc {rc}): {' '.join(err.split())[-240:]}")
        return
    info = json.loads(next(l for l in out.splitlines() if l.startswith("MEMORY"))[len("MEMORY"):])
    ref = reference_layout_bytes(preset, n)
    note = (f"dataset {info['dataset_host_bytes'] / 2**20:,.0f} MiB on the host, {info['dataset_device_bytes'] / 2**20:,.0f} MiB "
            f"on the device; the official per-step layout would hold {ref / 2**30:.1f} GiB; {wall:.0f} s wall")
    if info.get("device_peak_bytes"):
        note += f"; device peak {info['device_peak_bytes'] / 2**30:.2f} GiB"
    table.add(preset, f"peak memory, training on {n:,} trajectories", rss / 2**30, None, "GiB (RSS)", note)


def section_rq1(preset: str, args, table: Table):
    root = Path(__file__).resolve().parents[1]
    if not (root / "experiments" / "rq1.py").exists():
        table.note(preset, "rq1 --preset smoke", "not measured: experiments/rq1.py does not exist yet")
        return
    run_dir = Path(args.workdir) / f"rq1-{preset}"
    cmd = [sys.executable, "-m", "experiments.rq1", "--env", preset, "--preset", "smoke", "--run-dir", str(run_dir),
           "--no-progress"]
    # A cache of its own: the user's embedding cache is left alone, and the run starts cold.
    env = dict(os.environ, LTDT_CACHE_DIR=str(Path(args.workdir) / "rq1-cache"))
    rc, wall, rss, out, err = run_measured(cmd, timeout=args.rq1_timeout, env=env, cwd=root)
    if rc != 0:
        table.note(preset, "rq1 --preset smoke", f"FAILED (rc {rc}, {wall:.0f} s): {' '.join(err.split())[-240:]}")
        return
    table.add(preset, "rq1 --preset smoke, wall time", wall, None, "s", f"peak RSS {rss / 2**30:.2f} GiB; "
              f"`python -m experiments.rq1 --env {preset} --preset smoke`", peak_rss_bytes=rss)


# -- main --------------------------------------------------------------------------------------

def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--presets", default=",".join(PRESETS), help="comma-separated, from " + ", ".join(PRESETS))
    p.add_argument("--sections", default=",".join(SECTIONS), help="comma-separated, from " + ", ".join(SECTIONS))
    p.add_argument("--reps", type=int, default=5, help="timed repetitions of each measure (the median is shown)")
    p.add_argument("--steps", type=int, default=10,
                   help="train steps per repetition (train, loop); ltdt_jax runs them as one jitted chunk, and each "
                        "call page-faults in a fresh temporary buffer, so few steps per call undercount it against "
                        "training, which runs 100-250 per call (benchmarks/README.md part J)")
    p.add_argument("--dtypes", default="float32,bfloat16", help="ltdt_jax compute dtypes of the train section")
    p.add_argument("--no-breakdown", dest="breakdown", action="store_false", help="skip forward / backward alone")
    p.add_argument("--trajectories", type=int, default=500, help="synthetic trajectories for the speed sections")
    p.add_argument("--batch-size", type=int, default=0, help="0: the preset's (64 or 128)")
    p.add_argument("--sample-batches", type=int, default=50)
    p.add_argument("--infer-rows", type=int, default=500)
    p.add_argument("--infer-calls", type=int, default=10)
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument("--eval-steps", type=int, default=50)
    p.add_argument("--eval-reps", type=int, default=3, help="repetitions of the evaluation sections")
    p.add_argument("--e2e-episodes", type=int, default=100)
    p.add_argument("--e2e-steps", type=int, default=50)
    p.add_argument("--num-seeds", type=int, default=5)
    p.add_argument("--seed-steps", type=int, default=5, help="train steps per seed per repetition (seeds)")
    p.add_argument("--seed-modes", default="vmap,sequence",
                   help="ways of stacking seeds in one jit to time (seeds): vmap and/or sequence (lax.map)")
    p.add_argument("--memory-trajectories", type=int, default=0, help="0: the paper's largest dataset size")
    p.add_argument("--memory-steps", type=int, default=2)
    p.add_argument("--memory-timeout", type=float, default=1800)
    p.add_argument("--rq1-timeout", type=float, default=3600)
    p.add_argument("--torch-threads", type=int, default=0, help="0: one per usable core (XLA uses them all too)")
    p.add_argument("--torch-device", default="auto", help="auto (cuda when available), cpu or cuda")
    p.add_argument("--fma-units", type=int, default=None, help="FMA units per core for the peak (default 2 with AVX-512)")
    p.add_argument("--prng", default=None, help="jax_default_prng_impl for ltdt_jax, e.g. unsafe_rbg")
    p.add_argument("--quick", action="store_true", help="every section at small sizes (rq1 only if named)")
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--markdown", type=Path, default=None, help="write the table as markdown here")
    p.add_argument("--workdir", default=None, help="scratch folder (default: a temporary one)")
    p.add_argument("--memory-child", default=None, help=argparse.SUPPRESS)
    p.add_argument("--memory-child-trajectories", type=int, default=0, help=argparse.SUPPRESS)
    p.add_argument("--memory-child-steps", type=int, default=2, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    given = set(a.split("=")[0] for a in (argv if argv is not None else sys.argv[1:]))
    if args.quick:
        small = {"reps": 1, "steps": 2, "batch_size": 8, "trajectories": 60, "sample_batches": 5, "infer_rows": 32, "infer_calls": 2,
                 "eval_episodes": 8, "eval_steps": 6, "eval_reps": 1, "e2e_episodes": 3, "e2e_steps": 5,
                 "seed_steps": 1, "memory_trajectories": 300, "memory_steps": 1}
        for k, v in small.items():
            if f"--{k.replace('_', '-')}" not in given:
                setattr(args, k, v)
        if "--sections" not in given:
            args.sections = ",".join(x for x in SECTIONS if x != "rq1")
    args.presets = [x for x in args.presets.split(",") if x]
    args.sections = [x for x in args.sections.split(",") if x]
    args.dtypes = [x for x in args.dtypes.split(",") if x]
    args.seed_modes = [x for x in args.seed_modes.split(",") if x]
    for x in args.seed_modes:
        if x not in ("vmap", "sequence"):
            p.error(f"--seed-modes: unknown mode {x!r}; choose vmap or sequence")
    for x in args.presets:
        if x not in PRESETS:
            p.error(f"--presets: unknown preset {x!r}; choose from {', '.join(PRESETS)}")
    for x in args.sections:
        if x not in SECTIONS:
            p.error(f"--sections: unknown section {x!r}; choose from {', '.join(SECTIONS)}")
    for x in args.dtypes:
        if x not in ("float32", "bfloat16"):
            p.error(f"--dtypes: unknown dtype {x!r}; choose float32 or bfloat16")
    return args


def main(argv=None) -> None:
    args = parse(argv)
    if args.prng:
        jax.config.update("jax_default_prng_impl", args.prng)
    if args.memory_child:
        memory_child(args.memory_child, args.memory_child_trajectories, args.memory_child_steps)
        return
    import torch

    peak = machine_peak(args.fma_units)
    threads = args.torch_threads or peak["usable_cores"]
    torch.set_num_threads(threads)
    torch_device = ("cuda" if torch.cuda.is_available() else "cpu") if args.torch_device == "auto" else args.torch_device
    os.environ.setdefault("HF_HUB_OFFLINE", "1")
    started = time.perf_counter()
    print(machine_line(peak), flush=True)
    print(f"torch {torch.__version__} on {torch_device}, {torch.get_num_threads()} threads; "
          f"jax PRNG {jax.config.jax_default_prng_impl}", flush=True)
    print(f"command: python benchmarks/compare.py {' '.join(argv if argv is not None else sys.argv[1:])}", flush=True)
    table = Table()
    with contextlib.ExitStack() as stack:
        if args.workdir is None:
            args.workdir = stack.enter_context(tempfile.TemporaryDirectory(prefix="ltdt-compare-"))
        per_setup = [x for x in args.sections if x in ("train", "loop", "sample", "infer", "eval", "e2e", "seeds")]
        for preset in args.presets:
            print(f"\n{preset}: {'measure':<38} {'ltdt_jax':>10} {'torch':>10} {'unit':<14} {'ratio':>7}", flush=True)
            if per_setup:
                try:
                    setup = Setup(preset, args, torch_device)
                except Exception as err:  # noqa: BLE001 - report and go on with the next preset
                    table.note(preset, "setup", failure(err))
                    setup = None
                for name in per_setup if setup is not None else ():
                    try:
                        fn = globals()[f"section_{name}"]
                        fn(setup, table, peak) if name == "train" else fn(setup, table)
                    except Exception as err:  # noqa: BLE001
                        table.note(preset, name, failure(err))
            for name in ("memory", "rq1"):
                if name in args.sections:
                    try:
                        globals()[f"section_{name}"](preset, args, table)
                    except Exception as err:  # noqa: BLE001
                        table.note(preset, name, failure(err))
    print(f"\nload average at the end: {load_average()}; total {time.perf_counter() - started:.0f} s", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"machine": peak, "torch_device": torch_device, "torch_threads": threads,
                                         "args": {k: str(v) for k, v in vars(args).items()}, "rows": table.rows},
                                        indent=1, default=str))
    if args.markdown:
        args.markdown.write_text(table.markdown() + "\n")


if __name__ == "__main__":
    main()
