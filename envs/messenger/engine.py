"""Messenger's rules in NumPy: the world, one tick of dynamics, and the observations, for a batch.

A clean-room reimplementation of the Messenger game (Hanjie, Zhong, Narasimhan, ICML 2021) as the
LTDT paper uses it, written from a description of its rules, not from its code. The
original runs on the py-vgdl engine; we follow that engine's semantics as that description records them
(our tests check the random-policy and expert statistics against the engine's figures):

* Positions live on a half-cell lattice. A VGDL cell is 2 "pixels", the board is 20x20 pixels and
  every sprite is a 2x2 square, so a sprite's top-left corner is an integer 0..18 per axis. The
  avatar moves 2 units (one cell) per action; moving NPCs move 1 unit (half a cell) every tick.
* Chasers pick uniformly among the unit moves (up, left, down, right) that strictly decrease their
  Manhattan distance to the avatar's position before it moves (all four if none does); fleers
  among those that strictly increase it. A sprite whose new square leaves the board is put back.
* Two squares overlap iff |dx| < 2 and |dy| < 2 (touching edges does not count), so the avatar can
  hit an NPC drawn in the neighbouring cell while that NPC straddles two cells.
* Interactions resolve in the order enemy, decoy message, decoy goal (each deadly overlap -1), goal
  without the message (death, -1), message (pickup, +0.5), goal with the message (delivery, +1).

Everything is vectorised over a batch of ``B`` independent games, so the same code steps one
environment (``B = 1``) or the evaluator's hundreds. NPC randomness and the per-step shuffle of the
observation's entity order are counter-based hashes of (episode seed, tick), so game ``i`` of a
batch reset with seeds ``s`` plays exactly like a single game reset with ``s[i]``, and every
episode is reproducible from its seed (the original seeds only the layout, not the NPC moves).

Slots: every game has the same six sprite slots, in the engine's update order::

    0 enemy, 1 message, 2 goal, 3 decoy_message, 4 decoy_goal, 5 avatar

Stages 1 and 2 leave the decoy slots empty. Rows grow downwards (row 0 is the top).
"""
from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Sequence

import numpy as np

# ----------------------------------------------------------------------------------------------
# The world: ids, slots, actions, movement types
# ----------------------------------------------------------------------------------------------

GRID = 10  # cells per side
HALF_MAX = 2 * (GRID - 1)  # largest half-cell coordinate of a sprite's top-left corner (18)

# Entity ids, as the observation holds them (0 empty, 1 reserved, 14 wall, 15/16 the avatar).
ENTITY_IDS = {
    "airplane": 2, "mage": 3, "dog": 4, "bird": 5, "fish": 6, "scientist": 7,
    "thief": 8, "ship": 9, "ball": 10, "robot": 11, "queen": 12, "sword": 13,
}
ENTITY_NAMES = {v: k for k, v in ENTITY_IDS.items()}
AVATAR_NO_MESSAGE = 15
AVATAR_WITH_MESSAGE = 16

ENEMY, MESSAGE, GOAL, DECOY_MESSAGE, DECOY_GOAL, AVATAR = range(6)
NUM_NPC = 5
SLOT_NAMES = ("enemy", "message", "goal", "decoy_message", "decoy_goal", "avatar")
DEADLY_SLOTS = (ENEMY, DECOY_MESSAGE, DECOY_GOAL)  # touching these always kills

UP, DOWN, LEFT, RIGHT, STAY = range(5)
NUM_ACTIONS = 5
ACTION_NAMES = ("up", "down", "left", "right", "stay")
# Avatar displacement per action in half-cell units (row, col): one full cell.
AVATAR_DELTAS = np.array([[-2, 0], [2, 0], [0, -2], [0, 2], [0, 0]], dtype=np.int32)
# NPC candidate moves in the engine's order up, left, down, right: half a cell.
NPC_DELTAS = np.array([[-1, 0], [0, -1], [1, 0], [0, 1]], dtype=np.int32)

IMMOVABLE, CHASER, FLEEING = 0, 1, 2
MOVEMENT_NAMES = ("immovable", "chaser", "fleeing")

STATE_SIZE = 18  # six (id, row, col) triples; fewer entities are zero-padded at the end

# ----------------------------------------------------------------------------------------------
# Games (which entity plays which role) and dynamics variants (which movement each role has)
# ----------------------------------------------------------------------------------------------

# Our own games table, reproducing the structure of the original one (env_rules A.7): the
# multi-combination training games use six entities, each in exactly two of the three roles; the
# single-combination games are the two role cycles of two entity triples; every validation and
# test game uses three entity-role pairs never seen in training. The paper's fixed game
# (ship, scientist, queen) is one of the multi-combination games.
_MULTI_COMB_ROLES = {  # entity -> the two roles it plays in training
    "airplane": ("enemy", "message"), "scientist": ("enemy", "message"),
    "ship": ("enemy", "goal"), "thief": ("enemy", "goal"),
    "queen": ("message", "goal"), "robot": ("message", "goal"),
}


