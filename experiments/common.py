"""Plumbing shared by the experiment commands: presets, cached datasets, agents and evaluations
in a run directory, and results files.

A run directory holds

    .lock                             held by the command running in it (experiments/lock.py)
    config.json                       the command's arguments
    data/<key>/<setting>/             datasets (or, with --data-dir, a shared cache elsewhere)
    agents/<key>/                     one agent per (data, config): checkpoints, metrics.jsonl
    eval/<key>.json                   per-episode results of one (agent, teacher) evaluation
    results.json, results.csv, episodes.csv, summary.md, figure.png

Every stage is keyed by a hash of what determines it, written atomically, and skipped when it is
already there, so an interrupted sweep resumes with the same command; a half-trained agent
continues from its checkpoint. Keys hold content (a dataset's checksums), never paths, so a run
directory can be moved or copied; evaluation files carry a checksum, and a damaged one is computed
again.
"""
from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import hashlib
import io
import json
import os
import sys
import time
import uuid
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import numpy as np

from envs.registry import KNOWN_ENVS, get_spec
from ltdt_jax import tblog
from ltdt_jax.data import json_default
from ltdt_jax.embedding_cache import default_cache_dir
from ltdt_jax.errors import disk_full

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
_FIVE = (0, 1, 2, 3, 4)  # the paper's 5 runs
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
    # medium: the model and data sizes whose rq1 + rq2 (5/10/20 shots) ran for all four
    # environments in about 2.5 hours on one core (3 seeds x 20-50 episodes then), evaluated at
    # the paper's protocol: 5 runs (seeds) x 100 evaluation episodes ("Evaluation is performed
    # over 5 runs, with 100 random seeds for each run"); the README's results table.
    ("medium", "toy"): Sizes(1_000, 1_000, 100, _FIVE, "tiny", 1_500, 300, _MEDIUM_MODEL, _MEDIUM_TRAIN),
    ("medium", "messenger"): Sizes(1_000, 1_000, 100, _FIVE, "tiny", 1_500, 300, _MEDIUM_MODEL, _MEDIUM_TRAIN),
    ("medium", "homegrid"): Sizes(100, 500, 100, _FIVE, "tiny", 1_500, 300,
                                  dict(_MEDIUM_MODEL, state_encoder="linear"), _MEDIUM_TRAIN),
    ("medium", "metaworld"): Sizes(200, 200, 100, _FIVE, "tiny", 1_500, 300, _MEDIUM_MODEL, _MEDIUM_TRAIN),
    ("medium", "alfworld"): Sizes(60, 60, 100, _FIVE, "tiny", 1_000, 300, _MEDIUM_MODEL, _MEDIUM_TRAIN),
    ("paper", "toy"): Sizes(2_000, 2_000, 100, _FIVE, "tiny", 3_000, 1_000, dict(embed_dim=64)),
    ("paper", "homegrid"): Sizes(100, 6_432, 100, _FIVE, "homegrid"),
    ("paper", "alfworld"): Sizes(1_000, 1_000, 100, _FIVE, "alfworld"),
    ("paper", "messenger"): Sizes(20_000, 20_000, 100, _FIVE, "messenger"),
    ("paper", "metaworld"): Sizes(10_000, 10_000, 100, _FIVE, "metaworld"),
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


class UsageError(ValueError):
    """Bad command-line input, reported before any work starts."""


# ---------------------------------------------------------------------------------------------
# Command line


def base_parser(description: str, envs: Sequence[str] = KNOWN_ENVS, default_env: str = "toy") -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description, formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--env", default=default_env, help=f"environment, one of: {', '.join(envs)}")
    p.add_argument("--preset", default="smoke", help=f"sizes and hyperparameters, one of: {', '.join(PRESETS)} "
                   "(smoke finishes in minutes on a laptop CPU; paper uses the paper's sizes)")
    p.add_argument("--seeds", type=int, nargs="+", default=None,
                   help="training seeds (runs), trained together in one jit; default: the preset's")
    p.add_argument("--run-dir", type=Path, default=None, help="run directory (default runs/<command>-<env>-<preset>, and with --from-minari "
                   "runs/<command>-<env>-<preset>-minari-<names>)")
    p.add_argument("--data-dir", type=Path, default=None, help="share datasets here instead of <run-dir>/data")
    p.add_argument("--trajectories", type=int, default=None, help="override the preset's number of training trajectories")
    p.add_argument("--train-steps", type=int, default=None, help="override the preset's number of train steps")
    p.add_argument("--eval-episodes", type=int, default=None, help="override the preset's evaluation episodes per run")
    p.add_argument("--encoder", default="all-MiniLM-L6-v2",
                   help="sentence-transformers model name or local path (default: the packaged MiniLM)")
    p.add_argument("--pool", type=Path, default=None, help="your own paraphrase-pool JSON (replaces the shipped one)")
    p.add_argument("--combine", default="join", choices=("join", "mean"),
                   help="H+F as one joined sentence, or the mean of the two embeddings (official Messenger)")
    p.add_argument("--readout", default="language", choices=("language", "state"),
                   help="token that predicts the action: language (paper) or state (official code)")
    p.add_argument("--train-silence", type=float, default=0.0, metavar="P",
                   help="replace each training step's feedback by silence with probability P, at the same "
                        "steps in every language setting (0: the paper's Algorithm 1, feedback at every step)")
    p.add_argument("--part-drop", type=float, default=0.0, metavar="P",
                   help="an H+F training step keeps only its hindsight or only its foresight (half each) with "
                        "probability P (0: the paper's, both parts at every step; the official MetaWorld data: 0.3)")
    p.add_argument("--pad-language", default="masked", choices=("masked", "silence"),
                   help="a window's left padding: masked out (default) or attended as silent steps (the "
                        "official Messenger/MetaWorld code, whose agents so see silence in every short window)")
    p.add_argument("--state-norm", default="data", choices=("data", "none"),
                   help="normalise states with the training data's mean and std (default; the paper says "
                        "nothing), or not at all (the official MetaWorld code)")
    p.add_argument("--adapt-lr", type=float, default=None, metavar="LR",
                   help="learning rate of the few-shot adaptation (rq2, aligned --rq 2); default: the preset's "
                        "(paper: a tenth of pre-training in Messenger and MetaWorld; medium and smoke: 1e-3, "
                        "as in pre-training)")
    p.add_argument("--no-disturbances", action="store_true",
                   help="evaluate MetaWorld without the paper's random disturbances (the clean task)")
    p.add_argument("--workers", type=int, default=1, help="data-generation worker processes")
    p.add_argument("--eval-max-envs", type=int, default=128,
                   help="environments alive at once during evaluation (the episodes run in chunks; results "
                        "do not depend on it; 500 MetaWorld simulators take about 12 GB)")
    p.add_argument("--from-minari", nargs="+", default=None, metavar="NAME",
                   help="train from these Minari datasets (python -m ltdt_jax.minari_io export ... --minari NAME) "
                        "instead of generating data; each holds one task set in one language setting")
    p.add_argument("--eval-workers", type=int, default=None,
                   help="evaluation worker processes for the environments (default: one per core; 1: in this "
                        "process; Messenger always steps as one NumPy batch)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--no-tensorboard", action="store_true",
                   help="no TensorBoard event files (by default each agent's training, hyperparameters and "
                        "evaluations are logged under <run-dir>/tensorboard/<agent>/seed_<n>; view with "
                        "tensorboard --logdir <run-dir>/tensorboard)")
    p.add_argument("--eval-every", type=int, default=None, metavar="N",
                   help="also evaluate each agent every N train steps while it trains (the command's --teacher, "
                        "or simulated-human, on its data's task set), logged to TensorBoard; off by default "
                        "(the agents and results are the same either way)")
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not use JAX's persistent compilation cache (ltdt_jax/compile_cache.py)")
    p.add_argument("--parallel", default="none", choices=PARALLEL_MODES,
                   help="training over every device (of every process): seeds spread over devices, the batch "
                        "split over them (data), both (auto), or one device (none); see ltdt_jax/parallel.py")
    p.add_argument("--coordinator", default=None,
                   help="host:port of process 0, for a run over several processes or hosts; start the same "
                        "command in each, with the same --run-dir on a shared file system (README)")
    p.add_argument("--num-processes", type=int, default=1, help="processes in a multi-process run (with --coordinator)")
    p.add_argument("--process-id", type=int, default=0, help="this process's index in [0, --num-processes)")
    add_voice_args(p)
    p.add_argument("--batch-size", type=int, default=None, help="override the preset's training batch size "
                   "(pre-training; adaptation keeps its preset's)")
    p.add_argument("--debug", action="store_true", help="show the traceback of an error, not only its one line")
    return p


