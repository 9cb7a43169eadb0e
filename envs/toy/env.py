"""The toy hidden-goal grid world, its exact expert, its perturbed agent and its language rules."""
from __future__ import annotations

from pathlib import Path
from typing import Any, Mapping

import gymnasium as gym
import numpy as np

from envs.base import EnvSpec, Feedback, TaskSet

SIZE = 7
MAX_STEPS = 10
ACTIONS = ("up", "down", "left", "right")
MOVES = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])
OPPOSITE = {"up": "down", "down": "up", "left": "right", "right": "left"}
TASK = "Find the hidden goal square."


def expert_action(agent: np.ndarray, goal: np.ndarray) -> int:
    """A shortest-path move: close the larger gap first (rows on a tie)."""
    d_row, d_col = goal - agent
    if d_row == 0 and d_col == 0:
        return 0
    if abs(d_row) >= abs(d_col):
        return 0 if d_row < 0 else 1
    return 2 if d_col < 0 else 3


class ToyEnv(gym.Env):
    """Observation: the agent's (row, col) as float32. Actions: 0 up, 1 down, 2 left, 3 right."""

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(self, size: int = SIZE, max_steps: int = MAX_STEPS, render_mode: str | None = None):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r}: use None or 'ansi' (the grid as text)")
        self.size, self.max_steps, self.render_mode = size, max_steps, render_mode
        self.observation_space = gym.spaces.Box(0, size - 1, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(len(ACTIONS))

    def _info(self, hindsight: Feedback | None) -> dict[str, Any]:
        done = bool((self.agent == self.goal).all())
        expert = None if done else expert_action(self.agent, self.goal)
        foresight = None if expert is None else Feedback("move", {"direction": ACTIONS[expert]})
        return {
            "task": TASK, "expert_action": expert, "hindsight": hindsight, "foresight": foresight,
            "success": done, "summary": f"agent at {tuple(self.agent)}, goal at {tuple(self.goal)}",
        }

    def reset(self, *, seed: int | None = None, options: Mapping | None = None):
        super().reset(seed=seed)
        rng = self.np_random
        while True:
            self.agent = rng.integers(0, self.size, 2)
            self.goal = rng.integers(0, self.size, 2)
            if 3 <= np.abs(self.goal - self.agent).sum() <= 6:
                break
        self.t = 0
        info = self._info(None)
        info["expert_length"] = int(np.abs(self.goal - self.agent).sum())
        info["configuration"] = f"goal {info['expert_length']} steps away"
        return self.agent.astype(np.float32), info

    def step(self, action):
        action = int(np.asarray(action).reshape(-1)[0])
        before = np.abs(self.goal - self.agent).sum()
        expert = expert_action(self.agent, self.goal)
        self.agent = np.clip(self.agent + MOVES[action], 0, self.size - 1)
        self.t += 1
        after = np.abs(self.goal - self.agent).sum()
        if action == expert or after < before:
            hindsight = Feedback("closer", {"direction": ACTIONS[action]})
        else:
            hindsight = Feedback("away", {"direction": ACTIONS[action]})
        info = self._info(hindsight)
        reward = 1.0 if info["success"] else 0.0
        return self.agent.astype(np.float32), reward, info["success"], self.t >= self.max_steps, info

    def render(self):
        return self.render_text() if self.render_mode == "ansi" else None

    def render_text(self) -> str:
        rows = []
        for r in range(self.size):
            rows.append(" ".join("A" if (r, c) == tuple(self.agent) else "." for c in range(self.size)))
        return "\n".join(rows)

    def action_text(self, action) -> str:
        return ACTIONS[int(np.asarray(action).reshape(-1)[0])]


class ToyBehaviour:
    """The expert, except that with probability ``noise`` a step takes a random other action."""

    def __init__(self, noise: float = 0.15):
        if not 0 <= noise <= 1:
            raise ValueError(f"noise must be in [0, 1], got {noise}")
        self.noise = noise
        self.perturbed = False

    def reset(self, rng: np.random.Generator) -> None:
        self.perturbed = False

    def act(self, env, info, rng: np.random.Generator) -> int:
        expert = info["expert_action"]
        self.perturbed = bool(rng.random() < self.noise)
        if self.perturbed:
            return int(rng.choice([a for a in range(len(ACTIONS)) if a != expert]))
        return int(expert)


def disturb(feedback: Feedback, rng: np.random.Generator) -> Feedback:
    """Disturbed feedback: praise and criticism swapped, a wrong direction named."""
    wrong = str(rng.choice([d for d in ACTIONS if d != feedback.slots["direction"]]))
    key = {"closer": "away", "away": "closer"}.get(feedback.key, feedback.key)
    return Feedback(key, {"direction": wrong})


SPEC = EnvSpec(
    name="toy",
    make_env=ToyEnv,
    make_behaviour=ToyBehaviour,
    pool_path=Path(__file__).with_name("pool.json"),
    disturb=disturb,
    action_heads=(len(ACTIONS),),
    state_shape=(2,),
    state_dtype="float32",
    max_episode_steps=MAX_STEPS,
    return_scale=1.0,
    target_return=1.0,
    tasks={name: TaskSet(name) for name in ("rq1", "rq2_pretrain", "rq2_adapt")},
    action_description="0 up, 1 down, 2 left, 3 right (one grid cell; walls stop the move)",
)
