"""HomeGrid facts: the ThreeRoom map, names, tasks, episode layouts and a plain view of the state.

Everything here is NumPy and plain Python. The map is read from the PyPI ``homegrid`` package's
own ``ThreeRoom`` layout strings, so it cannot drift from the simulator we adapt.

Coordinates are ``(x, y)`` with ``x`` the column, ``y`` the row, row 0 at the top (the package's
convention). Directions are the package's: 0 right (+x), 1 down (+y), 2 left, 3 up.
Actions (``HomeGridBase.Actions``): 0 left, 1 right, 2 up, 3 down (turn to face that way, then
step forward if the cell ahead is free), 4 pickup, 5 drop, 6 get, 7 pedal, 8 grasp, 9 lift.
"""
from __future__ import annotations

import contextlib
import dataclasses
import io
from typing import Mapping, Sequence

import numpy as np

# gym 0.26 (the package's base) prints a deprecation notice on import; it concerns gym itself,
# which we use only as the package's base class, so keep it out of every log.
with contextlib.redirect_stderr(io.StringIO()):
    from homegrid.layout import CANS, OBJECTS, ROOMS, TRASH, ThreeRoom

# --- actions -------------------------------------------------------------------------------------
LEFT, RIGHT, UP, DOWN, PICKUP, DROP, GET, PEDAL, GRASP, LIFT = range(10)
NUM_ACTIONS = 10
MOVES = (LEFT, RIGHT, UP, DOWN)
OPEN_ACTIONS = (PEDAL, GRASP, LIFT)
ACTION_NAMES = ("left", "right", "up", "down", "pickup", "drop", "get", "pedal", "grasp", "lift")
OPEN_ACTION_OF = {"pedal": PEDAL, "grasp": GRASP, "lift": LIFT}  # bin's opening action -> id
DIR_VEC = ((1, 0), (0, 1), (-1, 0), (0, -1))                   # package direction -> (dx, dy)
MOVE_DIR = {LEFT: 2, RIGHT: 0, UP: 3, DOWN: 1}                  # move action -> direction
DIR_MOVE = {d: a for a, d in MOVE_DIR.items()}                  # direction -> move action
OPPOSITE_MOVE = {LEFT: RIGHT, RIGHT: LEFT, UP: DOWN, DOWN: UP}

# --- names ---------------------------------------------------------------------------------------
BIN_NAMES = tuple(c.replace("_", " ") for c in CANS)           # recycling bin, trash bin, compost bin
TRASH_NAMES = tuple(TRASH)                                      # bottle, fruit, papers, plates
ROOM_CODES = tuple(ROOMS)                                       # K, L, D
ROOM_NAMES = {code: spec.name for code, spec in ROOMS.items()}  # K -> kitchen, ...
ROOM_TEXTURES = {code: spec.texture for code, spec in ROOMS.items()}
BIN_STATES = ("closed", "open", "broken")
OPENING_ACTIONS = ("pedal", "grasp", "lift")
TASK_TYPES = ("find", "get", "cleanup", "rearrange", "open")

# Furniture in words (the package's texture names are terse: "chairl", "rugr", "sofa_side").
FURNITURE_WORDS = {
    "cupboard": "cupboard", "stove": "stove", "fridge": "fridge", "countertop": "countertop",
    "chairl": "chair", "chairr": "chair", "table": "table", "sofa": "sofa", "sofa_side": "sofa",
    "rugl": "rug", "rugr": "rug", "coffeetable": "coffee table", "cabinet": "cabinet",
    "plant": "plant",
}


def _parse_map():
    """Cells of the ThreeRoom map: rooms, walls, furniture and the spawn lists."""
    layout = ThreeRoom.LAYOUT
    rooms, fixed = layout["rooms"], layout["fixed_objects"]
    height, width = len(rooms), len(rooms[0])
    room_of, furniture, walls, floor_name = {}, {}, set(), {}
    for y, row in enumerate(rooms):
        for x, code in enumerate(row):
            if code == ".":
                continue  # void: no floor, never reachable
            if code == "W":
                walls.add((x, y))
                continue
            room_of[(x, y)] = code
            item_char = fixed[y][x]
            name = ROOM_TEXTURES[code]
            if item_char.islower():  # the package marks furniture with lower-case letters
                item = OBJECTS[ord(item_char) - ord("a")]
                furniture[(x, y)] = item
                name += f"_{item}"
            floor_name[(x, y)] = name  # the package's FloorWithObject name for this cell
    spawn = {}
    for key, grid in layout["valid_poss"].items():
        spawn[key] = tuple((x, y) for y, line in enumerate(grid) for x, c in enumerate(line) if c == "x")
    return width, height, room_of, furniture, frozenset(walls), floor_name, spawn


