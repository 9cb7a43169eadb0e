"""The sub-optimal data-collection agent and the mistakes of the hindsight study (no JAX).

The paper's non-expert "randomly reverse[s] the next step of expert action and let[s] the expert
planner recover", with 10-20% noise per trajectory. ``PerturbedExpert`` draws a noise rate per
trajectory uniformly from ``noise_range`` and, at each step with that probability, replaces the
expert's action by its reversal; the replanning expert then recovers from wherever that led.

Reversals (``reverse_action``), grouped into the three mistake kinds of the paper's appendix:
    navigation  a move becomes the opposite move
    pick_drop   pickup becomes drop, drop becomes pickup, get becomes drop
    bin         the right one of pedal/grasp/lift becomes one of the two wrong ones (which
                breaks a closed bin: for 1 tick if it is the episode's second bin, for 200
                if it is the first, which the default ``recoverable_only`` therefore skips)
"""
from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

import numpy as np

from envs.homegrid.world import DROP, GET, MOVE_DIR, OPEN_ACTIONS, OPPOSITE_MOVE, PICKUP, step_cell

MISTAKE_KINDS = ("navigation", "pick_drop", "bin")


def mistake_kind(action: int) -> str:
    """Which kind of mistake reversing ``action`` would be."""
    if action in MOVE_DIR:
        return "navigation"
    if action in (PICKUP, DROP, GET):
        return "pick_drop"
    return "bin"


def reverse_action(action: int, rng: np.random.Generator) -> int:
    """The reversal of an expert action (see the module docstring)."""
    if action in MOVE_DIR:
        return OPPOSITE_MOVE[action]
    if action == PICKUP:
        return DROP
    if action in (DROP, GET):
        return PICKUP if action == DROP else DROP
    wrong = [a for a in OPEN_ACTIONS if a != action]
    return wrong[int(rng.integers(len(wrong)))]


def _check_kinds(kinds: Sequence[str]) -> tuple[str, ...]:
    kinds = (kinds,) if isinstance(kinds, str) else tuple(kinds)
    bad = [k for k in kinds if k not in MISTAKE_KINDS]
    if bad:
        raise ValueError(f"mistake kinds {bad} are unknown; choose from {MISTAKE_KINDS}")
    return kinds


class PerturbedExpert:
    """The expert with random reversals (``envs.base.BehaviourPolicy``).

    Args:
      noise_range: (low, high) of the per-trajectory reversal probability (paper: 10-20%).
      kinds: which expert actions may be reversed (``MISTAKE_KINDS``); an action of another
        kind is always taken as the expert gives it.
      recoverable_only: skip a wrong bin action that would leave the bin broken past the
        episode's step cap (the first bin's 200 ticks), since the expert cannot recover from it.
    After each ``act``, ``perturbed`` tells whether that action was a reversal; ``noise`` is the
    trajectory's rate, and ``num_steps`` / ``num_perturbed`` count this trajectory's actions.
    """

    def __init__(self, noise_range: tuple[float, float] = (0.1, 0.2),
                 kinds: Sequence[str] = MISTAKE_KINDS, recoverable_only: bool = True):
        low, high = (float(v) for v in noise_range)
        if not 0.0 <= low <= high <= 1.0:
            raise ValueError(f"noise_range={noise_range}: need 0 <= low <= high <= 1, e.g. (0.1, 0.2)")
        self.noise_range = (low, high)
        self.kinds = _check_kinds(kinds)
        self.recoverable_only = bool(recoverable_only)
        self.noise = low
        self.perturbed = False
        self.num_steps = 0
        self.num_perturbed = 0

    def reset(self, rng: np.random.Generator) -> None:
        self.noise = float(rng.uniform(*self.noise_range))
        self.perturbed = False
        self.num_steps = 0
        self.num_perturbed = 0

    def act(self, env: Any, info: Mapping[str, Any], rng: np.random.Generator) -> int:
        action = info["expert_action"]
        if action is None:
            raise ValueError("PerturbedExpert.act: info['expert_action'] is None; the episode has ended")
        self.perturbed = bool(rng.random() < self.noise) and mistake_kind(action) in self.kinds
        if self.perturbed and self.recoverable_only and action in OPEN_ACTIONS:
            # The paper lets the expert recover from each perturbation; a wrong action on the
            # first bin breaks it for 200 ticks, past the episode's end, so that one is skipped.
            bin_ahead = env.world.at(env.world.front)
            self.perturbed = bin_ahead.ready_state != "closed" or \
                bin_ahead.reset_after < env.max_steps - env.steps
        if self.perturbed:
            action = reverse_action(action, rng)
            self.num_perturbed += 1
        self.num_steps += 1
        return int(action)


