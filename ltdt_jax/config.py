"""Frozen configuration dataclasses and the paper's presets.

A ``ModelConfig`` says what the network is; a ``TrainConfig`` how it is optimised. Both are
hashable, so they can be static arguments to ``jax.jit``. The environment fixes the state shape
and the action heads; a preset fixes the rest (the paper's Appendix tables, one per environment).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping


@dataclasses.dataclass(frozen=True)
class ModelConfig:
    state_shape: tuple[int, ...]
    """Shape of one state: ``(d,)`` for vectors, ``(H, W, C)`` images, ``(V, V)`` tile-id views."""
    action_heads: tuple[int, ...] = ()
    """Number of classes of each categorical action head (several heads = multi-discrete)."""
    continuous_action_dim: int = 0
    """If > 0 (and ``action_heads`` is empty) the action is a float vector with an MSE head."""
    lang_dim: int = 384
    """Size of the sentence embeddings (task description, feedback, text observations)."""
    embed_dim: int = 128
    """Width of the transformer (the paper's "embedding dimension")."""
    n_layers: int = 3
    n_heads: int = 1
    context_len: int = 10
    """K: steps per window; the sequence has 4K + 1 tokens."""
    max_timestep: int = 100
    """Size of the timestep-embedding table; later timesteps are clipped to the last entry."""
    dropout: float = 0.1
    activation: str = "relu"
    """``relu`` (the paper) or ``gelu`` (GPT-2)."""
    state_encoder: str = "linear"
    """``linear`` or ``mlp`` for vectors; ``cnn`` for images; ``tiles`` for tile-id views that are
    rendered to images on the device from a sprite atlas and then go through the CNN."""
    cnn_channels: tuple[int, ...] = (32, 64, 64, 64)
    """Output channels of the CNN's stride-2 3x3 convolutions (96 px -> 6 px with four)."""
    cnn_hidden: int = 512
    """Width of the dense layer after the CNN."""
    obs_text: bool = False
    """The state also has a text observation; its sentence embedding is concatenated with it."""
    readout: str = "language"
    """Token whose output predicts a_t. ``language`` (default, the paper: a_t sees the feedback of
    its own step, which holds the foresight for it) or ``state`` (the official code: l_t unseen)."""
    loss: str = "ce"
    """``ce``: masked cross-entropy (the paper). ``bce_onehot``: BCE on one-hot targets (the
    official HomeGrid/ALFWorld code)."""
    pad_language: str = "masked"
    """``masked``: a window's left padding is masked out of attention (the Decision Transformer's
    way, and the official HomeGrid/ALFWorld code's). ``silence``: padded steps are attended, with
    the silence embedding as their language (the official Messenger/MetaWorld code, whose padding
    is unmasked and whose language pad value is ``encode("")``), so every short window shows the
    agent silence; the loss still leaves padded steps out."""
    state_norm: str = "data"
    """``data``: states are normalised with the training data's per-feature mean and std (ours; the
    paper says nothing; the official HomeGrid/ALFWorld code, and Messenger's with fixed files).
    ``none``: mean 0 and std 1, states as the environment gives them (the official MetaWorld code)."""
    compute_dtype: str = "float32"
    """dtype of the matrix products (``bfloat16`` for mixed precision); parameters stay fp32."""

    def __post_init__(self):
        checks = {
            "activation": ("relu", "gelu"),
            "state_encoder": ("linear", "mlp", "cnn", "tiles"),
            "readout": ("language", "state"),
            "loss": ("ce", "bce_onehot"),
            "compute_dtype": ("float32", "bfloat16"),
            "pad_language": ("masked", "silence"),
            "state_norm": ("data", "none"),
        }
        for field, allowed in checks.items():
            if getattr(self, field) not in allowed:
                raise ValueError(f"ModelConfig.{field}={getattr(self, field)!r}; choose one of {allowed}")
        if bool(self.action_heads) == bool(self.continuous_action_dim):
            raise ValueError("give either action_heads (categorical) or continuous_action_dim, not both")
        if self.embed_dim % self.n_heads:
            raise ValueError(f"embed_dim={self.embed_dim} is not divisible by n_heads={self.n_heads}")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"ModelConfig.dropout={self.dropout!r}; give a rate in [0, 1)")

    @property
    def seq_len(self) -> int:
        return 4 * self.context_len + 1

    @property
    def action_width(self) -> int:
        """Number of integers (categorical) or floats (continuous) in one action."""
        return len(self.action_heads) or self.continuous_action_dim


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    batch_size: int = 64
    learning_rate: float = 1e-4
    weight_decay: float = 1e-4
    grad_clip: float | None = 0.25
    """Clip by global norm; ``None`` for no clipping."""
    warmup_steps: int = 10_000
    """Linear warm-up from 0 to ``learning_rate`` (then constant, or cosine to ``min_learning_rate``)."""
    schedule: str = "constant"
    """After warm-up: ``constant`` or ``cosine`` (down to ``min_learning_rate`` at ``num_steps``)."""
    min_learning_rate: float = 0.0
    num_steps: int = 30_000
    steps_per_call: int = 100
    """Train steps fused into one jitted ``lax.scan`` call."""
    checkpoint_every: int = 1_000
    """Save a checkpoint every this many steps (rounded up to a multiple of ``steps_per_call``)."""
    max_to_keep: int = 3
    return_scale: float = 1.0
    """Returns-to-go are divided by this."""
    target_return: float = 1.5
    """Return-to-go the agent is conditioned on at evaluation (raw units)."""

    def __post_init__(self):
        if self.schedule not in ("constant", "cosine"):
            raise ValueError(f"TrainConfig.schedule={self.schedule!r}; choose 'constant' or 'cosine'")
        for field in ("batch_size", "num_steps", "steps_per_call"):
            if getattr(self, field) < 1:
                raise ValueError(f"TrainConfig.{field} must be >= 1, got {getattr(self, field)}")


