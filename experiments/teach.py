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

The context window is the evaluator's (``ltdt_jax.evaluate.ContextBuffer``): the
last K steps right-aligned, returns-to-go starting at the agent's target return and dropping by
reward / return_scale, your sentences embedded by the same frozen encoder through its cache.
One ``TeachingSession`` steps the episode for both the terminal and the page
(``experiments/teach_web.py``); with ``--record-dir DIR`` it appends every step to a JSONL file
there as it happens (``python -m experiments.human_report DIR`` summarises them).
"""
from __future__ import annotations

import argparse
import dataclasses
import datetime
import functools
import json
import os
import sys
from pathlib import Path
from typing import Any, Mapping, TextIO

import numpy as np

from envs.registry import KNOWN_ENVS
from experiments.common import EVAL_ENV_KWARGS, EVAL_SEED_OFFSET, UsageError, main_guard

COMMANDS = {":expert": "show the expert's next action as a hint", ":help": "show these commands",
            ":q": "stop the episode"}
DEFAULT_WEB_RECORD_DIR = Path("runs/teach-recordings")


# ---------------------------------------------------------------------------------------------
# Command line


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", default=None, help=f"environment, one of: {', '.join(KNOWN_ENVS)} (required without --web)")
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
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not use JAX's persistent compilation cache (ltdt_jax/compile_cache.py)")
    args = p.parse_args(argv)
    if args.web:
        if args.record_dir is None:
            args.record_dir = DEFAULT_WEB_RECORD_DIR
        if not 0 < args.port < 65536:
            raise UsageError(f"--port must be between 1 and 65535, got {args.port}")
        return args  # the page checks the environment and checkpoint it is given
    for flag in ("env", "checkpoint"):
        if getattr(args, flag) is None:
            raise UsageError(f"--{flag} is required (or pass --web to choose it on a page)")
    return validate(args)


def validate(args):
    """Check the environment, episode cap, agent index and checkpoint of ``args`` (a UsageError
    names the flag); returns ``args`` with ``checkpoint`` set to the Orbax folder."""
    if args.env not in KNOWN_ENVS:
        raise UsageError(f"unknown environment {args.env!r}; choose one of: {', '.join(KNOWN_ENVS)}")
    if args.max_steps is not None and args.max_steps < 1:
        raise UsageError(f"--max-steps must be at least 1, got {args.max_steps}")
    if args.agent < 0:
        raise UsageError(f"--agent must be 0 or more, got {args.agent}")
    args.checkpoint = checkpoint_dir(args.checkpoint)
    return args


def checkpoint_dir(path: Path) -> Path:
    """The Orbax folder of an agent directory or of itself; a UsageError if it holds no checkpoint
    (checked before Orbax is asked, since its manager creates a missing folder)."""
    path = Path(path)
    if not path.is_dir():
        raise UsageError(f"--checkpoint {path} is not a directory; pass a trained agent's directory "
                         "(runs/<command>-<env>-<preset>/agents/<name>) or its checkpoints/ folder")
    for candidate in (path / "checkpoints", path):
        if candidate.is_dir() and any(p.is_dir() and p.name.isdigit() for p in candidate.iterdir()):
            return candidate
    raise UsageError(f"--checkpoint {path} holds no checkpoint (no numbered step folder in it or in "
                     f"{path / 'checkpoints'}); train an agent first, e.g. python -m experiments.rq1")


@functools.lru_cache(maxsize=4)
def _encoder(name: str, empty: str):
    """One encoder per (model, silence vector) in a process, so that a page loading agent after
    agent loads the sentence model once."""
    from ltdt_jax.embedding import SentenceEncoder

    return SentenceEncoder(name, empty=empty)


def load_teachable(args):
    """(spec, model_cfg, train_cfg, ModelPolicy of one agent, encoder, combine, task set, meta)."""
    import jax

    from envs.registry import get_spec
    from ltdt_jax.checkpoint import load_agent
    from ltdt_jax.evaluate import ModelPolicy

    model_cfg, train_cfg, params, stats, meta = load_agent(args.checkpoint)
    data_meta = meta.get("dataset", {})
    trained_env = data_meta.get("env")
    if trained_env is not None and trained_env != args.env:
        raise UsageError(f"the agent in {args.checkpoint} was trained on {trained_env!r}, not {args.env!r}; "
                         f"pass --env {trained_env}")
    seeds = meta.get("seeds", [])
    if args.agent >= len(seeds):
        raise UsageError(f"the checkpoint holds {len(seeds)} agent(s) (training seeds {seeds}); "
                         f"pass --agent between 0 and {len(seeds) - 1}")
    spec = get_spec(args.env)
    encoder = _encoder(args.encoder, data_meta.get("empty_embedding", "encoder"))
    trained_model = data_meta.get("embedding_model")
    if trained_model is not None and trained_model != encoder.model_id:
        raise UsageError(f"the agent was trained on embeddings of {trained_model!r}, but --encoder "
                         f"{args.encoder!r} is {encoder.model_id!r}; pass the same encoder")
    task_set = args.task_set or data_meta.get("task_set") or "rq1"
    if task_set not in spec.tasks:
        raise UsageError(f"unknown task set {task_set!r} for {args.env}; choose one of: {', '.join(spec.tasks)}")
    combine = args.combine or data_meta.get("combine", "join")
    one = jax.tree_util.tree_map(lambda x: x[args.agent:args.agent + 1], params)  # keep the seed axis: S = 1
    policy = ModelPolicy(model_cfg, one, stats)
    return spec, model_cfg, train_cfg, policy, encoder, combine, task_set, meta


# ---------------------------------------------------------------------------------------------
# The session: one episode stepped for a teacher, shared by the terminal and the page


@dataclasses.dataclass(frozen=True)
class View:
    """What the teacher sees before typing the sentence of step ``t``."""

    t: int
    picture: str                 # the environment as text (render_text, ALFWorld's text, or the state)
    image: np.ndarray | None     # [H, W, 3] uint8 where the environment has a picture (HomeGrid, Messenger)
    task: str
    last_action: str | None      # what the agent did at step t - 1, in words
    last_top: list               # its most likely actions then: [(action in words, probability)]
    reward: float                # the reward of step t - 1
    episode_return: float
    success: bool
    done: bool                   # the episode is over: the environment ended it or the cap was reached


class EpisodeRecorder:
    """Appends one JSON line per step to ``<dir>/<env>-seed<seed>-<UTC time>.jsonl``; each line is
    flushed and fsynced before ``write`` returns, so a crash loses at most the step being written.
    The file is created at the first step, so an episode without steps leaves none."""

    def __init__(self, record_dir: Path, env: str, seed: int):
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
        self.path = Path(record_dir) / f"{env}-seed{seed}-{stamp}.jsonl"
        self._file = None

    def write(self, line: Mapping[str, Any]) -> None:
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "x", encoding="utf-8")
            _fsync_dir(self.path.parent)  # the new name survives a crash too
        self._file.write(json.dumps(line, ensure_ascii=False) + "\n")  # one write per line
        self._file.flush()
        os.fsync(self._file.fileno())

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
            self._file = None


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class TeachingSession:
    """A loaded agent and its environment; ``start(seed)`` begins an episode, ``observe()`` shows
    it, ``step(sentence)`` feeds the sentence ("" is silence), lets the agent act and records the
    step. ``args`` holds what ``parse`` checks (``env``, ``checkpoint``, ``agent``, ...)."""

    def __init__(self, args):
        from envs.language import load_pool

        self.args = args
        (self.spec, self.model_cfg, self.train_cfg, self.policy, self.encoder, self.combine,
         self.task_set, self.meta) = load_teachable(args)
        self.pool = load_pool(self.spec.pool_path)
        env_kwargs = dict(self.spec.tasks[self.task_set].env_kwargs, **EVAL_ENV_KWARGS.get(args.env, {}))
        self.env = self.spec.make_env(**env_kwargs)
        self.max_steps = args.max_steps or self.spec.max_episode_steps
        self.agent_name = self.meta.get("agent", Path(args.checkpoint).parent.name)
        self.recorder: EpisodeRecorder | None = None
        self.seed: int | None = None

    def start(self, seed: int) -> View:
        from ltdt_jax.evaluate import ContextBuffer

        self.close_recording()
        self.seed = int(seed)
        self.obs, self.info = self.env.reset(seed=self.seed)
        self.expert_length = self.info.get("expert_length")
        self.buffer = ContextBuffer.for_spec(self.spec, 1, self.model_cfg.context_len, self.obs, self.encoder.dim)
        self.task = self.encoder.encode([self.info["task"]])  # [1, D]
        self.rtg = self.train_cfg.target_return / self.train_cfg.return_scale
        self.steps: list[dict] = []
        self.episode_return, self.success, self.ended, self.reward = 0.0, False, False, 0.0
        self.last_action, self.last_top = None, []
        if self.args.record_dir is not None:
            self.recorder = EpisodeRecorder(self.args.record_dir, self.args.env, self.seed)
        return self.observe()

    @property
    def done(self) -> bool:
        return self.ended or len(self.steps) >= self.max_steps

    def observe(self) -> View:
        picture = _render(self.env, self.obs, self.info)
        return View(t=len(self.steps), picture=picture, image=_image(self.env, self.obs), task=self.info["task"],
                    last_action=None if self.last_action is None else _action_text(self.env, self.last_action),
                    last_top=self.last_top, reward=self.reward, episode_return=self.episode_return,
                    success=self.success, done=self.done)

    def expert_hint(self) -> str:
        return _expert_hint(self.env, self.info, self.pool)

    def step(self, sentence: str) -> dict:
        """Feed ``sentence`` at this step's language token, act, record; returns the step's record."""
        from ltdt_jax.evaluate import env_action

        if self.done:
            raise RuntimeError("the episode is over; start a new one")
        t, info, spec = len(self.steps), self.info, self.spec
        text = sentence.strip()
        lang = self.encoder.encode_parts([(text, "")], combine=self.combine)  # [1, D]; a merged sentence sits first
        obs_text = self.encoder.encode([str(info.get("observation_text", ""))]) if spec.observation_text else None
        self.buffer.push(np.asarray(self.obs)[None], np.float32(self.rtg), lang, t, obs_text)
        context = self.buffer.context(self.task)
        probs = _probabilities(self.policy.logits(context))
        action_row = np.asarray(self.policy(context, [info])).reshape(-1)
        self.buffer.record_actions(action_row[None])
        action = env_action(spec, action_row)
        top = _top(self.env, probs, self.args.top)
        state = str(info.get("observation_text", "")) if spec.observation_text else np.asarray(self.obs).tolist()
        expert = info.get("expert_action")
        self.obs, reward, terminated, truncated, self.info = self.env.step(action)
        self.reward = float(reward)
        self.episode_return += self.reward
        self.rtg -= self.reward / self.train_cfg.return_scale
        self.success |= bool(self.info.get("success", False))
        self.ended = bool(terminated or truncated)
        self.last_action, self.last_top = action, top
        record = {"t": t, "text": text, "lang": lang[0], "action": action_row.copy(), "probs": probs,
                  "context": context}
        self.steps.append(record)
        if self.recorder is not None:
            self.recorder.write({
                "env": self.args.env, "checkpoint": str(Path(self.args.checkpoint).resolve()),
                "agent": self.args.agent, "agent_name": self.agent_name, "seed": self.seed, "step": t,
                "state": state, "sentence": text, "action": _as_list(action_row),
                "action_text": _action_text(self.env, action), "expert_action": _as_list(expert),
                "top": [[name, p] for name, p in top], "reward": self.reward,
                "return": self.episode_return, "success": self.success, "done": self.done,
                "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds"),
            })
        return record

    def result(self, quit_early: bool = False) -> dict:
        return {"return": self.episode_return, "success": self.success, "steps": self.steps, "quit": quit_early,
                "expert_length": self.expert_length, "seed": self.seed, "agent": self.args.agent,
                "combine": self.combine, "task_set": self.task_set,
                "recording": None if self.recorder is None else self.recorder.path}

    def close_recording(self) -> None:
        if self.recorder is not None:
            self.recorder.close()
            self.recorder = None

    def close(self) -> None:
        self.close_recording()
        if hasattr(self.env, "close"):
            self.env.close()


def _as_list(action) -> list | None:
    return None if action is None else np.asarray(action).reshape(-1).tolist()


# ---------------------------------------------------------------------------------------------
# The terminal


def run(argv=None, stdin: TextIO | None = None, stdout: TextIO | None = None) -> dict:
    """Teach one episode; returns its record (per step: the sentence typed, the language vector
    fed, the action and its probabilities) and the episode's return / success."""
    args = parse(argv)
    from ltdt_jax.compile_cache import setup as setup_compile_cache  # before the first jit

    setup_compile_cache(not args.no_compile_cache)
    if args.web:
        from experiments.teach_web import serve

        return serve(args)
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
    if session.recorder is not None and session.recorder.path.exists():
        say(f"Recorded in {session.recorder.path}")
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
            print(line.rstrip("\n"), file=out, flush=True)  # echo, so a transcript reads like a session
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


