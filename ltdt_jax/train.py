"""The training loop: one agent per seed, all in one jit (``ltdt_jax.train_step``, or its mesh
layout in ``ltdt_jax.parallel``), Orbax checkpoints with exact resume, metrics and TensorBoard logs.

A resumed run draws the same batches and dropout masks as an uninterrupted one: the keys of a
step are derived from the seed and the step (``ltdt_jax.train_step``), never stored.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import time
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ltdt_jax import parallel as par
from ltdt_jax import tblog
from ltdt_jax.checkpoint import Checkpointer, run_meta
from ltdt_jax.config import ModelConfig, TrainConfig
from ltdt_jax.data import Dataset, check_compatible, stats_dict
from ltdt_jax.errors import RunError
from ltdt_jax.train_step import abstract_train_state, init_train_state, to_device


class TrainingDiverged(RunError):
    """The loss became NaN or infinite."""


@dataclasses.dataclass
class TrainResult:
    state: dict  # seed-stacked train state
    stats: dict
    final_loss: np.ndarray  # [S] mean loss of the last chunk
    steps_per_second: float
    # Seconds of the chunk calls that compiled (or loaded from the persistent cache), less their
    # steps at the other calls' rate; all of those calls when every call compiled.
    compile_seconds: float = 0.0


def _append_jsonl(path: Path, rows: Sequence[Mapping]) -> None:
    with open(path, "a") as f:
        for row in rows:
            f.write(json.dumps(row) + "\n")


def _keep_metrics_up_to(path: Path, step: int) -> None:
    """Rewrite ``metrics.jsonl`` (atomically) with one row per (step, seed) up to ``step``, in order:
    a run killed after writing rows past its last checkpoint redoes those steps, and says them again."""
    if not path.is_file():
        return
    rows = {}
    for line in path.read_text().splitlines():
        try:
            row = json.loads(line)
            key = (int(row["step"]), int(row["seed"]))
        except (ValueError, KeyError, TypeError):
            continue  # a line cut short by a kill
        if key[0] <= step:
            rows[key] = line
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text("".join(rows[k] + "\n" for k in sorted(rows, key=lambda k: k[0])))
    os.replace(tmp, path)


def train(
    model_cfg: ModelConfig,
    train_cfg: TrainConfig,
    dataset: Dataset,
    run_dir: str | os.PathLike,
    seeds: Sequence[int] = (0,),
    *,
    atlas: np.ndarray | None = None,
    init_params: Any = None,
    extra_meta: Mapping[str, Any] | None = None,
    stop_at: int | None = None,
    progress: bool = True,
    parallel: str = "none",
    tensorboard: bool = True,
    log: Callable[[str], None] | None = None,
) -> TrainResult:
    """Train one agent per seed, all in one jit, checkpointing into ``run_dir/checkpoints``.

    A run directory that already holds checkpoints of the same configuration resumes from the
    latest one (an interrupted run continues exactly; a finished one returns at once).
    ``init_params`` (seed-stacked) starts from given weights, e.g. a pre-trained agent for RQ2.
    ``stop_at`` ends this call early at that step (after saving), as a time-boxed slice of the
    run; calling again with the same arguments continues it.
    ``parallel`` (``ltdt_jax.parallel.MODES``) lays seeds and/or the batch over every device of
    every process (call ``ltdt_jax.parallel.initialize`` first on several hosts); ``none`` is the
    single-device path.
    ``tensorboard`` also writes the loss, learning rate and speed of each seed as TensorBoard
    event files, with the agent's hyperparameters, under ``tblog.seed_dir(run_dir, s)``.
    ``log`` receives "resuming <agent> from step N" when a checkpoint is resumed.
    """
    check_compatible(dataset, model_cfg, where=str(dataset.meta.get("path", "dataset")))
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    seeds = [int(s) for s in seeds]
    meta = run_meta(model_cfg, train_cfg, seeds, {"dataset": dataset.meta, **(extra_meta or {})})
    data = to_device(dataset, train_cfg.return_scale)
    stats_np = stats_dict(dataset, atlas, normalise=model_cfg.state_norm == "data")
    stats = {k: jnp.asarray(v) for k, v in stats_np.items()}
    seed_array = jnp.asarray(seeds, jnp.int32)

    ckpt = Checkpointer(run_dir / "checkpoints", max_to_keep=train_cfg.max_to_keep)
    board = tblog.TrainLog(run_dir, seeds, enabled=tensorboard,
                           hparams=tblog.hparams(model_cfg, train_cfg, dataset.meta,
                                                 (extra_meta or {}).get("agent", run_dir.name)))
    try:
        state = _initial_state(ckpt, model_cfg, train_cfg, seeds, init_params)
        step = int(np.asarray(state["step"])[0])
        if step and log is not None:
            log(f"resuming {(extra_meta or {}).get('agent', run_dir.name)} from step {step}")
        metrics_file = run_dir / "metrics.jsonl"
        _keep_metrics_up_to(metrics_file, step)  # rows written after the checkpoint resumed are redone
        mesh = None if parallel == "none" else par.make_mesh(parallel, len(seeds), train_cfg.batch_size)
        if mesh is not None:
            state, data, stats, seed_array = par.place(mesh, state, data, stats, seed_array)
        chunk = train_cfg.steps_per_call
        save_every = max(chunk, math.ceil(train_cfg.checkpoint_every / chunk) * chunk)
        last_saved = ckpt.latest_step()
        final_loss = np.full(len(seeds), np.nan)
        bar = _progress_bar(progress, train_cfg.num_steps, step, f"train {run_dir.name}")
        started, started_step = time.perf_counter(), step
        calls = []  # (compiled, steps, seconds) of every chunk call
        end = train_cfg.num_steps if stop_at is None else min(stop_at, train_cfg.num_steps)
        while step < end:
            n = min(chunk, end - step)
            # Without a mesh this is train_chunk_fn itself; fetch gathers shards held by other processes.
            chunk_fn = par.train_chunk_fn(model_cfg, train_cfg, n, mesh)
            compiled_before, call_started = _compiled_count(chunk_fn), time.perf_counter()
            state, metrics = chunk_fn(state, data, stats, seed_array)
            metrics = par.fetch(metrics)
            loss = np.asarray(metrics["loss"])  # [S, n]
            calls.append((_compiled_count(chunk_fn) != compiled_before, n, time.perf_counter() - call_started))
            if not np.all(np.isfinite(loss)):
                seed_idx, offset = map(int, np.argwhere(~np.isfinite(loss))[0])
                raise TrainingDiverged(
                    f"loss became {loss[seed_idx, offset]} at step {step + offset + 1} (seed "
                    f"{seeds[seed_idx]}); the last good checkpoint is step {last_saved} in {ckpt.directory}. "
                    "Lower the learning rate or check the dataset."
                )
            step += n
            final_loss = loss.mean(1)
            rate = (step - started_step) / max(time.perf_counter() - started, 1e-9)
            lr = float(np.asarray(metrics["lr"])[0, -1])
            grad_norm = np.asarray(metrics["grad_norm"]).mean(1)
            _append_jsonl(metrics_file, [
                {"step": step, "seed": s, "loss": float(final_loss[i]),
                 "grad_norm": float(grad_norm[i]), "lr": lr, "steps_per_s": rate}
                for i, s in enumerate(seeds)
            ])
            board.log(step, final_loss, grad_norm, lr, rate)
            if bar is not None:
                bar.update(n)
                bar.set_postfix(loss=f"{final_loss.mean():.4f}", steps_s=f"{rate:.1f}")
            if step % save_every == 0 or step == end:
                ckpt.save(step, state, stats_np, meta)
                board.flush()
                last_saved = step
        if bar is not None:
            bar.close()
        elapsed = time.perf_counter() - started
        return TrainResult(state=state, stats=stats_np, final_loss=final_loss,
                           steps_per_second=(step - started_step) / elapsed if elapsed > 0 else float("nan"),
                           compile_seconds=compile_seconds(calls))
    finally:
        board.close()
        ckpt.close()


def _compiled_count(fn) -> int:
    """How many executables a jitted function holds (a call that adds one compiled)."""
    size = getattr(fn, "_cache_size", None)
    return size() if size is not None else 0


def compile_seconds(calls: Sequence[tuple[bool, int, float]]) -> float:
    """The compile time in chunk calls (compiled, steps, seconds): each compiling call's seconds
    less its steps at the rate of the calls that did not compile (all of it when none did not)."""
    steady = [(n, s) for compiled, n, s in calls if not compiled]
    per_step = sum(s for _, s in steady) / sum(n for n, _ in steady) if steady else 0.0
    return float(sum(max(s - n * per_step, 0.0) for compiled, n, s in calls if compiled))


def _initial_state(ckpt: Checkpointer, model_cfg, train_cfg, seeds, init_params):
    latest = ckpt.latest_step()
    if latest is not None:
        saved = ckpt.read_meta(latest)
        mine = run_meta(model_cfg, train_cfg, seeds)
        for field in ("model_config", "train_config", "seeds"):
            if json.loads(json.dumps(mine[field])) != saved[field]:
                raise ValueError(
                    f"{ckpt.directory} holds checkpoints of a different {field.replace('_', ' ')} "
                    f"(saved {saved[field]}, asked {mine[field]}); use a new run directory or delete it"
                )
        state, _, _ = ckpt.restore(abstract_train_state(model_cfg, train_cfg, len(seeds)), latest)
        return state
    keys = jnp.asarray(seeds, jnp.int32)
    if init_params is None:
        return jax.vmap(lambda s: init_train_state(jax.random.key(s), model_cfg, train_cfg))(keys)
    return jax.vmap(lambda s, p: init_train_state(jax.random.key(s), model_cfg, train_cfg, p))(keys, init_params)


def _progress_bar(enabled: bool, total: int, initial: int, desc: str):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="step", dynamic_ncols=True)


__all__ = ["train", "TrainingDiverged", "TrainResult"]
