"""The toy hidden-goal grid world (its expert, perturbed agent and language rules are beside it)."""
from __future__ import annotations

from typing import Any, Mapping

import gymnasium as gym
import numpy as np

from envs.base import Feedback
from envs.toy.expert import ACTIONS, MOVES, expert_action
from envs.toy.feedback import foresight, hindsight

SIZE = 7
MAX_STEPS = 10
TASK = "Find the hidden goal square."


class ToyEnv(gym.Env):
    """Observation: the agent's (row, col) as float32. Actions: 0 up, 1 down, 2 left, 3 right."""

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(self, size: int = SIZE, max_steps: int = MAX_STEPS, render_mode: str | None = None):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r}: use None or 'ansi' (the grid as text)")
        self.size, self.max_steps, self.render_mode = size, max_steps, render_mode
        self.observation_space = gym.spaces.Box(0, size - 1, (2,), np.float32)
        self.action_space = gym.spaces.Discrete(len(ACTIONS))

    def _info(self, said: Feedback | None) -> dict[str, Any]:
        done = bool((self.agent == self.goal).all())
        expert = None if done else expert_action(self.agent, self.goal)
        return {
            "task": TASK, "expert_action": expert, "hindsight": said, "foresight": foresight(expert),
            "success": done, "summary": f"agent at {tuple(self.agent.tolist())}, goal at {tuple(self.goal.tolist())}",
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
        info = self._info(hindsight(action, expert, closer=after < before))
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
