"""The pure training computation: windows sampled on the device and the jitted train step, a
``lax.scan`` of steps over several seeds in one jit (``vmap``-ed, or one after another on CPU).
The training loop around it (checkpoints, logs, resume) is ``ltdt_jax.train``; the same step laid
out on a device mesh is ``ltdt_jax.parallel``.

Keys are derived, never stored: the batch key of step s of seed i is
``fold_in(fold_in(key(i), BATCH_STREAM), s)``, so a resumed run draws the same batches and dropout
masks as an uninterrupted one.
"""
from __future__ import annotations

import functools
from typing import Mapping, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from ltdt_jax import model as ltdt_model
from ltdt_jax.config import ModelConfig, TrainConfig
from ltdt_jax.data import Dataset, returns_to_go

INIT_STREAM, BATCH_STREAM, DROPOUT_STREAM = 0, 1, 2


class DeviceData(NamedTuple):
    """A dataset as one struct of device arrays, passed to jit as an argument."""

    states: jax.Array  # [N, T, *S]
    actions: jax.Array  # [N, T, A]
    rtg: jax.Array  # [N, T] scaled returns-to-go
    task: jax.Array  # [N, D] task embedding of each trajectory
    lang_ids: jax.Array  # [N, T] rows of lang_table
    obs_text_ids: jax.Array  # [N, T] rows of lang_table (zeros when unused)
    lang_table: jax.Array  # [U, D]
    lengths: jax.Array  # [N]
    starts: jax.Array  # [P, 2]: (trajectory, t) of every real step = every window start (padded)
    num_starts: jax.Array  # []: the number of real rows of ``starts``


def _bucket(n: int, minimum: int = 1024) -> int:
    """Round a size up to a power of two, so that datasets which differ only in their number of
    distinct sentences or real steps share one compiled train step."""
    return max(minimum, 1 << max(n - 1, 0).bit_length())


def _pad_rows(x: np.ndarray, rows: int) -> np.ndarray:
    return np.concatenate([x, np.zeros((rows - len(x), *x.shape[1:]), x.dtype)]) if rows > len(x) else x


def to_device(dataset: Dataset, return_scale: float) -> DeviceData:
    traj, t = np.nonzero(dataset.valid)
    starts = np.stack([traj, t], 1).astype(np.int32)
    obs_text = dataset.obs_text_ids if dataset.obs_text_ids is not None else np.zeros_like(dataset.lang_ids)
    return DeviceData(
        states=jnp.asarray(dataset.states),
        actions=jnp.asarray(dataset.actions),
        rtg=jnp.asarray(returns_to_go(dataset.rewards, dataset.valid, return_scale)),
        task=jnp.asarray(dataset.task_table[dataset.task_ids]),
        lang_ids=jnp.asarray(dataset.lang_ids),
        obs_text_ids=jnp.asarray(obs_text),
        lang_table=jnp.asarray(_pad_rows(dataset.lang_table, _bucket(len(dataset.lang_table)))),
        lengths=jnp.asarray(dataset.lengths.astype(np.int32)),
        starts=jnp.asarray(_pad_rows(starts, _bucket(len(starts)))),
        num_starts=jnp.asarray(len(starts), jnp.int32),
    )