WIDTH, HEIGHT, ROOM_OF, FURNITURE, WALLS, FLOOR_NAME, _SPAWN = _parse_map()
# Cells the agent can stand on: floor without furniture (objects block too, checked at run time).
WALKABLE = frozenset(cell for cell in ROOM_OF if cell not in FURNITURE)
# Cells that accept a dropped object when nothing is on them: every floor cell, furniture
# included (the package only checks for a grid object in front, not the floor).
FLOOR_CELLS = frozenset(ROOM_OF)
BIN_CELLS = _SPAWN["can"]
TRASH_CELLS = _SPAWN["obj"]
# Deliberate deviation from the package: its agent start list includes the two rug cells, which
# the agent cannot walk on, and cells that may hold an object; we drop both kinds.
AGENT_CELLS = tuple(c for c in _SPAWN["agent_start"] if c in WALKABLE)


def in_map(cell: tuple[int, int]) -> bool:
    return 0 <= cell[0] < WIDTH and 0 <= cell[1] < HEIGHT


def step_cell(cell: tuple[int, int], direction: int) -> tuple[int, int]:
    dx, dy = DIR_VEC[direction]
    return (cell[0] + dx, cell[1] + dy)


# --- tasks ---------------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class Task:
    """One of the 38 HomeGrid tasks.

    ``kind``: find / get / cleanup / rearrange / open. ``target``: the object or bin the task is
    about. ``bin``: the receptacle of a clean-up task. ``room``: the room code of a rearrange task.
    """

    kind: str
    target: str
    bin: str | None = None
    room: str | None = None

    def __post_init__(self):
        if self.kind not in TASK_TYPES:
            raise ValueError(f"unknown task type {self.kind!r}; choose one of {TASK_TYPES}")
        wants_trash = self.kind in ("get", "cleanup", "rearrange")
        names = TRASH_NAMES if wants_trash else BIN_NAMES if self.kind == "open" else TRASH_NAMES + BIN_NAMES
        if self.target not in names:
            raise ValueError(f"a {self.kind} task needs a target among {names}, got {self.target!r}")
        if (self.kind == "cleanup") != (self.bin is not None) or (self.bin and self.bin not in BIN_NAMES):
            raise ValueError(f"a clean-up task (and only it) names a bin among {BIN_NAMES}; got {self.bin!r}")
        if (self.kind == "rearrange") != (self.room is not None) or (self.room and self.room not in ROOM_CODES):
            raise ValueError(f"a rearrange task (and only it) names a room code among {ROOM_CODES}; got {self.room!r}")

    @property
    def text(self) -> str:
        """The task sentence (the package's wording), e.g. "put the bottle in the compost bin"."""
        if self.kind == "cleanup":
            return f"put the {self.target} in the {self.bin}"
        if self.kind == "rearrange":
            return f"move the {self.target} to the {ROOM_NAMES[self.room]}"
        return f"{self.kind} the {self.target}"


def all_tasks(bins: Sequence[str] = BIN_NAMES, trash: Sequence[str] = TRASH_NAMES) -> list[Task]:
    """Every task the objects allow: 38 with the package's 3 bins and 4 trash objects."""
    tasks = [Task("find", name) for name in (*trash, *bins)]
    tasks += [Task("get", t) for t in trash]
    tasks += [Task("cleanup", t, bin=b) for t in trash for b in bins]
    tasks += [Task("rearrange", t, room=r) for t in trash for r in ROOM_CODES]
    tasks += [Task("open", b) for b in bins]
    return tasks


# --- episode layouts -----------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class BinSpec:
    """A bin at the start of an episode. ``contains`` names a trash object inside it, if any."""

    name: str
    pos: tuple[int, int]
    action: str
    state: str = "closed"
    reset_broken_after: int = 1
    contains: str | None = None