def _games_with_roles(enemies, messages, goals) -> tuple[tuple[str, str, str], ...]:
    return tuple(
        (e, m, g) for e in enemies for m in messages for g in goals if len({e, m, g}) == 3
    )


def _build_games() -> dict[str, tuple[tuple[str, str, str], ...]]:
    by_role = {r: sorted(n for n, rs in _MULTI_COMB_ROLES.items() if r in rs)
               for r in ("enemy", "message", "goal")}
    train_mc = _games_with_roles(by_role["enemy"], by_role["message"], by_role["goal"])  # 40
    train_sc = (("dog", "fish", "bird"), ("fish", "bird", "dog"),
                ("sword", "ball", "mage"), ("ball", "mage", "sword"))
    seen = {(name, role) for game in train_mc + train_sc
            for name, role in zip(game, ("enemy", "message", "goal"))}
    unseen = {r: sorted(n for n in ENTITY_IDS if (n, r) not in seen)
              for r in ("enemy", "message", "goal")}
    # 4 x 4 x 4 games of unseen pairs, split like a 3-d checkerboard so that every unseen pair
    # appears in validation and in test equally often.
    val, test = [], []
    for i, e in enumerate(unseen["enemy"]):
        for j, m in enumerate(unseen["message"]):
            for k, g in enumerate(unseen["goal"]):
                (val if (i + j + k) % 2 == 0 else test).append((e, m, g))
    return {"train_mc": train_mc, "train_sc": train_sc, "val": tuple(val), "test": tuple(test)}


GAMES = _build_games()
LTDT_GAME = ("ship", "scientist", "queen")  # the one game Teachable_RL trains and evaluates on
TRAIN_MC_PROBABILITY = 0.75  # the "train" split draws a multi-combination game with this chance


def _variant_name(types: Sequence[int]) -> str:
    letters = "".join("ICF"[t] for t in types)
    return letters if len(types) == 3 else f"{letters[:3]}-{letters[3:]}"


def _build_variants() -> dict[int, dict[str, tuple[int, ...]]]:
    perms = list(itertools.permutations((CHASER, FLEEING, IMMOVABLE)))
    stage3 = {}
    for e, m, g in perms:
        # Each decoy moves differently from its real counterpart, and the two decoys differ:
        # exactly three decoy assignments per permutation, 18 variants in all (env_rules A.7).
        for dm in (e, g):
            for dg in (e, m):
                if dm != dg:
                    stage3[_variant_name((e, m, g, dm, dg))] = (e, m, g, dm, dg)
    stage2 = {_variant_name(p): p for p in perms}
    stage2_new = {_variant_name(p): p for p in itertools.product((CHASER, FLEEING, IMMOVABLE),
                                                                 repeat=3)}
    return {1: {"III": (IMMOVABLE,) * 3}, 2: stage2 | stage2_new, 3: stage3}


# Variant names spell the movement types of (enemy, message, goal[, decoy_message, decoy_goal])
# with I(mmovable), C(haser), F(leeing): "FIC-FI" is a fleeing enemy, an immovable message, a
# chasing goal, a fleeing decoy message and an immovable decoy goal.
VARIANTS = _build_variants()
VARIANT_PRESETS = {
    # The three stage-3 variants Teachable_RL uses (its files dom_3_2, dom_4_2, dom_5_2).
    (3, "ltdt"): ("FIC-FI", "ICF-IC", "IFC-IF"),
    (3, "all"): tuple(VARIANTS[3]),
    (2, "train"): tuple(_variant_name(p) for p in itertools.permutations((CHASER, FLEEING,
                                                                           IMMOVABLE))),
    (2, "new_dynamics"): tuple(_variant_name(p) for p in itertools.product(
        (CHASER, FLEEING, IMMOVABLE), repeat=3)),
    (1, "all"): ("III",),
}
DEFAULT_VARIANTS = {1: "all", 2: "train", 3: "ltdt"}
VARIANT_ALIASES = {"dom_3_2": "FIC-FI", "dom_4_2": "ICF-IC", "dom_5_2": "IFC-IF"}

# Initial cells (row, col). Stage 3: the six sprites take the six slots in any of 720 orders;
# stage 2: enemy, message, goal and avatar take the four slots in any of 24 orders; stage 1: the
# avatar starts in the centre and the three NPCs take three of the four slots.
_STAGE3_CELLS = ((1, 2), (1, 8), (4, 5), (6, 1), (6, 9), (9, 5))
_STAGE2_CELLS = ((2, 2), (2, 7), (7, 2), (7, 7))
_STAGE1_CELLS = ((3, 5), (5, 3), (5, 7), (7, 5))
STAGE1_AVATAR_CELL = (5, 5)
LAYOUTS = {
    3: tuple(itertools.permutations(_STAGE3_CELLS)),          # order: E, M, G, N, H, X
    2: tuple(itertools.permutations(_STAGE2_CELLS)),          # order: E, M, G, X
    1: tuple(itertools.permutations(_STAGE1_CELLS, 3)),       # order: E, M, G
}