def sample_windows(data: DeviceData, key: jax.Array, batch_size: int, context_len: int,
                   obs_text: bool = False) -> dict:
    """B windows of K steps, left-padded with ``mask`` false.

    The start is uniform over all real steps, which samples trajectories in proportion to their
    length and the start uniformly within one, as in the original Decision Transformer; a window
    that runs past the trajectory's end is shifted right and padded on the left.
    """
    K = context_len
    pick = jax.random.randint(key, (batch_size,), 0, data.num_starts)
    traj, start = data.starts[pick, 0], data.starts[pick, 1]  # [B]
    width = jnp.minimum(K, data.lengths[traj] - start)  # real steps in the window
    offsets = jnp.arange(K)[None] - (K - width)[:, None]  # [B, K], < 0 on padding
    mask = offsets >= 0
    t = jnp.where(mask, start[:, None] + offsets, 0)
    rows = traj[:, None]

    def masked(x):  # zero the padding so that nothing leaks from it, whatever the dtype
        return jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 2)), x, jnp.zeros((), x.dtype))

    batch = {
        "task": data.task[traj],
        "states": masked(data.states[rows, t]),
        "actions": masked(data.actions[rows, t]),
        "rtg": masked(data.rtg[rows, t]),
        "lang": masked(data.lang_table[data.lang_ids[rows, t]]),
        "timesteps": t,
        "mask": mask,
    }
    if obs_text:
        batch["obs_text"] = masked(data.lang_table[data.obs_text_ids[rows, t]])
    return batch


def learning_rate_schedule(cfg: TrainConfig):
    """Linear warm-up to ``learning_rate`` (from lr/warmup at step 0, never exactly 0), then
    constant or cosine down to ``min_learning_rate``. It scales the learning rate only, so it
    cannot decay the updates to zero by sitting in front of the optimiser."""

    def schedule(step):
        step = jnp.asarray(step, jnp.float32)
        warm = jnp.minimum((step + 1) / max(cfg.warmup_steps, 1), 1.0) if cfg.warmup_steps else 1.0
        if cfg.schedule == "constant":
            return cfg.learning_rate * warm
        span = max(cfg.num_steps - cfg.warmup_steps, 1)
        progress = jnp.clip((step - cfg.warmup_steps) / span, 0.0, 1.0)
        cosine = cfg.min_learning_rate + 0.5 * (cfg.learning_rate - cfg.min_learning_rate) * (1 + jnp.cos(jnp.pi * progress))
        return jnp.where(step < cfg.warmup_steps, cfg.learning_rate * warm, cosine)

    return schedule


def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    adamw = optax.adamw(learning_rate_schedule(cfg), b1=0.9, b2=0.999, weight_decay=cfg.weight_decay)
    if cfg.grad_clip is None:
        return adamw
    return optax.chain(optax.clip_by_global_norm(cfg.grad_clip), adamw)


def init_train_state(key: jax.Array, model_cfg: ModelConfig, train_cfg: TrainConfig, params=None) -> dict:
    """{"step", "params", "opt_state"} for one seed; ``params`` to start from given weights."""
    if params is None:
        params = ltdt_model.init_params(jax.random.fold_in(key, INIT_STREAM), model_cfg)
    return {"step": jnp.zeros((), jnp.int32), "params": params, "opt_state": make_optimizer(train_cfg).init(params)}


def abstract_train_state(model_cfg: ModelConfig, train_cfg: TrainConfig, num_seeds: int):
    """Shapes and dtypes of a seed-stacked train state (the target an Orbax restore fills), on
    this process's first device, whatever mesh wrote the checkpoint."""
    keys = jnp.arange(num_seeds)
    shapes = jax.eval_shape(jax.vmap(lambda s: init_train_state(jax.random.key(s), model_cfg, train_cfg)), keys)
    local = jax.sharding.SingleDeviceSharding(jax.local_devices()[0])
    return jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=local), shapes)


