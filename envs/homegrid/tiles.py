"""The symbolic observation: the agent's 3x3 view as tile ids (NumPy and plain Python).

The package renders its 96x96x3 observation as a 3x3 block of 32x32 tiles centred on the agent
(allocentric: north is always up). Each tile's picture depends only on what the tile shows, so we
give every distinct picture an id and observe the 3x3 array of ids. ``render.sprite_atlas()``
holds one 32x32 picture per id, and ``render.render_view`` puts them together; a test checks the
result equals the package's own rendering.

Id layout (174 ids, so a ``uint8`` array of shape (3, 3)):
    0            nothing (void; never seen in the ThreeRoom map, used as padding)
    1            wall (also every cell outside the map)
    2 ..  86     floor kind (17) x {nothing, bottle, fruit, papers, plates} lying on it
    87 .. 113    plain floor (3) x bin (3) x bin state (closed, open, broken)
    114 .. 173   agent tile: plain floor (3) x carried {nothing, 4 trash} x facing (4)
The agent's direction and what it carries are drawn on its own tile, so they live in the
centre id; nothing else is needed to reproduce the image. Bins never move, and they stand only
on plain floor, so bin-on-furniture pictures are left out.
"""
from __future__ import annotations

import numpy as np

from envs.homegrid.world import (
    BIN_NAMES, BIN_STATES, FLOOR_CELLS, FLOOR_NAME, ROOM_CODES, ROOM_TEXTURES, TRASH_NAMES, WALLS,
    World, in_map,
)

PLAIN_FLOORS = tuple(ROOM_TEXTURES[code] for code in ROOM_CODES)               # tile, carpet, wood
FLOOR_KINDS = PLAIN_FLOORS + tuple(sorted(set(FLOOR_NAME.values()) - set(PLAIN_FLOORS)))
CARRIED = (None,) + TRASH_NAMES

VOID, WALL = 0, 1


def _vocabulary() -> list[tuple]:
    tiles: list[tuple] = [("void",), ("wall",)]
    tiles += [("floor", floor, item) for floor in FLOOR_KINDS for item in CARRIED]
    tiles += [("bin", floor, name, state) for floor in PLAIN_FLOORS for name in BIN_NAMES for state in BIN_STATES]
    tiles += [("agent", floor, carried, d) for floor in PLAIN_FLOORS for carried in CARRIED for d in range(4)]
    return tiles


TILES: tuple[tuple, ...] = tuple(_vocabulary())   # id -> description
TILE_ID = {tile: i for i, tile in enumerate(TILES)}
NUM_TILES = len(TILES)
VIEW_SHAPE = (3, 3)
assert NUM_TILES <= 256, "tile ids must fit the uint8 observation"


def cell_tile(world: World, cell: tuple[int, int]) -> int:
    """The tile id of a map cell as the agent sees it (the agent's own cell included)."""
    if not in_map(cell) or cell in WALLS:
        return WALL
    if cell not in FLOOR_CELLS:
        return VOID
    floor = FLOOR_NAME[cell]
    if cell == world.agent_pos:
        key = ("agent", floor, world.carrying, world.agent_dir)
    else:
        thing = world.at(cell)
        if thing is None:
            key = ("floor", floor, None)
        elif thing.kind == "trash":
            key = ("floor", floor, thing.name)
        else:
            key = ("bin", floor, thing.name, thing.state)
    try:
        return TILE_ID[key]
    except KeyError:
        raise ValueError(f"cell {cell} shows {key}, which has no tile id; extend tiles.TILES") from None


def encode_view(world: World) -> np.ndarray:
    """The (3, 3) uint8 view centred on the agent: ``view[row, col]`` is the cell
    ``(agent_x - 1 + col, agent_y - 1 + row)``, the same arrangement as the package's image."""
    x, y = world.agent_pos
    view = np.empty(VIEW_SHAPE, np.uint8)
    for row in range(3):
        for col in range(3):
            view[row, col] = cell_tile(world, (x - 1 + col, y - 1 + row))
    return view