def add_voice_args(p: argparse.ArgumentParser) -> None:
    """The evaluation wording (--eval-pool) and the training options for a new voice."""
    p.add_argument("--eval-pool", type=Path, default=None, metavar="FILE",
                   help="word the evaluation teachers' feedback from the test split of this pool file (e.g. "
                        "envs/<env>/pool_eval_voice.json) instead of the training pool's test split")
    p.add_argument("--word-noise", type=float, default=0.0, metavar="P",
                   help="each word of a training sentence is dropped, swapped with its neighbour or misspelt "
                        "with probability P (0: the paper's clean sentences)")
    p.add_argument("--mix-parts", action="store_true",
                   help="word a training step with both hindsight and foresight in a varied order and join, or "
                        "as one merged sentence (needs --combine join)")
    p.add_argument("--pool-styles", action="store_true",
                   help="sample pool settings from a train split extended by rule-made restylings (terse, casual, "
                        "question, indirect; envs/augment.py)")


def add_disturb_mode_arg(p: argparse.ArgumentParser) -> None:
    p.add_argument("--disturb-mode", default=None, metavar="MODE",
                   help="the disturbed teacher's rule where the environment has several (ALFWorld: mixed, the "
                        "default; flip: praise and criticism swapped, the action kept; wrong_action: the same "
                        "sentence about a wrong action)")


def add_teacher_args(p: argparse.ArgumentParser, default: str = "simulated-human") -> None:
    p.add_argument("--teacher", default=default,
                   help="online teacher at evaluation: none, simulated-human, llm, empty, disturbed, aligned "
                        "(with --teacher-setting), frequency (with --teacher-p)")
    p.add_argument("--teacher-setting", default=None, help="language setting the aligned teacher realises (--teacher aligned)")
    p.add_argument("--teacher-p", type=float, default=None,
                   help="probability of feedback at each step (--teacher frequency)")
    add_disturb_mode_arg(p)
    p.add_argument("--llm-base-url", default="http://127.0.0.1:8000/v1", help="OpenAI-compatible API base URL (--teacher llm)")
    p.add_argument("--llm-model", default="gpt-4", help="chat model name (--teacher llm)")
    p.add_argument("--llm-api-key-env", default="OPENAI_API_KEY", help="environment variable holding the API key")
    p.add_argument("--llm-request-deadline", type=float, default=60.0, metavar="SECONDS",
                   help="seconds one request to the LLM may take in all: connecting, every read, retries "
                        "(docs/llm-teacher.md)")
    p.add_argument("--llm-eval-deadline", type=float, default=10_800.0, metavar="SECONDS",
                   help="seconds one evaluation's LLM requests may take, from the first to the last")
    p.add_argument("--llm-cache", type=Path, default=None, metavar="FILE",
                   help="the LLM reply cache (default: $LTDT_CACHE_DIR/llm_replies.sqlite)")


