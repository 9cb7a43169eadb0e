"""The Language-Teachable Decision Transformer, in Flax Linen used functionally.

    params  = init_params(key, cfg)
    outputs = apply(params, cfg, batch, stats, train=False, dropout_key=None)
    loss    = action_loss(cfg, outputs, batch)

The sequence is one task-description token followed by (return-to-go, state, language, action)
for each of K steps: 4K + 1 tokens. (The paper writes a step as (R, s, a, l); the official code
interleaves language before the action, which is what lets a_t see the feedback of its own step.)

``batch`` holds, for B windows of K steps (left-padded, ``mask`` false on padding):
    task        [B, D]        task-description embedding
    states      [B, K, *S]    raw states (normalised here with ``stats``)
    obs_text    [B, K, D]     text-observation embeddings (only if ``cfg.obs_text``)
    lang        [B, K, D]     feedback embeddings
    rtg         [B, K]        scaled returns-to-go
    timesteps   [B, K]        absolute timesteps
    actions     [B, K, A]     int32 class ids per head (or floats, continuous)
    mask        [B, K]        bool, true on real steps
``stats`` holds ``mean`` and ``std`` of the states (of the rendered image for ``tiles``) and, for
``tiles``, the sprite ``atlas`` [num_tiles, P, P, 3].

Flax stays inside this file: the rest of the project sees pytrees and functions.
"""
from __future__ import annotations

from typing import Any, Mapping

import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from ltdt_jax.config import ModelConfig

Array = jax.Array


def _activation(name: str):
    return {"relu": nn.relu, "gelu": nn.gelu}[name]


@jax.custom_vjp
def matmul_2d(x: Array, w: Array) -> Array:
    """``x @ w`` for x [M, K] and w [K, N], whose weight gradient XLA:CPU runs faster.

    Autodiff writes the weight gradient ``x.T @ g`` as a product that contracts the rows of both
    operands, which XLA:CPU gives to Eigen instead of YNNPACK, at 0.6-0.75x the rate of the
    forward's products of the same size (``benchmarks/profile_step.py``). On CPU the backward
    materialises the transpose of the narrower of x and g (``optimization_barrier`` keeps XLA
    from folding it back into the product), so YNNPACK runs it: train steps 1.03-1.08x faster
    at the transformer presets (benchmarks/README.md part J). Other backends keep ``x.T @ g``.
    """
    return x @ w


def _matmul_2d_fwd(x, w):
    return x @ w, (x, w)


def _matmul_2d_bwd(residuals, g):
    x, w = residuals
    if jax.default_backend() != "cpu":
        return g @ w.T, x.T @ g
    barrier = jax.lax.optimization_barrier
    if x.shape[1] <= g.shape[1]:
        dw = barrier(x.T) @ g
    else:  # transpose g, the narrower; the barrier on the product keeps the last .T outside it
        dw = barrier(barrier(g.T) @ x).T
    return g @ w.T, dw


matmul_2d.defvjp(_matmul_2d_fwd, _matmul_2d_bwd)


class _Dense(nn.Module):
    """``nn.Dense`` on a 2-D input (same parameters, names and initial values) through ``matmul_2d``."""

    features: int
    dtype: Any = jnp.float32
    use_bias: bool = True

    @nn.compact
    def __call__(self, x: Array) -> Array:
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (x.shape[-1], self.features), jnp.float32)
        y = matmul_2d(x.astype(self.dtype), kernel.astype(self.dtype))
        if self.use_bias:
            y = y + self.param("bias", nn.initializers.zeros_init(), (self.features,), jnp.float32).astype(self.dtype)
        return y


class Dense2D(nn.Module):
    """A Dense layer applied to the 2-D (rows, features) view of its input.

    XLA:CPU emits one large GEMM for a 2-D operand instead of a batched one; this is measurably
    faster for the small per-token matrices of this model. Its parameters are an ``nn.Dense``'s
    named ``dense`` (checkpoints of either load in the other).
    """

    features: int
    dtype: Any = jnp.float32
    use_bias: bool = True

    @nn.compact
    def __call__(self, x: Array) -> Array:
        lead = x.shape[:-1]
        y = _Dense(self.features, dtype=self.dtype, use_bias=self.use_bias, name="dense")(x.reshape(-1, x.shape[-1]))
        return y.reshape(*lead, self.features)


