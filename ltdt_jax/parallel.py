"""Training on several devices and hosts with ``jax.sharding``.

A device mesh has two axes: ``seeds`` (independent runs) and ``data`` (the window batch of one
run). The train chunk is the one of ``ltdt_jax.train_step`` (vmap over seeds of a ``lax.scan`` of
steps), compiled for the mesh:

    mesh = make_mesh("auto", num_seeds=4, batch_size=64)     # all devices
    chunk = train_chunk_fn(model_cfg, train_cfg, 100, mesh)
    state, data, stats, seeds = place(mesh, state, data, stats, seeds)
    state, metrics = chunk(state, data, stats, seeds)

* ``data``: each step's batch is sharded over the ``data`` axis (a device computes B / n of the
  windows); parameters and optimiser state are replicated, and XLA adds the all-reduce of the
  gradients. The windows drawn and the dropout masks are those of the single-device step
  (threefry random bits do not depend on the sharding), so a sharded run equals a one-device
  run to float rounding (``tests/test_parallel.py``).
* ``seeds``: the leading seed axis of the stacked train state is sharded over ``seeds``, so a
  sweep of S seeds on n devices puts S / n seeds on each, with no communication at all.
* ``auto`` puts gcd(S, n) devices on ``seeds`` and as many of the rest on ``data`` as split
  the batch evenly (a mesh may leave devices out, never refuses).
* Several hosts: every process calls ``initialize(coordinator, num_processes, process_id)``
  first and then runs the same program with the same inputs; the mesh spans every host's
  devices. ``python -m ltdt_jax.parallel`` (see ``main``) checks such a set-up end to end.

Mode ``none`` is ``ltdt_jax.train_step.train_chunk_fn`` itself: the single-device path is unchanged.
"""
from __future__ import annotations

import argparse
import functools
import math
import re
import time
from typing import Any, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from ltdt_jax import train_step as T
from ltdt_jax.config import ModelConfig, TrainConfig
from ltdt_jax.data import Dataset, vector_state_stats

SEEDS, DATA = "seeds", "data"
MODES = ("none", "data", "seeds", "auto")


def initialize(coordinator_address: str, num_processes: int, process_id: int,
               local_device_ids: Sequence[int] | None = None, cpu_collectives: str = "gloo") -> None:
    """Join a multi-process JAX run (``jax.distributed.initialize``); call it before anything
    else touches JAX, with the same ``coordinator_address`` ("host:port" of process 0) and
    ``num_processes`` in every process and each its own ``process_id`` in [0, num_processes).

    ``cpu_collectives`` picks the CPU backend's cross-process collectives (``gloo``, or
    ``mpi``; ignored on GPU and TPU), which CPU-only multi-process runs need.
    """
    if not re.fullmatch(r"[^:\s]+:\d+", str(coordinator_address)):
        raise ValueError(f"coordinator_address={coordinator_address!r}; give host:port of process 0, e.g. 10.0.0.1:8476")
    if int(num_processes) < 1:
        raise ValueError(f"num_processes={num_processes}; give the number of processes in the run (>= 1)")
    if not 0 <= int(process_id) < int(num_processes):
        raise ValueError(f"process_id={process_id}; give this process's index in [0, {num_processes})")
    if cpu_collectives:
        try:
            jax.config.update("jax_cpu_collectives_implementation", cpu_collectives)
        except (AttributeError, KeyError, ValueError):  # an older or newer jax without the option
            pass
    jax.distributed.initialize(coordinator_address=coordinator_address, num_processes=int(num_processes),
                               process_id=int(process_id),
                               local_device_ids=None if local_device_ids is None else list(local_device_ids))


def mesh_shape(mode: str, num_seeds: int, batch_size: int, num_devices: int) -> tuple[int, int]:
    """(devices on the ``seeds`` axis, devices on the ``data`` axis) for a parallelism mode."""
    if mode not in MODES:
        raise ValueError(f"parallel mode {mode!r}; choose one of {', '.join(MODES)}")
    n = int(num_devices)
    if mode == "none":
        return 1, 1
    seed_devices = {"data": 1, "seeds": n, "auto": math.gcd(int(num_seeds), n)}[mode]
    data_devices = n // seed_devices
    if mode == "auto":  # never refuses: leaves out devices that would split the batch unevenly
        data_devices = math.gcd(data_devices, int(batch_size))
    if num_seeds % seed_devices:
        raise ValueError(f"{num_seeds} seeds cannot be split evenly over {seed_devices} devices; "
                         f"use a multiple of {seed_devices} seeds, or parallel mode 'auto' or 'data'")
    if batch_size % data_devices:
        raise ValueError(f"batch_size {batch_size} cannot be split evenly over {data_devices} devices; "
                         f"use a multiple of {data_devices}, or parallel mode 'seeds'")
    return seed_devices, data_devices