# ---------------------------------------------------------------------------------------------
# Showing the world and the agent's choice


def _expert_hint(env, info: Mapping, pool) -> str:
    expert = info.get("expert_action")
    if expert is None:
        return "The expert has no action here."
    hint = f"The expert's next action: {_action_text(env, expert)}."
    foresight = info.get("foresight")
    if foresight is not None:
        try:
            hint += f' (Its template foresight: "{pool.template_text(foresight)}")'
        except (KeyError, ValueError) as err:  # the environment's bug: show it, keep the session going
            hint += f" (its foresight {foresight.key!r} has no usable template: {err})"
    return hint


def _render(env, obs, info: Mapping) -> str:
    if hasattr(env, "render_text"):
        return env.render_text()
    if info.get("observation_text"):
        return str(info["observation_text"])
    return np.array2string(np.asarray(obs), threshold=200)


def _image(env, obs) -> np.ndarray | None:
    """The environment as a picture, where it has one: HomeGrid's 3x3 tile view from its sprite
    atlas (96x96, shown 3x larger), Messenger's grid with its legend (``render_rgb``)."""
    module = type(env).__module__
    if module == "envs.messenger.env":
        return env.render_rgb()
    if module != "envs.homegrid.env":  # checked first: importing the renderer loads homegrid
        return None
    from envs.homegrid.render import render_view
    from envs.homegrid.tiles import VIEW_SHAPE

    if np.shape(obs) != VIEW_SHAPE:
        return None

    return np.repeat(np.repeat(render_view(np.asarray(obs, np.int64)), 3, axis=0), 3, axis=1)


def _action_text(env, action) -> str:
    if hasattr(env, "action_text"):
        return env.action_text(action)
    return str(np.asarray(action).tolist())


def _probabilities(head_logits: Any) -> list[np.ndarray]:
    """Per action head, the agent's action probabilities at the newest step: [n_classes] each."""
    import jax

    heads = head_logits if isinstance(head_logits, (list, tuple)) else [head_logits]
    return [np.asarray(jax.nn.softmax(np.asarray(h).reshape(-1, np.asarray(h).shape[-1])[0])) for h in heads]


def _top(env, probs: list[np.ndarray], top: int) -> list[tuple[str, float]]:
    """The ``top`` most likely actions in words with their probabilities; none for several heads
    (their joint is scored over admissible rows, not a product of heads)."""
    if top <= 0 or len(probs) != 1:
        return []
    p = probs[0]
    return [(_action_text(env, int(a)), float(p[a])) for a in np.argsort(-p)[:top]]


def _top_text(top: list[tuple[str, float]]) -> str:
    return "   [" + ", ".join(f"{name} {p:.2f}" for name, p in top) + "]" if top else ""


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
