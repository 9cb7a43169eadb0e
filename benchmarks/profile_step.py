"""Where a train step's time goes, by XLA operation: the profile behind benchmarks/README.md part J.

    python benchmarks/profile_step.py --preset messenger              # one core: taskset -c 0 ...
    python benchmarks/profile_step.py --preset metaworld --top 40 --json out.json
    python benchmarks/profile_step.py --preset metaworld --variant flax_dropout   # ab_step.py's variants
    taskset -c 0 python benchmarks/profile_step.py --preset metaworld --torch      # the PyTorch reference

It compiles the project's own train chunk (``ltdt_jax.train_step.train_chunk_fn``, one seed,
``--steps-per-call`` steps in a ``lax.scan``, window sampling included) for a paper preset on the
synthetic data of ``train_step.py``, runs it once to warm up, then once under ``jax.profiler``
with XLA:CPU's per-thunk trace events on (``--xla_cpu_enable_xprof_traceme``). Every executed
thunk (a matrix product handed to YNNPACK, one run by Eigen, an XLA-emitted loop fusion, ...) is
named after its HLO instruction; the instruction's ``op_name`` metadata says which layer and
which pass it belongs to (``transpose(jvp(...))`` is the backward pass). The report sums the time
per step by kind and pass, then by operation with the block index dropped (the layers of a
preset are alike). Times are thread time: on two cores, operations that ran side by side both
count. The trace itself costs a few per cent; compare kinds, not the total with steps/s.

``--torch`` profiles the PyTorch reference's train step instead (``compare.py``'s, same weights
and batch) with ``torch.profiler``, summing each aten operation's self time: the time on the
calling thread, so the two reports compare like with like on one core (``taskset -c 0``).
"""
from __future__ import annotations

import argparse
import collections
import glob
import json
import os
import re
import sys
import tempfile
from pathlib import Path

FLAG = "--xla_cpu_enable_xprof_traceme=true"
if FLAG not in os.environ.get("XLA_FLAGS", ""):  # read when XLA starts, so before jax is imported
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {FLAG}".strip()

sys.path.insert(0, str(Path(__file__).resolve().parent))
import train_step as TS  # noqa: E402  (puts the repository on sys.path too)
from ab_step import VARIANTS  # noqa: E402

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402

from ltdt_jax import train_step as T  # noqa: E402

PREFIX = "jit(chunk)/while/body/closed_call/"


def op_names(hlo_text: str) -> dict[str, str]:
    """HLO instruction name -> its op_name metadata, from a compiled module's text."""
    ops = {}
    for line in hlo_text.splitlines():
        if m := TS._INSTRUCTION.match(line):
            op_name = re.search(r'op_name="([^"]*)"', line)
            ops.setdefault(m.group(1), op_name.group(1) if op_name else "")
    return ops


def kind_of(instruction: str) -> str:
    if instruction.startswith("ynn_fusion"):
        return "YNNPACK fusion (matrix products, reductions)"
    if instruction.startswith(("dot", "convolution")):
        return "Eigen matrix product"
    if instruction.startswith("xnn_fusion") or "onednn" in instruction:
        return "XNNPACK / oneDNN fusion"
    return "XLA loop fusion (elementwise, gathers, transposes)"


