"""The prepared GPU benchmark (issue 35): one command for a bare GPU machine, under 8 minutes.

    python benchmarks/accelerator.py OUT                    # on the GPU machine (7-minute deadline)
    python benchmarks/accelerator.py OUT --dry-run          # the same code path on a CPU, tiny sizes
    python benchmarks/accelerator.py OUT --deadline 200 --parts train,seeds --presets homegrid

It needs the working tree and what the GPU machine has installed (jax with CUDA, flax, optax,
orbax-checkpoint, numpy, torch with CUDA): no environment, no gymnasium, no tensorboardX, no
sentence encoder, so no wheel has to travel. Every figure is on synthetic data of each paper
preset's shapes (``benchmarks/train_step.py``): speed does not depend on the values. Parts:

  devices   JAX's and PyTorch's devices and versions, the GPU's datasheet peaks, and a large
            matrix product in JAX (fp32 at JAX's default precision, and bf16): the measured ceiling.
  train     per paper preset: ltdt_jax's training chunk (``train_chunk_fn``, on-device window
            sampling included) in fp32 and bf16 against the PyTorch reference's eager fp32 step
            on one fixed batch (its host-side sampler left out), steps/s and the share of the
            GPU's peak (FLOPs per step from XLA's cost analysis of a one-step chunk).
  seeds     5 seeds of the same chunk in one jit (vmap; lax.map) against 5 runs one after another,
            seed-steps/s, and the vmapped rate against one reference model.
  rq1       a paper-size RQ1 training (5 settings x 5 seeds x 30,000 steps) per environment,
            extrapolated from the seeds part's rate in the mode ``train`` picks here, beside the
            paper's GPU-hours on an RTX A6000.
  policy    the batched policy (the model side of evaluation) at 5 seeds x 100 episodes, one
            jitted call per step, env-steps/s, against the reference's one episode at a time.
  capacity  the most seeds of the paper-size HomeGrid model that train in one jit: seeds doubled
            until the device runs out of memory (caught), with their seed-steps/s.

Time: ``--deadline`` (default 420 s) bounds the whole run. Each part gets its share of the time
left when it starts; within a part, a unit (one preset, one capacity step) starts only if the
time left in the part is at least what the part's previous unit took, else it and the rest are
skipped with a note. Every measure is adaptive: a warm-up call (compile, autotuning), a timed
probe, then as many alternating calls as fill ``--measure-seconds`` (3 to 30), median taken.

It writes ``accelerator.json`` and ``accelerator.md`` (atomically) into OUT after every part,
marked unfinished until the end, and prints the table. A part that fails is reported in both, and
the command then exits 1; one skipped for time makes the status "partial".
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import gc
import importlib.metadata
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.append(str(Path(__file__).resolve().parents[1]))  # appended: an installed ltdt_jax keeps precedence

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import torch  # noqa: E402

from benchmarks import torch_ltdt as R  # noqa: E402
from benchmarks.compare import (LANG_DIM, Setup, SyntheticEnv, alternate, batched_rollout, compile_timed,  # noqa: E402
                                fmt, timed)
from benchmarks.train_step import PRESETS, block, flops_of, gpu_peaks, machine_peak, median  # noqa: E402
from ltdt_jax import train_step as T  # noqa: E402
from ltdt_jax.policy import ModelPolicy  # noqa: E402

PARTS = ("devices", "train", "seeds", "rq1", "policy", "capacity")
MEASURED_PARTS = ("train", "seeds", "policy", "capacity")  # rq1 is computed from seeds
# Each measured part's share of the time left when it starts (renormalised over the parts to come).
SHARES = {"train": 0.35, "seeds": 0.3, "policy": 0.15, "capacity": 0.2}
DTYPES = ("float32", "bfloat16")
SEED_MODES = ("vmap", "sequence")
CAPACITY_PRESET = "homegrid"
RQ1_SETTINGS, RQ1_STEPS = 5, 30_000  # experiments/presets.py RQ1_SETTINGS; the paper presets' num_steps
OUTPUT_FILES = ("accelerator.json", "accelerator.md")
PACKAGES = ("jaxlib", "flax", "optax", "orbax-checkpoint", "numpy")  # their versions go into the report

# The paper's training times (Appendix, training setup; each on one Nvidia RTX A6000), quoted.
# HomeGrid and ALFWorld state RQ1's; Messenger and MetaWorld only the pre-training on seen tasks.
PAPER_GPU_HOURS = {
    "homegrid": (3.0, "For research question 1, training takes 3 GPU hours."),
    "alfworld": (3.0, "For research question 1, training takes 3 GPU hours."),
    "messenger": (5.0, "The pretraining stage for seen tasks takes 5 GPU hours on one Nvidia RTX A6000."),
    "metaworld": (2.5, "The pretraining stage for seen tasks takes 2.5 GPU hours on one Nvidia RTX A6000."),
}

# --dry-run: a network small enough that every part compiles and runs in seconds on a CPU (no
# dropout, as the "tiny" preset: its random bits take XLA:CPU longer to compile than the rest),
# compiled with XLA:CPU's cheap optimisation (DRY_XLA_FLAGS): compiling is what a dry run waits for.
DRY_MODEL = dict(embed_dim=16, n_layers=1, n_heads=1, context_len=3, cnn_channels=(4, 4), cnn_hidden=16, dropout=0.0)
DRY_XLA_FLAGS = "--xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true"
DRY_SIZES = dict(presets="homegrid", batch_size=4, steps_per_call=2, trajectories=20, num_seeds=2,
                 episodes=3, eval_steps=3, capacity_max_seeds=4, matmul_size=128, measure_seconds=0.02)
GPU_SIZES = dict(presets=",".join(PRESETS), batch_size=0, steps_per_call=50, trajectories=500, num_seeds=5,
                 episodes=100, eval_steps=50, capacity_max_seeds=1024, matmul_size=8192, measure_seconds=1.0)


class UsageError(ValueError):
    """A bad argument, reported in one line before any work."""


class Parser(argparse.ArgumentParser):
    def error(self, message):  # argparse's own errors, in the project's one-line form
        raise UsageError(f"{message} in the arguments: see --help")


def parse(argv=None):
    p = Parser(description=__doc__.split("\n\n")[0])
    p.add_argument("out", type=Path, help="folder for accelerator.json and accelerator.md (made if missing)")
    p.add_argument("--dry-run", action="store_true", help="tiny sizes on this machine's CPU (the test's check)")
    p.add_argument("--deadline", type=float, default=420.0, help="seconds for the whole run (default 420)")
    p.add_argument("--parts", default=",".join(PARTS), help="comma-separated, from " + ", ".join(PARTS))
    p.add_argument("--presets", default=None, help="comma-separated, from " + ", ".join(PRESETS) + " (default: all; "
                   f"dry run: {DRY_SIZES['presets']})")
    for name, kind in (("batch_size", int), ("steps_per_call", int), ("trajectories", int), ("num_seeds", int),
                       ("episodes", int), ("eval_steps", int), ("capacity_max_seeds", int), ("matmul_size", int),
                       ("measure_seconds", float)):
        p.add_argument(f"--{name.replace('_', '-')}", type=kind, default=None,
                       help=f"default {GPU_SIZES[name]} (dry run: {DRY_SIZES[name]})")
    args = p.parse_args(argv)
    for name, value in (DRY_SIZES if args.dry_run else GPU_SIZES).items():
        if getattr(args, name) is None:
            setattr(args, name, value)
    args.parts = [x for x in args.parts.split(",") if x]
    args.presets = [x for x in args.presets.split(",") if x]
    for flag, given, known in (("--parts", args.parts, PARTS), ("--presets", args.presets, PRESETS)):
        unknown = [x for x in given if x not in known]
        if unknown or not given:
            raise UsageError(f"unknown or no name(s) {unknown} in {flag}: choose from {', '.join(known)}")
    if not args.deadline > 0:
        raise UsageError(f"deadline {args.deadline} in --deadline: give seconds > 0")
    for name in ("steps_per_call", "trajectories", "num_seeds", "episodes", "eval_steps", "capacity_max_seeds",
                 "matmul_size"):
        if getattr(args, name) < 1:
            raise UsageError(f"{getattr(args, name)} in --{name.replace('_', '-')}: give an integer >= 1")
    if args.batch_size < 0 or not args.measure_seconds > 0:
        raise UsageError("a negative --batch-size or --measure-seconds <= 0: give --batch-size >= 0 (0: the "
                         "preset's) and --measure-seconds > 0")
    if args.out.exists() and not args.out.is_dir():
        raise UsageError(f"{args.out} in OUT is a file: give a folder")
    args.out.mkdir(parents=True, exist_ok=True)
    if not os.access(args.out, os.W_OK):
        raise UsageError(f"{args.out} in OUT is not writable: give a folder this user can write")
    # compare.Setup's names for the same sizes
    args.steps = args.steps_per_call
    args.model_overrides = DRY_MODEL if args.dry_run else None
    return args


# -- time --------------------------------------------------------------------------------------

class Clock:
    """The run's deadline and each part's share of it."""

    def __init__(self, deadline_s: float):
        self.started, self.deadline = time.perf_counter(), deadline_s

    def now(self) -> float:
        return time.perf_counter() - self.started

    def left(self) -> float:
        return self.deadline - self.now()

    def part_end(self, part: str, parts_to_come) -> float:
        """The time (from the start) by which ``part`` should be done: its share of what is left."""
        total = sum(SHARES[p] for p in parts_to_come)
        return self.now() + max(self.left(), 0.0) * SHARES[part] / total


def rates(measures: dict, work: dict, target_s: float) -> tuple[dict[str, float], int]:
    """({name: work per second}, repetitions): each measure warmed up once (untimed), probed
    once, then called in turns until ``target_s`` is filled (3 to 30 repetitions); the median."""
    for fn in measures.values():
        fn()
    probe = sum(timed(fn)() for fn in measures.values())
    reps = int(min(30, max(3, target_s // max(probe, 1e-9))))
    seconds = alternate({k: timed(fn) for k, fn in measures.items()}, reps, warmups={k: lambda: None for k in measures})
    return {k: work[k] / median(v) for k, v in seconds.items()}, reps


def is_out_of_memory(err: BaseException) -> bool:
    text = str(err)
    return "RESOURCE_EXHAUSTED" in text or "Out of memory" in text or "out of memory" in text


def short(err: BaseException) -> str:
    return f"{type(err).__name__}: {' '.join(str(err).split())[:300]}"


# -- the report --------------------------------------------------------------------------------

class Report:
    """What the run found, as JSON: devices, and per part its rows and notes (skips, failures)."""

    def __init__(self, args, clock: Clock, argv):
        self.clock = clock
        self.data = {
            "command": " ".join(["python benchmarks/accelerator.py", *argv]),
            "dry_run": args.dry_run, "deadline_s": args.deadline, "started_utc": datetime.datetime.now(
                datetime.timezone.utc).isoformat(timespec="seconds"),
            "sizes": {k: getattr(args, k) for k in GPU_SIZES} | {"model_overrides": args.model_overrides},
            "devices": {}, "failed": [], "skipped": [],
            "parts": {p: {"rows": [], "notes": []} for p in PARTS if p in args.parts or p == "devices"},
        }

    def rows(self, part):
        return self.data["parts"][part]["rows"]

    def note(self, part, text):
        self.data["parts"][part]["notes"].append(text)
        print(f"  [{part}] {text}", flush=True)

    def skip(self, part, text):
        self.note(part, text)
        self.data["skipped"].append(part)

    def fail(self, part, what, err):
        self.note(part, f"FAILED ({what}): {short(err)}")
        self.data["failed"].append(f"{part} ({what})")

    def save(self, out: Path, finished: bool = False) -> str:
        """Write the JSON and the table as they stand (after every part: a run killed on its way
        keeps what it measured, marked unfinished); returns the table."""
        self.data["elapsed_s"] = round(self.clock.now(), 1)
        self.data["status"] = ("unfinished (still running, or killed)" if not finished else "failed"
                               if self.data["failed"] else "partial" if self.data["skipped"] else "complete")
        table = markdown(self.data)
        write_atomic(out / OUTPUT_FILES[0], json.dumps(self.data, indent=1, default=str) + "\n")
        write_atomic(out / OUTPUT_FILES[1], table + "\n")
        return table


def share(flop_rate: float, peaks: dict, keys) -> dict:
    """{peak name: the fraction of it that ``flop_rate`` is}, for the peaks this device has."""
    return {k: flop_rate / peaks[k] for k in keys if peaks.get(k)}


def shares(fractions: dict) -> str:
    return " / ".join(f"{100 * v:.1f}% of {k}" for k, v in fractions.items()) or "-"


def markdown(data: dict) -> str:
    """The markdown table of a report's JSON (a function of it alone, so the two agree)."""
    d = data["devices"]
    title = "Dry run on the CPU (tiny sizes, figures of no meaning)" if data["dry_run"] else f"GPU benchmark: {d.get('name', '?')}"
    lines = [f"# {title}", "", f"`{data['command']}`: {data['started_utc']}, {data.get('elapsed_s', '?')} s of a "
             f"{data['deadline_s']:.0f} s deadline; status **{data.get('status', '?')}**"
             + (f" (failed: {', '.join(data['failed'])})" if data["failed"] else "")
             + (f" (skipped for time: {', '.join(sorted(set(data['skipped'])))})" if data["skipped"] else ""), ""]
    if d:
        lines += [f"- device: {d['name']} ({d['backend']}); {d['jax']}; {d['torch']}; Python {d['python']}; "
                  + ", ".join(f"{k} {v}" for k, v in d["packages"].items()),
                  f"- peaks (FLOP/s, {d['peak_source']}): " + ", ".join(f"{k} {v / 1e12:.3g} T" for k, v in d["peaks"].items()),
                  f"- measured matrix product ({d['matmul_size']}^3, JAX): " + ", ".join(
                      f"{k} {v / 1e12:.3g} TFLOP/s" for k, v in d["matmul_flop_per_s"].items())
                  + f"; JAX fp32 matmul precision: {d['jax_matmul_precision']}; torch TF32 matmul: {d['torch_tf32']}"]
    lines += [f"- {n}" for n in data["parts"]["devices"]["notes"]] + [""]
    parts = data["parts"]
    sections = {
        "train": ("Train step, per paper preset", ["preset", "B", "GFLOP/step", "jax fp32 steps/s", "jax bf16 steps/s",
                                                   "torch fp32 steps/s", "fp32 ratio", "bf16 ratio",
                                                   "share of peak: jax fp32", "jax bf16", "torch fp32",
                                                   "compile s (fp32, bf16)"]),
        "seeds": ("Seeds in one jit against runs one after another", ["preset", "seeds", "mode", "seed-steps/s",
                                                                      "sequential seed-steps/s", "ratio",
                                                                      "vs one torch model", "compile s", "train() here"]),
        "rq1": ("Paper-size RQ1 training, extrapolated", ["preset", "mode", "seed-steps/s", "extrapolated", "paper (RTX A6000)",
                                                          "speed-up", "paper's words"]),
        "policy": ("Batched policy (model side of evaluation)", ["preset", "seeds x episodes", "steps", "jax env-steps/s",
                                                                 "torch env-steps/s (one episode at a time)", "ratio",
                                                                 "compile s"]),
        "capacity": (f"Most seeds of the {'' if data['dry_run'] else 'paper-size '}{CAPACITY_PRESET} model in one jit", [
            "seeds", "result", "seed-steps/s", "temp GiB (XLA)", "arguments GiB (XLA)", "device peak GiB"]),
    }
    for part, (heading, columns) in sections.items():
        if part not in parts:
            continue
        lines += [f"## {heading}", "", "| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
        for r in parts[part]["rows"]:
            lines.append("| " + " | ".join(str(c) for c in row_cells(part, r)) + " |")
        lines += [f"- {n}" for n in parts[part]["notes"]] + [""]
    return "\n".join(lines)


def row_cells(part: str, r: dict) -> list:
    if part == "train":
        jr = {dt: r["jax"][dt] for dt in r["jax"]}
        return [r["preset"], r["batch_size"], fmt(r["gflop_per_step"]),
                *(fmt(jr[dt]["steps_per_s"]) if dt in jr else "-" for dt in DTYPES), fmt(r["torch"]["steps_per_s"]),
                *(f"{jr[dt]['ratio']:.2f}x" if dt in jr else "-" for dt in DTYPES),
                *(shares(jr[dt]["share"]) if dt in jr else "-" for dt in DTYPES), shares(r["torch"]["share"]),
                ", ".join(f"{jr[dt]['compile_s']:.1f}" for dt in jr)]
    if part == "seeds":
        return [r["preset"], r["seeds"], r["mode"], fmt(r["seed_steps_per_s"]), fmt(r["sequential_seed_steps_per_s"]),
                f"{r['ratio']:.2f}x", "-" if r.get("vs_torch") is None else f"{r['vs_torch']:.2f}x",
                f"{r['compile_s']:.1f}", "yes" if r["used_by_train"] else "no"]
    if part == "rq1":
        return [r["preset"], r["mode"], fmt(r["seed_steps_per_s"]), f"{r['extrapolated_s'] / 60:.1f} min",
                f"{r['paper_gpu_hours']:g} GPU-hours", f"{r['speedup_vs_paper']:.1f}x", f"\"{r['paper_quote']}\""]
    if part == "policy":
        return [r["preset"], f"{r['seeds']} x {r['episodes']}", r["steps"], fmt(r["jax_env_steps_per_s"]),
                fmt(r["torch_env_steps_per_s"]), f"{r['ratio']:.2f}x", f"{r['compile_s']:.1f}"]
    if part == "capacity":
        gib = lambda x: "-" if x is None else f"{x / 2**30:.2f}"  # noqa: E731
        return [r["seeds"], "out of memory" if r.get("oom") else "ran",
                "-" if r.get("oom") else fmt(r["seed_steps_per_s"]), gib(r.get("temp_bytes")),
                gib(r.get("argument_bytes")), gib(r.get("device_peak_bytes"))]
    raise KeyError(part)


def write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(text)
    os.replace(tmp, path)


# -- parts -------------------------------------------------------------------------------------

@dataclasses.dataclass
class Bench:
    """What the parts share: arguments, report, devices, and each preset's set-up and compiled chunks."""

    args: argparse.Namespace
    report: Report
    torch_device: str
    peaks: dict
    setups: dict = dataclasses.field(default_factory=dict)
    compiled: dict = dataclasses.field(default_factory=dict)  # (preset, mode, dtype) -> (executable, compile s)
    torch_rates: dict = dataclasses.field(default_factory=dict)  # preset -> reference steps/s

    def setup(self, preset: str) -> Setup:
        if preset not in self.setups:
            self.setups[preset] = Setup(preset, self.args, self.torch_device)
        return self.setups[preset]

    def chunk(self, s: Setup, mode: str, dtype: str, state, seed):
        """The compiled training chunk of a preset (``train_chunk_fn``), compiled once per run."""
        key = (s.preset, mode, dtype)
        if key not in self.compiled:
            cfg = s.model_cfg if dtype == "float32" else dataclasses.replace(s.model_cfg, compute_dtype=dtype)
            fn = T.train_chunk_fn(cfg, s.train_cfg, self.args.steps_per_call, mode)
            self.compiled[key] = compile_timed(fn, state, s.data, s.stats, seed)
        return self.compiled[key]

    def seed_states(self, s: Setup, num_seeds: int):
        return init_seeds_fn(s.model_cfg, s.train_cfg)(jnp.arange(num_seeds, dtype=jnp.int32))


@functools.lru_cache(maxsize=None)
def init_seeds_fn(model_cfg, train_cfg):
    """jit(seed-stacked train states of seeds 0..S-1), one per configuration (compiled once per S)."""
    return jax.jit(jax.vmap(lambda k: T.init_train_state(jax.random.key(k), model_cfg, train_cfg)))


def check_finite(metrics, what: str) -> None:
    loss = np.asarray(metrics["loss"])
    if not np.all(np.isfinite(loss)):
        raise FloatingPointError(f"{what}: the loss is not finite ({loss.ravel()[:4]}), so its speed means nothing")


def devices_part(b: Bench) -> dict:
    dev = jax.devices()[0]
    name = getattr(dev, "device_kind", "") or dev.platform
    key, peaks = gpu_peaks(name) if dev.platform == "gpu" else (None, None)
    if peaks is None:
        if dev.platform == "gpu":
            b.report.note("devices", f"{name} is not in benchmarks/train_step.py's GPU_PEAKS: no share of peak")
            peaks, source = {}, "unknown GPU"
        else:
            cpu = machine_peak()
            peaks, source = {"fp32": cpu["fp32_peak"]} if cpu["fp32_peak"] else {}, f"CPU, {cpu['usable_cores']} cores"
    else:
        source = f"datasheet of the {key}"
    stats = dev.memory_stats() if hasattr(dev, "memory_stats") else None
    info = {
        "name": name, "backend": jax.default_backend(), "jax_devices": [str(d) for d in jax.devices()],
        "jax": f"jax {jax.__version__}", "torch": f"torch {torch.__version__} on {b.torch_device}"
        + (f" ({torch.cuda.get_device_name(0)})" if b.torch_device == "cuda" else ""),
        "python": platform.python_version(), "peaks": peaks, "peak_source": source,
        "packages": {pkg: importlib.metadata.version(pkg) for pkg in PACKAGES},
        "memory_bytes_limit": (stats or {}).get("bytes_limit"),
        "jax_matmul_precision": str(jax.config.jax_default_matmul_precision or "default"),
        "torch_tf32": bool(torch.backends.cuda.matmul.allow_tf32), "torch_threads": torch.get_num_threads(),
        "matmul_size": b.args.matmul_size,
    }
    n = b.args.matmul_size
    info["matmul_flop_per_s"] = {}
    for dtype in DTYPES:
        x = jax.random.normal(jax.random.key(0), (n, n), jnp.float32).astype(dtype)
        product = jax.jit(lambda a: a @ a)
        rate, _ = rates({"mm": lambda: block(product(x))}, {"mm": 2.0 * n ** 3}, b.args.measure_seconds)
        info["matmul_flop_per_s"][dtype] = rate["mm"]
    b.peaks = peaks
    print(f"JAX devices: {info['jax_devices']} ({name}); {info['torch']}; jax {jax.__version__}, Python "
          f"{info['python']}; memory limit {info['memory_bytes_limit']}", flush=True)
    return info


def train_unit(b: Bench, preset: str) -> None:
    s, n, seed = b.setup(preset), b.args.steps_per_call, jnp.asarray(0, jnp.int32)
    one_step = T.train_chunk_fn(s.model_cfg, s.train_cfg, 1, "single")
    flops = flops_of(one_step.lower(s.fresh_jax_state(), s.data, s.stats, seed))  # lowering alone: no compile
    measures, holders, compile_s = {}, {}, {}
    for dtype in DTYPES:
        cfg = s.model_cfg if dtype == "float32" else dataclasses.replace(s.model_cfg, compute_dtype=dtype)
        compiled, compile_s[dtype] = b.chunk(s, "single", dtype, s.fresh_jax_state(cfg), seed)
        holders[dtype] = {"state": s.fresh_jax_state(cfg)}

        def run(compiled=compiled, holder=holders[dtype]):
            holder["state"], holder["metrics"] = block(compiled(holder["state"], s.data, s.stats, seed))

        measures[dtype] = run
    s.reset_torch()
    optimizer, scheduler = s.fresh_torch_optimizer()
    losses = []

    def torch_run():
        for _ in range(n):
            loss = R.train_step(s.torch_model, optimizer, scheduler, s.torch_batch, s.torch_stats, s.train_cfg)
        losses.append(loss.item())  # one synchronisation per call, as the official loop's logging does
        s.sync()

    measures["torch"] = torch_run
    got, reps = rates(measures, {k: n for k in measures}, b.args.measure_seconds)
    for dtype in DTYPES:
        check_finite(holders[dtype]["metrics"], f"{preset} jax {dtype}")
    if not np.isfinite(losses).all():
        raise FloatingPointError(f"{preset} torch: the loss is not finite, so its speed means nothing")
    b.torch_rates[preset] = got["torch"]
    keys = {"float32": ("fp32", "tf32"), "bfloat16": ("bf16",)}
    row = {"preset": preset, "batch_size": s.train_cfg.batch_size, "steps_per_call": n, "reps": reps,
           "gflop_per_step": flops / 1e9, "jax": {}, "torch": {
               "steps_per_s": got["torch"], "share": share(flops * got["torch"], b.peaks, ("fp32", "tf32")),
               "what": "eager fp32 step on one fixed batch (its host-side sampler left out)"}}
    for dtype in DTYPES:
        row["jax"][dtype] = {"steps_per_s": got[dtype], "ratio": got[dtype] / got["torch"], "compile_s": compile_s[dtype],
                             # a CPU has no bf16 peak: its bf16 rows are a share of the fp32 one
                             "share": share(flops * got[dtype], b.peaks, keys[dtype] if "bf16" in b.peaks else ("fp32",))}
    b.report.rows("train").append(row)
    print(f"  train {preset}: jax fp32 {fmt(got['float32'])}, bf16 {fmt(got['bfloat16'])}, torch {fmt(got['torch'])} "
          f"steps/s ({reps} reps)", flush=True)


def seeds_unit(b: Bench, preset: str) -> None:
    s, S, n = b.setup(preset), b.args.num_seeds, b.args.steps_per_call
    seeds = jnp.arange(S, dtype=jnp.int32)
    measures, holders, compile_s = {}, {}, {}
    for mode in SEED_MODES:
        compiled, compile_s[mode] = b.chunk(s, mode, "float32", b.seed_states(s, S), seeds)
        holders[mode] = {"state": b.seed_states(s, S)}

        def run(compiled=compiled, holder=holders[mode]):
            holder["state"], holder["metrics"] = block(compiled(holder["state"], s.data, s.stats, seeds))

        measures[mode] = run
    single, compile_s["single"] = b.chunk(s, "single", "float32", s.fresh_jax_state(), seeds[0])
    singles = [T.init_train_state(jax.random.key(i), s.model_cfg, s.train_cfg) for i in range(S)]
    last = {}

    def sequential():
        for i in range(S):
            singles[i], last["metrics"] = block(single(singles[i], s.data, s.stats, seeds[i]))

    measures["single"] = sequential
    got, reps = rates(measures, {k: S * n for k in measures}, b.args.measure_seconds)
    for mode in SEED_MODES:
        check_finite(holders[mode]["metrics"], f"{preset} {S} seeds {mode}")
    check_finite(last["metrics"], f"{preset} sequential seeds")
    auto = "sequence" if T.seeds_in_sequence() else "vmap"
    torch_rate = b.torch_rates.get(preset)
    for mode in SEED_MODES:
        b.report.rows("seeds").append({
            "preset": preset, "seeds": S, "mode": mode, "seed_steps_per_s": got[mode],
            "sequential_seed_steps_per_s": got["single"], "ratio": got[mode] / got["single"],
            "vs_torch": got[mode] / torch_rate if torch_rate else None, "compile_s": compile_s[mode],
            "used_by_train": mode == auto, "reps": reps})
    print(f"  seeds {preset}: vmap {fmt(got['vmap'])}, lax.map {fmt(got['sequence'])}, sequential "
          f"{fmt(got['single'])} seed-steps/s", flush=True)


def rq1_part(b: Bench) -> None:
    """5 settings x 5 seeds x 30,000 steps at the seeds part's rate in ``train``'s mode, plus one compile."""
    for r in b.report.rows("seeds") if "seeds" in b.report.data["parts"] else []:
        if not r["used_by_train"]:
            continue
        seconds = RQ1_SETTINGS * RQ1_STEPS * r["seeds"] / r["seed_steps_per_s"] + r["compile_s"]
        hours, quote = PAPER_GPU_HOURS[r["preset"]]
        b.report.rows("rq1").append({
            "preset": r["preset"], "mode": r["mode"], "seeds": r["seeds"], "seed_steps_per_s": r["seed_steps_per_s"],
            "extrapolated_s": seconds, "paper_gpu_hours": hours, "speedup_vs_paper": hours * 3600 / seconds,
            "paper_quote": quote})
    if not b.report.rows("rq1"):
        b.report.note("rq1", "nothing to extrapolate from: the seeds part measured no preset")
    else:
        b.report.note("rq1", f"training alone ({RQ1_SETTINGS} settings x {b.args.num_seeds} seeds x {RQ1_STEPS:,} steps "
                      "at the measured rate, one compile): no data generation, embedding or evaluation; the step rate "
                      "does not depend on the dataset's size (windows are gathered on the device); the paper does not say "
                      "whether its GPU-hours cover every setting and seed, nor what else they include")


def policy_unit(b: Bench, preset: str) -> None:
    s, S, E, L = b.setup(preset), b.args.num_seeds, b.args.episodes, b.args.eval_steps
    cfg = s.model_cfg
    params = jax.tree_util.tree_map(lambda x: jnp.stack([x] * S), s.params)  # speed does not depend on the weights
    policy = ModelPolicy(cfg, params, {k: np.asarray(v) for k, v in s.stats.items()})
    envs = [SyntheticEnv(preset) for _ in range(S * E)]
    started = time.perf_counter()
    batched_rollout(policy, envs, 2, cfg.context_len, LANG_DIM, cfg.obs_text)  # compiles (full and incremental)
    compile_s = time.perf_counter() - started
    s.reset_torch()
    zeros = np.zeros(LANG_DIM, np.float32)
    measures = {
        "jax": lambda: batched_rollout(policy, envs, L, cfg.context_len, LANG_DIM, cfg.obs_text),
        "torch": lambda: R.evaluate_reference(lambda: SyntheticEnv(preset), range(1), s.torch_model, s.torch_stats,
                                              encode=lambda text: zeros, target_return=1.5, return_scale=1.0,
                                              max_steps=L, observation_text=cfg.obs_text, device=s.torch_device),
    }
    got, reps = rates(measures, {"jax": S * E * L, "torch": L}, b.args.measure_seconds)
    b.report.rows("policy").append({"preset": preset, "seeds": S, "episodes": E, "steps": L,
                                    "jax_env_steps_per_s": got["jax"], "torch_env_steps_per_s": got["torch"],
                                    "ratio": got["jax"] / got["torch"], "compile_s": compile_s, "reps": reps,
                                    "policy_calls": dict(policy.calls)})
    print(f"  policy {preset}: jax {fmt(got['jax'])}, torch {fmt(got['torch'])} env-steps/s", flush=True)


def capacity_part(b: Bench, until: float) -> None:
    """Seeds doubled from ``--num-seeds`` in ``train``'s mode until the device runs out of memory."""
    if CAPACITY_PRESET not in b.args.presets:
        b.report.note("capacity", f"not measured: {CAPACITY_PRESET} is not in --presets")
        return
    # A tenth of the other parts' chunk: a call of hundreds of seeds must stay short.
    s, n = b.setup(CAPACITY_PRESET), max(1, b.args.steps_per_call // 10)
    mode = "sequence" if T.seeds_in_sequence() else "vmap"
    fn = T.train_chunk_fn(s.model_cfg, s.train_cfg, n, mode)
    dev = jax.devices()[0]
    S, last_took, fitted = b.args.num_seeds, 0.0, None
    while True:
        if S > b.args.capacity_max_seeds:
            b.report.note("capacity", f"stopped at the cap of --capacity-max-seeds {b.args.capacity_max_seeds} before "
                          f"running out of memory: at least {fitted} seeds fit")
            break
        if until - b.report.clock.now() < 2 * last_took or b.report.clock.left() <= 0:  # twice the seeds
            b.report.skip("capacity", f"stopped by the deadline before {S} seeds (the last step took {last_took:.0f} s): "
                          f"at least {fitted} seeds fit" if fitted else "skipped: no time left")
            break
        started = time.perf_counter()
        seeds = jnp.arange(S, dtype=jnp.int32)
        holder = {}
        try:
            compiled, compile_s = compile_timed(fn, b.seed_states(s, S), s.data, s.stats, seeds)
            memory = compiled.memory_analysis()
            holder["state"] = b.seed_states(s, S)

            def run():
                holder["state"], holder["metrics"] = block(compiled(holder["state"], s.data, s.stats, seeds))

            got, reps = rates({"run": run}, {"run": S * n}, b.args.measure_seconds)
            check_finite(holder["metrics"], f"{CAPACITY_PRESET} {S} seeds")
            stats = dev.memory_stats() if hasattr(dev, "memory_stats") else None
            b.report.rows("capacity").append({
                "seeds": S, "mode": mode, "steps_per_call": n, "seed_steps_per_s": got["run"], "compile_s": compile_s,
                "reps": reps,
                "temp_bytes": getattr(memory, "temp_size_in_bytes", None),
                "argument_bytes": getattr(memory, "argument_size_in_bytes", None),
                "device_peak_bytes": (stats or {}).get("peak_bytes_in_use")})
            fitted = S
        except Exception as err:  # noqa: BLE001 - out of memory ends the search; anything else is a failure
            if not is_out_of_memory(err):
                raise
            b.report.rows("capacity").append({"seeds": S, "mode": mode, "oom": True, "error": short(err)})
            b.report.note("capacity", f"{fitted} seeds fit, {S} ran out of memory" if fitted else
                          f"{S} seeds already ran out of memory")
            break
        finally:
            holder.clear()
            gc.collect()
        last_took = time.perf_counter() - started
        S *= 2


# -- main --------------------------------------------------------------------------------------

def run_units(b: Bench, part: str, until: float, units) -> None:
    """Call each (name, fn) unless the time left in the part is less than the last unit took."""
    last_took = 0.0
    for i, (name, fn) in enumerate(units):
        left = until - b.report.clock.now()
        if left < last_took or b.report.clock.left() <= 0:
            rest = ", ".join(n for n, _ in units[i:])
            why = f"the last preset took {last_took:.0f} s" if i else "the deadline has passed"
            b.report.skip(part, f"skipped {rest}: {max(left, 0):.0f} s left of this part's time, and {why}")
            return
        started = time.perf_counter()
        try:
            fn()
        except Exception as err:  # noqa: BLE001 - one preset failing must not hide the others
            b.report.fail(part, name, err)
        last_took = time.perf_counter() - started


def main(argv=None) -> int:
    try:
        args = parse(argv)
    except UsageError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    clock = Clock(args.deadline)
    if args.dry_run:
        if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):  # read when JAX starts
            os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {DRY_XLA_FLAGS}".strip()  # its backend
        torch.set_num_threads(1)  # beside XLA's threads on a small CPU, more make its steps many times slower
    if not args.dry_run and (jax.default_backend() == "cpu" or not torch.cuda.is_available()):
        print(f"error: no GPU for {'JAX (backend cpu)' if jax.default_backend() == 'cpu' else 'PyTorch'} in this "
              "environment: run on a GPU machine with jax's CUDA plugin and a CUDA torch, or pass --dry-run",
              file=sys.stderr)
        return 1
    torch_device = "cpu" if args.dry_run else "cuda"
    report = Report(args, clock, sys.argv[1:] if argv is None else argv)
    b = Bench(args, report, torch_device, peaks={})
    print(f"accelerator benchmark: parts {', '.join(args.parts)}; presets {', '.join(args.presets)}; deadline "
          f"{args.deadline:.0f} s", flush=True)
    try:
        report.data["devices"] = devices_part(b)
    except Exception as err:  # noqa: BLE001 - the devices must be known before the rest means anything
        report.data["parts"].setdefault("devices", {"rows": [], "notes": []})
        report.fail("devices", "devices", err)
    report.save(args.out)
    if not report.data["failed"]:
        measured = [p for p in MEASURED_PARTS if p in args.parts]
        for i, part in enumerate(measured):
            until = clock.part_end(part, measured[i:])
            print(f"{part}: until {until:.0f} s of {args.deadline:.0f}", flush=True)
            if part == "capacity":
                try:
                    capacity_part(b, until)
                except Exception as err:  # noqa: BLE001
                    report.fail(part, CAPACITY_PRESET, err)
            else:
                unit = {"train": train_unit, "seeds": seeds_unit, "policy": policy_unit}[part]
                run_units(b, part, until, [(p, lambda p=p: unit(b, p)) for p in args.presets])
            if part == "seeds" and "rq1" in args.parts:
                rq1_part(b)
            report.save(args.out)
        if "rq1" in args.parts and "seeds" not in args.parts:
            report.note("rq1", "not computed: the seeds part it extrapolates from was not asked for (--parts)")
    table = report.save(args.out, finished=True)
    print("\n" + table, flush=True)
    print(f"wrote {args.out / OUTPUT_FILES[0]} and {args.out / OUTPUT_FILES[1]}", flush=True)
    return 1 if report.data["failed"] else 0


if __name__ == "__main__":
    sys.exit(main())