def make_behaviour(noise_range: tuple[float, float] = (0.1, 0.2), kinds: Sequence[str] = MISTAKE_KINDS,
                   recoverable_only: bool = True) -> PerturbedExpert:
    """``SPEC.make_behaviour``: the data-collection agent (see ``PerturbedExpert``)."""
    return PerturbedExpert(noise_range, kinds, recoverable_only)


# --- the hindsight-mistake study (paper appendix) ------------------------------------------------
class MistakeNotApplicable(ValueError):
    """The expert's action at the requested state does not allow the requested mistake."""


@dataclasses.dataclass
class MistakeProbe:
    """An environment just after an injected mistake.

    ``env`` is live, in the state after the mistake; ``obs`` / ``info`` are what that step
    returned (``info["hindsight"]`` comments on the mistake). ``expert_action`` is the expert's
    correct action now, the ground truth the agent's next action is scored against. ``prefix``
    (the expert's actions, then the mistake) restores the state: ``env.replay(seed, prefix)``.
    """

    env: Any
    obs: np.ndarray
    info: dict
    seed: int
    prefix: list[int]
    mistake: str
    mistake_action: int
    expert_action: int | None


def _applicable(env, expert_action: int, mistake: str) -> bool:
    if mistake == "navigation":
        # A reversal counts only if the agent really moves the opposite way (not just turns).
        world = env.world
        return expert_action in MOVE_DIR and world.passable(
            step_cell(world.agent_pos, MOVE_DIR[OPPOSITE_MOVE[expert_action]]))
    if mistake == "pick_drop":
        return expert_action in (PICKUP, DROP)
    return expert_action in OPEN_ACTIONS and env.world.at(env.world.front).ready_state == "closed"


def _make_env(env_kwargs):
    from envs.homegrid.env import HomeGridEnv
    return HomeGridEnv(**{"expert_length": False, **env_kwargs})


def mistake_steps(seed: int, mistake: str, **env_kwargs) -> list[int]:
    """The numbers of expert steps n after which ``inject_mistake(seed, n, mistake)`` applies."""
    (mistake,) = _check_kinds(mistake)
    env = _make_env(env_kwargs)
    _, info = env.reset(seed=seed)
    steps, n = [], 0
    while info["expert_action"] is not None:
        if _applicable(env, info["expert_action"], mistake):
            steps.append(n)
        _, _, _, _, info = env.step(info["expert_action"])
        n += 1
    return steps


def inject_mistake(seed: int, n_expert_steps: int, mistake: str, rng: np.random.Generator | None = None,
                   **env_kwargs) -> MistakeProbe:
    """Drive the env from ``seed`` with the expert for ``n_expert_steps``, then make ``mistake``.

    ``mistake``: "navigation" (the opposite of the expert's move, which must be free to walk),
    "pick_drop" (drop when the expert picks up, pick up when it drops) or "bin" (a wrong opening
    action where the expert opens a closed bin; ``rng`` picks which of the two, default seeded
    by ``seed``). Raises ``MistakeNotApplicable`` if the expert's action at that state does not
    allow it; ``mistake_steps`` lists the n that do.
    """
    (mistake,) = _check_kinds(mistake)
    env = _make_env(env_kwargs)
    _, info = env.reset(seed=seed)
    prefix = []
    for n in range(n_expert_steps):
        if info["expert_action"] is None:
            raise MistakeNotApplicable(f"seed {seed}: the expert finished after {n} steps, before step "
                                       f"{n_expert_steps}; see mistake_steps(seed, {mistake!r})")
        prefix.append(info["expert_action"])
        _, _, _, _, info = env.step(info["expert_action"])
    expert_action = info["expert_action"]
    if expert_action is None or not _applicable(env, expert_action, mistake):
        raise MistakeNotApplicable(
            f"seed {seed}, step {n_expert_steps}: the expert's action {expert_action} allows no {mistake!r} "
            f"mistake; choose n from mistake_steps(seed, {mistake!r})")
    rng = np.random.default_rng(seed) if rng is None else rng
    if mistake == "pick_drop":
        wrong = DROP if expert_action == PICKUP else PICKUP
    else:
        wrong = reverse_action(expert_action, rng)
    obs, _, _, _, info = env.step(wrong)
    return MistakeProbe(env, obs, info, seed, prefix + [wrong], mistake, wrong, info["expert_action"])