def make_mesh(mode: str, num_seeds: int, batch_size: int, devices: Sequence[Any] | None = None) -> Mesh:
    """A (seeds, data) mesh over ``devices`` (default: every device of every process)."""
    devices = list(jax.devices() if devices is None else devices)
    s, d = mesh_shape(mode, num_seeds, batch_size, len(devices))
    return Mesh(np.asarray(devices[: s * d], dtype=object).reshape(s, d), (SEEDS, DATA))


@functools.lru_cache(maxsize=None)
def train_chunk_fn(model_cfg: ModelConfig, train_cfg: TrainConfig, num_steps: int, mesh: Mesh | None = None):
    """jit(vmap over seeds(scan of ``num_steps`` train steps)) laid out on ``mesh``.

    Takes and returns seed-stacked states like ``ltdt_jax.train_step.train_chunk_fn``; without a
    mesh it is that function. Inputs should be placed with ``place`` (states and seeds sharded
    over ``seeds``, data and stats replicated).
    """
    if mesh is None:
        return T.train_chunk_fn(model_cfg, train_cfg, num_steps)
    batch_sharding = NamedSharding(mesh, P(DATA))  # every batch array's leading axis is the batch

    def chunk(state, data, stats, seed):
        def body(carry, _):
            return T.train_step(model_cfg, train_cfg, carry, data, stats, seed, batch_sharding)

        return jax.lax.scan(body, state, None, length=num_steps)

    # spmd_axis_name: inside the vmap, the seed axis of every constrained array is on ``seeds``.
    chunk_fn = jax.vmap(chunk, in_axes=(0, None, None, 0), spmd_axis_name=SEEDS)
    per_seed, replicated = NamedSharding(mesh, P(SEEDS)), NamedSharding(mesh, P())
    return jax.jit(chunk_fn, in_shardings=(per_seed, replicated, replicated, per_seed),
                   out_shardings=(per_seed, per_seed), donate_argnums=(0,))


def put(tree, sharding: NamedSharding):
    """Host values -> global arrays laid out as ``sharding``. Works across processes: each
    process supplies its own devices' pieces, so every process must pass the same values."""

    def one(x):
        x = np.asarray(x)
        return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])

    return jax.tree_util.tree_map(one, tree)


def place(mesh: Mesh, state, data: T.DeviceData, stats, seeds):
    """(state, data, stats, seeds) laid out for ``train_chunk_fn(..., mesh)``."""
    per_seed, replicated = NamedSharding(mesh, P(SEEDS)), NamedSharding(mesh, P())
    return put(state, per_seed), put(data, replicated), put(dict(stats), replicated), put(seeds, per_seed)


def fetch(tree):
    """Global arrays -> NumPy on every process (gathering shards held by other processes)."""

    def one(x):
        if isinstance(x, jax.Array) and not x.is_fully_addressable and not x.is_fully_replicated:
            from jax.experimental import multihost_utils

            return np.asarray(multihost_utils.process_allgather(x, tiled=True))
        return np.asarray(x)

    return jax.tree_util.tree_map(one, tree)


def seeds_per_device(tree) -> dict[str, int]:
    """How many seeds of a seed-stacked tree each local device holds: {device: count}."""
    leaf = jax.tree_util.tree_leaves(tree)[0]
    return {str(s.device): int(s.data.shape[0]) for s in leaf.addressable_shards}


# -- a self-check and a launch example: python -m ltdt_jax.parallel ---------------------------