# The paper's Appendix hyperparameter tables. The environment supplies state shape, actions and
# the return scale and target (they depend on its reward: see each EnvSpec).
# Where the official code differs, the comment says how; pass overrides to get its behaviour.
PRESETS: dict[str, dict[str, Mapping[str, Any]]] = {
    "homegrid": {
        # cnn_hidden sizes the whole model to about 2.9 M parameters (11.7 MB in fp32), near the
        # paper's 12.2 MB HomeGrid checkpoint (the official CNN was never published).
        "model": dict(n_layers=3, n_heads=1, embed_dim=128, context_len=10, state_encoder="tiles",
                      cnn_hidden=896),
        # paper: warm-up 1e5 steps; the official code warms up over 1e4 (warmup_steps=10_000).
        "train": dict(batch_size=64, learning_rate=1e-4, weight_decay=1e-4, grad_clip=0.25,
                      warmup_steps=100_000, num_steps=30_000),
    },
    "alfworld": {
        "model": dict(n_layers=3, n_heads=1, embed_dim=128, context_len=10, obs_text=True),
        "train": dict(batch_size=64, learning_rate=1e-3, weight_decay=1e-4, grad_clip=0.25,
                      warmup_steps=0, schedule="cosine", min_learning_rate=1e-5, num_steps=30_000),
    },
    "messenger": {
        # official code: embed_dim 256, K 6, Adam, no clipping (see official_code_notes.md 8.4).
        "model": dict(n_layers=5, n_heads=2, embed_dim=128, context_len=10),
        "train": dict(batch_size=128, learning_rate=1e-3, weight_decay=1e-4, grad_clip=0.25,
                      warmup_steps=100_000, num_steps=30_000),
    },
    "metaworld": {
        "model": dict(n_layers=5, n_heads=2, embed_dim=256, context_len=12),
        # The paper lists no gradient clipping for MetaWorld.
        "train": dict(batch_size=128, learning_rate=1e-5, weight_decay=1e-4, grad_clip=None,
                      warmup_steps=100_000, num_steps=30_000),
    },
    # A small, fast preset for tests and laptop smoke runs.
    "tiny": {
        "model": dict(n_layers=1, n_heads=1, embed_dim=32, context_len=4, dropout=0.0),
        "train": dict(batch_size=16, learning_rate=1e-3, weight_decay=1e-4, grad_clip=1.0,
                      warmup_steps=10, num_steps=200, steps_per_call=50, checkpoint_every=100),
    },
}

# Few-shot adaptation (RQ2) overrides of the pre-training preset, from the same tables.
ADAPT_OVERRIDES: dict[str, Mapping[str, Any]] = {
    "homegrid": dict(num_steps=3_000),
    "alfworld": dict(num_steps=3_000),
    "messenger": dict(batch_size=1, learning_rate=1e-4, num_steps=3_000),
    "metaworld": dict(batch_size=5, learning_rate=1e-6, num_steps=3_000),
    "tiny": dict(num_steps=100),
}


def make_configs(
    preset: str,
    *,
    state_shape: tuple[int, ...],
    action_heads: tuple[int, ...] = (),
    continuous_action_dim: int = 0,
    lang_dim: int,
    max_timestep: int,
    model_overrides: Mapping[str, Any] | None = None,
    train_overrides: Mapping[str, Any] | None = None,
) -> tuple[ModelConfig, TrainConfig]:
    """The (model, train) configs of a preset for an environment's shapes, with overrides."""
    if preset not in PRESETS:
        raise ValueError(f"unknown preset {preset!r}; known presets: {', '.join(PRESETS)}")
    model_kwargs = dict(PRESETS[preset]["model"], **(model_overrides or {}))
    train_kwargs = dict(PRESETS[preset]["train"], **(train_overrides or {}))
    model = ModelConfig(
        state_shape=tuple(state_shape), action_heads=tuple(action_heads),
        continuous_action_dim=continuous_action_dim, lang_dim=lang_dim,
        max_timestep=max_timestep, **model_kwargs,
    )
    return model, TrainConfig(**train_kwargs)


def to_dict(config) -> dict:
    return dataclasses.asdict(config)


def model_config_from_dict(d: Mapping[str, Any]) -> ModelConfig:
    d = dict(d)
    for key in ("state_shape", "action_heads", "cnn_channels"):
        d[key] = tuple(d[key])
    return ModelConfig(**d)


def train_config_from_dict(d: Mapping[str, Any]) -> TrainConfig:
    return TrainConfig(**d)
