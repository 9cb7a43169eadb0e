"""What every teacher shares (NumPy, no JAX): the ``Teacher`` protocol the evaluator calls, the
plumbing of one seeded random stream per environment (``BatchTeacher``), and the comparison of
the agent's last action with the expert's. The teachers themselves: ``ltdt_jax.teachers``.
"""
from __future__ import annotations

from typing import Any, Mapping, Protocol, Sequence

import numpy as np

from envs.base import EnvSpec, Feedback
from envs.pools import Pool

SILENCE = ("", "")
EVAL_SPLIT = "test"


class Teacher(Protocol):
    """Feedback for a batch of environments, one call per time step.

    ``reset(num_envs, seed)`` starts a batch of episodes (seeded: the same seed gives the same
    words). ``__call__(infos, last_actions, active)`` takes each env's latest ``info`` (see
    ``envs.base``), the actions just taken (``None`` right after reset) and a mask of envs still
    running, and returns one (hindsight_text, foresight_text) pair per env: ("", "") for silence
    and for finished envs, a merged sentence in the first slot. The teachers here also keep a
    ``stats`` dict of counts for the evaluation report.
    """

    def reset(self, num_envs: int, seed: int, slots: Sequence[int] | None = None) -> None: ...

    def __call__(
        self, infos: Sequence[Mapping], last_actions: Sequence | None, active: np.ndarray
    ) -> list[tuple[str, str]]: ...



def check_batch(infos: Sequence[Mapping], last_actions: Sequence | None, active, num_envs: int):
    """Validate one call's arguments against the batch started by ``reset``; returns the mask."""
    if num_envs < 0:
        raise RuntimeError("call teacher.reset(num_envs, seed) before the first step")
    if len(infos) != num_envs:
        raise ValueError(
            f"got {len(infos)} infos but reset() started {num_envs} envs; pass one info per env"
        )
    if last_actions is not None and len(last_actions) != num_envs:
        raise ValueError(
            f"got {len(last_actions)} last_actions for {num_envs} envs; pass one per env (or None)"
        )
    active = np.asarray(active, dtype=bool).reshape(-1)
    if active.shape != (num_envs,):
        raise ValueError(f"active has shape {active.shape}, expected ({num_envs},): one flag per env")
    return active



class BatchTeacher:
    """Shared plumbing: one random stream per env (env i's draws do not depend on the others)."""

    def __init__(self, spec: EnvSpec, pool: Pool):
        self.spec = spec
        self.pool = pool
        self.num_envs = -1
        self.rngs: list[np.random.Generator] = []
        self.stats: dict[str, int] = {"steps": 0, "spoke": 0}

    def reset(self, num_envs: int, seed: int, slots: Sequence[int] | None = None) -> None:
        """A new batch of ``num_envs`` episodes. Env i draws from the random stream of slot
        ``slots[i]`` (default i), the slot-th child of ``SeedSequence(seed)``, so an evaluation
        run in chunks of slots speaks as one run over all of them."""
        if int(num_envs) < 0:
            raise ValueError(f"num_envs must be >= 0, got {num_envs}")
        self.num_envs = int(num_envs)
        slots = range(self.num_envs) if slots is None else list(slots)
        if len(slots) != self.num_envs:
            raise ValueError(f"got {len(slots)} slots for {self.num_envs} envs; pass one per env")
        # SeedSequence(seed).spawn(n)[k] is SeedSequence(seed, spawn_key=(k,)).
        self.rngs = [np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(int(k),))) for k in slots]

    def __call__(self, infos, last_actions, active) -> list[tuple[str, str]]:
        active = check_batch(infos, last_actions, active, self.num_envs)
        out = []
        for i in range(self.num_envs):
            if not active[i]:
                out.append(SILENCE)
                continue
            last = None if last_actions is None else last_actions[i]
            texts = self.speak(i, infos[i], last)
            self.stats["steps"] += 1
            self.stats["spoke"] += texts != SILENCE
            out.append(texts)
        return out

    def speak(self, i: int, info: Mapping, last_action: Any) -> tuple[str, str]:
        raise NotImplementedError

    def word(self, feedback: Feedback | None, rng: np.random.Generator) -> str:
        return "" if feedback is None else self.pool.sample_text(feedback, rng, EVAL_SPLIT)



def last_was_mistake(last_action: Any, previous_expert: Any) -> bool | None:
    """Whether the agent's last action differs from the expert's at the previous state; None when
    either is unknown (the start of an episode, or an env that gave no expert action)."""
    if last_action is None or previous_expert is None:
        return None
    # Flattened: the evaluator's action rows are [A] arrays, a single-head env's expert action an
    # int (comparing shapes (1,) and () called every step a mistake, so the teacher never kept quiet).
    return not np.array_equal(np.asarray(last_action).reshape(-1), np.asarray(previous_expert).reshape(-1))