def _random_dataset(num_traj: int, max_len: int, state_dim: int, num_actions: int, lang_dim: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    lengths = rng.integers(2, max_len + 1, num_traj)
    valid = np.arange(max_len)[None] < lengths[:, None]
    states = rng.standard_normal((num_traj, max_len, state_dim), dtype=np.float32) * valid[..., None]
    mean, std = vector_state_stats(states, valid)
    return Dataset(
        states=states, actions=(rng.integers(0, num_actions, (num_traj, max_len, 1)) * valid[..., None]).astype(np.int32),
        rewards=np.where(valid, rng.random((num_traj, max_len)), 0).astype(np.float32), valid=valid,
        task_ids=np.zeros(num_traj, np.int32), task_table=rng.standard_normal((1, lang_dim), dtype=np.float32),
        lang_ids=np.where(valid, rng.integers(0, 50, (num_traj, max_len)), 0).astype(np.int32),
        lang_table=rng.standard_normal((50, lang_dim), dtype=np.float32), state_mean=mean, state_std=std,
        sentences=[str(i) for i in range(50)], tasks=["task"], meta={"env": "synthetic"},
    )


def main(argv=None) -> None:
    """Train a small model on random data with a parallel mode, on every device of every
    process, and compare it with the same run on one device (process 0's first)."""
    parser = argparse.ArgumentParser(description=main.__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--parallel", default="auto", choices=MODES)
    parser.add_argument("--seeds", type=int, default=0, help="number of seeds (default: one per device on the seeds axis, at least 2)")
    parser.add_argument("--batch-size", type=int, default=0, help="default: 8 per device")
    parser.add_argument("--steps", type=int, default=10)
    parser.add_argument("--coordinator", default=None, help="host:port of process 0 (a multi-process run)")
    parser.add_argument("--num-processes", type=int, default=1)
    parser.add_argument("--process-id", type=int, default=0)
    args = parser.parse_args(argv)
    if args.coordinator:
        initialize(args.coordinator, args.num_processes, args.process_id)
    elif args.num_processes != 1:
        parser.error("--num-processes > 1 needs --coordinator host:port")
    n = jax.device_count()
    num_seeds = args.seeds or max(2, n if args.parallel == "seeds" else 2)
    batch_size = args.batch_size or 8 * n
    model_cfg = ModelConfig(state_shape=(4,), action_heads=(3,), lang_dim=8, embed_dim=32, n_layers=2, n_heads=2,
                            context_len=4, max_timestep=16, dropout=0.1)
    train_cfg = TrainConfig(batch_size=batch_size, learning_rate=1e-3, warmup_steps=2, num_steps=args.steps,
                            steps_per_call=args.steps)
    dataset = _random_dataset(64, 12, 4, 3, 8)
    data = T.to_device(dataset, 1.0)
    stats = {"mean": jnp.asarray(dataset.state_mean), "std": jnp.asarray(dataset.state_std)}
    seeds = np.arange(num_seeds, dtype=np.int32)
    init = jax.vmap(lambda s: T.init_train_state(jax.random.key(s), model_cfg, train_cfg))
    mesh = make_mesh(args.parallel, num_seeds, batch_size)
    state = init(jnp.asarray(seeds))
    placed = place(mesh, fetch(state), fetch(data), fetch(stats), seeds)
    chunk = train_chunk_fn(model_cfg, train_cfg, args.steps, mesh)
    started = time.perf_counter()
    out, metrics = chunk(*placed)
    loss, params = fetch(metrics["loss"]), fetch(out["params"])  # collectives: every process takes part
    seconds = time.perf_counter() - started
    where = seeds_per_device(out["params"])
    print(f"process {jax.process_index()}/{jax.process_count()}: {n} devices, mesh {dict(mesh.shape)}, "
          f"{num_seeds} seeds x batch {batch_size}; local seeds per device {where}; "
          f"{args.steps} steps in {seconds:.1f} s (compile included); final loss per seed {np.round(loss[:, -1], 5)}")
    if jax.process_index() == 0:
        one = T.train_chunk_fn(model_cfg, train_cfg, args.steps)
        local = jax.local_devices()[0]
        ref_state, ref_metrics = one(jax.device_put(init(jnp.asarray(seeds)), local), jax.device_put(data, local),
                                     jax.device_put(stats, local), jax.device_put(jnp.asarray(seeds), local))
        ref_loss = np.asarray(ref_metrics["loss"])
        diff = float(np.abs(loss - ref_loss).max())
        pdiff = max(float(np.abs(a - b).max()) for a, b in zip(jax.tree_util.tree_leaves(params),
                                                              jax.tree_util.tree_leaves(fetch(ref_state["params"]))))
        print(f"one-device run of the same seeds: max |loss difference| {diff:.2e}, max |parameter difference| {pdiff:.2e}")


if __name__ == "__main__":
    main()
