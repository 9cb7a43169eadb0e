"""One episode of a trained agent, stepped for a person who teaches it: the model that both front
ends show, the terminal (``experiments/teach.py``) and the page (``experiments/teach_web.py``).

``TeachingSession(args)`` loads an agent; ``start(seed)`` begins an episode, ``observe()`` shows
it, ``step(sentence)`` feeds the sentence at the language token ("" is silence), lets the agent
act and appends the step to the recording, ``expert_hint()`` shows the expert's next action (and
the step's recording line says so), ``stop()`` ends the episode early.

The context window is the evaluator's (``ltdt_jax.evaluate.ContextBuffer``): the last K steps
right-aligned, returns-to-go starting at the agent's target return and dropping by reward /
return_scale, sentences embedded by the same frozen encoder through its cache.

Teaching is never lost: the recording folder is checked (created, written to) before an episode
starts, every line is fsynced before ``step`` returns, and a failed write stops the episode at
once (``RecordingFailed``) instead of letting the agent act on without a record.

The errors for what a person chose (an agent folder that holds none, an agent number out of range,
an environment the agent was not trained on, an unusable recording folder) carry what was wrong as
attributes, so that each front end words the fix in its own terms (a flag, a box on the page);
their message is the command line's.

JAX and the agent's code (``ltdt_jax.agent``, ``ltdt_jax.evaluate``) are imported where an
agent is loaded and stepped, not with this module: the front ends import it before they check
their input, and bad input is refused at once (0.4 s), not after the seconds JAX takes to import.
"""
from __future__ import annotations

import contextlib
import dataclasses
import datetime
import functools
import json
import os
import uuid
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from envs.pools import load_pool
from envs.registry import get_spec
from experiments.error_exit import UsageError
from experiments.presets import EVAL_ENV_KWARGS
from experiments.teaching_display import (action_probabilities, action_text, expert_hint, image_of, picture_text,
                                          top_actions)
from ltdt_jax.embedding import SentenceEncoder
from ltdt_jax.errors import RunError

AGENT_LAYOUT = "runs/<command>-<env>-<preset>/agents/<name>"


# ---------------------------------------------------------------------------------------------
# What a person chose, and what was wrong with it


class NotAnAgent(UsageError):
    """``path`` is not a trained agent's folder: ``problem`` is "missing" or "no checkpoint"."""

    def __init__(self, path: Path, problem: str):
        self.path, self.problem = Path(path), problem
        if problem == "missing":
            text = (f"--checkpoint {path} is not a directory; pass a trained agent's directory "
                    f"({AGENT_LAYOUT}) or its checkpoints/ folder")
        else:
            text = (f"--checkpoint {path} holds no checkpoint (no numbered step folder in it or in "
                    f"{path / 'checkpoints'}); train an agent first, e.g. python -m experiments.rq1")
        super().__init__(text)


class WrongEnvironment(UsageError):
    """The agent in ``checkpoint`` was trained on ``trained``, not on the ``asked`` environment."""

    def __init__(self, checkpoint: Path, trained: str, asked: str):
        self.checkpoint, self.trained, self.asked = checkpoint, trained, asked
        super().__init__(f"the agent in {checkpoint} was trained on {trained!r}, not {asked!r}; pass --env {trained}")


class NoSuchAgent(UsageError):
    """Agent number ``index`` of a checkpoint that holds the agents of training ``seeds``."""

    def __init__(self, index: int, seeds: list):
        self.index, self.seeds = index, list(seeds)
        super().__init__(f"the checkpoint holds {len(seeds)} agent(s) (training seeds {seeds}); "
                         f"pass --agent between 0 and {len(seeds) - 1}")


class UnusableRecordFolder(UsageError):
    """The recording folder ``path`` cannot be created or written to (``reason`` says why)."""

    def __init__(self, path: Path, reason: str):
        self.path, self.reason = Path(path), reason
        super().__init__(f"--record-dir {path} cannot hold recordings ({reason}); "
                         "pass a folder you can write to")


