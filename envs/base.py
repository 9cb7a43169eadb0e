"""The protocol every environment adapter meets (layer 1: NumPy and plain Python, no JAX).

An adapter is a gymnasium-style environment whose observation is the model's state array and
whose ``info`` dict carries what the data generator, the evaluator and the teachers need:

``info`` keys, on ``reset`` and on every ``step``:
    ``task``            str: the task description (the model's task token).
    ``expert_action``   the expert's action for the state just returned (int, or an int array
                        for multi-discrete actions); ``None`` once the episode has ended.
    ``hindsight``       ``Feedback`` on the action just taken (compared with the expert's action
                        at the previous state), or ``None`` (always ``None`` after ``reset``).
    ``foresight``       ``Feedback`` guiding the next action (from ``expert_action``), or ``None``.
    ``success``         bool: the task is completed.
``info`` keys on ``reset`` only:
    ``expert_length``   int or ``None``: the expert's episode length L* from this seed, for the
                        path-weighted return ``r * L* / max(L, L*)``.
Optional ``info`` keys:
    ``summary``         str: a short text summary of the true state, for an LLM teacher.
    ``configuration``   str (on reset): the task configuration the episode belongs to, for the
                        difficulty analysis (default: the task description).
    ``admissible``      int array (M, n_heads): the structured actions that are legal now; the
                        evaluator then picks the admissible row the action heads score highest.
    ``observation_text`` str: where ``EnvSpec.observation_text`` is set, the text observation;
                        the core embeds it and gives it to the model beside the state array.
    ``executed_action`` (on step) the action the environment actually ran, where it can differ
                        from the one given (MetaWorld's forced disturbances); the evaluator puts
                        it in the agent's context and shows it to the teacher.
Optional methods: ``render_text() -> str`` (a text picture of the state, for live teaching),
``action_text(action) -> str`` (an action in words).

Each environment package exposes an ``EnvSpec`` (below) named ``SPEC`` that tells the rest of
the project how to build the environment, its sub-optimal data-collection agent and its
language.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Mapping, Protocol

import numpy as np


@dataclasses.dataclass(frozen=True)
class Feedback:
    """One piece of language feedback before it is worded: a template key and its slot values."""

    key: str
    slots: Mapping[str, str] = dataclasses.field(default_factory=dict)

    def __hash__(self) -> int:  # slots is a dict; hash by its sorted items
        return hash((self.key, tuple(sorted(self.slots.items()))))


class BehaviourPolicy(Protocol):
    """The sub-optimal data-collection agent: the expert plus perturbations.

    ``reset`` is called after each ``env.reset``; ``act`` returns the action to take given the
    latest ``info`` (which holds the expert's action). ``perturbed`` tells whether the last
    action returned by ``act`` deviated from the expert on purpose.
    """

    perturbed: bool

    def reset(self, rng: np.random.Generator) -> None: ...

    def act(self, env: Any, info: Mapping[str, Any], rng: np.random.Generator) -> Any: ...


@dataclasses.dataclass(frozen=True)
class TaskSet:
    """A named group of tasks: the keyword arguments that make the environment draw from them."""

    name: str
    env_kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)


@dataclasses.dataclass(frozen=True)
class EnvSpec:
    """What the project needs to know about one environment.

    Attributes:
      name: registry name, e.g. ``"messenger"``.
      make_env: ``make_env(**env_kwargs) -> env`` (gymnasium-style, see the module docstring).
      make_behaviour: ``make_behaviour(**kwargs) -> BehaviourPolicy`` for data collection.
      pool_path: the shipped paraphrase-pool JSON file (see ``envs.pools``).
      disturb: ``disturb(feedback, rng) -> Feedback``: the disturbed-feedback ablation's rule.
      disturb_modes: names of the rules ``disturb(feedback, rng, mode=...)`` also takes, the
        default's first (ALFWorld: mixed, flip, wrong_action); () where there is one rule.
      action_heads: number of classes of each categorical action head.
      state_shape, state_dtype: shape and dtype of one observation.
      max_episode_steps: the evaluation episode cap.
      return_scale: returns-to-go are divided by this.
      target_return: the return-to-go the agent is conditioned on at evaluation (raw units).
      tasks: named task sets: ``rq1`` (seen tasks), ``rq2_pretrain``, ``rq2_adapt`` (unseen task).
      action_description: the action space in words (for an LLM teacher's prompt).
      observation_text: the environment also gives a text observation (``info["observation_text"]``).
      eval_tasks: the paper's evaluation protocol where it differs from the training task set:
        training task set -> the task set its agents are evaluated on (MetaWorld: with the
        paper's random disturbances forced over the agent's actions).
    """

    name: str
    make_env: Callable[..., Any]
    make_behaviour: Callable[..., BehaviourPolicy]
    pool_path: Path
    disturb: Callable[[Feedback, np.random.Generator], Feedback]
    action_heads: tuple[int, ...]
    state_shape: tuple[int, ...]
    state_dtype: str
    max_episode_steps: int
    return_scale: float
    target_return: float
    tasks: Mapping[str, TaskSet]
    action_description: str = ""
    observation_text: bool = False
    eval_tasks: Mapping[str, str] = dataclasses.field(default_factory=dict)
    disturb_modes: tuple[str, ...] = ()

    def eval_task_set(self, task_set: str, disturbances: bool = True) -> str:
        """The task set an agent of ``task_set`` is evaluated on: the paper's protocol, or the
        training task set itself with ``disturbances=False``."""
        return self.eval_tasks.get(task_set, task_set) if disturbances else task_set