TASK_ORDERS = ("message_first", "goal_first")
REWARD_MODES = ("game", "sparse", "official")
MANUAL_STYLES = ("ltdt", "upstream")
GAME_SPLITS = ("train", "train_mc", "train_sc", "val", "test")

# ----------------------------------------------------------------------------------------------
# Configuration
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class MessengerConfig:
    """How the Messenger game is set up. The defaults are the paper's game (env_rules A.1).

    Attributes:
      stage: 1, 2 or 3. The paper uses stage 3 (five NPCs: enemy, message, goal and two decoys).
      game: a fixed (enemy, message, goal) entity triple, or ``None`` to draw one per episode
        from ``game_split``. Default: the paper's (ship, scientist, queen).
      game_split: where games are drawn from when ``game`` is None: ``train`` (a multi-combination
        game with p = 0.75, else a single-combination one), ``train_mc``, ``train_sc``, ``val``,
        ``test`` (the last two use entity-role pairs never seen in training).
      variants: the movement variants drawn from, uniformly: a preset name (stage 3: ``ltdt``,
        the paper's three, or ``all``, the 18; stage 2: ``train``, the 6 permutations, or
        ``new_dynamics``, all 27) or a tuple of variant names such as ``("FIC-FI",)``. ``None``
        picks the stage's default (``ltdt``, ``train``, ``all``).
      task_order: ``message_first`` (the RQ1 / RQ2-pretraining task) or ``goal_first`` (RQ2's
        unseen task: touch the goal entity first, which hands over the "message", then deliver it
        to the message entity; touching the message entity first kills). This changes the rules,
        not only the text.
      manual_style: stage 3 only. ``ltdt``: five described entities in a fixed order, as the
        paper's code builds it; ``upstream``: those five plus a distractor sentence, shuffled, as
        the original game builds it.
      manual_split: which part of our manual sentence bank to word the manual from (``train``,
        ``validation``, ``test``); ``None`` follows ``game_split`` (val -> validation, test ->
        test, else train).
      task_sentence: put the task-order sentence in front of the manual.
      max_steps: the episode cap (truncation); ``None`` for no cap. The paper evaluates with 50.
      shuffle_entities: re-shuffle the order of the entity triples in the state vector at every
        observation, as the original's channel shuffle does, so a slot's position tells nothing.
      reward_mode: ``game`` (the game's own rewards: +0.5 message, +1 delivery, -1 per deadly
        touch); ``sparse`` (1 on delivery only, the paper's wording); ``official`` (the official
        code's 100 x game reward + 5/d_target - 1/d_enemy shaping).
      message_probability: stage 1 only: the chance that the avatar starts with the message.
      unknown_probability: stage 2 only: the chance that a manual sentence leaves out movement.
    """

    stage: int = 3
    game: tuple[str, str, str] | None = LTDT_GAME
    game_split: str = "train"
    variants: str | tuple[str, ...] | None = None
    task_order: str = "message_first"
    manual_style: str = "ltdt"
    manual_split: str | None = None
    task_sentence: bool = True
    max_steps: int | None = 50
    shuffle_entities: bool = True
    reward_mode: str = "game"
    message_probability: float = 0.2
    unknown_probability: float = 0.15

    def __post_init__(self):
        def bad(field, value, fix):
            raise ValueError(f"MessengerConfig.{field}={value!r} is invalid: {fix}")

        if self.stage not in (1, 2, 3):
            bad("stage", self.stage, "use 1, 2 or 3")
        if self.game is not None:
            game = tuple(self.game)
            if len(game) != 3 or len(set(game)) != 3 or any(n not in ENTITY_IDS for n in game):
                bad("game", self.game, f"give three different entity names from {sorted(ENTITY_IDS)}")
            object.__setattr__(self, "game", game)
        if self.game_split not in GAME_SPLITS:
            bad("game_split", self.game_split, f"use one of {GAME_SPLITS}")
        if self.task_order not in TASK_ORDERS:
            bad("task_order", self.task_order, f"use one of {TASK_ORDERS}")
        if self.manual_style not in MANUAL_STYLES:
            bad("manual_style", self.manual_style, f"use one of {MANUAL_STYLES}")
        if self.manual_split not in (None, "train", "validation", "test"):
            bad("manual_split", self.manual_split, "use None, 'train', 'validation' or 'test'")
        if self.reward_mode not in REWARD_MODES:
            bad("reward_mode", self.reward_mode, f"use one of {REWARD_MODES}")
        if self.max_steps is not None and (not isinstance(self.max_steps, int) or self.max_steps < 1):
            bad("max_steps", self.max_steps, "use a positive int, or None for no cap")
        for field in ("message_probability", "unknown_probability"):
            if not 0.0 <= getattr(self, field) <= 1.0:
                bad(field, getattr(self, field), "use a probability in [0, 1]")
        object.__setattr__(self, "variants", self._resolve_variants())

    def _resolve_variants(self) -> tuple[str, ...]:
        spec = DEFAULT_VARIANTS[self.stage] if self.variants is None else self.variants
        if isinstance(spec, str):
            if (self.stage, spec) in VARIANT_PRESETS:
                return VARIANT_PRESETS[(self.stage, spec)]
            spec = (spec,)
        names = tuple(VARIANT_ALIASES.get(v, v) for v in spec)
        presets = sorted(p for s, p in VARIANT_PRESETS if s == self.stage)
        for name in names:
            if name not in VARIANTS[self.stage]:
                raise ValueError(
                    f"MessengerConfig.variants: {name!r} is not a stage-{self.stage} variant; use a "
                    f"preset {presets} or names like {list(VARIANTS[self.stage])[:3]}"
                )
        if not names:
            raise ValueError("MessengerConfig.variants is empty; give at least one variant")
        return names

    @property
    def num_npcs(self) -> int:
        return 5 if self.stage == 3 else 3

    @property
    def first_slot(self) -> int:
        """The NPC slot the avatar must touch first (it then carries the 'message')."""
        return MESSAGE if self.task_order == "message_first" else GOAL

    @property
    def second_slot(self) -> int:
        """The NPC slot the avatar must reach while carrying, to win."""
        return GOAL if self.task_order == "message_first" else MESSAGE

    @property
    def resolved_manual_split(self) -> str:
        if self.manual_split is not None:
            return self.manual_split
        if self.game is None and self.game_split in ("val", "test"):
            return {"val": "validation", "test": "test"}[self.game_split]
        return "train"


