"""Teach a trained agent live: you are its teacher, typing one sentence of feedback per step.

    python -m experiments.teach --env homegrid --checkpoint runs/rq1-homegrid-smoke/agents/rq1-pool_hf-<key>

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
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, Mapping, TextIO

import numpy as np

from envs.registry import KNOWN_ENVS
from experiments.common import EVAL_ENV_KWARGS, EVAL_SEED_OFFSET, UsageError, main_guard

COMMANDS = {":expert": "show the expert's next action as a hint", ":help": "show these commands",
            ":q": "stop the episode"}


# ---------------------------------------------------------------------------------------------
# Command line


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--env", required=True, help=f"environment, one of: {', '.join(KNOWN_ENVS)}")
    p.add_argument("--checkpoint", type=Path, required=True,
                   help="a trained agent: its directory (runs/<command>/agents/<name>) or its checkpoints/ folder")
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
    p.add_argument("--no-compile-cache", action="store_true",
                   help="do not use JAX's persistent compilation cache (ltdt_jax/compile_cache.py)")
    args = p.parse_args(argv)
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


def load_teachable(args):
    """(spec, model_cfg, train_cfg, ModelPolicy of one agent, encoder, combine, task set, meta)."""
    import jax

    from envs.registry import get_spec
    from ltdt_jax.checkpoint import load_agent
    from ltdt_jax.embedding import SentenceEncoder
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
    encoder = SentenceEncoder(args.encoder, empty=data_meta.get("empty_embedding", "encoder"))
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
# The session


def run(argv=None, stdin: TextIO | None = None, stdout: TextIO | None = None) -> dict:
    """Teach one episode; returns its record (per step: the sentence typed, the language vector
    fed, the action and its probabilities) and the episode's return / success."""
    args = parse(argv)
    from ltdt_jax.compile_cache import setup as setup_compile_cache  # before the first jit

    setup_compile_cache(not args.no_compile_cache)
    stdin = sys.stdin if stdin is None else stdin
    out = sys.stdout if stdout is None else stdout
    spec, model_cfg, train_cfg, policy, encoder, combine, task_set, meta = load_teachable(args)
    from envs.language import load_pool

    pool = load_pool(spec.pool_path)
    env_kwargs = dict(spec.tasks[task_set].env_kwargs, **EVAL_ENV_KWARGS.get(args.env, {}))
    env = spec.make_env(**env_kwargs)
    max_steps = args.max_steps or spec.max_episode_steps
    say = lambda text="": print(text, file=out, flush=True)  # noqa: E731

    if stdin is sys.stdin and stdin.isatty():
        say("Loading the sentence encoder ...")
        _load_encoder_quietly(encoder)  # now, so that the first sentence typed gets an answer at once

    from ltdt_jax.evaluate import ContextBuffer, env_action

    obs, info = env.reset(seed=args.seed)
    expert_length = info.get("expert_length")
    buffer = ContextBuffer.for_spec(spec, 1, model_cfg.context_len, obs, encoder.dim)
    task = encoder.encode([info["task"]])  # [1, D]
    rtg = train_cfg.target_return / train_cfg.return_scale
    setting = meta.get("dataset", {}).get("language_setting", "?")
    say(f"Teaching agent {args.agent} ({meta.get('agent', args.checkpoint.parent.name)}, trained with "
        f"'{setting}' language) on {args.env}, episode seed {args.seed}.")
    say("Type one sentence of feedback per step; an empty line is silence. " + _commands_text())
    if model_cfg.readout == "state":
        say("(This agent reads its action at the state token, as the official code does, so a sentence "
            "reaches it from its next action on.)")

    steps, episode_return, success, last_action, reward, quit_early = [], 0.0, False, None, 0.0, False
    for t in range(max_steps):
        say(f"\n--- step {t} " + "-" * 40)
        picture = _render(env, obs, info)
        say(picture)
        if info["task"] not in picture:  # HomeGrid's text map already states it
            say(f"Task: {info['task']}")
        if last_action is not None:
            say(f"The agent did: {_action_text(env, last_action)} (reward {reward:g}, return so far {episode_return:g})")
        text = _ask(stdin, out, "guidance> " if t == 0 else "feedback> ", env, info, pool)
        if text is None:
            quit_early = True
            break
        lang = encoder.encode_parts([(text, "")], combine=combine)  # [1, D]; a merged sentence sits first
        obs_text = encoder.encode([str(info.get("observation_text", ""))]) if spec.observation_text else None
        buffer.push(np.asarray(obs)[None], np.float32(rtg), lang, t, obs_text)
        context = buffer.context(task)
        head_logits = policy.logits(context)
        action_row = np.asarray(policy(context, [info])).reshape(-1)
        buffer.record_actions(action_row[None])
        probs = _probabilities(head_logits)
        last_action = env_action(spec, action_row)
        say(f"The agent chooses: {_action_text(env, last_action)}" + _top_text(env, probs, args.top))
        steps.append({"t": t, "text": text, "lang": lang[0], "action": action_row.copy(), "probs": probs,
                      "context": context})
        obs, reward, terminated, truncated, info = env.step(last_action)
        episode_return += float(reward)
        rtg -= float(reward) / train_cfg.return_scale
        success |= bool(info.get("success", False))
        if terminated or truncated:
            say(f"\n--- after step {t} " + "-" * 34)
            say(_render(env, obs, info))
            say(f"The agent did: {_action_text(env, last_action)} (reward {reward:g})")
            break
    ended = "stopped by you" if quit_early else ("task done" if success else f"not done after {len(steps)} steps")
    expert_text = f" (the expert needs {expert_length})" if expert_length else ""
    say(f"\nEpisode over, {ended}: return {episode_return:g}, success {success}, {len(steps)} steps{expert_text}.")
    if hasattr(env, "close"):
        env.close()
    return {"return": episode_return, "success": success, "steps": steps, "quit": quit_early,
            "expert_length": expert_length,
            "seed": args.seed, "agent": args.agent, "combine": combine, "task_set": task_set}


