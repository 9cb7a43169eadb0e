"""Teach a trained agent live: you are its teacher, typing one sentence of feedback per step.

    python -m experiments.teach --env homegrid --checkpoint runs/rq1-homegrid-smoke/agents/rq1-pool_hf-<key>
    python -m experiments.teach --web          # the same, on a page in the browser (pip install -e '.[ui]')

Each step shows the environment (``env.render_text()``, or ALFWorld's text), the task and what the
agent just did, then reads a line: your feedback for this step, which the agent sees at the
language token before it chooses its next action, exactly where the evaluator's teacher speaks
(hindsight on the action just taken, foresight on the next one, in one sentence). Before the first
action you may give guidance. An empty line is silence (the embedding of "", as in training).

    :expert   show the expert's next action (and the template foresight for it) as a hint
    :help     show these commands
    :q        stop the episode (so does the end of the input)

The episode is a ``TeachingSession`` (``experiments/teaching_session.py``: the evaluator's context
window, the recording), the one the page (``experiments/teach_web.py``) steps too; with
``--record-dir DIR`` every step is appended to a JSONL file there as it happens
(``python -m experiments.human_report DIR`` summarises them).
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import TextIO

from envs.registry import KNOWN_ENVS
from experiments import teach_web
from experiments.error_exit import UsageError, main_guard
from experiments.presets import EVAL_SEED_OFFSET
from experiments.plain_text import printable
from experiments.teaching_session import TeachingSession, check_record_dir, find_checkpoint

COMMANDS = {":expert": "show the expert's next action as a hint", ":help": "show these commands",
            ":q": "stop the episode"}
DEFAULT_WEB_RECORD_DIR = Path("runs/teach-recordings")


# ---------------------------------------------------------------------------------------------
# Command line


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default=None, help=f"environment, one of: {', '.join(KNOWN_ENVS)} (required without --web; "
                   "with it, the page teaches only this environment's agents)")
    p.add_argument("--checkpoint", type=Path, default=None,
                   help="a trained agent: its directory (runs/<command>/agents/<name>) or its checkpoints/ folder "
                        "(required without --web; with it, the page's first choice)")
    p.add_argument("--seed", type=int, default=EVAL_SEED_OFFSET,
                   help="episode seed (default %(default)s, the first evaluation seed; training data uses seeds from 0)")
    p.add_argument("--agent", type=int, default=0, help="which of the checkpoint's seed-stacked agents, 0-based (default %(default)s)")
    p.add_argument("--task-set", default=None, help="task set to draw the episode from (default: the agent's training set)")
    p.add_argument("--encoder", default="all-MiniLM-L6-v2",
                   help="sentence encoder, the one the agent was trained with (default %(default)s)")
    p.add_argument("--combine", default=None, choices=("join", "mean"),
                   help="how (hindsight, foresight) pairs are embedded (default: the agent's training data's)")
    p.add_argument("--max-steps", type=int, default=None, help="episode cap (default: the environment's)")
    p.add_argument("--top", type=int, default=3, help="show the agent's N most likely actions with their probabilities (default %(default)s; 0: off)")
    p.add_argument("--record-dir", type=Path, default=None,
                   help="append every step to a JSONL file per episode in this folder (default: no recording; "
                        f"with --web: {DEFAULT_WEB_RECORD_DIR})")
    p.add_argument("--web", action="store_true", help="teach on a page in the browser instead of the terminal")
    p.add_argument("--host", default="127.0.0.1", help="with --web: the address to serve on (default %(default)s, this machine only)")
    p.add_argument("--port", type=int, default=7860, help="with --web: the port (default %(default)s)")
    p.add_argument("--runs", type=Path, default=Path("runs"),
                   help="with --web: the folder whose trained agents the page lists (default %(default)s)")
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not use JAX's persistent compilation cache (ltdt_jax/compile_cache.py)")
    args = p.parse_args(argv)
    if args.env is not None and args.env not in KNOWN_ENVS:
        raise UsageError(f"unknown environment {args.env!r}; choose one of: {', '.join(KNOWN_ENVS)}")
    if args.max_steps is not None and args.max_steps < 1:
        raise UsageError(f"--max-steps must be at least 1, got {args.max_steps}")
    if args.agent < 0:
        raise UsageError(f"--agent must be 0 or more, got {args.agent}")
    if args.web:
        if args.record_dir is None:
            args.record_dir = DEFAULT_WEB_RECORD_DIR
        if not 0 < args.port < 65536:
            raise UsageError(f"--port must be between 1 and 65535, got {args.port}")
        return args  # the page checks the agent it is given (--env, when given, is the one it must be trained on)
    for flag in ("env", "checkpoint"):
        if getattr(args, flag) is None:
            raise UsageError(f"--{flag} is required (or pass --web to choose it on a page)")
    args.checkpoint = find_checkpoint(args.checkpoint)
    return args


# ---------------------------------------------------------------------------------------------
# The terminal


def run(argv=None, stdin: TextIO | None = None, stdout: TextIO | None = None) -> dict:
    """Teach one episode; returns its record (per step: the sentence typed, the language vector
    fed, the action and its probabilities) and the episode's return / success."""
    args = parse(argv)
    if args.record_dir is not None:
        check_record_dir(args.record_dir)  # before any work: teaching that cannot be saved is not started
    # Imported after the input is checked, since it imports JAX (seconds): bad input is refused at once.
    from ltdt_jax.compile_cache import setup as setup_compile_cache

    setup_compile_cache(not args.no_compile_cache)  # before the first jit
    if args.web:
        return teach_web.serve(args)
    stdin = sys.stdin if stdin is None else stdin
    out = sys.stdout if stdout is None else stdout
    session = TeachingSession(args)
    say = lambda text="": print(text, file=out, flush=True)  # noqa: E731

    if stdin is sys.stdin and stdin.isatty():
        say("Loading the sentence encoder ...")
        _load_encoder_quietly(session.encoder)  # now, so that the first sentence typed gets an answer at once

    view = session.start(args.seed)
    setting = session.meta.get("dataset", {}).get("language_setting", "?")
    say(f"Teaching agent {args.agent} ({session.agent_name}, trained with "
        f"'{setting}' language) on {args.env}, episode seed {args.seed}.")
    say("Type one sentence of feedback per step; an empty line is silence. " + _commands_text())
    if session.model_cfg.readout == "state":
        say("(This agent reads its action at the state token, as the official code does, so a sentence "
            "reaches it from its next action on.)")

    quit_early = False
    while not view.done:
        say(f"\n--- step {view.t} " + "-" * 40)
        say(view.picture)
        if view.task not in view.picture:  # HomeGrid's text map already states it
            say(f"Task: {view.task}")
        if view.last_action is not None:
            say(f"The agent did: {view.last_action} (reward {view.reward:g}, return so far {view.episode_return:g})")
        text = _ask(stdin, out, "guidance> " if view.t == 0 else "feedback> ", session.expert_hint)
        if text is None:
            quit_early = True
            break
        session.step(text)
        view = session.observe()
        say(f"The agent chooses: {view.last_action}" + _top_text(view.last_top))
    if session.ended:
        say(f"\n--- after step {view.t - 1} " + "-" * 34)
        say(view.picture)
        say(f"The agent did: {view.last_action} (reward {view.reward:g})")
    n = len(session.steps)
    ended = "stopped by you" if quit_early else ("task done" if session.success else f"not done after {n} steps")
    expert_text = f" (the expert needs {session.expert_length})" if session.expert_length else ""
    say(f"\nEpisode over, {ended}: return {session.episode_return:g}, success {session.success}, {n} steps{expert_text}.")
    if session.recording is not None and session.recording.exists():
        say(f"Recorded in {session.recording}")
    result = session.result(quit_early)
    session.close()
    return result