@dataclasses.dataclass(frozen=True)
class Layout:
    """Everything that defines an episode's start: objects, agent and task.

    ``trash`` maps each trash object on the grid to its cell; ``carrying`` names one more trash
    object that starts in the agent's hands. Build one by hand to set up a particular state, or
    draw one with ``sample_layout``.
    """

    task: Task
    bins: tuple[BinSpec, ...]
    trash: Mapping[str, tuple[int, int]]
    agent_pos: tuple[int, int]
    agent_dir: int
    carrying: str | None = None

    def validate(self) -> None:
        """Raise ``ValueError`` naming the field and the fix if the layout is not a legal state."""
        taken: dict[tuple[int, int], str] = {}
        names = [b.name for b in self.bins] + list(self.trash) + [self.carrying] * (self.carrying is not None)
        names += [b.contains for b in self.bins if b.contains]
        if len(set(names)) != len(names):
            raise ValueError(f"layout names an object twice: {names}; each object appears once")
        for b in self.bins:
            if b.name not in BIN_NAMES:
                raise ValueError(f"bin {b.name!r} is unknown; use one of {BIN_NAMES}")
            if b.action not in OPENING_ACTIONS or b.state not in BIN_STATES:
                raise ValueError(f"bin {b.name!r}: action must be in {OPENING_ACTIONS} and state in {BIN_STATES}")
            if b.contains is not None and b.contains not in TRASH_NAMES:
                raise ValueError(f"bin {b.name!r} contains {b.contains!r}; only {TRASH_NAMES} fit in a bin")
            if b.pos not in WALKABLE:
                raise ValueError(f"bin {b.name!r} at {b.pos}: bins stand on plain floor cells such as {BIN_CELLS}")
            taken[b.pos] = b.name
        for name, pos in self.trash.items():
            if name not in TRASH_NAMES:
                raise ValueError(f"trash object {name!r} is unknown; use one of {TRASH_NAMES}")
            if pos not in FLOOR_CELLS or pos in taken:
                raise ValueError(f"trash {name!r} at {pos}: needs a free floor or furniture cell")
            taken[pos] = name
        if self.carrying is not None and self.carrying not in TRASH_NAMES:
            raise ValueError(f"carrying {self.carrying!r}: the agent can only carry one of {TRASH_NAMES}")
        if self.agent_pos not in WALKABLE or self.agent_pos in taken:
            raise ValueError(f"agent at {self.agent_pos}: needs a free walkable cell, e.g. one of {AGENT_CELLS[:5]}")
        if self.agent_dir not in range(4):
            raise ValueError(f"agent_dir {self.agent_dir}: use 0 right, 1 down, 2 left, 3 up")
        present = set(names)
        needed = {self.task.target} | ({self.task.bin} if self.task.bin else set())
        if not needed <= present:
            raise ValueError(f"task {self.task.text!r} names {sorted(needed - present)}, which the layout lacks")


def sample_layout(
    rng: np.random.Generator,
    task_types: Sequence[str] = TASK_TYPES,
    *,
    num_bins: int = 2,
    num_trash: int = 2,
    initial_bin_state: str = "closed",
    bin_reset_after: tuple[int, int] = (200, 1),
    rearrange_to_other_room: bool = True,
) -> Layout:
    """Draw an episode the way the package does, but from one generator (reproducible by seed).

    Two bins on distinct bin cells, each with a hidden opening action; two trash objects on
    distinct trash cells; the task type uniform over ``task_types``, then its objects uniform over
    those present; the agent on a free start cell facing a random direction.
    ``initial_bin_state``: "closed" (official LTDT code) or "random" (open or closed, the package).
    ``bin_reset_after``: ticks after which a broken bin closes again, per bin (official: 200, 1).
    ``rearrange_to_other_room``: draw a rearrange room other than the object's own room. The
    package draws it independently, so about a third of its rearrange tasks are solved by any first
    action; set False for that behaviour.
    """
    bins = [str(b) for b in rng.choice(BIN_NAMES, num_bins, replace=False)]
    bin_cells = [BIN_CELLS[i] for i in rng.choice(len(BIN_CELLS), num_bins, replace=False)]
    bin_specs = []
    for i, (name, cell) in enumerate(zip(bins, bin_cells)):
        action = OPENING_ACTIONS[int(rng.integers(3))]
        state = "closed" if initial_bin_state == "closed" else ("open", "closed")[int(rng.integers(2))]
        bin_specs.append(BinSpec(name, cell, action, state, bin_reset_after[min(i, len(bin_reset_after) - 1)]))
    trash = [str(t) for t in rng.choice(TRASH_NAMES, num_trash, replace=False)]
    trash_cells = [TRASH_CELLS[i] for i in rng.choice(len(TRASH_CELLS), num_trash, replace=False)]
    trash_pos = dict(zip(trash, trash_cells))

    kind = str(task_types[int(rng.integers(len(task_types)))])
    if kind == "find":
        task = Task(kind, str(rng.choice(trash + bins)))
    elif kind == "get":
        task = Task(kind, str(rng.choice(trash)))
    elif kind == "open":
        task = Task(kind, str(rng.choice(bins)))
    elif kind == "cleanup":
        task = Task(kind, str(rng.choice(trash)), bin=str(rng.choice(bins)))
    else:
        target = str(rng.choice(trash))
        rooms = [r for r in ROOM_CODES if not rearrange_to_other_room or r != ROOM_OF[trash_pos[target]]]
        task = Task(kind, target, room=str(rng.choice(rooms)))

    taken = set(bin_cells) | set(trash_cells)
    free = [c for c in AGENT_CELLS if c not in taken]
    agent_pos = free[int(rng.integers(len(free)))]
    agent_dir = int(rng.integers(4))
    return Layout(task, tuple(bin_specs), trash_pos, agent_pos, agent_dir)


