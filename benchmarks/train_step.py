"""Steady-state train steps/s of ltdt_jax at each paper preset, on synthetic data (issue 2).

    python benchmarks/train_step.py                       # all four presets, fp32 and bf16
    python benchmarks/train_step.py --quick               # a smoke check, well under a minute
    python benchmarks/train_step.py --presets homegrid --dtypes float32 --calls 10 --json out.json

For each preset it times the project's own training chunk (``ltdt_jax.train_step.train_chunk_fn``:
``lax.scan`` over ``--steps-per-call`` steps, on-device window sampling included), compiled once
with ``jax.jit(...).lower(...).compile()`` so the compile time is reported apart; the rate is
the median over ``--calls`` calls. FLOPs per step come from XLA's ``cost_analysis()`` of a
one-step chunk, and the FLOP rate is given as a fraction of this machine's fp32 peak (see
``machine_peak``). With ``bfloat16`` it also reports how far the loss and gradient move from
fp32 on the same weights and batch, and what XLA actually emitted: how many matrix products
(dot / convolution) of the compiled step take bf16 operands.

The data are random arrays of each environment's shapes (HomeGrid: 3x3 tile ids rendered
through a 32 px sprite atlas; ALFWorld: 3 flags + a text-observation embedding, 5 heads;
Messenger: 18-d vectors, 5 actions; MetaWorld: 10-d vectors, heads (7, 3)): speed does not
depend on the values. This module also holds the helpers ``benchmarks/compare.py`` shares.
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import os
import platform
import re
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.append(str(ROOT))  # appended: an installed or PYTHONPATH ltdt_jax keeps precedence

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from ltdt_jax import model as ltdt_model  # noqa: E402
from ltdt_jax import train_step as T  # noqa: E402
from ltdt_jax.config import make_configs  # noqa: E402
from ltdt_jax.data import Dataset, tile_image_stats, vector_state_stats  # noqa: E402

PRESETS = ("homegrid", "alfworld", "messenger", "metaworld")
LANG_DIM = 384  # all-MiniLM-L6-v2, the project's default sentence encoder


@dataclasses.dataclass(frozen=True)
class EnvShapes:
    """What an environment fixes about the model and its data (from each ``envs/<name>`` spec)."""

    state_shape: tuple[int, ...]
    state_dtype: str
    action_heads: tuple[int, ...]
    max_timestep: int  # timestep table: the evaluation episode cap
    max_length: int  # longest trajectory in the synthetic data
    obs_text: bool = False
    num_tiles: int = 0  # > 0: tile-id states rendered through an atlas of this many sprites
    paper_trajectories: int = 0  # the largest dataset the paper trains on


ENVS = {
    "homegrid": EnvShapes((3, 3), "uint8", (10,), 100, 100, num_tiles=64, paper_trajectories=6_432),
    # ALFWorld's heads as envs/alfworld/codec.py has them now (verb, object, index, object, index).
    "alfworld": EnvShapes((3,), "float32", (15, 110, 50, 110, 50), 100, 100, obs_text=True,
                          paper_trajectories=10_000),
    "messenger": EnvShapes((18,), "float32", (5,), 50, 50, paper_trajectories=20_000),
    "metaworld": EnvShapes((10,), "float32", (7, 3), 30, 30, paper_trajectories=20_000),
}


def preset_configs(preset: str, compute_dtype: str = "float32", model_overrides=None, **train_overrides):
    """(model_cfg, train_cfg) of a paper preset for its environment's shapes; ``model_overrides``
    change the network (``accelerator.py --dry-run`` shrinks it)."""
    env = ENVS[preset]
    model_overrides = {**(model_overrides or {}), "compute_dtype": compute_dtype}
    if env.obs_text:
        model_overrides["obs_text"] = True
    return make_configs(preset, state_shape=env.state_shape, action_heads=env.action_heads, lang_dim=LANG_DIM,
                        max_timestep=env.max_timestep, model_overrides=model_overrides,
                        train_overrides=train_overrides or None)


def synthetic_dataset(preset: str, num_trajectories: int, num_sentences: int = 2_000, seed: int = 0):
    """(Dataset, atlas or None): random contents of the environment's shapes and dtypes.

    Trajectory lengths are uniform in [max_length / 5, max_length]; every step has a feedback
    sentence id and (ALFWorld) a text-observation id into one table of ``num_sentences`` rows.
    """
    env = ENVS[preset]
    rng = np.random.default_rng(seed)
    N, T_ = num_trajectories, env.max_length
    lengths = rng.integers(max(T_ // 5, 2), T_ + 1, N)
    valid = np.arange(T_)[None] < lengths[:, None]
    if env.num_tiles:
        states = rng.integers(0, env.num_tiles, (N, T_, *env.state_shape), dtype=np.uint8)
        atlas = rng.integers(0, 256, (env.num_tiles, 32, 32, 3), dtype=np.uint8)
        mean, std = tile_image_stats(states, valid, atlas)
    else:
        states = rng.standard_normal((N, T_, *env.state_shape), dtype=np.float32)
        atlas = None
        mean, std = vector_state_stats(states, valid)
    states[~valid] = 0
    actions = np.stack([rng.integers(0, n, (N, T_)) for n in env.action_heads], -1).astype(np.int32)
    actions[~valid] = 0
    rewards = np.where(valid & (rng.random((N, T_)) < 0.05), 1.0, 0.0).astype(np.float32)
    lang_ids = np.where(valid, rng.integers(0, num_sentences, (N, T_)), 0).astype(np.int32)
    dataset = Dataset(
        states=states, actions=actions, rewards=rewards, valid=valid,
        task_ids=rng.integers(0, 8, N).astype(np.int32),
        task_table=rng.standard_normal((8, LANG_DIM), dtype=np.float32),
        lang_ids=lang_ids,
        lang_table=rng.standard_normal((num_sentences, LANG_DIM), dtype=np.float32),
        state_mean=mean, state_std=std,
        sentences=[f"sentence {i}" for i in range(num_sentences)], tasks=[f"task {i}" for i in range(8)],
        meta={"env": preset, "language_setting": "synthetic", "embedding_model": "random"},
        obs_text_ids=np.where(valid, rng.integers(0, num_sentences, (N, T_)), 0).astype(np.int32) if env.obs_text else None,
    )
    return dataset, atlas


def device_stats(dataset: Dataset, atlas) -> dict:
    stats = {"mean": dataset.state_mean, "std": dataset.state_std}
    if atlas is not None:
        stats["atlas"] = atlas
    return {k: jnp.asarray(v) for k, v in stats.items()}


# -- the machine -------------------------------------------------------------------------------

def _lscpu() -> dict[str, str]:
    try:
        text = subprocess.run(["lscpu"], capture_output=True, text=True, check=True).stdout
    except (OSError, subprocess.CalledProcessError):
        return {}
    return {k.strip(): v.strip() for k, v in (line.split(":", 1) for line in text.splitlines() if ":" in line)}


def _cpu_flags() -> set[str]:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("flags"):
                return set(line.split(":", 1)[1].split())
    except OSError:
        pass
    return set()


# Dense peak FLOP/s of the GPUs a benchmark may meet, from NVIDIA's datasheets (the sparsity
# figures halved): fp32 on the vector units, TF32 and bf16 on the tensor cores. Keys are matched
# as substrings of the device name (JAX's device_kind, e.g. "NVIDIA H100 80GB HBM3" for the SXM
# part), so the more specific names come first.
GPU_PEAKS = {
    "H100 PCIe": {"fp32": 51e12, "tf32": 378e12, "bf16": 756e12},
    "H100 NVL": {"fp32": 60e12, "tf32": 417.5e12, "bf16": 835.5e12},
    "H100": {"fp32": 67e12, "tf32": 494.5e12, "bf16": 989.5e12},  # SXM
    "H200 NVL": {"fp32": 60e12, "tf32": 417.5e12, "bf16": 835.5e12},
    "H200": {"fp32": 67e12, "tf32": 494.5e12, "bf16": 989.5e12},  # SXM
    "A100": {"fp32": 19.5e12, "tf32": 156e12, "bf16": 312e12},  # SXM and PCIe alike
    "A6000": {"fp32": 38.7e12, "tf32": 77.4e12, "bf16": 154.8e12},  # RTX A6000, the paper's GPU
    "L4": {"fp32": 30.3e12, "tf32": 60e12, "bf16": 121e12},
}


def gpu_peaks(device_name: str) -> tuple[str, dict[str, float]] | tuple[None, None]:
    """(table key, {"fp32", "tf32", "bf16": FLOP/s}) of a GPU by its name, or (None, None)."""
    key = next((k for k in GPU_PEAKS if k in device_name), None)
    return (key, GPU_PEAKS[key]) if key else (None, None)


def machine_peak(fma_units: int | None = None) -> dict:
    """This machine's fp32 peak FLOP/s, from its core count, clock and vector width.

    Per core: 2 (an FMA is a multiply and an add) x lanes (vector bits / 32) x FMA units x
    clock. The clock is lscpu's max MHz, else the nominal "@ x GHz" of the model name, else
    /proc/cpuinfo's current MHz. The number of FMA units per core is not in /proc/cpuinfo:
    Xeon Scalable parts with AVX-512 have two (Gold 6xxx / Platinum; some Silver and Gold 5xxx
    have one), so 2 is assumed for AVX-512 and AVX2 parts unless ``fma_units`` says otherwise.
    """
    info = _lscpu()
    flags = _cpu_flags()
    model = info.get("Model name", platform.processor())
    cores = int(info.get("CPU(s)", os.cpu_count() or 1))
    threads_per_core = int(info.get("Thread(s) per core", "1") or 1)
    physical = max(cores // threads_per_core, 1)
    ghz, source = None, None
    if info.get("CPU max MHz"):
        ghz, source = float(info["CPU max MHz"]) / 1e3, "lscpu max MHz"
    elif m := re.search(r"@\s*([\d.]+)\s*GHz", model):
        ghz, source = float(m.group(1)), "model name"
    else:
        try:
            mhz = [float(l.split(":")[1]) for l in open("/proc/cpuinfo") if l.startswith("cpu MHz")]
            ghz, source = (max(mhz) / 1e3, "/proc/cpuinfo cpu MHz") if mhz else (None, None)
        except OSError:
            pass
    width = 512 if "avx512f" in flags else 256 if "avx2" in flags or "avx" in flags else 128
    units = fma_units or (2 if width >= 256 else 1)
    per_core = 2 * (width // 32) * units * (ghz or 0) * 1e9
    # The cores this process may run on (taskset / cgroup pinning), at most one per physical core.
    usable = min(physical, len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else physical)
    out = {
        "cpu": model, "physical_cores": physical, "logical_cpus": cores, "usable_cores": usable, "ghz": ghz,
        "clock_source": source, "vector_bits": width, "fma_units_per_core": units, "fma_units_assumed": fma_units is None,
        "fp32_peak_per_core": per_core, "fp32_peak": per_core * usable,
        "amx_bf16": "amx_bf16" in flags, "avx512_bf16": "avx512_bf16" in flags,
    }
    dev = jax.devices()[0]
    out["jax_device"] = f"{dev.platform}:{getattr(dev, 'device_kind', '')}"
    if dev.platform == "gpu":
        kind = getattr(dev, "device_kind", "")
        _, peaks = gpu_peaks(kind)
        out.update(gpu=kind, gpu_fp32_peak=peaks and peaks["fp32"])
    return out


def peak_for_jax(peak: dict) -> tuple[float | None, str]:
    """(FLOP/s the fraction is taken of, what it is) for the device JAX runs on."""
    if peak.get("gpu"):
        return peak.get("gpu_fp32_peak"), f"fp32 peak of one {peak['gpu']}"
    return peak["fp32_peak"] or None, f"fp32 peak of {peak['usable_cores']} core{'s' if peak['usable_cores'] > 1 else ''}"


def load_average() -> str:
    try:
        return " ".join(open("/proc/loadavg").read().split()[:3])
    except OSError:
        return "n/a"


def machine_line(peak: dict) -> str:
    gflop = peak["fp32_peak_per_core"] / 1e9
    parts = [f"{peak['cpu']}, {peak['physical_cores']} cores ({peak['usable_cores']} usable here) @ {peak['ghz']} GHz ({peak['clock_source']}), "
             f"{peak['vector_bits']}-bit vectors x {peak['fma_units_per_core']} FMA units"
             f"{' (assumed)' if peak['fma_units_assumed'] else ''}: fp32 peak {gflop:.0f} GFLOP/s per core, "
             f"{peak['fp32_peak'] / 1e9:.0f} GFLOP/s on the usable cores; AMX-BF16 {'yes' if peak['amx_bf16'] else 'no'}, "
             f"AVX512-BF16 {'yes' if peak['avx512_bf16'] else 'no'}"]
    if peak.get("gpu"):
        parts.append(f"GPU {peak['gpu']} (fp32 peak {peak['gpu_fp32_peak'] and peak['gpu_fp32_peak'] / 1e12} TFLOP/s)")
    parts.append(f"jax {jax.__version__} on {peak['jax_device']}; load average {load_average()}")
    return "; ".join(parts)


# -- XLA introspection -------------------------------------------------------------------------

def flops_of(compiled) -> float:
    """FLOPs XLA's cost analysis counts for one call of a compiled function."""
    cost = compiled.cost_analysis()
    if isinstance(cost, (list, tuple)):  # older jax: one dict per computation
        cost = cost[0] if cost else {}
    return float(cost.get("flops", float("nan"))) if cost else float("nan")