def train_step(model_cfg: ModelConfig, train_cfg: TrainConfig, state: dict, data: DeviceData,
               stats: Mapping[str, jax.Array], seed: jax.Array, batch_sharding=None):
    """One optimiser step for one seed: (state, metrics).

    ``batch_sharding`` (a ``jax.sharding.Sharding``) lays the sampled windows out over devices
    for data-parallel training (``ltdt_jax.parallel``); the computation is otherwise the same.
    """
    root = jax.random.key(seed)
    step = state["step"]
    batch_key = jax.random.fold_in(jax.random.fold_in(root, BATCH_STREAM), step)
    dropout_key = jax.random.fold_in(jax.random.fold_in(root, DROPOUT_STREAM), step)
    batch = sample_windows(data, batch_key, train_cfg.batch_size, model_cfg.context_len, model_cfg.obs_text)
    if batch_sharding is not None:
        batch = jax.lax.with_sharding_constraint(batch, batch_sharding)

    def loss_fn(params):
        outputs = ltdt_model.apply(params, model_cfg, batch, stats, train=True, dropout_key=dropout_key)
        return ltdt_model.action_loss(model_cfg, outputs, batch)

    loss, grads = jax.value_and_grad(loss_fn)(state["params"])
    updates, opt_state = make_optimizer(train_cfg).update(grads, state["opt_state"], state["params"])
    params = optax.apply_updates(state["params"], updates)
    metrics = {"loss": loss, "grad_norm": optax.global_norm(grads), "lr": learning_rate_schedule(train_cfg)(step)}
    return {"step": step + 1, "params": params, "opt_state": opt_state}, metrics


TRACE_COUNTS: dict[tuple, int] = {}  # how often each chunk function was traced (tests: compile once)


SEED_MODES = ("auto", "vmap", "sequence", "single")


def train_chunk_fn(model_cfg: ModelConfig, train_cfg: TrainConfig, num_steps: int, over_seeds: str = "auto"):
    """jit(over seeds(scan of ``num_steps`` train steps)); data and stats are arguments.

    ``over_seeds``: ``vmap`` the seeds, run them in ``sequence`` (a ``lax.map``), ``auto`` (the
    sequence on CPU, see ``seeds_in_sequence``; vmap elsewhere), or ``single`` (one unstacked seed).
    """
    if over_seeds not in SEED_MODES:
        raise ValueError(f"over_seeds={over_seeds!r}; choose one of {', '.join(SEED_MODES)}")
    if over_seeds == "auto":
        over_seeds = "sequence" if seeds_in_sequence() else "vmap"
    return _train_chunk_fn(model_cfg, train_cfg, num_steps, over_seeds)


@functools.lru_cache(maxsize=None)
def _train_chunk_fn(model_cfg: ModelConfig, train_cfg: TrainConfig, num_steps: int, over_seeds: str):
    key = (model_cfg, train_cfg, num_steps, over_seeds)

    def chunk(state, data, stats, seed):
        TRACE_COUNTS[key] = TRACE_COUNTS.get(key, 0) + 1

        def body(carry, _):
            return train_step(model_cfg, train_cfg, carry, data, stats, seed)

        return jax.lax.scan(body, state, None, length=num_steps)

    chunk_fn = {"single": chunk, "sequence": functools.partial(over_seeds_in_sequence, chunk),
                "vmap": jax.vmap(chunk, in_axes=(0, None, None, 0))}[over_seeds]
    return jax.jit(chunk_fn, donate_argnums=(0,))


def seeds_in_sequence() -> bool:
    """On CPU, seeds run one after another inside the jit: XLA:CPU executes a vmapped matrix
    product (a batched GEMM) or convolution (a grouped one) slower than the seeds in turn,
    e.g. 5 seeds of the ALFWorld preset at 6.12 seed-steps/s vmapped and 6.98 in sequence,
    against 6.56 as 5 separate runs, on one core (benchmarks/README.md). Accelerators vmap."""
    return jax.default_backend() == "cpu"


def over_seeds_in_sequence(fn, stacked, *shared_then_per_seed):
    """``vmap(fn, in_axes=(0, ..., 0))`` (leading and last arguments per seed, the others shared)
    as a ``lax.map``: one seed at a time, inside one jit, compiled once whatever the seed count."""
    *shared, per_seed = shared_then_per_seed
    return jax.lax.map(lambda xs: fn(xs[0], *shared, xs[1]), (stacked, per_seed))


__all__ = [
    "DeviceData", "to_device", "sample_windows", "learning_rate_schedule", "make_optimizer",
    "init_train_state", "abstract_train_state", "train_step", "train_chunk_fn", "seeds_in_sequence",
]