def _load_encoder_quietly(encoder) -> None:
    try:
        from transformers.utils import logging as transformers_logging

        transformers_logging.disable_progress_bar()  # its weight-loading bar would cut into the session
    except ImportError:
        pass
    _ = encoder.model


def _commands_text() -> str:
    return "Commands: " + "; ".join(f"{k} {v}" for k, v in COMMANDS.items()) + "."


def _ask(stdin: TextIO, out: TextIO, prompt: str, hint) -> str | None:
    """One line of feedback, after any commands; None to stop (":q" or the end of the input)."""
    interactive = stdin is sys.stdin and stdin.isatty()
    while True:
        if interactive:
            try:
                line = input(prompt)
            except (EOFError, KeyboardInterrupt):  # Ctrl-D / Ctrl-C end the episode, not the program
                print(file=out, flush=True)
                return None
        else:
            print(prompt, end="", file=out, flush=True)
            line = stdin.readline()
            if not line:  # end of the input
                print("(end of input)", file=out, flush=True)
                return None
            print(printable(line.rstrip("\n")), file=out, flush=True)  # echo, so a transcript reads like a session
        raw = line.rstrip("\n")
        text = raw.strip()
        if not raw.startswith(":"):  # " :)" is a sentence; ":q" is a command
            return text
        if text == ":q":
            return None
        if text == ":help":
            print(_commands_text(), file=out, flush=True)
            continue
        if text == ":expert":
            print(hint(), file=out, flush=True)
            continue
        print(f"unknown command {text!r}. {_commands_text()} (to say something starting with ':', "
              "put a space before it)", file=out, flush=True)


def _top_text(top: list[tuple[str, float]]) -> str:
    return "   [" + ", ".join(f"{name} {p:.2f}" for name, p in top) + "]" if top else ""


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
