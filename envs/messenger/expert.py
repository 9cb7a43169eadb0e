"""The Messenger expert: A* with an enemy-proximity cost (the perturbed expert is in ``perturbed.py``).

The expert replans from the current cells at every step (env_rules A.11): it searches the 10x10
grid with 4-neighbour moves for the cheapest path to the target (the message, then the goal),
where entering a cell costs 1 plus a penalty that grows as the cell nears an enemy (the enemy, the
decoys, and the goal while the message is not held). It does not predict NPC motion. Its first
step is the action.
"""
from __future__ import annotations

import heapq
import math

from envs.messenger.engine import DOWN, GRID, LEFT, RIGHT, STAY, UP, Scene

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
