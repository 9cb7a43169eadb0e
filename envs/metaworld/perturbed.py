"""Random disturbances and the data-collection behaviour policy (NumPy only).

A disturbance is a burst of 1-3 macro steps that all repeat one random position id while the
gripper keeps its previous level; the expert then has to recover. The schedules follow the
official code (env_rules C.4): data collection starts the first burst at step U{2..6} and the
next ones U{3..7} steps after the previous burst ends; evaluation waits U{4..8}; at most three
bursts per episode. Steps count from 0 (the first action of the episode).
"""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np

from envs.metaworld import tasks as T
from envs.metaworld.feedback import same_action


def task_of(env: Any) -> T.TaskConfig:
    """The ``TaskConfig`` of a MetaWorld macro env, also through gymnasium wrappers."""
    return getattr(env, "unwrapped", env).task


@dataclasses.dataclass(frozen=True)
class DisturbanceSchedule:
    """When disturbances happen. Ranges are inclusive ``(low, high)`` in macro steps.

    Attributes:
      first_start: step of the first burst.
      length: steps per burst.
      gap: steps from the end of one burst to the start of the next.
      max_bursts: bursts per episode at most.
    """

    first_start: tuple[int, int] = (2, 6)
    length: tuple[int, int] = (1, 3)
    gap: tuple[int, int] = (3, 7)
    max_bursts: int = 3

    def draw(self, rng: np.random.Generator, n_position_ids: int, horizon: int) -> dict[int, int]:
        """One episode's disturbances: {macro step: forced position id} within ``horizon`` steps."""
        forced: dict[int, int] = {}
        start = int(rng.integers(self.first_start[0], self.first_start[1] + 1))
        for _ in range(self.max_bursts):
            length = int(rng.integers(self.length[0], self.length[1] + 1))
            position = int(rng.integers(n_position_ids))
            for t in range(start, min(start + length, horizon)):
                forced[t] = position
            start = start + length + int(rng.integers(self.gap[0], self.gap[1] + 1))
            if start >= horizon:
                break
        return forced


DATA_DISTURBANCES = DisturbanceSchedule(gap=(3, 7))
EVAL_DISTURBANCES = DisturbanceSchedule(gap=(4, 8))
NO_DISTURBANCES = DisturbanceSchedule(max_bursts=0)


class DisturbedExpert:
    """The sub-optimal data-collection agent: the expert's action, except during disturbances.

    ``act`` reads the expert's action from ``info["expert_action"]``; during a burst it returns the
    burst's position id with the gripper level of the previous action (the last expert gripper
    level). ``disturbed`` marks the burst steps, ``perturbed`` those that differ from the expert.
    With ``NO_DISTURBANCES`` it is the clean expert.
    """

    def __init__(self, schedule: DisturbanceSchedule = DATA_DISTURBANCES, horizon: int = 30):
        self.schedule = schedule
        self.horizon = horizon
        self.perturbed = False
        self.disturbed = False
        self._forced: dict[int, int] = {}
        self._t = 0
        self._previous: np.ndarray | None = None

    def reset(self, rng: np.random.Generator) -> None:
        # The number of position ids depends on the task, known at the first act; draw then,
        # from a stream fixed now, so the schedule depends only on this rng.
        self._forced = {}
        self._schedule_rng = np.random.default_rng(rng.integers(2**63))
        self._drawn = False
        self._t = 0
        self._previous = None
        self.perturbed = False
        self.disturbed = False

    def act(self, env: Any, info: Mapping[str, Any], rng: np.random.Generator) -> np.ndarray:
        """The macro-action to take: int64 [2] (position id, gripper level)."""
        expert = info.get("expert_action")
        if expert is None:
            raise ValueError("info has no 'expert_action' (the episode has ended); call env.reset first")
        if not self._drawn:
            n_position_ids = task_of(env).n_position_ids
            self._forced = self.schedule.draw(self._schedule_rng, n_position_ids, self.horizon)
            self._drawn = True
        action = np.array(expert, dtype=np.int64)
        self.disturbed = self._t in self._forced
        if self.disturbed:
            gripper = self._previous[1] if self._previous is not None else action[1]
            action = np.array([self._forced[self._t], gripper], dtype=np.int64)
        # A forced step that happens to be the expert's move is no deviation.
        self.perturbed = self.disturbed and not same_action(task_of(env), action, expert)
        self._t += 1
        self._previous = action
        return action


def make_behaviour(disturbances: bool = True, horizon: int = 30) -> DisturbedExpert:
    """The data-collection agent: the expert with data-collection disturbances (or without)."""
    return DisturbedExpert(DATA_DISTURBANCES if disturbances else NO_DISTURBANCES, horizon)