class RecordingFailed(RunError):
    """A step could not be written to the recording: the episode was stopped there."""

    def __init__(self, path: Path, err: OSError, saved: int):
        self.path, self.saved = Path(path), saved
        super().__init__(f"could not write step {saved} to the recording {path} ({err.strerror or err}); "
                         f"the episode was stopped with its {saved} earlier step(s) saved there: make room "
                         "or choose another recording folder, then start a new episode")


def find_checkpoint(path: Path) -> Path:
    """The Orbax folder of an agent directory or of itself; ``NotAnAgent`` if it holds no
    checkpoint (checked before Orbax is asked, since its manager creates a missing folder)."""
    path = Path(path)
    if not path.is_dir():
        raise NotAnAgent(path, "missing")
    for candidate in (path / "checkpoints", path):
        if _holds_steps(candidate):
            return candidate
    raise NotAnAgent(path, "no checkpoint")


def _holds_steps(folder: Path) -> bool:
    try:
        return folder.is_dir() and any(p.is_dir() and p.name.isdigit() for p in folder.iterdir())
    except OSError:  # unreadable: not an agent anyone can teach
        return False


def find_agents(runs: Path) -> list[Path]:
    """The trained agents under ``runs`` (``runs/<run>/agents/<name>`` with a checkpoint), sorted."""
    return sorted(p for p in Path(runs).glob("*/agents/*") if _holds_steps(p / "checkpoints"))


def check_record_dir(path: Path) -> None:
    """Create the recording folder ``path`` and write a file in it, so that an episode starts
    only where its steps can be saved; ``UnusableRecordFolder`` says why not."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise UnusableRecordFolder(path, "it is a file, not a folder")
    probe = path / f".write-test-{uuid.uuid4().hex}"
    try:
        path.mkdir(parents=True, exist_ok=True)
        with open(probe, "x", encoding="utf-8") as f:
            f.write("ok\n")
            f.flush()
            os.fsync(f.fileno())
    except OSError as err:
        raise UnusableRecordFolder(path, err.strerror or str(err)) from None
    finally:
        with contextlib.suppress(OSError):  # where the folder could not be made there is nothing to remove
            probe.unlink(missing_ok=True)


# ---------------------------------------------------------------------------------------------
# Loading an agent


@functools.lru_cache(maxsize=4)
def _encoder(name: str, empty: str) -> SentenceEncoder:
    """One encoder per (model, silence vector) in a process, so that a page loading agent after
    agent loads the sentence model once."""
    return SentenceEncoder(name, empty=empty)


def load_teachable(args):
    """(spec, model_cfg, train_cfg, ModelPolicy of one agent, encoder, combine, task set, meta) of
    ``args.checkpoint`` (an Orbax folder); ``args.env`` None takes the agent's environment."""
    import jax  # here, not at the top: see the module's docstring

    from ltdt_jax.agent import load_agent
    from ltdt_jax.evaluate import ModelPolicy

    model_cfg, train_cfg, params, stats, meta = load_agent(args.checkpoint)
    data_meta = meta.get("dataset", {})
    trained_env = data_meta.get("env")
    if args.env is None:
        if trained_env is None:
            raise UsageError(f"the agent in {args.checkpoint} does not record its environment; "
                             "pass --env to python -m experiments.teach")
        args.env = trained_env
    if trained_env is not None and trained_env != args.env:
        raise WrongEnvironment(args.checkpoint, trained_env, args.env)
    seeds = meta.get("seeds", [])
    if args.agent >= len(seeds):
        raise NoSuchAgent(args.agent, seeds)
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
# The episode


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
    done: bool                   # the episode is over: the environment ended it, the cap was reached or it was stopped
    stopped: bool = False        # ended early: by the person, or by a failed write to the recording