def thunk_times(trace_dir: str) -> collections.Counter:
    """Total nanoseconds per thunk (HLO instruction) over the XLA worker threads of a trace."""
    from jax._src.lib import _profile_data

    files = sorted(glob.glob(f"{trace_dir}/**/*.xplane.pb", recursive=True))
    if not files:
        raise SystemExit(f"no .xplane.pb trace was written under {trace_dir}")
    totals = collections.Counter()
    for plane in _profile_data.ProfileData.from_file(files[-1]).planes:
        for line in plane.lines:
            if not line.name.startswith("tf_XLAEigen"):  # XLA:CPU's intra-op threads run the thunks
                continue
            for event in line.events:
                if not event.name.startswith("ThunkExecutor"):
                    totals[event.name] += event.duration_ns
    return totals


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="messenger", choices=TS.PRESETS)
    p.add_argument("--steps-per-call", type=int, default=3, help="train steps in the profiled call")
    p.add_argument("--top", type=int, default=25, help="operations to list")
    p.add_argument("--trajectories", type=int, default=1_000)
    p.add_argument("--json", help="also write the breakdown here")
    p.add_argument("--variant", default="committed", choices=VARIANTS,
                   help="profile the step with one of ab_step.py's changes in place")
    p.add_argument("--torch", action="store_true",
                   help="profile the PyTorch reference's train step instead (torch.profiler, by aten operation)")
    p.add_argument("--torch-threads", type=int, default=len(os.sched_getaffinity(0)),
                   help="torch intra-op threads (default: the cores this process may run on)")
    args = p.parse_args(argv)
    if args.torch and args.variant != "committed":
        p.error("--variant changes ltdt_jax's step; the reference's (--torch) has no variants")
    if args.torch:
        return profile_torch(args)

    model_cfg, train_cfg = TS.preset_configs(args.preset)
    dataset, atlas = TS.synthetic_dataset(args.preset, args.trajectories)
    data, stats = T.to_device(dataset, train_cfg.return_scale), TS.device_stats(dataset, atlas)
    state = T.init_train_state(jax.random.key(0), model_cfg, train_cfg)
    seed = jnp.int32(0)
    with VARIANTS[args.variant]():
        compiled, _ = TS.compile_chunk(model_cfg, train_cfg, args.steps_per_call, state, data, stats, seed)
    state, _ = TS.block(compiled(state, data, stats, seed))  # warm-up
    with tempfile.TemporaryDirectory() as trace_dir:
        jax.profiler.start_trace(trace_dir)
        state, _ = TS.block(compiled(state, data, stats, seed))
        jax.profiler.stop_trace()
        times = thunk_times(trace_dir)

    ops = op_names(compiled.as_text())
    n = args.steps_per_call
    by_kind, by_op = collections.Counter(), collections.Counter()
    for instruction, ns in times.items():
        op_name = ops.get(instruction, "")
        phase = "backward" if "transpose(jvp(" in op_name else "forward"
        kind = kind_of(instruction)
        by_kind[(kind, phase)] += ns
        where = re.sub(r"block_\d+", "block_*", op_name.replace(PREFIX, "")) or "(no op_name)"
        by_op[(kind, where)] += ns
    total = sum(by_kind.values())
    if not total:
        raise SystemExit("the trace holds no thunk events: is XLA:CPU the backend (jax.devices())?")
    products = sum(ns for (kind, where), ns in by_op.items() if where.endswith(("dot_general", "conv_general_dilated")))
    print(f"{args.preset} ({args.variant}): {total / 1e6 / n:.1f} ms of thunk time per step ({n} steps profiled, "
          f"{len(times)} operations; jax {jax.__version__}, {jax.devices()[0].platform}); "
          f"matrix products (dot_general, conv_general_dilated) {products / 1e6 / n:.1f} ms, {100 * products / total:.1f}%")
    print(f"\n{'ms/step':>9} {'share':>6}  kind, pass")
    for (kind, phase), ns in by_kind.most_common():
        print(f"{ns / 1e6 / n:9.1f} {100 * ns / total:5.1f}%  {kind}, {phase}")
    print(f"\n{'ms/step':>9} {'share':>6}  operation (op_name, every block together)")
    for (kind, where), ns in by_op.most_common(args.top):
        print(f"{ns / 1e6 / n:9.1f} {100 * ns / total:5.1f}%  [{kind.split(' (')[0]}] {where[:110]}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "preset": args.preset, "variant": args.variant, "steps": n, "ms_per_step": total / 1e6 / n,
            "matrix_products_ms_per_step": products / 1e6 / n,
            "by_kind": [{"kind": k, "pass": ph, "ms_per_step": ns / 1e6 / n} for (k, ph), ns in by_kind.most_common()],
            "by_op": [{"kind": k, "op": w, "ms_per_step": ns / 1e6 / n} for (k, w), ns in by_op.most_common()],
        }, indent=1))
    return 0


MATMUL_OPS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::mkldnn_convolution", "aten::convolution_backward")


def profile_torch(args) -> int:
    """The reference's train step (compare.py's, same weights and batch) under torch.profiler."""
    import types

    import torch
    from torch.profiler import ProfilerActivity, profile

    from benchmarks.compare import Setup

    torch.set_num_threads(args.torch_threads)
    s = Setup(args.preset, types.SimpleNamespace(batch_size=None, steps=args.steps_per_call,
                                                 trajectories=args.trajectories), "cpu")
    optimizer, scheduler = s.fresh_torch_optimizer()

    def step():
        return s.R.train_step(s.torch_model, optimizer, scheduler, s.torch_batch, s.torch_stats, s.train_cfg)

    step().item()  # warm-up
    n = args.steps_per_call
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(n):
            loss = step()
        loss.item()
    self_us = collections.Counter({e.key: e.self_cpu_time_total for e in prof.key_averages()})
    total = sum(self_us.values())
    products = sum(us for op, us in self_us.items() if op in MATMUL_OPS)
    print(f"{args.preset} (PyTorch reference, {args.torch_threads} thread{'s' * (args.torch_threads > 1)}): "
          f"{total / 1e3 / n:.1f} ms of self CPU time per step ({n} steps profiled; torch {torch.__version__}); "
          f"matrix products ({', '.join(MATMUL_OPS)}) {products / 1e3 / n:.1f} ms, "
          f"{100 * products / total:.1f}%")
    print(f"\n{'ms/step':>9} {'share':>6}  aten operation")
    for op, us in self_us.most_common(args.top):
        print(f"{us / 1e3 / n:9.1f} {100 * us / total:5.1f}%  {op}")
    if args.json:
        Path(args.json).write_text(json.dumps({
            "preset": args.preset, "framework": "torch", "threads": args.torch_threads, "steps": n,
            "ms_per_step": total / 1e3 / n, "matrix_products_ms_per_step": products / 1e3 / n,
            "by_op": [{"op": op, "ms_per_step": us / 1e3 / n} for op, us in self_us.most_common()],
        }, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
