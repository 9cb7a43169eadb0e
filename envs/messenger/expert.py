"""The Messenger expert (A* with an enemy-proximity cost) and the sub-optimal behaviour policy.

The expert replans from the current cells at every step (env_rules A.11): it searches the 10x10
grid with 4-neighbour moves for the cheapest path to the target (the message, then the goal),
where entering a cell costs 1 plus a penalty that grows as the cell nears an enemy (the enemy, the
decoys, and the goal while the message is not held). It does not predict NPC motion. Its first
step is the action.

The behaviour policy that collects the training data is the expert with bursts of random actions
(the official code's scheme): in each chunk, with probability 0.4 and at most 5 times per episode,
take 2 uniformly random actions followed by 6 expert steps; otherwise take 3 expert steps. That
perturbs about 10-20% of the steps of a trajectory (Algorithm 1 of the paper).
"""
from __future__ import annotations

import heapq
import math
from typing import Any, Mapping

import numpy as np

from envs.messenger.engine import DOWN, GRID, LEFT, NUM_ACTIONS, RIGHT, STAY, UP, Scene

# Entering a cell costs 1 + a penalty by the Euclidean distance e (cells) to the nearest enemy.
PENALTY_ON_ENEMY = 1e6       # e == 0
PENALTY_BESIDE_ENEMY = 2e4   # e <= 1.2: an orthogonal neighbour of an enemy
PENALTY_DIAGONAL = 3e3       # e < 2: a diagonal neighbour

# For each flat cell, its (action, neighbour) pairs in action order up, down, left, right.
_NEIGHBOURS = []
for _cell in range(GRID * GRID):
    _r, _c = divmod(_cell, GRID)
    _NEIGHBOURS.append(tuple(
        (action, (_r + dr) * GRID + (_c + dc))
        for action, (dr, dc) in ((UP, (-1, 0)), (DOWN, (1, 0)), (LEFT, (0, -1)), (RIGHT, (0, 1)))
        if 0 <= _r + dr < GRID and 0 <= _c + dc < GRID
    ))
# Euclidean distance between every pair of flat cells: the heuristic, looked up per target.
_EUCLID = [[math.hypot(a // GRID - b // GRID, a % GRID - b % GRID) for b in range(GRID * GRID)]
           for a in range(GRID * GRID)]
# An enemy's penalty footprint: (row offset, col offset, penalty). Because the penalty only
# falls with distance, stamping every enemy and keeping the largest penalty per cell equals the
# penalty of the nearest enemy.
_FOOTPRINT = ([(0, 0, PENALTY_ON_ENEMY)]
              + [(dr, dc, PENALTY_BESIDE_ENEMY) for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1))]
              + [(dr, dc, PENALTY_DIAGONAL) for dr in (-1, 1) for dc in (-1, 1)])


def step_costs(enemies: list[tuple[int, int]]) -> list[float]:
    """The cost of entering each flat cell (row * 10 + col), given the enemies' cells."""
    penalty = [0.0] * (GRID * GRID)
    for row, col in enemies:
        for dr, dc, value in _FOOTPRINT:
            r, c = row + dr, col + dc
            if 0 <= r < GRID and 0 <= c < GRID and value > penalty[r * GRID + c]:
                penalty[r * GRID + c] = value
    return [1.0 + p for p in penalty]