class EpisodeRecorder:
    """Appends one JSON line per step to ``<dir>/<env>-seed<seed>-<UTC time>.jsonl``; each line is
    flushed and fsynced before ``write`` returns, so a crash loses at most the step being written.
    The file is created at the first step, so an episode without steps leaves none. A line ends
    at its "\\n" alone: JSON escapes every control character, but U+2028 and U+2029 stay as they
    were typed, so a reader splits on "\\n" (``experiments.human_report``), not ``splitlines()``."""

    def __init__(self, record_dir: Path, env: str, seed: int):
        stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y%m%dT%H%M%S.%fZ")
        self.path = Path(record_dir) / f"{env}-seed{seed}-{stamp}.jsonl"
        self.lines = 0
        self._file = None

    def write(self, line: Mapping[str, Any]) -> None:
        if self._file is None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self._file = open(self.path, "x", encoding="utf-8")
            _fsync_dir(self.path.parent)  # the new name survives a crash too
        self._file.write(json.dumps(line, ensure_ascii=False) + "\n")  # one write per line
        self._file.flush()
        os.fsync(self._file.fileno())
        self.lines += 1

    def close(self) -> None:
        if self._file is not None:
            try:
                self._file.close()
            except OSError:  # a failed write's buffer: the lines written before were fsynced
                pass
            self._file = None


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class TeachingSession:
    """A loaded agent and its environment, one episode at a time. ``args`` holds what
    ``experiments.teach.parse`` checks (``env``, ``checkpoint`` as an Orbax folder, ``agent``,
    ``record_dir``, ...); ``env`` None takes the agent's."""

    def __init__(self, args):
        self.args = args
        (self.spec, self.model_cfg, self.train_cfg, self.policy, self.encoder, self.combine,
         self.task_set, self.meta) = load_teachable(args)
        self.pool = load_pool(self.spec.pool_path)
        env_kwargs = dict(self.spec.tasks[self.task_set].env_kwargs, **EVAL_ENV_KWARGS.get(args.env, {}))
        self.env = self.spec.make_env(**env_kwargs)
        self.max_steps = args.max_steps or self.spec.max_episode_steps
        self.agent_name = self.meta.get("agent", Path(args.checkpoint).parent.name)
        self.recorder: EpisodeRecorder | None = None
        self.recording: Path | None = None
        self.seed: int | None = None
        self.steps: list[dict] = []

    def start(self, seed: int) -> View:
        """Begin a new episode; the recording folder is checked first, so a folder that cannot
        hold it raises ``UnusableRecordFolder`` with the episode in progress left as it was."""
        from ltdt_jax.evaluate import ContextBuffer  # loaded with the agent already: see the module's docstring

        if self.args.record_dir is not None:
            check_record_dir(self.args.record_dir)
        self.close_recording()
        self.seed = int(seed)
        self.obs, self.info = self.env.reset(seed=self.seed)
        self.expert_length = self.info.get("expert_length")
        self.buffer = ContextBuffer.for_spec(self.spec, 1, self.model_cfg.context_len, self.obs, self.encoder.dim)
        self.task = self.encoder.encode([self.info["task"]])  # [1, D]
        self.rtg = self.train_cfg.target_return / self.train_cfg.return_scale
        self.steps = []
        self.episode_return, self.success, self.ended, self.stopped, self.reward = 0.0, False, False, False, 0.0
        self.last_action, self.last_top, self.hints = None, [], []
        if self.args.record_dir is not None:
            self.recorder = EpisodeRecorder(self.args.record_dir, self.args.env, self.seed)
        self.recording = None if self.recorder is None else self.recorder.path  # kept once the episode is closed
        return self.observe()

    @property
    def done(self) -> bool:
        return self.ended or self.stopped or len(self.steps) >= self.max_steps

    def observe(self) -> View:
        done = self.done
        return View(t=len(self.steps), picture=picture_text(self.env, self.obs, self.info, done),
                    image=image_of(self.env, self.obs), task=self.info["task"],
                    last_action=None if self.last_action is None else action_text(self.env, self.last_action),
                    last_top=self.last_top, reward=self.reward, episode_return=self.episode_return,
                    success=self.success, done=done, stopped=self.stopped)

    def expert_hint(self) -> str:
        """The expert's next action in words; recorded with the step that follows."""
        if self.done:
            return "The episode is over; the expert has nothing more to show."
        hint = expert_hint(self.env, self.info, self.pool)
        self.hints.append(hint)
        return hint

    def step(self, sentence: str) -> dict:
        """Feed ``sentence`` at this step's language token, act, record; returns the step's record.
        A failed write to the recording stops the episode and raises ``RecordingFailed``."""
        from ltdt_jax.evaluate import env_action  # loaded with the agent already: see the module's docstring

        if self.done:
            raise RuntimeError("the episode is over; start a new one")
        t, info, spec = len(self.steps), self.info, self.spec
        # What a browser can send but UTF-8 cannot store (a lone surrogate) becomes "?": the
        # sentence embedded is the sentence recorded.
        text = sentence.strip().encode("utf-8", "replace").decode("utf-8")
        lang = self.encoder.encode_parts([(text, "")], combine=self.combine)  # [1, D]; a merged sentence sits first
        obs_text = self.encoder.encode([str(info.get("observation_text", ""))]) if spec.observation_text else None
        self.buffer.push(np.asarray(self.obs)[None], np.float32(self.rtg), lang, t, obs_text)
        context = self.buffer.context(self.task)
        probs = action_probabilities(self.policy.logits(context))
        action_row = np.asarray(self.policy(context, [info])).reshape(-1)
        self.buffer.record_actions(action_row[None])
        action = env_action(spec, action_row)
        top = top_actions(self.env, probs, self.args.top)
        state = str(info.get("observation_text", "")) if spec.observation_text else np.asarray(self.obs).tolist()
        expert = info.get("expert_action")
        self.obs, reward, terminated, truncated, self.info = self.env.step(action)
        self.reward = float(reward)
        self.episode_return += self.reward
        self.rtg -= self.reward / self.train_cfg.return_scale
        self.success |= bool(self.info.get("success", False))
        self.ended = bool(terminated or truncated)
        self.last_action, self.last_top = action, top
        hints, self.hints = self.hints, []
        record = {"t": t, "text": text, "lang": lang[0], "action": action_row.copy(), "probs": probs,
                  "context": context, "action_text": action_text(self.env, action), "reward": self.reward,
                  "hints": hints}
        self.steps.append(record)
        if self.recorder is not None:
            self._record({
                "env": self.args.env, "checkpoint": str(Path(self.args.checkpoint).resolve()),
                "agent": self.args.agent, "agent_name": self.agent_name, "seed": self.seed, "step": t,
                "state": state, "sentence": text, "action": _as_list(action_row),
                "action_text": record["action_text"], "expert_action": _as_list(expert),
                "top": [[name, p] for name, p in top], "reward": self.reward,
                "return": self.episode_return, "success": self.success, "done": self.done, "hints": hints,
                "time": datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="milliseconds"),
            })
        return record

    def _record(self, line: Mapping[str, Any]) -> None:
        try:
            self.recorder.write(line)
        except OSError as err:
            saved, path = self.recorder.lines, self.recorder.path
            self.stopped = True
            self.close_recording()
            raise RecordingFailed(path, err, saved) from err

    def stop(self) -> None:
        """End the episode now (the steps taken stay recorded)."""
        self.stopped = True
        self.close_recording()

    def result(self, quit_early: bool = False) -> dict:
        return {"return": self.episode_return, "success": self.success, "steps": self.steps, "quit": quit_early,
                "expert_length": self.expert_length, "seed": self.seed, "agent": self.args.agent,
                "combine": self.combine, "task_set": self.task_set,
                "recording": self.recording}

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