def _load_encoder_quietly(encoder) -> None:
    try:
        from transformers.utils import logging as transformers_logging

        transformers_logging.disable_progress_bar()  # its weight-loading bar would cut into the session
    except ImportError:
        pass
    _ = encoder.model


def _commands_text() -> str:
    return "Commands: " + "; ".join(f"{k} {v}" for k, v in COMMANDS.items()) + "."


def _ask(stdin: TextIO, out: TextIO, prompt: str, env, info: Mapping, pool) -> str | None:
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
            print(_expert_hint(env, info, pool), file=out, flush=True)
            continue
        print(f"unknown command {text!r}. {_commands_text()} (to say something starting with ':', "
              "put a space before it)", file=out, flush=True)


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


def _action_text(env, action) -> str:
    if hasattr(env, "action_text"):
        return env.action_text(action)
    return str(np.asarray(action).tolist())


def _probabilities(head_logits: Any) -> list[np.ndarray]:
    """Per action head, the agent's action probabilities at the newest step: [n_classes] each."""
    import jax

    heads = head_logits if isinstance(head_logits, (list, tuple)) else [head_logits]
    return [np.asarray(jax.nn.softmax(np.asarray(h).reshape(-1, np.asarray(h).shape[-1])[0])) for h in heads]


def _top_text(env, probs: list[np.ndarray], top: int) -> str:
    if top <= 0 or len(probs) != 1:  # several heads: their joint is scored over admissible rows
        return ""
    p = probs[0]
    best = np.argsort(-p)[:top]
    return "   [" + ", ".join(f"{_action_text(env, int(a))} {p[a]:.2f}" for a in best) + "]"


def main(argv=None):
    return main_guard(run, argv)


if __name__ == "__main__":
    main()
