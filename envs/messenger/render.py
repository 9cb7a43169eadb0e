"""Messenger as a picture: the 10x10 grid in coloured cells with a legend strip below it.

``render_scene(scene)`` draws a ``Scene`` (``envs.messenger.engine.scene``) as an [H, W, 3] uint8
image with NumPy and Pillow (no JAX): each NPC is a disc of its role's colour with the letter
``render_text`` uses (E enemy, M message, G goal, m/g the stage-3 decoys), the avatar a cream
square with ``@`` (ink-framed; gold-framed with ``&`` once it carries the message), several
sprites in one cell share it in smaller pieces, and the legend lists each sprite's entity, role, movement and
cell in words. The picture depends on the scene only, so it is deterministic.
"""
from __future__ import annotations

import functools
import math

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from envs.messenger import engine
from envs.messenger.engine import AVATAR, DECOY_GOAL, DECOY_MESSAGE, ENEMY, GOAL, GRID, MESSAGE

CELL = 32          # pixels per grid cell
MARGIN = 16        # the row and column numbers left of and above the grid
LINE = 16          # pixels per legend line
LEGEND_LINES = 7   # you, up to five NPCs, the overlap note: the picture's size never changes
WIDTH = MARGIN + GRID * CELL
HEIGHT = MARGIN + GRID * CELL + 6 + LEGEND_LINES * LINE + 4

BACKGROUND = (250, 250, 246)
FLOOR = ((226, 232, 222), (212, 220, 206))  # a checkerboard, so rows and columns are easy to count
GRID_LINE = (180, 188, 176)
INK = (30, 30, 30)
# Each sprite's fill colour and letter. No other pixel of the grid has exactly these colours (the
# white letters on the discs blend only towards white), so tests can find a sprite by its colour.
COLOURS = {ENEMY: (214, 39, 40), MESSAGE: (31, 119, 220), GOAL: (44, 160, 44),
           DECOY_MESSAGE: (148, 103, 189), DECOY_GOAL: (140, 86, 75), AVATAR: (255, 246, 200)}
CARRYING_FRAME = (255, 176, 0)  # the avatar's frame once it carries the message
LETTERS = engine.SYMBOLS


@functools.cache
def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    return ImageFont.load_default(size=size)  # Pillow's bundled font: the same on every machine


def cell_box(row: int, col: int) -> tuple[int, int, int, int]:
    """The pixel box (top, left, bottom, right; bottom and right exclusive) of a grid cell."""
    top, left = MARGIN + row * CELL, MARGIN + col * CELL
    return top, left, top + CELL, left + CELL


def _letter(slot: int, carrying: bool) -> str:
    return ("&" if carrying else "@") if slot == AVATAR else LETTERS[slot]


def _draw_sprite(draw: ImageDraw.ImageDraw, slot: int, box: tuple[int, int, int, int],
                 carrying: bool) -> None:
    left, top, right, bottom = box
    size = right - left
    pad = max(2, size // 10)
    inner = (left + pad, top + pad, right - pad, bottom - pad)
    if slot == AVATAR:
        if carrying:
            draw.rectangle(inner, fill=CARRYING_FRAME)
            frame = max(2, size // 8)
            draw.rectangle((inner[0] + frame, inner[1] + frame, inner[2] - frame, inner[3] - frame),
                           fill=COLOURS[AVATAR])
        else:
            draw.rectangle(inner, fill=COLOURS[AVATAR], outline=INK, width=2)
        ink = INK
    else:
        draw.ellipse(inner, fill=COLOURS[slot])
        ink = (255, 255, 255)
    font = _font(max(8, int(size * 0.55)))
    draw.text(((left + right) / 2, (top + bottom) / 2), _letter(slot, carrying), fill=ink,
              font=font, anchor="mm")


def legend(scene: engine.Scene) -> list[tuple[int | None, str]]:
    """The legend: (the slot whose swatch starts the line, or None; the line in words), the
    same things ``render_text`` lists under its grid."""
    if scene.avatar is None:
        lines: list[tuple[int | None, str]] = [(None, "you: out of the game")]
    else:
        carrying = ", carrying the message" if scene.carrying else ""
        lines = [(AVATAR, f"{_letter(AVATAR, scene.carrying)} you{carrying} at row "
                          f"{scene.avatar[0]}, column {scene.avatar[1]}")]
    lines += [(slot, engine.describe(scene, slot)) for slot in sorted(scene.cells)]
    return lines


def render_scene(scene: engine.Scene) -> np.ndarray:
    """The scene as a [HEIGHT, WIDTH, 3] uint8 picture: grid, sprites and legend."""
    image = Image.new("RGB", (WIDTH, HEIGHT), BACKGROUND)
    draw = ImageDraw.Draw(image)
    small = _font(10)
    for i in range(GRID):  # row numbers on the left, column numbers on top
        centre = MARGIN + i * CELL + CELL / 2
        draw.text((MARGIN / 2, centre), str(i), fill=INK, font=small, anchor="mm")
        draw.text((centre, MARGIN / 2), str(i), fill=INK, font=small, anchor="mm")
    for r in range(GRID):
        for c in range(GRID):
            top, left, bottom, right = cell_box(r, c)
            draw.rectangle((left, top, right - 1, bottom - 1), fill=FLOOR[(r + c) % 2],
                           outline=GRID_LINE)

    occupants: dict[tuple[int, int], list[int]] = {}
    for slot, cell in sorted(scene.cells.items()):
        occupants.setdefault(cell, []).append(slot)
    if scene.avatar is not None:
        occupants.setdefault(scene.avatar, []).append(AVATAR)
    shared = False
    for (r, c), slots in sorted(occupants.items()):
        top, left, _, _ = cell_box(r, c)
        across = math.ceil(math.sqrt(len(slots)))  # k sprites share the cell in a near-square tiling
        size = CELL // across
        shared |= len(slots) > 1
        for i, slot in enumerate(slots):
            x, y = left + (i % across) * size, top + (i // across) * size
            _draw_sprite(draw, slot, (x + 1, y + 1, x + size, y + size), scene.carrying)

    font = _font(12)
    y = MARGIN + GRID * CELL + 6
    lines = legend(scene)
    if shared:
        lines.append((None, "small pieces: several sprites in one cell"))
    for slot, line in lines[:LEGEND_LINES]:
        if slot is not None:
            _draw_sprite(draw, slot, (4, y, 4 + LINE, y + LINE), scene.carrying)
        draw.text((4 + LINE + 6, y + LINE / 2), line, fill=INK, font=font, anchor="lm")
        y += LINE
    return np.asarray(image, dtype=np.uint8)
