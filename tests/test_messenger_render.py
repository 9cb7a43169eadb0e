"""Messenger's picture (envs.messenger.render): size and type, each sprite's colour in its own cell,
the avatar's carrying mark, the legend's words, determinism and gymnasium's render_mode."""
import gymnasium as gym
import numpy as np
import pytest

from envs.messenger import render
from envs.messenger.engine import (
    AVATAR, DECOY_GOAL, DECOY_MESSAGE, ENEMY, GOAL, GRID, MESSAGE, RIGHT, custom_state,
)
from envs.messenger.env import ENV_ID, MessengerEnv

SHAPE = (render.HEIGHT, render.WIDTH, 3)


def _env(stage: int = 2) -> MessengerEnv:
    return MessengerEnv(stage=stage, expert_length=False, summary=False)


def _placed(stage: int, cells: dict[int, tuple[int, int]], carrying: bool = False) -> MessengerEnv:
    env = _env(stage)
    env.set_state(custom_state(env.config, {s: (2 * r, 2 * c) for s, (r, c) in cells.items()},
                               carrying=carrying))
    return env


def _count(image: np.ndarray, colour, row: int, col: int) -> int:
    top, left, bottom, right = render.cell_box(row, col)
    return int(np.all(image[top:bottom, left:right] == colour, axis=-1).sum())


def _cells_with(image: np.ndarray, colour) -> set[tuple[int, int]]:
    return {(r, c) for r in range(GRID) for c in range(GRID) if _count(image, colour, r, c) > 0}


@pytest.mark.parametrize("stage", [1, 2, 3])
def test_shape_dtype_and_a_fixed_size(stage):
    env = _env(stage)
    for seed in range(3):
        env.reset(seed=seed)
        image = env.render_rgb()
        assert image.shape == SHAPE and image.dtype == np.uint8


def test_each_sprite_has_its_colour_in_its_cell_and_nowhere_else_on_the_grid():
    cells = {ENEMY: (1, 2), MESSAGE: (6, 1), GOAL: (6, 9), DECOY_MESSAGE: (1, 8),
             DECOY_GOAL: (9, 5), AVATAR: (4, 5)}
    image = _placed(3, cells).render_rgb()
    colours = {tuple(render.COLOURS[s]) for s in cells}
    assert len(colours) == len(cells)  # distinct
    for slot, cell in cells.items():
        assert _cells_with(image, render.COLOURS[slot]) == {cell}, slot
        assert _count(image, render.COLOURS[slot], *cell) > 100  # a disc or square, not a speck


def test_moving_a_sprite_moves_its_colour_and_changes_only_those_cells():
    base = {ENEMY: (2, 2), MESSAGE: (7, 7), GOAL: (0, 9), AVATAR: (5, 5)}
    before = _placed(2, base).render_rgb()
    after = _placed(2, base | {ENEMY: (3, 6)}).render_rgb()
    assert _cells_with(after, render.COLOURS[ENEMY]) == {(3, 6)}
    grid_rows = slice(render.MARGIN, render.MARGIN + GRID * render.CELL)
    changed = np.any(before[grid_rows] != after[grid_rows], axis=-1)
    rows, cols = np.nonzero(changed)
    touched = {(r // render.CELL, (c - render.MARGIN) // render.CELL) for r, c in zip(rows, cols)}
    assert touched == {(2, 2), (3, 6)}


def test_a_step_moves_the_avatar_in_the_picture():
    env = _placed(2, {ENEMY: (9, 9), MESSAGE: (0, 9), GOAL: (9, 0), AVATAR: (4, 4)})
    avatar = render.COLOURS[AVATAR]
    assert (4, 4) in _cells_with(env.render_rgb(), avatar)
    env.step(RIGHT)
    assert env.scene.avatar == (4, 5)
    assert _count(env.render_rgb(), avatar, 4, 5) > 100 and _count(env.render_rgb(), avatar, 4, 4) == 0


def test_the_avatar_is_marked_when_it_carries_the_message():
    cells = {ENEMY: (9, 9), GOAL: (0, 0), AVATAR: (4, 4)}
    free = _placed(2, cells).render_rgb()
    carrying = _placed(2, cells, carrying=True).render_rgb()
    assert _count(free, render.CARRYING_FRAME, 4, 4) == 0
    assert _count(carrying, render.CARRYING_FRAME, 4, 4) > 50
    assert _cells_with(carrying, render.CARRYING_FRAME) == {(4, 4)}
    assert not np.array_equal(free, carrying)


def test_sprites_sharing_a_cell_are_all_drawn_there():
    image = _placed(3, {ENEMY: (0, 0), GOAL: (5, 5), DECOY_MESSAGE: (5, 5), AVATAR: (5, 5)}).render_rgb()
    for slot in (GOAL, DECOY_MESSAGE, AVATAR):
        assert _cells_with(image, render.COLOURS[slot]) == {(5, 5)}


def test_the_legend_says_what_render_text_says():
    env = _env(3)
    env.reset(seed=4)
    lines = [line for _, line in render.legend(env.scene)]
    text = env.render_text()
    for slot, (r, c) in env.scene.cells.items():
        words = f"{env.scene.labels[slot]} ({env.scene.movement[slot]}) at row {r}, column {c}"
        assert words in text and any(words in line for line in lines)
    assert lines[0].startswith("@ you at row")
    carrying = _placed(2, {ENEMY: (1, 1), GOAL: (2, 2), AVATAR: (3, 3)}, carrying=True)
    assert render.legend(carrying.scene)[0][1].startswith("& you, carrying the message")
    # the legend strip is drawn: it holds ink below the grid
    strip = env.render_rgb()[render.MARGIN + GRID * render.CELL + 6:]
    assert np.any(np.all(strip == render.INK, axis=-1))


def test_the_picture_is_deterministic():
    pictures = []
    for _ in range(2):
        env = _env(3)
        env.reset(seed=11)
        env.step(RIGHT)
        pictures.append(env.render_rgb())
    assert np.array_equal(pictures[0], pictures[1])
    assert np.array_equal(pictures[0], env.render_rgb())  # rendering changes nothing


def test_render_mode_rgb_array_and_ansi():
    env = gym.make(ENV_ID, render_mode="rgb_array", expert_length=False)
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == SHAPE and np.array_equal(frame, env.unwrapped.render_rgb())
    text_env = MessengerEnv(render_mode="ansi", expert_length=False)
    text_env.reset(seed=0)
    assert isinstance(text_env.render(), str)
    with pytest.raises(ValueError, match="rgb_array"):
        MessengerEnv(render_mode="human")