def check_task_types(task_types: Sequence[str]) -> tuple[str, ...]:
    """Validate a task-type selection (the environment's ``task_types`` argument)."""
    if isinstance(task_types, str):
        task_types = (task_types,)
    task_types = tuple(task_types)
    unknown = [t for t in task_types if t not in TASK_TYPES]
    if not task_types or unknown:
        raise ValueError(f"task_types={task_types!r}: choose a non-empty subset of {TASK_TYPES}")
    return task_types


# --- a plain view of the state (what the expert and the feedback rules read) ---------------------
@dataclasses.dataclass(frozen=True)
class Thing:
    """An object's state. ``pos`` is None while it is carried or inside a bin (``inside``)."""

    name: str
    kind: str                          # "bin" or "trash"
    pos: tuple[int, int] | None
    state: str | None = None           # bins: open / closed / broken
    action: str | None = None          # bins: the hidden opening action
    contents: tuple[str, ...] = ()     # bins
    broken_t: int = 0
    reset_after: int = 0
    inside: str | None = None          # trash: the bin holding it

    @property
    def ready_state(self) -> str | None:
        """The bin state the next action will meet: objects tick before the action, so a broken bin
        due to close on this tick is already closed for it."""
        if self.state == "broken" and self.broken_t + 1 == self.reset_after:
            return "closed"
        return self.state


@dataclasses.dataclass
class World:
    """The true state, read from the simulator after each step."""

    agent_pos: tuple[int, int]
    agent_dir: int
    carrying: str | None
    things: dict[str, Thing]
    occupied: dict[tuple[int, int], str] = dataclasses.field(default_factory=dict)

    def __post_init__(self):
        self.occupied = {t.pos: t.name for t in self.things.values() if t.pos is not None}

    @property
    def front(self) -> tuple[int, int]:
        return step_cell(self.agent_pos, self.agent_dir)

    def at(self, cell: tuple[int, int]) -> Thing | None:
        name = self.occupied.get(cell)
        return self.things[name] if name else None

    def passable(self, cell: tuple[int, int]) -> bool:
        return cell in WALKABLE and cell not in self.occupied

    def droppable(self, cell: tuple[int, int]) -> bool:
        return cell in FLOOR_CELLS and cell not in self.occupied

    def room_of(self, name: str) -> str | None:
        """Room code where an object is: its cell's room, the holding bin's room, or the agent's."""
        thing = self.things[name]
        if thing.pos is not None:
            return ROOM_OF.get(thing.pos)
        if thing.inside is not None:
            return self.room_of(thing.inside)
        return ROOM_OF.get(self.agent_pos)

    def describe_cell(self, cell: tuple[int, int]) -> tuple[str, str]:
        """(kind, words) of what occupies a cell: wall / furniture / floor / trash / bin."""
        thing = self.at(cell)
        if thing is not None:
            return thing.kind, thing.name
        if cell in FURNITURE:
            return "furniture", FURNITURE_WORDS[FURNITURE[cell]]
        if cell in FLOOR_CELLS:
            return "floor", "floor"
        return "wall", "wall"
