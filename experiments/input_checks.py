"""Every check of a command's input, run before any work: one ``UsageError`` line per bad flag or file."""
from __future__ import annotations

import os
from pathlib import Path
from typing import Sequence

import numpy as np

from envs.alfworld.data import NoGamesError, check_games_available
from envs.pools import SETTINGS, PoolError, check_pool_fits, load_pool
from envs.registry import KNOWN_ENVS, get_spec
from experiments.error_exit import UsageError
from experiments.from_minari import check_names
from experiments.presets import PRESETS
from experiments.teacher_options import resolve_teacher_options
from ltdt_jax.embedding import EncoderError, check_model_available
from ltdt_jax.teachers import TEACHERS, make_teacher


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
        from ltdt_jax.parallel import initialize  # JAX: imported only for a multi-process run (start-up speed)

        try:
            initialize(args.coordinator, args.num_processes, args.process_id)
        except ValueError as err:
            raise UsageError(f"--coordinator/--num-processes/--process-id: {err}") from None
    elif getattr(args, "num_processes", 1) != 1:
        raise UsageError("--num-processes above 1 needs --coordinator host:port (the address of process 0)")
    get_spec(args.env)  # imports the environment: a missing simulator fails here, before any work
    if getattr(args, "from_minari", None):
        check_names(args.from_minari, args.env)
    check_voice_args(args)


def check_voice_args(args) -> None:
    """--eval-pool names a pool that loads and words every template of the training pool;
    --word-noise is a probability; each --train-voice loads, words every template, and is not the
    evaluation voice; --eval-snap is not negative; --mix-parts needs --combine join."""
    if getattr(args, "eval_pool", None) is not None:
        check_eval_pool_file(args.eval_pool, args, "--eval-pool")
    noise = getattr(args, "word_noise", 0.0)
    if not 0.0 <= noise <= 1.0:
        raise UsageError(f"--word-noise must be a probability in [0, 1], got {noise}")
    for path in getattr(args, "train_voice", None) or []:
        check_eval_pool_file(path, args, "--train-voice")
        for flag in ("eval_pool", "voice_pool"):
            other = getattr(args, flag, None)
            if other == "default":  # rq1's --voice-pool default
                from envs.voice import default_eval_voice_path

                other = default_eval_voice_path(get_spec(args.env).pool_path)
            if other is not None and Path(other).resolve() == Path(path).resolve():
                raise UsageError(f"--{flag.replace('_', '-')} {other} is also a --train-voice: a voice the agents "
                                 "trained on is not new to them; evaluate with another voice")
    if getattr(args, "eval_snap", 0) < 0:
        raise UsageError(f"--eval-snap is a number of training sentences (0: off), got {args.eval_snap}")
    if getattr(args, "mix_parts", False) and args.combine != "join":
        raise UsageError("--mix-parts words both parts as one text: it needs --combine join")
    if getattr(args, "from_minari", None) and (noise or getattr(args, "mix_parts", False) or getattr(args, "train_voice", None)
                                               or getattr(args, "pool_styles", False) or args.part_drop):
        raise UsageError("--word-noise/--mix-parts/--pool-styles/--train-voice/--part-drop act on data generation; a "
                         "--from-minari dataset holds its worded text already")


def check_eval_pool_file(path: Path, args, flag: str) -> None:
    """A pool file an evaluation teacher can word this environment's feedback from: it loads
    (``envs.pools.load_pool``), has a test split, and has every template key of the training
    pool with the same slots."""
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
        try:
            check_games_available()
        except NoGamesError as err:
            raise UsageError(f"--env alfworld: {err}") from None
    if getattr(args, "teacher", None) is not None:
        check_teacher(args)
    mode = getattr(args, "disturb_mode", None)
    if mode is not None:  # the disturbed teacher's own check
        try:
            make_teacher("disturbed", spec, pool=shipped, mode=mode)
        except ValueError as err:
            raise UsageError(f"--disturb-mode {mode}: {err}") from None


def check_teacher(args) -> None:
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
