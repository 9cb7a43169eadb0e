"""The sizes of each preset and environment, and the constants every experiment shares: seed
offsets, language settings and their labels, environment keyword arguments."""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping


PRESETS = ("smoke", "medium", "paper")
PARALLEL_MODES = ("none", "data", "seeds", "auto")  # ltdt_jax.parallel.MODES (not imported: no JAX at parse time)
# Bumped when a teacher's behaviour changes, so that no evaluation cached before is reused:
# 2: single-head actions compared with the expert's flattened (before, every step was a "mistake").
TEACHERS_VERSION = 2
EVAL_SEED_OFFSET = 1_000_000  # evaluation episodes never share a seed with training data
PROCESS_0_WAIT_S = 3_600  # how long the other processes of a --coordinator run wait for process 0's datasets
ADAPT_SEED_OFFSET = 2_000_000

RQ1_SETTINGS = ("none", "template_h", "template_f", "template_hf", "pool_hf")
RQ2_SETTINGS = ("none", "pool_h", "pool_f", "pool_hf")
LABELS = {
    "none": "No Language", "template_h": "Template H", "template_f": "Template F",
    "template_hf": "Template H+F", "pool_h": "Pool H", "pool_f": "Pool F", "pool_hf": "Pool H+F",
}


@dataclasses.dataclass(frozen=True)
class Sizes:
    """Data and evaluation sizes of a preset for one environment."""

    rq1_trajectories: int
    rq2_pretrain_trajectories: int
    eval_episodes: int
    seeds: tuple[int, ...]
    model_preset: str
    train_steps: int | None = None  # None: the model preset's own number of steps
    adapt_steps: int | None = None
    model_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    train_overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)


_SMOKE_MODEL = dict(embed_dim=64, n_layers=1, n_heads=1, context_len=4, dropout=0.1)
_SMOKE_TRAIN = dict(batch_size=32, learning_rate=1e-3, warmup_steps=50, steps_per_call=100, checkpoint_every=200)
_MEDIUM_MODEL = dict(embed_dim=96, n_layers=2, n_heads=2, context_len=6, dropout=0.1)
PAPER_SEEDS = (0, 1, 2, 3, 4)  # the paper's 5 runs
_MEDIUM_TRAIN = dict(batch_size=32, learning_rate=1e-3, warmup_steps=150, steps_per_call=250, checkpoint_every=500)

# Paper sizes (main text): RQ1 100 / 1,000 / 20,000 / 10,000 trajectories for HomeGrid / ALFWorld
# / Messenger / MetaWorld; RQ2 pre-training 6,432 / 1,000 / 20,000 / 10,000; 5 runs x 100 seeds.
SIZES: dict[tuple[str, str], Sizes] = {
    ("smoke", "toy"): Sizes(400, 400, 50, (0, 1), "tiny", 600, 200, _SMOKE_MODEL, _SMOKE_TRAIN),
    ("smoke", "messenger"): Sizes(200, 200, 20, (0, 1), "tiny", 300, 100, _SMOKE_MODEL, _SMOKE_TRAIN),
    # The smoke preset reads HomeGrid's symbolic tile-id view (fast); paper renders the images.
    ("smoke", "homegrid"): Sizes(60, 60, 20, (0, 1), "tiny", 300, 100,
                                 dict(_SMOKE_MODEL, state_encoder="linear"), _SMOKE_TRAIN),
    ("smoke", "metaworld"): Sizes(30, 30, 10, (0, 1), "tiny", 300, 100, _SMOKE_MODEL, _SMOKE_TRAIN),
    ("smoke", "alfworld"): Sizes(12, 12, 6, (0, 1), "tiny", 200, 100, _SMOKE_MODEL, _SMOKE_TRAIN),
    # medium: smaller models and data than the paper's, evaluated at the paper's protocol: 5 runs
    # (seeds) x 100 evaluation episodes ("Evaluation is performed over 5 runs, with 100 random
    # seeds for each run"); the README's results table.
    ("medium", "toy"): Sizes(1_000, 1_000, 100, PAPER_SEEDS, "tiny", 1_500, 300, _MEDIUM_MODEL, _MEDIUM_TRAIN),
    ("medium", "messenger"): Sizes(1_000, 1_000, 100, PAPER_SEEDS, "tiny", 1_500, 300, _MEDIUM_MODEL, _MEDIUM_TRAIN),
    ("medium", "homegrid"): Sizes(100, 500, 100, PAPER_SEEDS, "tiny", 1_500, 300,
                                  dict(_MEDIUM_MODEL, state_encoder="linear"), _MEDIUM_TRAIN),
    ("medium", "metaworld"): Sizes(200, 200, 100, PAPER_SEEDS, "tiny", 1_500, 300, _MEDIUM_MODEL, _MEDIUM_TRAIN),
    ("medium", "alfworld"): Sizes(60, 60, 100, PAPER_SEEDS, "tiny", 1_000, 300, _MEDIUM_MODEL, _MEDIUM_TRAIN),
    ("paper", "toy"): Sizes(2_000, 2_000, 100, PAPER_SEEDS, "tiny", 3_000, 1_000, dict(embed_dim=64)),
    ("paper", "homegrid"): Sizes(100, 6_432, 100, PAPER_SEEDS, "homegrid"),
    ("paper", "alfworld"): Sizes(1_000, 1_000, 100, PAPER_SEEDS, "alfworld"),
    ("paper", "messenger"): Sizes(20_000, 20_000, 100, PAPER_SEEDS, "messenger"),
    ("paper", "metaworld"): Sizes(10_000, 10_000, 100, PAPER_SEEDS, "metaworld"),
}

# Keyword arguments an environment needs at evaluation, beside its task set's (held-out games).
EVAL_ENV_KWARGS: dict[str, Mapping[str, Any]] = {"alfworld": {"split": "eval"}}
# What an environment needs to report the expert's path length L* (``info["expert_length"]``), for
# the path-weighted return: MetaWorld runs a clean expert from the same scene at every reset for it,
# which doubles a reset's cost, so only the commands that need L* ask (``difficulty``); the others'
# MetaWorld evaluations have no path-weighted return.
EXPERT_LENGTH_ENV_KWARGS: dict[str, Mapping[str, Any]] = {"metaworld": {"with_expert_length": True}}
TRAIN_ENV_KWARGS: dict[str, Mapping[str, Any]] = {"alfworld": {"split": "train"}}
# Data generation keeps only successful trajectories here, as the official code does.
KEEP_SUCCESSFUL_ONLY = {"metaworld"}