def check_common(args, envs: Sequence[str] = KNOWN_ENVS) -> None:
    if args.env not in envs:
        raise UsageError(f"unknown environment {args.env!r} for this command; choose one of: {', '.join(envs)}")
    if args.preset not in PRESETS:
        raise UsageError(f"unknown preset {args.preset!r}; choose one of: {', '.join(PRESETS)}")
    for name in ("trajectories", "train_steps", "eval_episodes", "workers", "eval_max_envs", "eval_workers",
                 "batch_size", "eval_every"):
        value = getattr(args, name, None)
        if value is not None and value < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be at least 1, got {value}")
    if args.adapt_lr is not None and not args.adapt_lr > 0:
        raise UsageError(f"--adapt-lr must be a positive learning rate, got {args.adapt_lr}")
    for name in ("train_silence", "part_drop"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            raise UsageError(f"--{name.replace('_', '-')} must be a probability in [0, 1], got {getattr(args, name)}")
    check_seeds(getattr(args, "seeds", None))
    check_run_dir(args.run_dir)
    if args.pool is not None and not Path(args.pool).is_file():
        raise UsageError(f"--pool {args.pool} is not a file")
    check_inputs(args)
    if getattr(args, "coordinator", None):
        from ltdt_jax.parallel import initialize

        try:
            initialize(args.coordinator, args.num_processes, args.process_id)
        except ValueError as err:
            raise UsageError(f"--coordinator/--num-processes/--process-id: {err}") from None
    elif getattr(args, "num_processes", 1) != 1:
        raise UsageError("--num-processes above 1 needs --coordinator host:port (the address of process 0)")
    get_spec(args.env)  # imports the environment: a missing simulator fails here, before any work
    if getattr(args, "from_minari", None):
        from experiments.from_minari import check_names

        check_names(args.from_minari, args.env)
    check_voice_args(args)


def check_voice_args(args) -> None:
    """--eval-pool names a pool that loads and words every template of the training pool;
    --word-noise is a probability; --mix-parts needs --combine join."""
    if getattr(args, "eval_pool", None) is not None:
        check_eval_pool_file(args.eval_pool, args, "--eval-pool")
    noise = getattr(args, "word_noise", 0.0)
    if not 0.0 <= noise <= 1.0:
        raise UsageError(f"--word-noise must be a probability in [0, 1], got {noise}")
    if getattr(args, "mix_parts", False) and args.combine != "join":
        raise UsageError("--mix-parts words both parts as one text: it needs --combine join")
    if getattr(args, "from_minari", None) and (noise or getattr(args, "mix_parts", False)
                                               or getattr(args, "pool_styles", False) or args.part_drop):
        raise UsageError("--word-noise/--mix-parts/--pool-styles/--part-drop act on data generation; a "
                         "--from-minari dataset holds its worded text already")


def check_eval_pool_file(path: Path, args, flag: str) -> None:
    """A pool file an evaluation teacher can word this environment's feedback from: it loads
    (``envs.pools.load_pool``), has a test split, and has every template key of the training
    pool with the same slots."""
    from envs.pools import PoolError, load_pool

    try:
        pool = load_pool(path)
        train = load_pool(args.pool or get_spec(args.env).pool_path)
    except PoolError as err:
        raise UsageError(f"{flag}: {err}") from None
    if pool.split["test"] <= 0:
        raise UsageError(f"{flag} {path}: its split gives the test part nothing; evaluation words from the test part")
    missing = sorted(set(train.templates) - set(pool.templates))
    if missing:
        raise UsageError(f"{flag} {path}: no template for key(s) {missing} of the {args.env} pool")
    for key, t in train.templates.items():
        if pool.templates[key].slots != t.slots:
            raise UsageError(f"{flag} {path}: template {key!r} has slots {sorted(pool.templates[key].slots)}, "
                             f"the {args.env} pool {sorted(t.slots)}")


SEED_MAX = 2**31 - 1  # seeds are int32 on the device (jax.random.key, the seed arrays)


def check_seeds(seeds: Sequence[int] | None) -> None:
    """Refuse duplicate seeds (two equal agents are not two runs) and seeds the PRNG cannot take."""
    if not seeds:
        return
    duplicates = sorted({s for s in seeds if list(seeds).count(s) > 1})
    if duplicates:
        raise UsageError(f"duplicate seed(s) {duplicates} in --seeds: give each seed once (equal seeds train "
                         "equal agents, which are one run, not several)")
    bad = [s for s in seeds if not 0 <= s <= SEED_MAX]
    if bad:
        raise UsageError(f"seed(s) {bad} out of range in --seeds: give integers in [0, {SEED_MAX}]")


def check_inputs(args) -> None:
    """Every input file and every name that later stages load, checked now (no JAX, no model):
    the pool (and that it fits the environment), the encoder, the teacher and its options."""
    from envs.pools import PoolError, check_pool_fits, load_pool
    from ltdt_jax.embedding import EncoderError, check_model_available

    spec = get_spec(args.env)
    try:
        shipped = load_pool(spec.pool_path)
        if args.pool is not None:
            check_pool_fits(load_pool(args.pool), args.env, shipped)
    except PoolError as err:
        raise UsageError(str(err)) from None
    try:
        check_model_available(args.encoder)
    except EncoderError as err:
        raise UsageError(f"--encoder {args.encoder}: {err}") from None
    if args.env == "alfworld":  # evaluation steps the games, whatever the training data
        from envs.alfworld.data import NoGamesError, check_games_available

        try:
            check_games_available()
        except NoGamesError as err:
            raise UsageError(f"--env alfworld: {err}") from None
    if getattr(args, "teacher", None) is not None:
        check_teacher(args)
    mode = getattr(args, "disturb_mode", None)
    if mode is not None:  # the disturbed teacher's own check
        from ltdt_jax.teachers import make_teacher

        try:
            make_teacher("disturbed", spec, pool=shipped, mode=mode)
        except ValueError as err:
            raise UsageError(f"--disturb-mode {mode}: {err}") from None


def check_teacher(args) -> None:
    from envs.pools import SETTINGS
    from ltdt_jax.teachers import TEACHERS

    name = args.teacher
    if name not in TEACHERS:
        raise UsageError(f"unknown teacher {name!r} in --teacher: choose one of {', '.join(TEACHERS)}")
    if name == "aligned" and args.teacher_setting not in SETTINGS:
        raise UsageError(f"the aligned teacher needs a language setting in --teacher-setting (got "
                         f"{args.teacher_setting!r}): pass one of {', '.join(SETTINGS)}")
    if name == "frequency" and (args.teacher_p is None or not 0.0 <= args.teacher_p <= 1.0):
        raise UsageError(f"the frequency teacher needs a probability in --teacher-p (got {args.teacher_p!r}): "
                         "pass a number in [0, 1], e.g. 0.2")
    if name == "llm":
        check_llm_server(args)


def check_llm_server(args) -> None:
    """The LLM teacher's options, its reply cache, and that its server answers a real chat
    completion (a closed port, or one that never answers, fails now, not after training)."""
    from ltdt_jax.teachers import make_teacher

    for flag, seconds in (("--llm-request-deadline", args.llm_request_deadline),
                          ("--llm-eval-deadline", args.llm_eval_deadline)):
        if not (seconds > 0 and np.isfinite(seconds)):
            raise UsageError(f"{flag} must be a positive, finite number of seconds, got {seconds}")
    try:
        teacher = make_teacher("llm", get_spec(args.env), pool=args.pool or get_spec(args.env).pool_path,
                               **resolve_teacher_options(args, "llm", None))
    except ValueError as err:
        raise UsageError(f"--teacher llm: {err}") from None
    teacher.cache.check()
    error = teacher.client.check()
    if error:
        raise UsageError(f"the LLM server does not answer a chat completion for model {args.llm_model!r} ({error}) "
                         f"in --llm-base-url {args.llm_base_url}: start the server, or pass the URL of a running "
                         "OpenAI-compatible API and a model it serves (--llm-model)") from None


def resolve_teacher_options(args, name: str, options: Mapping | None) -> dict:
    """A teacher's options: the command's own (``options``), else those its flags give. Everything
    here but ``NOT_SAID`` changes what the teacher says, so it is in the cache key."""
    flags = {}
    if name == "llm":
        flags = dict(base_url=args.llm_base_url, model=args.llm_model, api_key_env=args.llm_api_key_env,
                     request_deadline=args.llm_request_deadline, evaluation_deadline=args.llm_eval_deadline,
                     **({"cache_path": args.llm_cache} if args.llm_cache is not None else {}))
    elif name == "aligned" and getattr(args, "teacher_setting", None) is not None:
        flags = {"setting": args.teacher_setting}
    elif name == "frequency" and getattr(args, "teacher_p", None) is not None:
        flags = {"p": args.teacher_p}
    elif name == "disturbed" and getattr(args, "disturb_mode", None) is not None:
        flags = {"mode": args.disturb_mode}
    return dict(flags, **(options or {}))


_run_dirs: list[Path] = []  # the run directories of this process's commands, for a full disk's message


def check_run_dir(run_dir: Path | None) -> None:
    """Refuse a --run-dir that is a file, or in a folder that cannot be written, before any work
    (and before anything is created)."""
    if run_dir is None:
        return
    run_dir = Path(run_dir)
    existing = next(p for p in (run_dir, *run_dir.absolute().parents) if p.exists())
    if not existing.is_dir():
        raise UsageError(f"--run-dir {run_dir}: {existing} is a file, not a folder: pass a folder (it is created "
                         "if missing), e.g. runs/my-run")
    if not os.access(existing, os.W_OK | os.X_OK):
        raise UsageError(f"--run-dir {run_dir} cannot be written ({existing} is read-only or not yours): pass a "
                         "folder you can write to")


def run_dir_for(args, command: str) -> Path:
    name = f"{command}-{args.env}-{args.preset}"
    if getattr(args, "from_minari", None):  # a folder of its own: never the run the data was exported from
        name += "-minari-" + "-".join(n.replace("/", "_") for n in args.from_minari)
    run_dir = args.run_dir or Path("runs") / name
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        if not getattr(args, "coordinator", None):  # the processes of one multi-process run share it
            from experiments.lock import lock_run_dir

            lock_run_dir(run_dir)
        config = {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}
        write_json(run_dir / "config.json", {"command": command, **config})
    except OSError as err:
        if disk_full(err) is not None:
            raise
        raise UsageError(f"the run directory {run_dir} cannot be written ({type(err).__name__}: {err.strerror or err}) "
                         "in --run-dir: pass a folder you can write to") from None
    _run_dirs.append(run_dir)
    return run_dir


# ---------------------------------------------------------------------------------------------
# Files


def write_atomic(path: Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{uuid.uuid4().hex[:6]}.tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        err.filename = err.filename or str(path)  # a failed write() names no file
        raise


def write_json(path: Path, obj: Any) -> None:
    write_atomic(path, json.dumps(obj, indent=1, default=json_default))


def write_checked_json(path: Path, obj: Mapping) -> None:
    """``write_json`` with a checksum of the content, which ``read_checked_json`` verifies."""
    write_json(path, {**obj, "checksum": digest(obj)})


def read_checked_json(path: Path, log: Callable[[str], None] | None = None) -> dict | None:
    """The content of a ``write_checked_json`` file; None when there is none, or when it is damaged
    (truncated, edited, or older than its checksum), which is logged with the file's name, so the
    caller computes it again."""
    if not path.is_file():
        return None
    try:
        obj = json.loads(path.read_text())
        checksum = obj.pop("checksum")
        intact = checksum == digest(obj)
    except (OSError, ValueError, KeyError, AttributeError, TypeError) as err:
        intact, checksum = False, f"{type(err).__name__}"
    if not intact:
        if log is not None:
            log(f"{path} is damaged (it does not match its checksum: {checksum}); computing it again")
        return None
    return obj


# Teacher options that do not change what it says: where the API key and the replies are kept, and
# the deadlines (an evaluation that passed one failed, and failed evaluations are not kept).
NOT_SAID = ("api_key_env", "cache_path", "request_deadline", "evaluation_deadline")


def said_by(options: Mapping) -> dict:
    """The options that change what a teacher says (the cache key's part): all but ``NOT_SAID``."""
    return {k: v for k, v in options.items() if k not in NOT_SAID}


# The results column of a teacher option, named as the flag that sets it; others are teacher_<option>.
OPTION_COLUMNS = {"base_url": "llm_base_url", "model": "llm_model", "setting": "teacher_setting", "p": "teacher_p",
                  "mode": "disturb_mode"}


def teacher_columns(evaluation: Mapping, spec) -> dict:
    """The options that changed what an evaluation's teacher said (``said_by``), as results columns:
    none for a teacher without options (the simulated human), so those tables are as they were; the
    disturbed teacher's rule where the environment has several, the default one included."""
    options = said_by(evaluation.get("teacher_options") or {})
    if evaluation.get("teacher") == "disturbed" and spec.disturb_modes:
        options.setdefault("mode", spec.disturb_modes[0])  # EnvSpec.disturb_modes: the default's first
    return {OPTION_COLUMNS.get(k, f"teacher_{k}"): v for k, v in options.items()}


def check_teacher_failures(teacher) -> None:
    """A teacher whose requests failed too often over the whole evaluation stops the run."""
    check = getattr(teacher, "check_failures", None)
    if check is not None:
        check(final=True)


def failed_request_share(evaluation: Mapping) -> float:
    """The share of a teacher's requests that failed (0 for teachers that send none)."""
    stats = evaluation.get("teacher_stats") or {}
    return float(stats.get("failures", 0)) / stats["calls"] if stats.get("calls") else 0.0


def digest(obj: Any) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=json_default).encode()).hexdigest()[:12]