# ----------------------------------------------------------------------------------------------
# Counter-based randomness: uniform numbers as a hash of (key, tick, index)
# ----------------------------------------------------------------------------------------------

_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def _splitmix64(x: np.ndarray) -> np.ndarray:
    """The SplitMix64 finaliser, elementwise on uint64 arrays (wrap-around is intended)."""
    x = (x ^ (x >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
    x = (x ^ (x >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
    return x ^ (x >> np.uint64(31))


def hashed_uniform(key: np.ndarray, tick: np.ndarray, n: int) -> np.ndarray:
    """Uniform floats in [0, 1) that depend only on (key, tick, index).

    Args:
      key: [B] uint64 per-game stream keys.
      tick: [B] int tick counters.
      n: how many numbers per game and tick.
    Returns:
      [B, n] float64.
    """
    counter = tick.astype(np.uint64)[:, None] * np.uint64(n) + np.arange(1, n + 1, dtype=np.uint64)
    x = _splitmix64(key[:, None] + counter * _GOLDEN)
    return (x >> np.uint64(11)).astype(np.float64) * (1.0 / (1 << 53))


# ----------------------------------------------------------------------------------------------
# Episode set-up and the batched state
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class EpisodeSetup:
    """What a seed decides at reset, beyond positions: the game, the variant, the layout."""

    seed: int
    game: tuple[str, str, str]          # (enemy, message, goal) entity names
    variant: str                        # e.g. "FIC-FI"
    movement: tuple[int, ...]           # movement type per NPC slot (5 entries; unused are 0)
    layout: int                         # index into LAYOUTS[stage]
    starts_with_message: bool


@dataclasses.dataclass
class EngineState:
    """The full state of a batch of ``B`` games. Arrays are mutated in place by ``step``.

    Attributes:
      pos: [B, 6, 2] int32 half-cell (row, col) of each slot's top-left corner.
      present: [B, 6] bool: the sprite is on the board (a consumed message, a delivered goal, an
        unused decoy slot and a dead avatar are not).
      entity: [B, 5] int32 entity id of each NPC slot (0 where unused).
      movement: [B, 5] int32 movement type of each NPC slot.
      carrying: [B] bool: the avatar carries the message (its id is 16 rather than 15).
      done, won: [B] bool: the game has ended / has been won.
      tick: [B] int32 ticks played.
      npc_key, shuffle_key: [B] uint64 keys of the NPC-move and observation-shuffle streams.
    """

    pos: np.ndarray
    present: np.ndarray
    entity: np.ndarray
    movement: np.ndarray
    carrying: np.ndarray
    done: np.ndarray
    won: np.ndarray
    tick: np.ndarray
    npc_key: np.ndarray
    shuffle_key: np.ndarray

    @property
    def batch_size(self) -> int:
        return self.pos.shape[0]

    def copy(self) -> "EngineState":
        """A deep copy (for look-ahead: stepping it leaves this state untouched)."""
        return EngineState(**{f.name: getattr(self, f.name).copy()
                              for f in dataclasses.fields(self)})

    def take(self, index: int) -> "EngineState":
        """Game ``index`` as a batch of one (a copy)."""
        return EngineState(**{f.name: getattr(self, f.name)[index:index + 1].copy()
                              for f in dataclasses.fields(self)})


def draw_setup(config: MessengerConfig, seed: int) -> EpisodeSetup:
    """Everything a seed decides about an episode's set-up (game, variant, layout)."""
    if not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed={seed!r} is invalid: use a non-negative int")
    rng = np.random.default_rng([int(seed), 0])
    if config.game is not None:
        game = config.game
    else:
        split = config.game_split
        if split == "train":
            split = "train_mc" if rng.random() < TRAIN_MC_PROBABILITY else "train_sc"
        games = GAMES[split]
        game = games[int(rng.integers(len(games)))]
    variant = config.variants[int(rng.integers(len(config.variants)))]
    types = VARIANTS[config.stage][variant]
    movement = tuple(types) + (IMMOVABLE,) * (NUM_NPC - len(types))
    layout = int(rng.integers(len(LAYOUTS[config.stage])))
    starts_with_message = config.stage == 1 and bool(rng.random() < config.message_probability)
    return EpisodeSetup(int(seed), tuple(game), variant, movement, layout, starts_with_message)


def _stream_keys(seed: int) -> tuple[int, int]:
    keys = np.random.SeedSequence([int(seed), 1]).generate_state(2, dtype=np.uint64)
    return int(keys[0]), int(keys[1])


def initial_state(config: MessengerConfig, setups: Sequence[EpisodeSetup]) -> EngineState:
    """The engine state at the start of each episode, one game per setup."""
    B = len(setups)
    pos = np.zeros((B, 6, 2), np.int32)
    present = np.zeros((B, 6), bool)
    entity = np.zeros((B, NUM_NPC), np.int32)
    movement = np.zeros((B, NUM_NPC), np.int32)
    carrying = np.zeros(B, bool)
    npc_key = np.zeros(B, np.uint64)
    shuffle_key = np.zeros(B, np.uint64)
    layouts = LAYOUTS[config.stage]
    for b, setup in enumerate(setups):
        cells = layouts[setup.layout]
        if config.stage == 3:      # E, M, G, decoy M, decoy G, avatar
            slot_cells = dict(zip((ENEMY, MESSAGE, GOAL, DECOY_MESSAGE, DECOY_GOAL, AVATAR), cells))
        elif config.stage == 2:    # E, M, G, avatar
            slot_cells = dict(zip((ENEMY, MESSAGE, GOAL, AVATAR), cells))
        else:                      # E, M, G; the avatar starts in the centre
            slot_cells = dict(zip((ENEMY, MESSAGE, GOAL), cells)) | {AVATAR: STAGE1_AVATAR_CELL}
        for slot, cell in slot_cells.items():
            pos[b, slot] = 2 * np.asarray(cell)
            present[b, slot] = True
        e, m, g = (ENTITY_IDS[n] for n in setup.game)
        entity[b] = (e, m, g, m, g) if config.stage == 3 else (e, m, g, 0, 0)  # decoys share ids
        movement[b] = setup.movement
        carrying[b] = setup.starts_with_message
        npc_key[b], shuffle_key[b] = _stream_keys(setup.seed)
    return EngineState(pos, present, entity, movement, carrying, done=np.zeros(B, bool),
                       won=np.zeros(B, bool), tick=np.zeros(B, np.int32), npc_key=npc_key,
                       shuffle_key=shuffle_key)


def custom_state(config: MessengerConfig, positions: dict[int, tuple[int, int]],
                 movement: dict[int, int] | None = None,
                 game: tuple[str, str, str] | None = None, carrying: bool = False,
                 seed: int = 0) -> EngineState:
    """A one-game state with sprites where you put them (for tests and scripted scenarios).

    Args:
      positions: slot -> half-cell (row, col) of the sprite's top-left corner (0..18); slots left
        out are absent. Use ``2 * cell`` for a sprite sitting exactly on a cell.
      movement: NPC slot -> movement type id (default immovable).
      game: (enemy, message, goal) entity names (default: the config's game, else the paper's).
      carrying: the avatar starts with the message.
      seed: keys the NPC-move and shuffle streams.
    """
    game = game or config.game or LTDT_GAME
    state = initial_state(config, [EpisodeSetup(seed, game, "custom", (IMMOVABLE,) * NUM_NPC,
                                                0, carrying)])
    state.present[:] = False
    for slot, (row, col) in positions.items():
        if not (0 <= row <= HALF_MAX and 0 <= col <= HALF_MAX):
            raise ValueError(f"positions[{slot}]=({row}, {col}) is off the board; half-cell "
                             f"coordinates run 0..{HALF_MAX}")
        if slot >= config.num_npcs and slot != AVATAR:
            raise ValueError(f"slot {slot} ({SLOT_NAMES[slot]}) does not exist in stage "
                             f"{config.stage}")
        state.pos[0, slot] = (row, col)
        state.present[0, slot] = True
    for slot, kind in (movement or {}).items():
        state.movement[0, slot] = kind
    return state


# ----------------------------------------------------------------------------------------------
# One tick
# ----------------------------------------------------------------------------------------------


@dataclasses.dataclass
class TickEvents:
    """What happened in one tick, per game ([B] arrays).

    Attributes:
      reward: float64, the game's score change (+0.5 pickup, +1 delivery, -1 per deadly touch).
      died, picked_up, delivered: bool.
      killer: int32 NPC slot that killed the avatar (the first in resolution order), else -1.
      active: bool, the game was still running when the tick started.
    """

    reward: np.ndarray
    died: np.ndarray
    picked_up: np.ndarray
    delivered: np.ndarray
    killer: np.ndarray
    active: np.ndarray


def overlaps(state: EngineState) -> np.ndarray:
    """[B, 5] bool: the avatar's square overlaps each present NPC's square."""
    gap = np.abs(state.pos[:, :NUM_NPC] - state.pos[:, AVATAR:AVATAR + 1])   # [B, 5, 2]
    return (gap < 2).all(-1) & state.present[:, :NUM_NPC] & state.present[:, AVATAR:AVATAR + 1]


def _move_npcs(state: EngineState, active: np.ndarray) -> None:
    """Move every chasing and fleeing NPC half a cell (relative to the avatar before it moves)."""
    npc = state.pos[:, :NUM_NPC]                                           # [B, 5, 2]
    offset = npc - state.pos[:, AVATAR:AVATAR + 1]                         # [B, 5, 2]
    distance = np.abs(offset).sum(-1)[..., None]                           # [B, 5, 1]
    new_distance = np.abs(offset[:, :, None, :] + NPC_DELTAS).sum(-1)      # [B, 5, 4]
    allowed = np.where((state.movement == CHASER)[..., None], new_distance < distance,
                       new_distance > distance)
    allowed |= ~allowed.any(-1, keepdims=True)  # no move qualifies: all four are candidates
    # A uniform choice among the allowed moves: the allowed move with the largest uniform draw.
    draws = hashed_uniform(state.npc_key, state.tick, NUM_NPC * 4).reshape(-1, NUM_NPC, 4)
    moved = npc + NPC_DELTAS[np.where(allowed, draws, -1.0).argmax(-1)]     # [B, 5, 2]
    inside = ((moved >= 0) & (moved <= HALF_MAX)).all(-1)                  # edge rule: step back
    mobile = (state.movement != IMMOVABLE) & state.present[:, :NUM_NPC] & active[:, None]
    state.pos[:, :NUM_NPC] = np.where((mobile & inside)[..., None], moved, npc)


def step(config: MessengerConfig, state: EngineState, actions: np.ndarray,
         running: np.ndarray | None = None) -> TickEvents:
    """Advance every game one tick, in place. Games that have ended do not change.

    Args:
      config: the rules (stage and task order).
      state: the batch, mutated.
      actions: [B] ints in 0..4 (up, down, left, right, stay).
      running: optional [B] bool; games where it is False are frozen too (e.g. truncated ones).
    Returns:
      The tick's events per game.
    """
    actions = np.asarray(actions)
    B = state.batch_size
    if actions.shape != (B,):
        raise ValueError(f"actions has shape {actions.shape}; give one action per game, shape ({B},)")
    if not np.issubdtype(actions.dtype, np.integer) or actions.min() < 0 or actions.max() >= NUM_ACTIONS:
        raise ValueError(f"actions must be ints in 0..{NUM_ACTIONS - 1} (up, down, left, right, "
                         f"stay); got {actions.tolist()}")
    active = ~state.done if running is None else ~state.done & running

    # 1. NPCs in declaration order react to where the avatar was; then the avatar moves.
    _move_npcs(state, active)
    moved = state.pos[:, AVATAR] + AVATAR_DELTAS[actions]
    inside = ((moved >= 0) & (moved <= HALF_MAX)).all(-1) & active
    state.pos[:, AVATAR] = np.where(inside[:, None], moved, state.pos[:, AVATAR])

    # 2. Collisions.
    touch = overlaps(state) & active[:, None]                             # [B, 5]
    first, second = config.first_slot, config.second_slot
    reward = np.zeros(B)
    if config.stage == 1:
        killer = np.full(B, -1)
        # Stage 1 has no VGDL rules: every touch ends the game.
        died = touch[:, ENEMY] | (touch[:, first] & state.carrying) | (touch[:, second] & ~state.carrying)
        won = (touch[:, first] & ~state.carrying) | (touch[:, second] & state.carrying)
        reward = np.where(won, 1.0, 0.0) - died
        for slot in (ENEMY, first, second):
            killer = np.where(died & (killer < 0) & touch[:, slot], slot, killer)
        picked_up = np.zeros(B, bool)
        delivered = won
    else:
        # a-c: every deadly overlap costs -1 (the engine scores each one, so -2 is possible).
        deadly = touch[:, DEADLY_SLOTS]                                   # [B, 3]
        reward -= deadly.sum(-1)
        died = deadly.any(-1)
        killer = np.where(died, np.asarray(DEADLY_SLOTS)[deadly.argmax(-1)], -1)  # the first
        # d: reaching the second target without the message kills.
        early = ~died & ~state.carrying & touch[:, second]
        reward -= early
        killer = np.where(early, second, killer)
        died |= early
        # e: pickup; f: delivery.
        picked_up = ~died & ~state.carrying & touch[:, first]
        reward += 0.5 * picked_up
        state.carrying |= picked_up
        state.present[:, first] &= ~picked_up
        delivered = ~died & state.carrying & touch[:, second]
        reward += 1.0 * delivered
        won = delivered
    state.present[:, second] &= ~(delivered & (config.stage != 1))
    state.present[:, AVATAR] &= ~died

    # 3. Termination: death first, then the win.
    state.won |= won & ~died
    state.done |= died | won
    state.tick += active
    return TickEvents(reward, died, picked_up, delivered, killer, active)


# ----------------------------------------------------------------------------------------------
# Observations
# ----------------------------------------------------------------------------------------------


def cells(state: EngineState) -> np.ndarray:
    """[B, 6, 2] int32 observed cell (row, col) of every slot: the floored half-cell position."""
    return state.pos // 2


def entity_order(state: EngineState, shuffle: bool) -> np.ndarray:
    """[B, 5] the NPC slots in the order the observation lists them (a fresh shuffle each tick)."""
    B = state.batch_size
    if not shuffle:
        return np.broadcast_to(np.arange(NUM_NPC), (B, NUM_NPC)).copy()
    return np.argsort(hashed_uniform(state.shuffle_key, state.tick, NUM_NPC), axis=-1)


def state_vectors(state: EngineState, shuffle: bool) -> np.ndarray:
    """The model's state vector: an (id, row, col) triple per entity on the board.

    The five NPC channels are scanned in ``entity_order`` and the avatar channel last, as the
    official code scans the shuffled entity grid; triples of absent sprites are dropped and the
    vector is zero-padded at the end (after the pickup, 5 triples and 3 zeros).

    Returns:
      [B, 18] float32.
    """
    B = state.batch_size
    slot = np.empty((B, 6), np.intp)                                       # scan order of slots
    slot[:, :NUM_NPC] = entity_order(state, shuffle)
    slot[:, NUM_NPC] = AVATAR
    rows = np.arange(B)[:, None]
    triples = np.empty((B, 6, 3), np.float32)
    triples[:, :NUM_NPC, 0] = state.entity[rows, slot[:, :NUM_NPC]]
    triples[:, NUM_NPC, 0] = np.where(state.carrying, AVATAR_WITH_MESSAGE, AVATAR_NO_MESSAGE)
    triples[:, :, 1:] = state.pos[rows, slot] // 2
    present = state.present[rows, slot]                                    # [B, 6]
    front = np.argsort(~present, axis=1, kind="stable")                   # present ones first
    triples *= present[..., None]
    return triples[rows, front].reshape(B, STATE_SIZE)


def entity_grids(state: EngineState, shuffle: bool) -> dict[str, np.ndarray]:
    """The original game's observation: one id channel per NPC (shuffled) and an avatar channel.

    Returns:
      ``entities``: [B, 10, 10, 5] float32 (stages 1-2 leave the decoy channels empty);
      ``avatar``: [B, 10, 10, 1] float32 (15 or 16 at the avatar's cell, zeros once it is dead).
    """
    B = state.batch_size
    order = entity_order(state, shuffle)
    cell = cells(state)
    entities = np.zeros((B, GRID, GRID, NUM_NPC), np.float32)
    avatar = np.zeros((B, GRID, GRID, 1), np.float32)
    for b in range(B):
        for channel, slot in enumerate(order[b]):
            if state.present[b, slot]:
                entities[b, cell[b, slot, 0], cell[b, slot, 1], channel] = state.entity[b, slot]
        if state.present[b, AVATAR]:
            avatar[b, cell[b, AVATAR, 0], cell[b, AVATAR, 1], 0] = (
                AVATAR_WITH_MESSAGE if state.carrying[b] else AVATAR_NO_MESSAGE)
    return {"entities": entities, "avatar": avatar}


# ----------------------------------------------------------------------------------------------
# The true state of one game in cells, with the roles the task gives each sprite
# ----------------------------------------------------------------------------------------------

COMPASS = ("right", "up-right", "up", "up-left", "left", "down-left", "down", "down-right")


def compass(origin: tuple[int, int], target: tuple[int, int]) -> str:
    """The 8-way direction from cell ``origin`` to cell ``target`` (45-degree sectors centred on
    the axes, "up" towards row 0), or ``"overlap"`` for the same cell."""
    d_col, d_up = target[1] - origin[1], origin[0] - target[0]
    if d_col == 0 and d_up == 0:
        return "overlap"
    angle = math.degrees(math.atan2(d_up, d_col))
    return COMPASS[int(math.floor((angle + 22.5) / 45.0)) % 8]


def manhattan(a: tuple[int, int], b: tuple[int, int]) -> int:
    return abs(a[0] - b[0]) + abs(a[1] - b[1])


@dataclasses.dataclass(frozen=True)
class Scene:
    """One game's true state in cells, as the expert and the feedback rules see it (A.11).

    Attributes:
      avatar: the avatar's cell (row, col), or ``None`` once it is dead.
      carrying: the avatar holds the message (in the reversed task: has visited the goal).
      cells: present NPC slot -> cell (row, col).
      labels: NPC slot -> words, e.g. "enemy ship", "message scientist", "goal queen"; a decoy is
        "enemy <its entity>", which tells it from the real message or goal.
      movement: NPC slot -> movement name.
      target: the slot to reach next (the first target, then the second), ``None`` once won.
      dangers: the present slots that kill on touch now: the enemy, the decoys, and the second
        target while the avatar does not carry the message.
    """

    avatar: tuple[int, int] | None
    carrying: bool
    cells: dict[int, tuple[int, int]]
    labels: dict[int, str]
    movement: dict[int, str]
    target: int | None
    dangers: tuple[int, ...]

    def nearest_danger(self, within: int | None = None) -> int | None:
        """The danger slot nearest the avatar (Manhattan; ties go to the earlier slot), if any is
        within ``within`` cells."""
        if self.avatar is None or not self.dangers:
            return None
        distance, slot = min((manhattan(self.avatar, self.cells[s]), s) for s in self.dangers)
        return slot if within is None or distance <= within else None


# The letter of each entity in the text and the picture renderings (the avatar is @, or & carrying).
SYMBOLS = {ENEMY: "E", MESSAGE: "M", GOAL: "G", DECOY_MESSAGE: "m", DECOY_GOAL: "g"}


def describe(scene: "Scene", slot: int) -> str:
    """One entity in words, as both renderings' legends give it: "E enemy ship (immovable) at row r, column c"."""
    r, c = scene.cells[slot]
    return f"{SYMBOLS[slot]} {scene.labels[slot]} ({scene.movement[slot]}) at row {r}, column {c}"


def scene(config: MessengerConfig, state: EngineState, index: int = 0) -> Scene:
    """The ``Scene`` of game ``index`` of a batch."""
    cell = state.pos[index] // 2
    present = state.present[index]
    names = [ENTITY_NAMES.get(int(i), "") for i in state.entity[index]]
    labels = {ENEMY: f"enemy {names[ENEMY]}", MESSAGE: f"message {names[MESSAGE]}",
              GOAL: f"goal {names[GOAL]}"}
    if config.stage == 3:
        labels |= {DECOY_MESSAGE: f"enemy {names[MESSAGE]}", DECOY_GOAL: f"enemy {names[GOAL]}"}
    npc_slots = range(config.num_npcs)
    carrying = bool(state.carrying[index])
    first, second = config.first_slot, config.second_slot
    target = first if present[first] and not carrying else (second if present[second] else None)
    dangers = [s for s in (ENEMY, DECOY_MESSAGE, DECOY_GOAL) if s < config.num_npcs and present[s]]
    if not carrying and present[second]:
        dangers.append(second)
    if config.stage == 1 and carrying and present[first]:
        dangers.append(first)  # stage 1: touching the message again while carrying it kills
    return Scene(
        avatar=(int(cell[AVATAR, 0]), int(cell[AVATAR, 1])) if present[AVATAR] else None,
        carrying=carrying,
        cells={s: (int(cell[s, 0]), int(cell[s, 1])) for s in npc_slots if present[s]},
        labels=labels,
        movement={s: MOVEMENT_NAMES[int(state.movement[index, s])] for s in npc_slots},
        target=None if state.won[index] else target,
        dangers=tuple(sorted(dangers)),
    )
