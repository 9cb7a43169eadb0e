"""What the gymnasium ids add to the project's environments: an ``info`` that gymnasium's vector
layer and Minari's ``DataCollector`` can stack, and the task text in the observation as an option.

The project's own code builds environments through ``envs.registry.get_spec(name).make_env`` and
reads the protocol's ``info`` of ``envs.base`` (``Feedback`` objects, ``None`` once an episode has
ended, keys that only ``reset`` or only ``step`` gives). Stacking needs one type and shape per key
at every step, and Minari the same keys at ``reset`` and at ``step`` with no dataclasses; so every
registered id applies ``PlainInfo`` (a ``WrapperSpec`` of its ``EnvSpec``), which rewrites the
protocol's ``info`` into plain values, and leaves the project's environments as they are:

    task, summary, configuration, observation_text, command, expert_command, game, task_type,
    last_action_text        str ("" where the environment has none yet)
    expert_action           int (one head) or int64 array (heads,): the expert's next action,
                            -1 once the episode has ended; ``expert_action_valid`` says which
    executed_action         the same, for the action the environment ran (-1 at reset)
    hindsight, foresight    str: the feedback's template key ("" for none);
                            ``hindsight_slots`` / ``foresight_slots``: its slots as JSON ("{}")
    success, carrying, disturbed   bool
    expert_length           int: the expert's episode length from this seed, -1 if unknown;
                            given at reset, repeated at every step of the episode
    admissible              (ALFWorld) int64 (MAX_ADMISSIBLE, 5): the legal actions, padded with
                            -1; ``admissible_count`` rows are real. ``admissible_commands``: the
                            same actions as text, one per line

Every id's ``info`` holds the same keys at ``reset`` and at every step: those of the above its
environment gives (``carrying`` is Messenger's; ``admissible``, ``observation_text``, ``game``
and the like ALFWorld's), and for every id ``expert_length``, ``configuration`` (default: the
task) and the ``STEP_KEYS`` below, with their empty value ("", False, -1) where the environment
has none.

``TaskObservation`` puts the task text into the observation, as minigrid's mission:
``gym.make_vec(id, 4, wrappers=[TaskObservation])`` observes ``{"state": ..., "task": str}`` (ALFWorld's
``{"state", "text"}`` gains ``"task"``).
"""
from __future__ import annotations

import json
import string
from typing import Any, Mapping

import gymnasium
import numpy as np
from gymnasium.utils import RecordConstructorArgs

# ALFWorld's rooms admit a few dozen commands at a time; more than this is refused, not cut.
MAX_ADMISSIBLE = 256
MAX_TASK_LENGTH = 1024
TEXT_KEYS = ("task", "summary", "configuration", "observation_text", "command", "expert_command", "game",
             "task_type", "last_action_text")
ACTION_KEYS = ("expert_action", "executed_action")
FEEDBACK_KEYS = ("hindsight", "foresight")
FLAG_KEYS = ("success", "carrying", "disturbed")
# Given by ``step`` only (by some environments): their value where an environment gives none.
STEP_KEYS = {"executed_action": None, "command": "", "last_action_text": "", "disturbed": False}


class PlainInfo(gymnasium.Wrapper, RecordConstructorArgs):
    """The protocol's ``info`` as plain values of one type and shape per key (module docstring)."""

    def __init__(self, env: gymnasium.Env):
        RecordConstructorArgs.__init__(self)
        gymnasium.Wrapper.__init__(self, env)
        space = env.action_space
        self._action_shape = () if isinstance(space, gymnasium.spaces.Discrete) else tuple(space.shape)
        self._keys: set[str] | None = None  # fixed at the first reset
        self._episode: dict[str, Any] = {}

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._episode = {"expert_length": info.get("expert_length"),
                         "configuration": info.get("configuration", info.get("task", ""))}
        plain = self._plain({**STEP_KEYS, **info})
        self._keys = self._keys or set(plain)
        return obs, plain

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        return obs, reward, terminated, truncated, self._plain({**STEP_KEYS, "executed_action": action, **info})

    def _plain(self, info: Mapping[str, Any]) -> dict[str, Any]:
        info = {**info, **self._episode}
        out: dict[str, Any] = {}
        for key, value in info.items():
            if key in TEXT_KEYS:
                out[key] = "" if value is None else str(value)
            elif key in ACTION_KEYS:
                out[key] = self._action(value)
                out[f"{key}_valid"] = value is not None
            elif key in FEEDBACK_KEYS:
                out[key] = "" if value is None else value.key
                out[f"{key}_slots"] = json.dumps({} if value is None else dict(value.slots), sort_keys=True)
            elif key in FLAG_KEYS:
                out[key] = bool(value)
            elif key == "expert_length":
                out[key] = -1 if value is None else int(value)
            elif key == "admissible":
                out[key], out["admissible_count"] = _padded_rows(value)
            elif key == "admissible_commands":
                out[key] = "\n".join(value)
            else:
                raise KeyError(f"PlainInfo: info key {key!r} of {type(self.env.unwrapped).__name__} has no plain "
                               "form; add it to envs.gym_api")
        if self._keys is not None and set(out) != self._keys:
            missing, extra = sorted(self._keys - set(out)), sorted(set(out) - self._keys)
            raise KeyError(f"PlainInfo: {type(self.env.unwrapped).__name__}'s info keys changed (missing {missing}, "
                           f"new {extra}); every key must be given at reset and at every step")
        return out

    def _action(self, value):
        if not self._action_shape:
            return -1 if value is None else int(np.asarray(value).reshape(-1)[0])
        if value is None:
            return np.full(self._action_shape, -1, np.int64)
        return np.asarray(value, np.int64).reshape(self._action_shape)


def _padded_rows(rows) -> tuple[np.ndarray, int]:
    rows = np.asarray(rows, np.int64)
    if len(rows) > MAX_ADMISSIBLE:
        raise ValueError(f"PlainInfo: {len(rows)} admissible actions, more than MAX_ADMISSIBLE={MAX_ADMISSIBLE} "
                         "of envs.gym_api; raise it")
    out = np.full((MAX_ADMISSIBLE, rows.shape[1]), -1, np.int64)
    out[:len(rows)] = rows
    return out, len(rows)


class TaskObservation(gymnasium.ObservationWrapper, RecordConstructorArgs):
    """The observation as a ``Dict`` holding the task text under ``"task"`` (a ``Text`` space)
    beside the environment's own observation (``"state"``, or ALFWorld's ``Dict`` keys)."""

    def __init__(self, env: gymnasium.Env):
        RecordConstructorArgs.__init__(self)
        gymnasium.ObservationWrapper.__init__(self, env)
        inner = env.observation_space
        spaces = dict(inner.spaces) if isinstance(inner, gymnasium.spaces.Dict) else {"state": inner}
        spaces["task"] = gymnasium.spaces.Text(MAX_TASK_LENGTH, min_length=0, charset=string.printable)
        self.observation_space = gymnasium.spaces.Dict(spaces)
        self._task = ""

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        obs, info = self.env.reset(seed=seed, options=options)
        self._task = str(info["task"])
        return self.observation(obs), info

    def observation(self, observation):
        parts = dict(observation) if isinstance(observation, Mapping) else {"state": observation}
        parts["task"] = "".join(c if c in string.printable else "?" for c in self._task[:MAX_TASK_LENGTH])
        return parts


__all__ = ["PlainInfo", "TaskObservation", "MAX_ADMISSIBLE"]