def file_digest(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()[:12]


# ---------------------------------------------------------------------------------------------
# The stages


PHASES = ("rollouts", "embedding", "compile", "training", "evaluation")


class PhaseTimes:
    """Wall seconds of a command by phase, summed over its stages (results.json's ``timings_s``).

    Phases do not overlap: ``embedding`` is every call of the sentence encoder, wherever it
    happens, and is taken out of the stage that made it; ``compile`` is the train chunks' first
    calls less their steps at the later calls' rate (``ltdt_jax.train.TrainResult``); the
    policy's compile is inside ``evaluation``; ``other`` is the rest (imports of environments,
    realising the language, writing files)."""

    def __init__(self, encoder_seconds: Callable[[], float]):
        self.seconds = dict.fromkeys(PHASES, 0.0)
        self.started = time.perf_counter()
        self._encoder_seconds = encoder_seconds

    @contextlib.contextmanager
    def __call__(self, phase: str):
        start, embedding = time.perf_counter(), self._encoder_seconds()
        try:
            yield
        finally:
            self.seconds[phase] += time.perf_counter() - start - (self._encoder_seconds() - embedding)

    def summary(self) -> dict[str, float]:
        seconds = dict(self.seconds, embedding=self._encoder_seconds())
        total = time.perf_counter() - self.started
        return {**{k: round(max(v, 0.0), 2) for k, v in seconds.items()},
                "other": round(max(total - sum(seconds.values()), 0.0), 2), "total": round(total, 2)}

    def report(self) -> dict[str, float]:
        """The summary, also printed on stderr."""
        s = self.summary()
        print("time by phase: " + ", ".join(f"{k} {v:.1f} s" for k, v in s.items()), file=sys.stderr, flush=True)
        return s


class Context:
    """Everything a command shares: arguments, sizes, encoder, spec, run directory."""

    def __init__(self, args, command: str):
        self.args = args
        self.command = command
        self.times = PhaseTimes(lambda: getattr(self._encoder, "seconds", 0.0))
        from ltdt_jax.compile_cache import setup as setup_compile_cache  # before the first jit

        self.compile_cache = setup_compile_cache(not getattr(args, "no_compile_cache", False))
        self.spec = get_spec(args.env)
        sizes = SIZES[(args.preset, args.env)]
        self.sizes = sizes
        self.seeds = tuple(args.seeds) if args.seeds else sizes.seeds
        if args.parallel != "none":  # an impossible device layout fails now, before any work
            import jax

            from ltdt_jax.config import PRESETS as MODEL_PRESETS
            from ltdt_jax.parallel import mesh_shape

            batch = getattr(args, "batch_size", None) or sizes.train_overrides.get(
                "batch_size", MODEL_PRESETS[sizes.model_preset]["train"]["batch_size"])
            try:
                mesh_shape(args.parallel, len(self.seeds), batch, jax.device_count())
            except ValueError as err:
                raise UsageError(f"--parallel {args.parallel}: {err} (--batch-size sets the batch size)") from None
        self.eval_episodes = args.eval_episodes or sizes.eval_episodes
        self.progress = not args.no_progress
        self._encoder = None
        from envs.pools import load_pool

        self.pool_path = Path(args.pool) if args.pool else self.spec.pool_path
        self.pool = load_pool(self.pool_path)
        self.eval_pool_path = Path(getattr(args, "eval_pool", None) or self.pool_path)  # --eval-pool
        self.eval_pool = self.pool if self.eval_pool_path == self.pool_path else load_pool(self.eval_pool_path)
        # Last: the run directory (and its lock) exists only once every check has passed.
        self.run_dir = run_dir_for(args, command)
        self.data_root = Path(args.data_dir) if args.data_dir else self.run_dir / "data"

    @property
    def encoder(self):
        if self._encoder is None:
            from ltdt_jax.embedding import SentenceEncoder

            self._encoder = SentenceEncoder(self.args.encoder, progress=self.progress)
        return self._encoder

    def protocol(self) -> dict:
        """How the agents were trained and evaluated, beside the sizes: every results file says it."""
        a = self.args
        evaluated = {t: self.spec.eval_task_set(t, not a.no_disturbances) for t in self.spec.eval_tasks}
        return {"eval_task_sets": evaluated, "train_silence": a.train_silence, "part_drop": a.part_drop,
                "pad_language": a.pad_language, "readout": a.readout, "state_norm": a.state_norm,
                "adapt_lr": a.adapt_lr,  # None: the preset's
                **self.voice_protocol()}

    def voice_protocol(self) -> dict:
        """Which pool worded the evaluation, and the training options for a new voice."""
        a = self.args
        return {"eval_pool": str(self.eval_pool_path), "eval_pool_digest": file_digest(self.eval_pool_path),
                "word_noise": getattr(a, "word_noise", 0.0), "mix_parts": getattr(a, "mix_parts", False),
                "pool_styles": getattr(a, "pool_styles", False)}

    def log(self, msg: str) -> None:
        print(f"[{self.command}] {msg}", file=sys.stderr, flush=True)

    # -- data ----------------------------------------------------------------------------------
    def setting_dir(self, setting: str) -> str:
        """A setting's dataset folder: the setting, then a suffix per data option that changes its
        language (none of them changes no language, so its data and agent are shared)."""
        o = self.language_options(setting)
        return (setting + (f"-silence{o['train_silence']:g}" if o["train_silence"] else "")
                + (f"-partdrop{o['part_drop']:g}" if o["part_drop"] else "")
                + (f"-noise{o['word_noise']:g}" if o["word_noise"] else "") + ("-mixed" if o["mix_parts"] else "")
                + ("-styles" if o["pool_styles"] else ""))

    def language_options(self, setting: str) -> dict:
        """``build_dataset``'s language options for a setting, each only where it changes the
        language (none never; --part-drop and --mix-parts where both parts are said; --pool-styles
        pool settings)."""
        a, parts = self.args, setting.split("_")[-1]
        return {"train_silence": 0.0 if setting == "none" else a.train_silence,
                "part_drop": a.part_drop if parts == "hf" else 0.0,
                "word_noise": 0.0 if setting == "none" else getattr(a, "word_noise", 0.0),
                "mix_parts": getattr(a, "mix_parts", False) and parts == "hf",
                "pool_styles": getattr(a, "pool_styles", False) and setting.startswith("pool_")}

    def datasets(self, task_set: str, num: int, settings: Sequence[str], seed_offset: int = 0) -> dict[str, Path]:
        """Datasets of ``num`` trajectories of ``task_set`` for each language setting (cached)."""
        if self.args.from_minari:
            from experiments import from_minari

            return from_minari.datasets(self, task_set, num, settings)
        from ltdt_jax.data import load_dataset, write_dataset
        from ltdt_jax.generate import build_dataset

        env = self.args.env
        key_fields = {
            "env": env, "task_set": task_set, "num": num, "seed_offset": seed_offset,
            "env_kwargs": dict(TRAIN_ENV_KWARGS.get(env, {})), "encoder": self.args.encoder,
            "combine": self.args.combine, "pool": file_digest(self.pool_path),
            "keep_successful": env in KEEP_SUCCESSFUL_ONLY,
        }
        root = self.data_root / f"{env}-{task_set}-n{num}-{digest(key_fields)}"
        dirs = {s: self.setting_dir(s) for s in settings}
        wanted = [] if self.other_process_writes() else [
            s for s in settings if not (root / dirs[s] / "meta.json").is_file()]
        if wanted:
            with self.times("rollouts"):
                trajectories = self._trajectories(root, task_set, num, seed_offset)
            atlas = self.atlas()
            self.log(f"embedding language for {len(wanted)} setting(s) into {root}")
            for s in wanted:
                dataset = build_dataset(
                    trajectories, env, s, self.encoder, pool=self.pool, combine=self.args.combine, atlas=atlas,
                    **self.language_options(s),
                    extra_meta={"task_set": task_set, "generator": key_fields,
                                "kept_only_successful": env in KEEP_SUCCESSFUL_ONLY})
                write_dataset(dataset, root / dirs[s], overwrite=True)
        self.sync_processes(f"datasets {root.name}", written=[root / dirs[s] / "meta.json" for s in settings])
        for s in settings:
            load_dataset(root / dirs[s], verify_checksums=False)  # fail early on a damaged cache
        return {s: root / dirs[s] for s in settings}

    # -- several processes (--coordinator): process 0 writes the datasets, the others wait -----
    def other_process_writes(self) -> bool:
        if not self.args.coordinator:
            return False
        import jax

        return jax.process_index() != 0

    def sync_processes(self, name: str, written: Sequence[Path] = ()) -> None:
        """A barrier of every process; the others first poll the shared run directory until
        process 0 has written ``written``. Waiting inside the barrier instead fails when process 0's
        work is long: the first barrier opens Gloo's connections, which time out (seen with 2
        processes on a loaded 2-core machine)."""
        if not self.args.coordinator:
            return
        import jax
        from jax.experimental import multihost_utils

        deadline = time.monotonic() + PROCESS_0_WAIT_S
        while jax.process_index() != 0 and not all(Path(p).is_file() for p in written):
            if time.monotonic() > deadline:
                missing = next(str(p) for p in written if not Path(p).is_file())
                raise RuntimeError(
                    f"process {jax.process_index()} waited {PROCESS_0_WAIT_S} s for process 0 to write {missing} "
                    f"({name}): is process 0 running, and do all processes share this run directory (--run-dir)?")
            time.sleep(1.0)
        multihost_utils.sync_global_devices(name)

    def _trajectories(self, root: Path, task_set: str, num: int, seed_offset: int):
        from ltdt_jax.generate import collect

        keep_successful = self.args.env in KEEP_SUCCESSFUL_ONLY
        kept, next_seed = [], seed_offset
        # Generate in rounds until enough trajectories are kept (all of them, unless filtering).
        while len(kept) < num:
            need = num - len(kept)
            batch = max(need, int(need * 1.5)) if keep_successful else need
            seeds = range(next_seed, next_seed + batch)
            next_seed += batch
            trajs = collect(self.args.env, task_set, seeds, env_kwargs=TRAIN_ENV_KWARGS.get(self.args.env),
                            workers=self.args.workers, cache_dir=root / "rollouts", progress=self.progress)
            kept += [t for t in trajs if t.success or not keep_successful]
            if keep_successful and next_seed - seed_offset > 20 * num:
                raise RuntimeError(f"only {len(kept)} of {next_seed - seed_offset} trajectories succeeded")
        return kept[:num]

    def atlas(self):
        if self.spec.name == "homegrid":
            from envs.homegrid.render import sprite_atlas

            return sprite_atlas()
        return None

    # -- agents --------------------------------------------------------------------------------
    def configs(self, dataset, adapt: bool = False):
        from ltdt_jax.config import ADAPT_OVERRIDES, make_configs

        sizes, spec = self.sizes, self.spec
        model_overrides = dict(sizes.model_overrides, readout=self.args.readout, pad_language=self.args.pad_language,
                               state_norm=self.args.state_norm)
        if spec.name == "homegrid":
            model_overrides.setdefault("state_encoder", "tiles")
        if spec.observation_text:
            model_overrides.setdefault("obs_text", True)
        train_overrides = dict(sizes.train_overrides, return_scale=spec.return_scale, target_return=spec.target_return)
        steps = sizes.adapt_steps if adapt else sizes.train_steps
        if adapt:
            train_overrides.update(ADAPT_OVERRIDES.get(sizes.model_preset, {}))
            if self.args.adapt_lr is not None:
                train_overrides["learning_rate"] = self.args.adapt_lr
        if self.args.train_steps:
            steps = self.args.train_steps if not adapt else max(1, self.args.train_steps // 10)
        if steps:
            train_overrides["num_steps"] = steps
        if getattr(self.args, "batch_size", None) and not adapt:
            train_overrides["batch_size"] = self.args.batch_size
        if sizes.model_preset == "tiny" or adapt:
            # Small runs: warm up over a tenth of the run at most.
            n = train_overrides.get("num_steps", 0)
            if n:
                train_overrides["warmup_steps"] = min(train_overrides.get("warmup_steps", 10_000), max(1, n // 10))
        return make_configs(
            sizes.model_preset, state_shape=tuple(dataset.states.shape[2:]), action_heads=spec.action_heads,
            lang_dim=dataset.lang_table.shape[1], max_timestep=spec.max_episode_steps + 1,
            model_overrides=model_overrides, train_overrides=train_overrides,
        )

    def agent(self, name: str, dataset_path: Path, init_from: Path | None = None, adapt: bool = False) -> Path:
        """Train (or resume, or reuse) the agents of all seeds on a dataset; returns the agent dir."""
        from ltdt_jax.agent import load_agent
        from ltdt_jax.checkpoint import has_step
        from ltdt_jax.config import to_dict
        from ltdt_jax.data import DatasetError, content_checksums, load_dataset
        from ltdt_jax.train import train

        try:
            dataset = load_dataset(dataset_path)
        except DatasetError as err:
            raise DatasetError(f"{err}, in dataset {dataset_path}: delete that folder to generate it again") from None
        model_cfg, train_cfg = self.configs(dataset, adapt=adapt)
        # Keyed on the dataset's content and the base agent's key, never on a path: a run directory
        # can be moved, copied or shared and is reused as it is.
        model_key = to_dict(model_cfg)
        if model_key["state_norm"] == "data":  # the only behaviour before the option: those agents keep their key
            del model_key["state_norm"]
        key = digest({"data": content_checksums(dataset_path), "model": model_key,
                      "train": to_dict(train_cfg), "seeds": self.seeds, "init": init_from.name if init_from else None})
        agent_dir = self.run_dir / "agents" / f"{name}-{key}"
        done = agent_dir / "DONE"
        if done.is_file() and self.finished(agent_dir, train_cfg.num_steps):
            return agent_dir
        init_params = None
        if init_from is not None:
            _, _, init_params, _, _ = load_agent(init_from / "checkpoints")
        self.log(f"training {name} ({len(self.seeds)} seeds, {train_cfg.num_steps} steps) in {agent_dir}")
        atlas = self.atlas() if model_cfg.state_encoder == "tiles" else None
        every = getattr(self.args, "eval_every", None)
        # --eval-every: training in slices (each resumes exactly where the last one saved), an
        # evaluation after each; without it one call, as before.
        for stop in [*(range(every, train_cfg.num_steps, every) if every else ()), None]:
            with self.times("training"):
                result = train(model_cfg, train_cfg, dataset, agent_dir, seeds=self.seeds, atlas=atlas,
                               init_params=init_params, extra_meta={"agent": name}, progress=self.progress,
                               log=self.log, tensorboard=tblog.enabled(self.args), stop_at=stop,
                               # Adaptation batches can be tiny (Messenger's is 1): lay them out as auto does.
                               parallel="auto" if adapt and self.args.parallel == "data" else self.args.parallel)
            compiling = getattr(result, "compile_seconds", 0.0)  # train's first chunk calls
            self.times.seconds["training"] -= compiling
            self.times.seconds["compile"] += compiling
            if stop is not None and has_step(agent_dir / "checkpoints", stop):  # (else evaluated and pruned before)
                self.evaluation(agent_dir, dataset.meta.get("task_set", "rq1"),
                                getattr(self.args, "teacher", None) or "simulated-human", step=stop)
        write_atomic(done, time.strftime("%Y-%m-%dT%H:%M:%S"))
        return agent_dir

    def finished(self, agent_dir: Path, num_steps: int) -> bool:
        """Whether a DONE agent still has its final checkpoint; if not, DONE is removed (and the
        agent trained again, from the latest checkpoint left, if any)."""
        from ltdt_jax.checkpoint import has_step

        if has_step(agent_dir / "checkpoints", num_steps):
            return True
        self.log(f"{agent_dir} is marked DONE but its checkpoint of step {num_steps} is missing; training it again")
        (agent_dir / "DONE").unlink()
        return False

    # -- evaluation ----------------------------------------------------------------------------
    def teacher(self, name: str, eval_pool: Path | None = None, **options):
        """The evaluation teacher ``name``, wording from the test split of ``eval_pool`` (default:
        --eval-pool, else the training pool)."""
        from envs.pools import load_pool
        from ltdt_jax.teachers import make_teacher

        pool = self.eval_pool if eval_pool is None or Path(eval_pool) == self.eval_pool_path else load_pool(eval_pool)
        return make_teacher(name, self.spec, pool=pool, **resolve_teacher_options(self.args, name, options))

    def evaluation(self, agent_dir: Path, task_set: str, teacher: str, teacher_options: Mapping | None = None,
                   eval_offset: int = EVAL_SEED_OFFSET, eval_pool: Path | None = None,
                   env_overrides: Mapping[str, Any] | None = None, step: int | None = None) -> dict:
        """Per-episode results of every seed's agent with one teacher (cached by key), worded from
        the test split of ``eval_pool`` (default: --eval-pool, else the training pool);
        ``env_overrides`` are extra environment keyword arguments (part of the key when given);
        ``step`` evaluates the checkpoint of that train step instead of the last (--eval-every)."""
        from ltdt_jax.agent import checkpoint_reads_constant_std_as_one, load_agent
        from ltdt_jax.evaluate import ModelPolicy, evaluate

        options = resolve_teacher_options(self.args, teacher, teacher_options)
        task_set = self.spec.eval_task_set(task_set, disturbances=not self.args.no_disturbances)
        eval_pool = Path(eval_pool) if eval_pool is not None else self.eval_pool_path
        # An agent whose checkpoint predates data.safe_std reads a constant feature with std 1 now:
        # its evaluations cached before then divided by 1e-6 and are not reused.
        fixed = {"constant_std_one": True} if checkpoint_reads_constant_std_as_one(agent_dir / "checkpoints") else {}
        key = digest({"agent": agent_dir.name, "task_set": task_set, "teacher": teacher, "options": said_by(options),
                      "episodes": self.eval_episodes, "offset": eval_offset, "encoder": self.args.encoder,
                      "pool": file_digest(eval_pool),  # the pool the teacher words its feedback from
                      "teachers": TEACHERS_VERSION, **({"env": dict(env_overrides)} if env_overrides else {}), **fixed,
                      **({"step": step} if step is not None else {})})
        out = self.run_dir / "eval" / f"{agent_dir.name}--{teacher}-{key}.json"
        cached = read_checked_json(out, self.log)
        if cached is not None and not (cached.get("teacher_stats") or {}).get("failures"):
            return cached
        if cached is not None:
            self.log(f"{out} holds an evaluation with failed teacher requests; asking the teacher again")
        model_cfg, train_cfg, params, stats, meta = load_agent(agent_dir / "checkpoints", step=step)
        env_kwargs = dict(self.spec.tasks[task_set].env_kwargs, **EVAL_ENV_KWARGS.get(self.args.env, {}),
                          **(env_overrides or {}))
        seeds = [eval_offset + i for i in range(self.eval_episodes)]
        teacher_obj = self.teacher(teacher, eval_pool=eval_pool, **options)
        with self.times("evaluation"):
            report = evaluate(
                self.args.env, ModelPolicy(model_cfg, params, stats), seeds, self.encoder,
                teacher=teacher_obj, env_kwargs=env_kwargs,
                target_return=train_cfg.target_return, return_scale=train_cfg.return_scale,
                context_len=model_cfg.context_len, combine=self.args.combine, progress=self.progress,
                max_envs=self.args.eval_max_envs,
                workers=getattr(self.args, "eval_workers", None),
            )
        check_teacher_failures(teacher_obj)
        result = {"agent": agent_dir.name, "teacher": teacher, "teacher_options": options, "task_set": task_set,
                  "eval_pool": str(eval_pool), "episodes": report.episodes, "per_agent": report.per_agent,
                  "overall": report.overall, "teacher_stats": report.teacher_stats}
        if report.teacher_stats.get("failures"):  # tolerated in this run's results, but not kept: a rerun asks again
            self.log(f"{report.teacher_stats['failures']} of {report.teacher_stats['calls']} teacher requests failed; "
                     f"this evaluation is not kept as finished ({out.name})")
        else:
            write_checked_json(out, result)
        tblog.log_evaluation(agent_dir, result, meta["seeds"], train_cfg.num_steps if step is None else step,
                             tblog.enabled(self.args))
        return result


# ---------------------------------------------------------------------------------------------
# Results


class Results:
    """A command's results: one summary row per evaluated condition and its per-episode rows,
    written together at the end (``write_results``)."""

    def __init__(self, ctx: "Context"):
        self.ctx, self.rows, self.episodes = ctx, [], []

    def add(self, label: Mapping[str, Any], evaluation: Mapping) -> None:
        columns = teacher_columns(evaluation, self.ctx.spec)
        label = dict(label, **{k: v for k, v in columns.items() if k not in label})
        self.rows.append(summary_row(label, evaluation))
        self.episodes += episode_rows(label, evaluation)

    def write(self, meta: Mapping, figure: Callable[[Path], None] | None = None) -> dict:
        """Every results file, then the summary table on stdout; what ``run`` returns."""
        ctx = self.ctx
        meta = {**meta, **ctx.protocol(), "timings_s": ctx.times.report()}
        write_results(ctx.run_dir, ctx.command, self.rows, self.episodes, meta, figure)
        print((ctx.run_dir / "summary.md").read_text())
        return {"run_dir": ctx.run_dir, "rows": self.rows}


def write_results(run_dir: Path, command: str, rows: list[dict], episodes: list[dict], meta: Mapping,
                  figure: Callable[[Path], None] | None = None, metric: str = "return") -> None:
    """results.json / results.csv / episodes.csv / summary.md (+ figure.png), all atomically."""
    write_json(run_dir / "results.json", {"command": command, **meta, "rows": rows, "episodes": episodes})
    write_atomic(run_dir / "results.csv", _csv(rows))
    write_atomic(run_dir / "episodes.csv", _csv(episodes))
    write_atomic(run_dir / "summary.md", summary_markdown(command, rows, meta, metric))
    if figure is not None:
        tmp = run_dir / f".figure.{uuid.uuid4().hex[:6]}.png"
        figure(tmp)
        os.replace(tmp, run_dir / "figure.png")


def _csv(rows: list[dict]) -> str:
    if not rows:
        return ""
    fields = list(dict.fromkeys(k for r in rows for k in r))
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=fields)
    writer.writeheader()
    writer.writerows(rows)
    return buf.getvalue()


def summary_row(label: Mapping[str, Any], evaluation: Mapping) -> dict:
    """A results row: labels plus mean / std / ci95 over runs of each metric."""
    row = dict(label)
    for metric, s in evaluation["overall"].items():
        row[f"{metric}_mean"] = s["mean"]
        row[f"{metric}_std"] = s["std"]
        row[f"{metric}_ci95"] = s["ci95"]
    row["teacher_failed_requests"] = failed_request_share(evaluation)
    row["runs"] = evaluation["overall"]["return"]["n"]
    row["episodes_per_run"] = len(evaluation["episodes"]) // max(row["runs"], 1)
    for metric in ("return", "success"):  # the error bar of a figure with fewer than 3 runs
        values = np.array([e[metric] for e in evaluation["episodes"]], float)
        row[f"{metric}_episode_se"] = float(values.std(ddof=1) / np.sqrt(len(values))) if len(values) > 1 else float("nan")
    return row


def episode_rows(label: Mapping[str, Any], evaluation: Mapping) -> list[dict]:
    return [dict(label, **e) for e in evaluation["episodes"]]


def summary_markdown(command: str, rows: list[dict], meta: Mapping, metric: str) -> str:
    # Every row's labels, in order of appearance: rows of different teachers have different options.
    label_keys = [k for k in dict.fromkeys(k for r in rows for k in r)
                  if not any(k.endswith(s) for s in ("_mean", "_std", "_ci95", "_episode_se"))
                  and k not in ("runs", "episodes_per_run", "teacher_failed_requests")]
    lines = [f"# {command}: {meta.get('env', '')} ({meta.get('preset', '')})", ""]
    lines.append(" ".join(f"{k}={v}" for k, v in meta.items() if k not in ("env", "preset")))
    lines.append("")
    head = label_keys + ["return", "success", "path-weighted", "runs x episodes"]
    lines.append("| " + " | ".join(head) + " |")
    lines.append("|" + "---|" * len(head))

    few_runs = bool(rows) and min(r["runs"] for r in rows) < MIN_RUNS_FOR_CI

    def cell(row, m):
        if not np.isfinite(row[f"{m}_mean"]):
            return "n/a"  # the path-weighted return where no episode had an expert length
        err = row.get(f"{m}_episode_se" if few_runs else f"{m}_ci95")
        err_text = "" if err is None or not np.isfinite(err) else f" ± {err:.3f}"
        return f"{row[f'{m}_mean']:.3f}{err_text}"

    for row in rows:
        lines.append("| " + " | ".join([str(row.get(k, "")) for k in label_keys] + [
            cell(row, "return"), cell(row, "success"), cell(row, "path_weighted_return"),
            f"{row['runs']} x {row['episodes_per_run']}"]) + " |")
    lines.append("")
    if few_runs:
        lines.append("Mean over runs (seeds); ± is the standard error over all episodes (fewer than "
                     f"{MIN_RUNS_FOR_CI} runs: a confidence interval over runs would be meaningless).")
    else:
        lines.append("Mean over runs (seeds); ± is the 95% confidence half-width over runs.")
    lines.append(failed_requests_line(rows))
    if any(not np.isfinite(r["path_weighted_return_mean"]) for r in rows):
        lines.append("Path-weighted: n/a where no episode had the expert's path length (MetaWorld's evaluations "
                     "run no clean expert; `difficulty` asks for it).")
    if meta.get("preset") == "smoke":
        lines += ["", SMOKE_NOTES.get(meta.get("env"), SMOKE_PLUMBING)]
    return "\n".join(lines) + "\n"


SMOKE_PLUMBING = ("This is the smoke preset, a plumbing check: at its sizes the ordering of the settings is noise "
                  "and this table supports no conclusion; `--preset medium` gives the README's results.")
# Environments whose smoke rq1 was measured to rank pool H+F above no language, as medium does:
# none yet with the corrected simulated-human teacher (TEACHERS_VERSION 2).
SMOKE_NOTES: dict[str, str] = {}


MIN_RUNS_FOR_CI = 3  # below this, a t-interval over runs is meaningless: figures show the episode SE


def error_bars(rows: list[dict], metric: str) -> tuple[list[float], str]:
    """Each row's error bar and the caption that says what it is: the 95% CI half-width over runs
    (seeds), or with fewer than ``MIN_RUNS_FOR_CI`` runs the standard error over all episodes."""
    runs = min((r["runs"] for r in rows), default=0)
    if runs >= MIN_RUNS_FOR_CI:
        errs, caption = [r[f"{metric}_ci95"] for r in rows], f"error bars: 95% CI over {runs} seeds"
    else:
        errs = [r.get(f"{metric}_episode_se", float("nan")) for r in rows]
        caption = (f"error bars: standard error over episodes ({runs} seed{'s' if runs != 1 else ''}: "
                   "too few for an interval over seeds)")
    return [e if np.isfinite(e) else 0.0 for e in errs], caption


def _axis_label(metric: str) -> str:
    return {"success": "success rate", "return": "return"}.get(metric, metric.replace("_", " "))


def failed_requests_line(rows: list[dict]) -> str:
    shares = [r.get("teacher_failed_requests", 0.0) for r in rows]
    return f"Failed teacher requests: at most {max(shares, default=0.0):.1%} of an evaluation's requests."


def bar_figure(rows: list[dict], label_key, metric: str, title: str):
    """Bars with error bars (``error_bars``), one per row, in the style of the paper's figures.

    ``label_key`` names the row field that labels a bar, or is a function of the row."""

    def draw(path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(1.3 * len(rows) + 2, 3.9))
        label = label_key if callable(label_key) else (lambda r: LABELS.get(r[label_key], str(r[label_key])))
        labels = [label(r) for r in rows]
        means = [r[f"{metric}_mean"] for r in rows]
        errs, caption = error_bars(rows, metric)
        colors = plt.cm.viridis(np.linspace(0.15, 0.85, len(rows)))
        ax.bar(labels, means, yerr=errs, capsize=4, color=colors)
        ax.set_ylabel(_axis_label(metric))
        if metric == "success":
            ax.set_ylim(0, 1.05)
        ax.set_title(title)
        ax.tick_params(axis="x", rotation=20)
        fig.text(0.5, 0.01, caption, ha="center", va="bottom", fontsize=7)
        fig.tight_layout(rect=(0, 0.04, 1, 1))
        fig.savefig(path, format="png", dpi=120)
        plt.close(fig)

    return draw


def line_figure(rows: list[dict], x_key: str, series_key: str | None, metric: str, title: str, xlabel: str):
    """Lines with error bars (``error_bars``): ``metric`` against ``x_key``, one line per
    ``series_key`` value."""

    def draw(path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        fig, ax = plt.subplots(figsize=(5, 3.9))
        series = dict.fromkeys(r[series_key] for r in rows) if series_key else [None]
        caption = ""
        for name in series:
            mine = sorted((r for r in rows if series_key is None or r[series_key] == name), key=lambda r: r[x_key])
            err, caption = error_bars(mine, metric)
            ax.errorbar([r[x_key] for r in mine], [r[f"{metric}_mean"] for r in mine], yerr=err, marker="o",
                        capsize=3, label=None if name is None else LABELS.get(name, str(name)))
        ax.set_xlabel(xlabel)
        ax.set_ylabel(_axis_label(metric))
        if metric == "success":
            ax.set_ylim(-0.02, 1.05)
        ax.set_title(title)
        if series_key:
            ax.legend(fontsize=8)
        fig.text(0.5, 0.01, caption, ha="center", va="bottom", fontsize=7)
        fig.tight_layout(rect=(0, 0.04, 1, 1))
        fig.savefig(path, format="png", dpi=120)
        plt.close(fig)

    return draw


def expected_errors() -> tuple[type[BaseException], ...]:
    """The failures a command reports in one line (exit code 1): their messages say what is wrong,
    where, and how to fix it. Anything else is a bug and keeps its traceback."""
    from envs.alfworld.data import NoGamesError
    from envs.pools import PoolError
    from ltdt_jax.data import DatasetError
    from ltdt_jax.embedding import EncoderError
    from ltdt_jax.errors import RunError

    return PoolError, DatasetError, EncoderError, RunError, NoGamesError


def main_guard(run: Callable[[Sequence[str] | None], Any], argv=None):
    """Run a command; an expected failure ends in one line ``error: <what> in <where>: <fix>``,
    with exit code 2 for bad input (``UsageError``) and 1 for a failed run; ``--debug`` raises it
    with its traceback instead."""
    debug = "--debug" in (sys.argv[1:] if argv is None else list(argv))
    try:
        return run(argv)
    except Exception as err:
        code = 2 if isinstance(err, UsageError) else 1 if isinstance(err, expected_errors()) else None
        full = disk_full(err) if code is None else None  # the expected errors say it their own way
        if code is None and full is None:
            raise
        if debug:
            import traceback

            traceback.print_exc()
        print(f"error: {one_line(err) if full is None else disk_full_message(full, err)}", file=sys.stderr)
        raise SystemExit(code or 1)


def disk_full_message(path: str, err: BaseException) -> str:
    """The line for a run stopped by a full disk (``ltdt_jax.errors.disk_full``): the file, else
    the folders the run writes in."""
    where = path or f"the run directory {_run_dirs[-1] if _run_dirs else 'runs/'} or the caches in {default_cache_dir()}"
    detail = err.strerror if isinstance(err, OSError) and err.strerror else f"{type(err).__name__}: {one_line(err)[:200]}"
    return (f"disk full writing {where} ({detail}): free space on that disk (or set LTDT_CACHE_DIR / --run-dir to "
            "another one), then run the same command again: finished work is kept")


def one_line(err: BaseException) -> str:
    return " ".join(str(err).split())