_INSTRUCTION = re.compile(r"^\s*(?:ROOT\s+)?%?([\w.\-]+)\s*=\s*(\w+)\[")
_MATMUL = re.compile(r"\s(dot|convolution)\(([^)]*)\)")


def matmul_dtypes(compiled) -> dict[str, int]:
    """Counts of the dot / convolution instructions of the optimised HLO by operand dtype
    (e.g. {"dot bf16": 40, "dot f32": 2}): what XLA really runs, after any up-casting.

    Operands are printed by name, so each computation's names are mapped to their dtypes.
    """
    counts: dict[str, int] = {}
    types: dict[str, str] = {}
    for line in compiled.as_text().splitlines():
        if line.rstrip().endswith("{") and "=" not in line.split("{")[0].split("(")[0]:
            types = {}  # a new computation: its own names
        m = _INSTRUCTION.match(line)
        if m:
            types[m.group(1)] = m.group(2)
        mm = _MATMUL.search(line)
        if m and mm:
            operands = [o.strip().lstrip("%").split()[-1].lstrip("%") for o in mm.group(2).split(",")[:2]]
            dtypes = sorted({types.get(o, "?") for o in operands})
            key = f"{mm.group(1)} {'/'.join(dtypes)}->{m.group(2)}"
            counts[key] = counts.get(key, 0) + 1
    return dict(sorted(counts.items()))