class Dropout(nn.Module):
    """Inverted dropout, as ``nn.Dropout``, drawing 16 random bits per element instead of 32.

    ``nn.Dropout`` compares a float32 uniform per element, and JAX's threefry makes each one
    from a whole threefry2x32 block; here one block's 32 bits serve two elements, halving the
    random-number work, which is most of dropout's cost on CPU (whole train steps 1.003-1.037x on
    one core, benchmarks/README.md part K). The rate is ``rate`` rounded to a
    multiple of 2^-16 (0.1 -> 0.1000061), and kept elements are scaled by the inverse of that
    rounded keep probability, so each output's expectation is its input, as with ``nn.Dropout``.
    """

    rate: float

    @nn.compact
    def __call__(self, x: Array, deterministic: bool) -> Array:
        if deterministic or self.rate == 0.0:
            return x
        if not 0.0 <= self.rate < 1.0:
            raise ValueError(f"dropout rate {self.rate} is not in [0, 1)")
        dropped = round(self.rate * 65536)  # of 65,536 equally likely 16-bit values
        words = jax.random.bits(self.make_rng("dropout"), ((x.size + 1) // 2,), jnp.uint32)
        bits = jax.lax.bitcast_convert_type(words, jnp.uint16).reshape(-1)[: x.size].reshape(x.shape)
        scale = jnp.asarray(65536 / (65536 - dropped), x.dtype)
        return jnp.where(bits >= dropped, x * scale, jnp.zeros((), x.dtype))


class CausalSelfAttention(nn.Module):
    cfg: ModelConfig

    @nn.compact
    def __call__(self, x: Array, attend: Array, train: bool) -> Array:
        cfg = self.cfg
        dtype = jnp.dtype(cfg.compute_dtype)
        B, T, C = x.shape
        head_dim = C // cfg.n_heads
        qkv = Dense2D(3 * C, dtype=dtype, use_bias=False, name="qkv")(x)  # [B, T, 3C]
        q, k, v = jnp.split(qkv, 3, axis=-1)
        # Biases for queries and values only. A key bias shifts every score of a query by the same
        # amount, so its gradient is zero in exact arithmetic; Adam would turn the rounding noise of
        # that zero into lr-sized updates, and runs would differ with the batch layout.
        bias = self.param("qv_bias", nn.initializers.zeros, (2 * C,))
        q, v = q + bias[:C].astype(dtype), v + bias[C:].astype(dtype)
        # [B, T, C] -> [B, heads, T, head_dim]
        q, k, v = (t.reshape(B, T, cfg.n_heads, head_dim).transpose(0, 2, 1, 3) for t in (q, k, v))
        scores = jnp.einsum("bhqd,bhkd->bhqk", q, k).astype(jnp.float32) / jnp.sqrt(head_dim)
        scores = jnp.where(attend[:, None], scores, jnp.finfo(jnp.float32).min)
        weights = jax.nn.softmax(scores, axis=-1)
        weights = Dropout(cfg.dropout)(weights, deterministic=not train)
        y = jnp.einsum("bhqk,bhkd->bhqd", weights.astype(dtype), v)
        y = y.transpose(0, 2, 1, 3).reshape(B, T, C)
        y = Dense2D(C, dtype=dtype, name="proj")(y)
        return Dropout(cfg.dropout)(y, deterministic=not train)


class Block(nn.Module):
    """GPT-2 pre-LayerNorm block: x + attn(ln(x)); x + mlp(ln(x))."""

    cfg: ModelConfig

    @nn.compact
    def __call__(self, x: Array, attend: Array, train: bool) -> Array:
        cfg = self.cfg
        dtype = jnp.dtype(cfg.compute_dtype)
        x = x + CausalSelfAttention(cfg, name="attn")(nn.LayerNorm(name="ln_1")(x), attend, train)
        h = Dense2D(4 * cfg.embed_dim, dtype=dtype, name="fc")(nn.LayerNorm(name="ln_2")(x))
        h = Dense2D(cfg.embed_dim, dtype=dtype, name="fc_out")(_activation(cfg.activation)(h))
        return x + Dropout(cfg.dropout)(h, deterministic=not train)


class StateEncoder(nn.Module):
    """Normalised state [B, K, *S] -> [B, K, embed_dim]."""

    cfg: ModelConfig

    @nn.compact
    def __call__(self, states: Array, stats: Mapping[str, Array]) -> Array:
        cfg = self.cfg
        dtype = jnp.dtype(cfg.compute_dtype)
        B, K = states.shape[:2]
        if cfg.state_encoder == "tiles":
            states = render_tiles(states, stats["atlas"])  # [B, K, V*P, V*P, 3] uint8
        x = (states.astype(jnp.float32) - stats["mean"]) / stats["std"]
        if cfg.state_encoder in ("linear", "mlp"):
            x = x.reshape(B, K, -1)
            if cfg.state_encoder == "mlp":
                x = _activation(cfg.activation)(Dense2D(cfg.embed_dim, dtype=dtype, name="hidden")(x))
            return Dense2D(cfg.embed_dim, dtype=dtype, name="out")(x)
        # CNN over [B*K, H, W, C] images.
        x = x.reshape(B * K, *x.shape[2:]).astype(dtype)
        for i, channels in enumerate(cfg.cnn_channels):
            x = nn.relu(StridedConv(channels, dtype=dtype, name=f"conv_{i}")(x))
        x = x.reshape(B * K, -1)
        x = nn.relu(nn.Dense(cfg.cnn_hidden, dtype=dtype, name="cnn_dense")(x))
        x = nn.Dense(cfg.embed_dim, dtype=dtype, name="out")(x)
        return x.reshape(B, K, cfg.embed_dim)


class StridedConv(nn.Module):
    """``nn.Conv(features, (3, 3), strides=(2, 2))`` with "SAME" padding, the same parameters
    (``kernel`` [3, 3, C, features], ``bias``) and the same result up to rounding, computed as one
    matrix product over the nine strided slices of the padded input (im2col).

    Why not ``nn.Conv``: XLA:CPU runs a stride-2 convolution's gradients (a convolution with a
    dilated input, and one with a dilated kernel) as a naive emitted loop instead of its Eigen
    convolution; one step of the paper-size HomeGrid CNN took minutes on one core that way
    (benchmarks/README.md). The slices' gradients are pads and the product's are matrix products.
    """

    features: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x: Array) -> Array:
        N, H, W, C = x.shape
        kernel = self.param("kernel", nn.initializers.lecun_normal(), (3, 3, C, self.features), jnp.float32)
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,), jnp.float32)
        (lo_h, hi_h), (lo_w, hi_w) = jax.lax.padtype_to_pads((H, W), (3, 3), (2, 2), "SAME")
        x = jnp.pad(x, ((0, 0), (lo_h, hi_h), (lo_w, hi_w), (0, 0)))
        Ho, Wo = -(-H // 2), -(-W // 2)
        patches = jnp.concatenate([x[:, i:i + 2 * Ho - 1:2, j:j + 2 * Wo - 1:2] for i in range(3) for j in range(3)], -1)
        y = patches.astype(self.dtype) @ kernel.reshape(9 * C, self.features).astype(self.dtype)
        return y + bias.astype(self.dtype)


def render_tiles(tile_ids: Array, atlas: Array) -> Array:
    """Tile-id views [..., V, V] -> images [..., V*P, V*P, 3] by gathering P x P atlas sprites."""
    *lead, V, W = tile_ids.shape
    P = atlas.shape[1]
    tiles = atlas[tile_ids]  # [..., V, W, P, P, 3]
    n = len(lead)
    perm = (*range(n), n, n + 2, n + 1, n + 3, n + 4)  # [..., V, P, W, P, 3]
    return tiles.transpose(perm).reshape(*lead, V * P, W * P, atlas.shape[-1])


class LTDT(nn.Module):
    cfg: ModelConfig

    @nn.compact
    def __call__(self, batch: Mapping[str, Array], stats: Mapping[str, Array], train: bool):
        cfg = self.cfg
        dtype = jnp.dtype(cfg.compute_dtype)
        B, K = batch["mask"].shape
        H = cfg.embed_dim

        time = nn.Embed(cfg.max_timestep, H, name="timestep")(
            jnp.clip(batch["timesteps"], 0, cfg.max_timestep - 1)
        )  # [B, K, H]
        task = Dense2D(H, dtype=dtype, name="task")(batch["task"])[:, None]  # [B, 1, H]
        returns = Dense2D(H, dtype=dtype, name="rtg")(batch["rtg"][..., None])
        if "state_embedding" in batch:  # encoded earlier (``encode_states``), e.g. by the evaluator's cache
            state = batch["state_embedding"].astype(dtype)
        else:
            state = StateEncoder(cfg, name="state")(batch["states"], stats)
        if cfg.obs_text:
            state = state + Dense2D(H, dtype=dtype, name="obs_text")(batch["obs_text"])
        lang_in = batch["lang"]
        if cfg.pad_language == "silence":
            if "empty_lang" not in stats:
                raise ValueError("pad_language='silence' needs stats['empty_lang'], the silence embedding; "
                                 "regenerate the dataset (datasets now store it as lang_table row meta['silence_id'])")
            lang_in = jnp.where(batch["mask"][..., None], lang_in, jnp.asarray(stats["empty_lang"], lang_in.dtype))
        lang = Dense2D(H, dtype=dtype, name="lang")(lang_in)
        if cfg.action_heads:
            # One embedding table per head, summed: the same as a Linear layer on concatenated
            # one-hots. Padding ids (< 0) are clipped; padded tokens are masked out anyway.
            actions = jnp.clip(batch["actions"], 0)
            action = sum(
                nn.Embed(n, H, name=f"action_{i}")(actions[..., i]) for i, n in enumerate(cfg.action_heads)
            )
        else:
            action = Dense2D(H, dtype=dtype, name="action")(batch["actions"])

        # [B, K, 4, H] -> [B, 4K, H] in the order (R, s, l, a) per step; then the task token first.
        steps = jnp.stack([returns, state, lang, action], axis=2) + time[:, :, None].astype(dtype)
        x = jnp.concatenate([task.astype(dtype), steps.reshape(B, 4 * K, H)], axis=1)
        x = nn.LayerNorm(name="ln_embed")(x)
        x = Dropout(cfg.dropout)(x, deterministic=not train)

        # A token may attend to earlier tokens that are not padding (with pad_language="silence",
        # padding too, as silent steps); the task token always.
        real = batch["mask"] if cfg.pad_language == "masked" else jnp.ones_like(batch["mask"])
        valid = jnp.concatenate([jnp.ones((B, 1), bool), jnp.repeat(real, 4, axis=1)], axis=1)
        causal = jnp.tril(jnp.ones((4 * K + 1, 4 * K + 1), bool))
        attend = causal[None] & valid[:, None, :]  # [B, T, T]
        for i in range(cfg.n_layers):
            x = Block(cfg, name=f"block_{i}")(x, attend, train)
        x = nn.LayerNorm(name="ln_final")(x)

        offset = {"state": 2, "language": 3}[cfg.readout]  # token index within a step, +1 for task
        readout = x[:, offset::4][:, :K]  # [B, K, H]
        if cfg.action_heads:
            logits = Dense2D(sum(cfg.action_heads), dtype=dtype, name="head")(readout).astype(jnp.float32)
            splits = np.cumsum(cfg.action_heads)[:-1].tolist()  # static: the config's head sizes
            return {"logits": jnp.split(logits, splits, axis=-1)}
        return {"action": Dense2D(cfg.continuous_action_dim, dtype=dtype, name="head")(readout).astype(jnp.float32)}


def init_params(key: Array, cfg: ModelConfig) -> Any:
    """Fresh parameters for ``cfg`` (shapes from a dummy batch of one window)."""
    batch, stats = dummy_inputs(cfg, batch_size=1)
    return LTDT(cfg).init({"params": key}, batch, stats, train=False)["params"]


def apply(params, cfg: ModelConfig, batch, stats, train: bool = False, dropout_key: Array | None = None):
    rngs = {"dropout": dropout_key} if train else {}
    return LTDT(cfg).apply({"params": params}, batch, stats, train, rngs=rngs)


def encode_states(params, cfg: ModelConfig, states: Array, stats) -> Array:
    """The state encoder alone: states [B, K, *S] -> [B, K, embed_dim], what ``apply`` computes
    for them; pass it back as ``batch["state_embedding"]`` (in place of ``states``)."""
    return StateEncoder(cfg).apply({"params": params["state"]}, states, stats)


def action_loss(cfg: ModelConfig, outputs, batch) -> Array:
    """Mean over real steps of the action loss (summed over heads); padding never contributes."""
    mask = batch["mask"].astype(jnp.float32)
    denom = jnp.maximum(mask.sum(), 1.0)
    if not cfg.action_heads:
        err = ((outputs["action"] - batch["actions"]) ** 2).mean(-1)
        return (err * mask).sum() / denom
    total = 0.0
    for i, logits in enumerate(outputs["logits"]):
        target = jnp.clip(batch["actions"][..., i], 0)
        if cfg.loss == "ce":
            per_step = -jnp.take_along_axis(jax.nn.log_softmax(logits), target[..., None], -1)[..., 0]
        else:  # official code: BCE-with-logits on one-hot targets, averaged over classes
            one_hot = jax.nn.one_hot(target, logits.shape[-1])
            per_step = (jnp.maximum(logits, 0) - logits * one_hot + jnp.log1p(jnp.exp(-jnp.abs(logits)))).mean(-1)
        total = total + (per_step * mask).sum() / denom
    return total


def dummy_inputs(cfg: ModelConfig, batch_size: int = 1, num_tiles: int = 2, tile_px: int = 32):
    """Zero inputs of the right shapes (for init and shape checks)."""
    B, K, D = batch_size, cfg.context_len, cfg.lang_dim
    state_dtype = jnp.int32 if cfg.state_encoder == "tiles" else jnp.float32
    action_dtype = jnp.int32 if cfg.action_heads else jnp.float32
    batch = {
        "task": jnp.zeros((B, D)),
        "states": jnp.zeros((B, K, *cfg.state_shape), state_dtype),
        "lang": jnp.zeros((B, K, D)),
        "rtg": jnp.zeros((B, K)),
        "timesteps": jnp.zeros((B, K), jnp.int32),
        "actions": jnp.zeros((B, K, cfg.action_width), action_dtype),
        "mask": jnp.ones((B, K), bool),
    }
    if cfg.obs_text:
        batch["obs_text"] = jnp.zeros((B, K, D))
    if cfg.state_encoder == "tiles":
        V, W = cfg.state_shape
        image = (V * tile_px, W * tile_px, 3)
        stats = {"mean": jnp.zeros(image), "std": jnp.ones(image),
                 "atlas": jnp.zeros((num_tiles, tile_px, tile_px, 3), jnp.uint8)}
    else:
        stats = {"mean": jnp.zeros(cfg.state_shape), "std": jnp.ones(cfg.state_shape)}
    if cfg.pad_language == "silence":
        stats["empty_lang"] = jnp.zeros((D,))
    return batch, stats


def count_params(params) -> int:
    return sum(x.size for x in jax.tree_util.tree_leaves(params))
