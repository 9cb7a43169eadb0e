"""The replanning BFS expert for HomeGrid (NumPy and plain Python).

Every call plans from the current true state (the official planner planned once per episode and
never replanned, so it could not recover from a perturbation). A task is a chain of sub-goals;
the expert finds the first unmet one, runs a breadth-first search over (cell, facing) states to
the nearest state where the cell in front satisfies that sub-goal, and returns the search's first
move, or the sub-goal's interaction once it is in front of the agent.

Sub-goals (``Plan.phase``):
    find          face the target (the last move only turns toward it; success when faced)
    pickup        face a trash object and pick it up
    open          face a bin and use its opening action (also the wait on a broken bin)
    get           face an open bin and take its content out
    drop_in_bin   face the open, empty target bin and drop the carried object into it
    drop_in_room  face a free cell of the target room and drop the carried object there
    drop_free     face any free cell and drop: to empty the hands of an unwanted object, or to
                  set down a carried "find" target so that it is in front of the agent

The search tries moves in the order right, down, left, up (as the official planner did), so ties
between equally short paths break the same way every time. Moves are absolute: an action turns
the agent to face that way and steps forward if the cell ahead is free, so facing a blocked
cell (furniture, an object, a wall) costs one action and facing a free cell needs a step in.
"""
from __future__ import annotations

import dataclasses
from collections import deque
from typing import Callable

from envs.homegrid.world import (
    DIR_MOVE, DROP, GET, MOVE_DIR, OPEN_ACTION_OF, PICKUP, RIGHT, DOWN, LEFT, UP,
    ROOM_OF, WALKABLE, Task, World, step_cell,
)

SEARCH_ORDER = (RIGHT, DOWN, LEFT, UP)
UNREACHABLE = 100  # moves counted for a goal the search cannot reach (the official code used 100)


@dataclasses.dataclass(frozen=True)
class Plan:
    """The expert's decision at one state.

    ``action``: the next action. ``phase`` and ``target`` name the sub-goal (the target is an
    object name, or a room code for ``drop_in_room``). ``interaction``: the action that ends the
    sub-goal once it is in front (None for ``find``). ``moves``: moves the search needs before
    that; ``UNREACHABLE`` when no path exists.
    """

    action: int
    phase: str
    target: str
    interaction: int | None
    moves: int

    @property
    def key(self) -> tuple[str, str]:
        return self.phase, self.target

    @property
    def cost(self) -> int:
        """Actions left to finish this sub-goal (``find`` needs at least its facing move)."""
        if self.interaction is None:
            return max(self.moves, 1)
        return self.moves + 1


# The search graph, precomputed once: walkable cells by index, the cell ahead of each (cell,
# facing), and the walkable cell a move would enter (-1 where the map blocks it). Objects, which
# move, are checked per search.
_CELLS = tuple(sorted(WALKABLE))
_INDEX = {cell: i for i, cell in enumerate(_CELLS)}
_AHEAD = tuple(tuple(step_cell(cell, d) for d in range(4)) for cell in _CELLS)
_ENTER = tuple(tuple(_INDEX.get(ahead, -1) for ahead in row) for row in _AHEAD)
_ORDER = tuple((move, MOVE_DIR[move]) for move in SEARCH_ORDER)


def search(world: World, goal: Callable[[tuple[int, int]], bool]) -> tuple[int | None, int]:
    """Breadth-first search over (cell, facing) with the four moves.

    ``goal(front_cell)`` tells whether a state is done. Returns ``(first_move, moves)`` of a
    shortest path; ``(None, 0)`` if the agent already faces a goal cell; ``(None, UNREACHABLE)``
    if none can be reached.
    """
    cell, facing = _INDEX[world.agent_pos], world.agent_dir
    if goal(_AHEAD[cell][facing]):
        return None, 0
    blocked = {_INDEX[c] for c in world.occupied if c in _INDEX}
    seen = bytearray(4 * len(_CELLS))
    seen[4 * cell + facing] = 1
    frontier = deque([(cell, None, 0)])
    while frontier:
        cell, first, depth = frontier.popleft()
        for move, direction in _ORDER:
            nxt = _ENTER[cell][direction]
            if nxt < 0 or nxt in blocked:
                nxt = cell  # blocked: the move only turns the agent
            state = 4 * nxt + direction
            if seen[state]:
                continue
            seen[state] = 1
            first_move = move if first is None else first
            if goal(_AHEAD[nxt][direction]):
                return first_move, depth + 1
            frontier.append((nxt, first_move, depth + 1))
    return None, UNREACHABLE