# -- timing ------------------------------------------------------------------------------------

def block(tree):
    jax.tree_util.tree_map(lambda x: x.block_until_ready() if hasattr(x, "block_until_ready") else x, tree)
    return tree


def median(xs):
    return statistics.median(xs) if xs else float("nan")


def compile_chunk(model_cfg, train_cfg, num_steps, state, data, stats, seed):
    """(compiled train chunk, compile seconds) of the project's own ``train_chunk_fn``."""
    fn = T.train_chunk_fn(model_cfg, train_cfg, num_steps, over_seeds="single")
    started = time.perf_counter()
    compiled = fn.lower(state, data, stats, seed).compile()
    return compiled, time.perf_counter() - started


def bf16_agreement(preset: str, data, stats, batch_size: int) -> dict:
    """How far bf16 matrix products move the loss and the gradient from fp32, same weights and batch."""
    cfg32, _ = preset_configs(preset, "float32")
    cfg16, _ = preset_configs(preset, "bfloat16")
    params = ltdt_model.init_params(jax.random.key(0), cfg32)
    batch = T.sample_windows(data, jax.random.key(1), batch_size, cfg32.context_len, cfg32.obs_text)

    def loss_and_grad(cfg):
        f = jax.jit(jax.value_and_grad(lambda p: ltdt_model.action_loss(cfg, ltdt_model.apply(p, cfg, batch, stats), batch)))
        return f(params)

    (l32, g32), (l16, g16) = loss_and_grad(cfg32), loss_and_grad(cfg16)
    a = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(g32)])
    b = np.concatenate([np.ravel(x) for x in jax.tree_util.tree_leaves(g16)])
    return {"loss_fp32": float(l32), "loss_bf16": float(l16),
            "loss_rel_diff": abs(float(l16) - float(l32)) / abs(float(l32)),
            "grad_cosine": float(a @ b / (np.linalg.norm(a) * np.linalg.norm(b)))}


