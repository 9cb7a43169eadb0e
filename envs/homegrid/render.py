"""Images from the symbolic view: a sprite atlas built with the package's own tile renderer.

``sprite_atlas()`` is a (NUM_TILES, 32, 32, 3) uint8 array, one picture per tile id of
``envs.homegrid.tiles``. An observation ``view`` (3, 3) becomes the paper's 96x96x3 image by
placing ``atlas[view[row, col]]`` at block (row, col); ``render_view`` does that in NumPy, and the
model side does the same gather on the device. Datasets therefore store 9 bytes per step instead
of 27,648.
"""
from __future__ import annotations

import contextlib
import functools
import io

import numpy as np

from envs.homegrid.tiles import FLOOR_KINDS, NUM_TILES, TILES, VIEW_SHAPE
from envs.homegrid.world import FLOOR_NAME, HEIGHT, WIDTH

with contextlib.redirect_stderr(io.StringIO()):  # gym 0.26's import-time notice; see world.py
    from homegrid.base import Grid, Pickable, Storage, Wall
    from homegrid.layout import ThreeRoom

TILE_PIXELS = 32
IMAGE_SHAPE = (VIEW_SHAPE[0] * TILE_PIXELS, VIEW_SHAPE[1] * TILE_PIXELS, 3)  # (96, 96, 3)


@functools.lru_cache(maxsize=1)
def sprite_atlas() -> np.ndarray:
    """(NUM_TILES, 32, 32, 3) uint8: tile id -> the package's rendering of that tile.

    Rendered once per process with ``homegrid.base.Grid.render_tile`` exactly as the package's
    partial view draws its cells (highlighted, 32 px, no supersampling). The package's class-level
    tile cache is swapped out while we render, so our tiles never stand in for its own.
    """
    layout = ThreeRoom()  # loads the package's textures
    grid = Grid(WIDTH, HEIGHT)
    layout.populate(grid)
    floors = {}
    for (x, y), name in FLOOR_NAME.items():
        floors.setdefault(name, grid.get_floor(x, y))
    missing = [f for f in FLOOR_KINDS if f not in floors]
    if missing:
        raise RuntimeError(f"floor kinds {missing} are not in the package's ThreeRoom map")
    textures = layout.textures

    def trash(name):
        return None if name is None else Pickable(name, textures[name])

    saved, Grid.tile_cache = Grid.tile_cache, {}
    try:
        atlas = np.empty((NUM_TILES, TILE_PIXELS, TILE_PIXELS, 3), np.uint8)
        for tile_id, tile in enumerate(TILES):
            kind, agent_dir, obj, floor = tile[0], None, None, None
            if kind == "wall":
                obj = Wall()
            elif kind == "floor":
                floor, obj = floors[tile[1]], trash(tile[2])
            elif kind == "bin":
                stem = tile[2].replace(" ", "_")
                obj = Storage(stem, {"open": textures[f"{stem}_open"], "closed": textures[f"{stem}_closed"]},
                              state=tile[3], action="pedal")
                floor = floors[tile[1]]
            elif kind == "agent":
                floor, obj, agent_dir = floors[tile[1]], trash(tile[2]), tile[3]
            atlas[tile_id] = Grid.render_tile(obj, floor, agent_dir=agent_dir, highlight=True,
                                              tile_size=TILE_PIXELS, subdivs=1)
    finally:
        Grid.tile_cache = saved
    atlas.setflags(write=False)
    return atlas


def render_view(symbolic: np.ndarray) -> np.ndarray:
    """The 96x96x3 uint8 image of a (..., 3, 3) tile-id view (leading batch axes allowed)."""
    symbolic = np.asarray(symbolic)
    if symbolic.shape[-2:] != VIEW_SHAPE:
        raise ValueError(f"render_view needs views of shape (..., 3, 3), got {symbolic.shape}")
    if symbolic.size and (symbolic.min() < 0 or symbolic.max() >= NUM_TILES):
        raise ValueError(f"tile ids must lie in [0, {NUM_TILES}); got {symbolic.min()}..{symbolic.max()}")
    tiles = sprite_atlas()[symbolic]                        # (..., 3, 3, 32, 32, 3)
    lead = symbolic.shape[:-2]
    n = len(lead)
    # (..., row, col, y, x, c) -> (..., row, y, col, x, c) -> (..., 96, 96, 3)
    tiles = tiles.transpose(*range(n), n, n + 2, n + 1, n + 3, n + 4)
    return tiles.reshape(*lead, *IMAGE_SHAPE)
