"""The flags the experiment commands share."""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Sequence

from envs.registry import KNOWN_ENVS
from experiments.presets import PARALLEL_MODES, PRESETS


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
    p.add_argument("--train-voice", type=Path, nargs="+", default=[], metavar="FILE",
                   help="also train the pool settings on every sentence of these pool files (other writers' "
                        "voices, e.g. envs/<env>/pool_eval_voice.json; an agent is then not evaluated on them "
                        "as a new voice)")
    p.add_argument("--eval-snap", type=int, default=0, metavar="K",
                   help="at evaluation, replace each step's feedback embedding by the mean of the K training "
                        "sentences nearest to it (the agent's own datasets; silence kept; ltdt_jax/snap.py); "
                        "0: off, the paper's")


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