def bench_preset(preset: str, dtype: str, steps_per_call: int, calls: int, num_trajectories: int,
                 peak: dict) -> dict:
    model_cfg, train_cfg = preset_configs(preset, dtype, steps_per_call=steps_per_call)
    dataset, atlas = synthetic_dataset(preset, num_trajectories)
    data = T.to_device(dataset, train_cfg.return_scale)
    stats = device_stats(dataset, atlas)
    seed = jnp.asarray(0, jnp.int32)

    def fresh_state():
        return T.init_train_state(jax.random.key(0), model_cfg, train_cfg)

    one_step, _ = compile_chunk(model_cfg, train_cfg, 1, fresh_state(), data, stats, seed)
    flops = flops_of(one_step)
    compiled, compile_s = compile_chunk(model_cfg, train_cfg, steps_per_call, fresh_state(), data, stats, seed)
    state = fresh_state()
    state, metrics = block(compiled(state, data, stats, seed))  # first call: warm caches and allocations
    seconds = []
    for _ in range(calls):
        started = time.perf_counter()
        state, metrics = block(compiled(state, data, stats, seed))
        seconds.append(time.perf_counter() - started)
    steps_per_s = steps_per_call / median(seconds)
    peak_flops, peak_what = peak_for_jax(peak)
    row = {
        "preset": preset, "dtype": dtype, "batch_size": train_cfg.batch_size, "context_len": model_cfg.context_len,
        "params": ltdt_model.count_params(state["params"]), "compile_s": compile_s, "steps_per_s": steps_per_s,
        "step_ms": 1e3 / steps_per_s, "gflop_per_step": flops / 1e9, "gflop_per_s": flops * steps_per_s / 1e9,
        "fraction_of_peak": flops * steps_per_s / peak_flops if peak_flops else None, "peak": peak_what,
        "final_loss": float(np.asarray(metrics["loss"])[-1]), "matmuls": matmul_dtypes(compiled),
    }
    if dtype == "bfloat16":
        row.update(bf16_agreement(preset, data, stats, train_cfg.batch_size))
    return row