def _toward(world: World, cell: tuple[int, int]) -> int:
    """A move toward ``cell`` by Manhattan distance (the fallback when no path exists)."""
    dx, dy = cell[0] - world.agent_pos[0], cell[1] - world.agent_pos[1]
    if abs(dx) >= abs(dy) and dx != 0:
        return RIGHT if dx > 0 else LEFT
    return DOWN if dy > 0 else UP


def _face_and(world: World, phase: str, name: str, interaction: int | None) -> Plan:
    """Go to face the object ``name`` and then use ``interaction`` on it."""
    cell = world.things[name].pos
    first, moves = search(world, lambda front: front == cell)
    if moves == UNREACHABLE:
        return Plan(_toward(world, cell), phase, name, interaction, moves)
    if first is None:  # already facing it
        # find: repeat the facing move (it only turns, the agent stays put and keeps facing it).
        action = DIR_MOVE[world.agent_dir] if interaction is None else interaction
        return Plan(action, phase, name, interaction, 0)
    return Plan(first, phase, name, interaction, moves)


def _drop_where(world: World, phase: str, target: str, goal: Callable[[tuple[int, int]], bool]) -> Plan:
    first, moves = search(world, goal)
    if moves == UNREACHABLE:
        # Nowhere to drop: keep turning on the spot (cannot happen on the ThreeRoom map).
        return Plan(DIR_MOVE[(world.agent_dir + 1) % 4], phase, target, DROP, moves)
    return Plan(DROP if first is None else first, phase, target, DROP, moves)


def _drop_free(world: World, target: str) -> Plan:
    return _drop_where(world, "drop_free", target, world.droppable)


def _retrieve(world: World, name: str) -> Plan:
    """Take ``name`` out of the bin holding it: open the bin if needed, then get."""
    holder = world.things[world.things[name].inside]
    if holder.ready_state != "open":
        return _face_and(world, "open", holder.name, OPEN_ACTION_OF[holder.action])
    return _face_and(world, "get", holder.name, GET)


def plan(world: World, task: Task) -> Plan:
    """The expert's next action and sub-goal at ``world`` for ``task`` (see the module docstring)."""
    target = world.things[task.target]
    carrying = world.carrying

    if task.kind == "open":
        return _face_and(world, "open", target.name, OPEN_ACTION_OF[target.action])

    if task.kind == "find":
        if carrying == target.name:
            return _drop_free(world, target.name)
        if carrying is None and target.inside is not None:
            return _retrieve(world, target.name)
        if target.pos is None:  # inside a bin while the hands are full: free them first
            return _drop_free(world, carrying)
        return _face_and(world, "find", target.name, None)

    # get / cleanup / rearrange all start by getting the target object into the hands.
    if carrying == target.name:
        if task.kind == "cleanup":
            receptacle = world.things[task.bin]
            if receptacle.ready_state != "open":
                return _face_and(world, "open", receptacle.name, OPEN_ACTION_OF[receptacle.action])
            if receptacle.contents:  # full with something else: set ours down, empty it, retry
                return _drop_free(world, target.name)
            return _face_and(world, "drop_in_bin", receptacle.name, DROP)
        if task.kind == "rearrange":
            room = task.room
            return _drop_where(world, "drop_in_room", room,
                               lambda front: ROOM_OF.get(front) == room and world.droppable(front))
        # get: carrying the target is success; the episode is over. Keep a well-defined answer.
        return Plan(DIR_MOVE[world.agent_dir], "pickup", target.name, None, 0)
    if carrying is not None:
        return _drop_free(world, carrying)
    if task.kind == "cleanup":
        receptacle = world.things[task.bin]
        for other in receptacle.contents:
            if other != target.name:
                return _retrieve(world, other)
    if target.inside is not None:
        return _retrieve(world, target.name)
    return _face_and(world, "pickup", target.name, PICKUP)
