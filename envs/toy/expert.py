"""The toy world's exact expert: a shortest path to the hidden goal."""
from __future__ import annotations

import numpy as np

ACTIONS = ("up", "down", "left", "right")
MOVES = np.array([(-1, 0), (1, 0), (0, -1), (0, 1)])


def expert_action(agent: np.ndarray, goal: np.ndarray) -> int:
    """A shortest-path move: close the larger gap first (rows on a tie)."""
    d_row, d_col = goal - agent
    if d_row == 0 and d_col == 0:
        return 0
    if abs(d_row) >= abs(d_col):
        return 0 if d_row < 0 else 1
    return 2 if d_col < 0 else 3