def plan(start: tuple[int, int], target: tuple[int, int],
         enemies: list[tuple[int, int]]) -> list[int]:
    """The actions of a least-cost path from ``start`` to ``target`` (A*, Euclidean heuristic).

    The heuristic is admissible and consistent (every step costs at least 1 and moves at most 1
    cell), so the path is optimal; ties in f go to the node nearer the target, then to the one
    pushed first. Returns [] when ``start == target``.
    """
    begin, goal = start[0] * GRID + start[1], target[0] * GRID + target[1]
    cost = step_costs(enemies)
    heuristic = _EUCLID[goal]
    best = {begin: 0.0}
    parent: dict[int, tuple[int, int]] = {}
    frontier = [(heuristic[begin], heuristic[begin], 0, begin)]
    closed = set()
    pushes = 0
    while frontier:
        _, _, _, node = heapq.heappop(frontier)
        if node == goal:
            break
        if node in closed:
            continue
        closed.add(node)
        g = best[node]
        for action, neighbour in _NEIGHBOURS[node]:
            g_next = g + cost[neighbour]
            if g_next < best.get(neighbour, math.inf):
                best[neighbour] = g_next
                parent[neighbour] = (node, action)
                pushes += 1
                heapq.heappush(frontier, (g_next + heuristic[neighbour], heuristic[neighbour],
                                          pushes, neighbour))
    actions = []
    node = goal
    while node != begin:
        node, action = parent[node]
        actions.append(action)
    return actions[::-1]


def expert_action(scene: Scene) -> int | None:
    """The expert's action in ``scene``, or ``None`` when the game is over (no avatar/target)."""
    if scene.avatar is None or scene.target is None:
        return None
    path = plan(scene.avatar, scene.cells[scene.target], [scene.cells[s] for s in scene.dangers])
    return path[0] if path else STAY


class PerturbedExpert:
    """The data-collection agent: the expert, with bursts of uniformly random actions.

    Each chunk of steps is either a burst (with ``burst_probability``, at most ``max_bursts``
    times per episode): ``burst_length`` random actions (stay included) then ``recovery_steps``
    expert steps; or ``chunk_steps`` expert steps. The defaults are the official code's and
    perturb about 10-20% of the steps; raise ``burst_probability`` or ``burst_length`` for more.
    ``perturbed`` tells whether the last action came from a burst. (The official code also stops
    after 20 chunks; with at least 3 steps a chunk, that lies beyond the 50-step cap, so we drop it.)
    """

    def __init__(self, burst_probability: float = 0.4, burst_length: int = 2,
                 recovery_steps: int = 6, chunk_steps: int = 3, max_bursts: int = 5):
        if not 0.0 <= burst_probability <= 1.0:
            raise ValueError(f"burst_probability={burst_probability!r}: use a probability in [0, 1]")
        for name, value, low in (("burst_length", burst_length, 1), ("recovery_steps", recovery_steps, 0),
                                 ("chunk_steps", chunk_steps, 1), ("max_bursts", max_bursts, 0)):
            if not isinstance(value, (int, np.integer)) or value < low:
                raise ValueError(f"{name}={value!r}: use an int >= {low}")
        self.burst_probability = burst_probability
        self.burst_length = int(burst_length)
        self.recovery_steps = int(recovery_steps)
        self.chunk_steps = int(chunk_steps)
        self.max_bursts = int(max_bursts)
        self.perturbed = False
        self._plan: list[bool] = []  # the rest of the current chunk: True = a random step
        self._bursts = 0

    def reset(self, rng: np.random.Generator) -> None:
        self.perturbed = False
        self._plan = []
        self._bursts = 0

    def act(self, env: Any, info: Mapping[str, Any], rng: np.random.Generator) -> int:
        if not self._plan:
            if self._bursts < self.max_bursts and rng.random() < self.burst_probability:
                self._bursts += 1
                self._plan = [True] * self.burst_length + [False] * self.recovery_steps
            else:
                self._plan = [False] * self.chunk_steps
        self.perturbed = self._plan.pop(0)
        if self.perturbed:
            return int(rng.integers(NUM_ACTIONS))
        action = info["expert_action"]
        if action is None:
            raise ValueError("info['expert_action'] is None: the episode has ended; reset the env "
                             "before asking the behaviour policy for an action")
        return int(action)


def make_behaviour(**kwargs) -> PerturbedExpert:
    """``SPEC.make_behaviour``: a ``PerturbedExpert`` with the given settings."""
    return PerturbedExpert(**kwargs)