def print_row(row: dict) -> None:
    frac = f"{100 * row['fraction_of_peak']:.1f}%" if row.get("fraction_of_peak") else "n/a"
    print(f"{row['preset']:<10} {row['dtype']:<9} B={row['batch_size']:<4} {row['steps_per_s']:8.2f} steps/s "
          f"({row['step_ms']:7.1f} ms)  compile {row['compile_s']:6.1f} s  {row['gflop_per_step']:6.2f} GFLOP/step  "
          f"{row['gflop_per_s']:7.1f} GFLOP/s = {frac} of {row['peak']}", flush=True)
    print(f"{'':<10} matrix products in the compiled step: {row['matmuls']}", flush=True)
    if "loss_rel_diff" in row:
        print(f"{'':<10} bf16 vs fp32, same weights and batch: loss {row['loss_fp32']:.5f} -> {row['loss_bf16']:.5f} "
              f"(rel. diff {row['loss_rel_diff']:.2e}), gradient cosine {row['grad_cosine']:.4f}", flush=True)


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--presets", default=",".join(PRESETS), help="comma-separated, from " + ", ".join(PRESETS))
    parser.add_argument("--dtypes", default="float32,bfloat16", help="compute dtypes: float32, bfloat16")
    parser.add_argument("--steps-per-call", type=int, default=20, help="train steps fused in one jitted scan")
    parser.add_argument("--calls", type=int, default=5, help="timed calls; the rate is their median")
    parser.add_argument("--trajectories", type=int, default=500, help="synthetic trajectories per dataset")
    parser.add_argument("--prng", default=None, help="jax_default_prng_impl, e.g. unsafe_rbg (default: jax's)")
    parser.add_argument("--fma-units", type=int, default=None, help="FMA units per core (default: 2 for AVX-512)")
    parser.add_argument("--quick", action="store_true", help="smoke check: 2 steps per call, 2 calls")
    parser.add_argument("--json", type=Path, default=None, help="also write the rows here")
    args = parser.parse_args(argv)
    if args.quick:
        args.steps_per_call, args.calls, args.trajectories = 2, 2, 50
    if args.prng:
        jax.config.update("jax_default_prng_impl", args.prng)
    presets = [p for p in args.presets.split(",") if p]
    for p in presets:
        if p not in ENVS:
            parser.error(f"--presets: unknown preset {p!r}; choose from {', '.join(PRESETS)}")
    dtypes = [d for d in args.dtypes.split(",") if d]
    for d in dtypes:
        if d not in ("float32", "bfloat16"):
            parser.error(f"--dtypes: unknown dtype {d!r}; choose float32 or bfloat16")

    peak = machine_peak(args.fma_units)
    print(machine_line(peak), flush=True)
    print(f"command: {' '.join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])])}", flush=True)
    rows = []
    for preset in presets:
        for dtype in dtypes:
            try:
                row = bench_preset(preset, dtype, args.steps_per_call, args.calls, args.trajectories, peak)
            except Exception as err:  # noqa: BLE001 - one preset failing must not hide the others
                msg = " ".join(str(err).split())[:300]
                print(f"{preset:<10} {dtype:<9} FAILED: {type(err).__name__}: {msg}", flush=True)
                rows.append({"preset": preset, "dtype": dtype, "error": f"{type(err).__name__}: {msg}"})
                continue
            print_row(row)
            rows.append(row)
    print(f"load average at the end: {load_average()}", flush=True)
    if args.json:
        args.json.write_text(json.dumps({"machine": peak, "prng": args.prng, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
