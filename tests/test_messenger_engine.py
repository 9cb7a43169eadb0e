"""Messenger's rules: movement, the edge rule, collisions, rewards, the reversed task, stage 1,
the state vector, the tables, and batch / single / seed reproducibility."""
import itertools

import numpy as np
import pytest

from envs.messenger import engine
from envs.messenger.engine import (
    AVATAR, CHASER, DECOY_GOAL, DECOY_MESSAGE, DOWN, ENEMY, FLEEING, GOAL, IMMOVABLE, LEFT,
    MESSAGE, RIGHT, STAY, UP, MessengerConfig, custom_state,
)
from envs.messenger.env import MessengerBatch, MessengerEnv

CFG = MessengerConfig(max_steps=None)
FAR = {ENEMY: (0, 0), MESSAGE: (0, 18), GOAL: (18, 0), DECOY_MESSAGE: (18, 18)}  # corners


def tick(state, action=STAY, config=CFG):
    return engine.step(config, state, np.array([action]))


def manhattan(state, slot):
    return int(np.abs(state.pos[0, slot] - state.pos[0, AVATAR]).sum())


# --- movement ---------------------------------------------------------------------------------

def test_chaser_closes_half_a_cell_every_tick():
    for seed in range(20):
        state = custom_state(CFG, {DECOY_GOAL: (2, 14), AVATAR: (12, 4)},
                             movement={DECOY_GOAL: CHASER}, seed=seed)
        for _ in range(10):
            before = manhattan(state, DECOY_GOAL)
            tick(state)
            assert manhattan(state, DECOY_GOAL) == before - 1


def test_chaser_choices_are_the_decreasing_moves_uniformly():
    """Off-axis a chaser has two distance-reducing moves; on-axis only one."""
    moves = []
    for seed in range(400):
        state = custom_state(CFG, {ENEMY: (6, 6), AVATAR: (10, 12)}, movement={ENEMY: CHASER},
                             seed=seed)
        tick(state)
        moves.append(tuple(state.pos[0, ENEMY] - (6, 6)))
    counts = {m: moves.count(m) for m in set(moves)}
    assert set(counts) == {(1, 0), (0, 1)}          # down or right, never up/left
    assert 150 < counts[(1, 0)] < 250                # a fair coin over 400 draws
    state = custom_state(CFG, {ENEMY: (6, 6), AVATAR: (6, 12)}, movement={ENEMY: CHASER})
    tick(state)
    assert tuple(state.pos[0, ENEMY]) == (6, 7)


def test_chaser_on_the_avatar_picks_any_move():
    moves = set()
    for seed in range(60):
        state = custom_state(CFG, {ENEMY: (8, 8), AVATAR: (8, 8)}, movement={ENEMY: CHASER},
                             seed=seed)
        engine._move_npcs(state, np.array([True]))
        moves.add(tuple(state.pos[0, ENEMY] - (8, 8)))
    assert moves == {(-1, 0), (1, 0), (0, -1), (0, 1)}


def test_fleer_opens_the_distance_away_from_edges():
    for seed in range(20):
        state = custom_state(CFG, {MESSAGE: (8, 8), AVATAR: (6, 6)}, movement={MESSAGE: FLEEING},
                             seed=seed)
        for _ in range(3):
            before = manhattan(state, MESSAGE)
            tick(state)
            assert manhattan(state, MESSAGE) == before + 1


def test_fleer_in_a_corner_can_be_stepped_back_by_the_edge():
    """Cornered at (18, 18) with the avatar up-left, both increasing moves leave the board."""
    for seed in range(10):
        state = custom_state(CFG, {MESSAGE: (18, 18), AVATAR: (4, 4)},
                             movement={MESSAGE: FLEEING}, seed=seed)
        tick(state)
        assert tuple(state.pos[0, MESSAGE]) == (18, 18)


def test_immovables_stay_and_avatar_moves_a_full_cell():
    state = custom_state(CFG, {GOAL: (4, 4), AVATAR: (10, 10)}, movement={GOAL: IMMOVABLE})
    for action, delta in ((UP, (-2, 0)), (DOWN, (2, 0)), (LEFT, (0, -2)), (RIGHT, (0, 2)),
                          (STAY, (0, 0))):
        before = state.pos[0, AVATAR].copy()
        tick(state, action)
        assert tuple(state.pos[0, AVATAR] - before) == delta
        assert tuple(state.pos[0, GOAL]) == (4, 4)


def test_avatar_bumping_the_edge_stays_put():
    state = custom_state(CFG, {**FAR, AVATAR: (0, 8)})
    tick(state, UP)
    assert tuple(state.pos[0, AVATAR]) == (0, 8)
    state = custom_state(CFG, {**FAR, AVATAR: (8, 18)})
    tick(state, RIGHT)
    assert tuple(state.pos[0, AVATAR]) == (8, 18)


def test_npcs_react_to_the_avatar_before_it_moves():
    """Chaser and avatar swap past each other: the chaser aims at the old avatar position."""
    state = custom_state(CFG, {DECOY_GOAL: (8, 3), AVATAR: (8, 8)}, movement={DECOY_GOAL: CHASER})
    tick(state, LEFT)
    assert tuple(state.pos[0, DECOY_GOAL]) == (8, 4)   # moved right, towards column 8
    assert tuple(state.pos[0, AVATAR]) == (8, 6)


# --- collisions and rewards -------------------------------------------------------------------

def test_overlap_is_strict_and_half_cells_reach_the_next_cell():
    # An NPC at half-column 7 is drawn in cell 3 but overlaps an avatar at half-column 8 (cell 4).
    state = custom_state(CFG, {ENEMY: (8, 7), AVATAR: (8, 8)})
    assert engine.overlaps(state)[0, ENEMY]
    assert engine.cells(state)[0, ENEMY, 1] == 3
    # Touching edges (2 half-cells apart) is not an overlap.
    state = custom_state(CFG, {ENEMY: (8, 6), AVATAR: (8, 8)})
    assert not engine.overlaps(state)[0, ENEMY]
    state = custom_state(CFG, {ENEMY: (7, 7), AVATAR: (8, 8)})
    assert engine.overlaps(state)[0, ENEMY]


def test_each_deadly_overlap_costs_one():
    # The avatar steps onto (8, 8): the enemy at (8, 6) only touches edges, the decoy overlaps.
    state = custom_state(CFG, {ENEMY: (8, 6), DECOY_MESSAGE: (7, 8), GOAL: (0, 0),
                               MESSAGE: (18, 18), AVATAR: (10, 8)})
    events = tick(state, UP)
    assert events.reward[0] == -1 and events.killer[0] == DECOY_MESSAGE
    state = custom_state(CFG, {ENEMY: (8, 7), DECOY_MESSAGE: (7, 8), GOAL: (0, 0),
                               MESSAGE: (18, 18), AVATAR: (10, 8)})
    events = tick(state, UP)
    assert events.reward[0] == -2 and events.died[0] and events.killer[0] == ENEMY
    assert state.done[0] and not state.won[0] and not state.present[0, AVATAR]


def test_goal_without_message_kills_once():
    state = custom_state(CFG, {GOAL: (6, 8), MESSAGE: (18, 18), AVATAR: (8, 8)})
    events = tick(state, UP)
    assert events.reward[0] == -1 and events.died[0] and events.killer[0] == GOAL
    # With a deadly overlap as well, the goal adds nothing (it is checked only if still alive).
    state = custom_state(CFG, {GOAL: (6, 8), ENEMY: (6, 9), MESSAGE: (18, 18), AVATAR: (8, 8)})
    assert tick(state, UP).reward[0] == -1


def test_pickup_then_delivery():
    state = custom_state(CFG, {MESSAGE: (6, 8), GOAL: (6, 12), ENEMY: (18, 0), AVATAR: (8, 8)})
    events = tick(state, UP)
    assert events.reward[0] == 0.5 and events.picked_up[0]
    assert state.carrying[0] and not state.present[0, MESSAGE] and not state.done[0]
    vector = engine.state_vectors(state, shuffle=True)[0].reshape(6, 3)
    assert vector[2].tolist() == [16, 3, 4]          # enemy, goal, then the avatar with id 16
    assert not vector[3:].any()                      # zero padding
    tick(state, RIGHT)
    events = tick(state, RIGHT)
    assert events.reward[0] == 1.0 and events.delivered[0]
    assert state.done[0] and state.won[0] and not state.present[0, GOAL]
    before = state.pos.copy()
    events = tick(state, LEFT)                       # after the end nothing happens
    assert events.reward[0] == 0 and not events.active[0] and (state.pos == before).all()


def test_reversed_task_swaps_the_rules():
    cfg = MessengerConfig(task_order="goal_first", max_steps=None)
    # Touching the message entity first kills.
    state = custom_state(cfg, {MESSAGE: (6, 8), GOAL: (0, 0), AVATAR: (8, 8)})
    events = tick(state, UP, cfg)
    assert events.died[0] and events.reward[0] == -1 and events.killer[0] == MESSAGE
    # Touching the goal entity first hands over the "message"; then the message entity wins.
    state = custom_state(cfg, {GOAL: (6, 8), MESSAGE: (6, 12), AVATAR: (8, 8)})
    events = tick(state, UP, cfg)
    assert events.picked_up[0] and events.reward[0] == 0.5
    assert state.carrying[0] and not state.present[0, GOAL]
    tick(state, RIGHT, cfg)
    events = tick(state, RIGHT, cfg)
    assert events.delivered[0] and events.reward[0] == 1.0 and state.won[0]
    # The same first move in the normal task kills.
    state = custom_state(CFG, {GOAL: (6, 8), MESSAGE: (6, 12), AVATAR: (8, 8)})
    assert tick(state, UP).died[0]


def test_stage_one_touches_end_the_game():
    cfg = MessengerConfig(stage=1, max_steps=None)
    layout = {MESSAGE: (6, 10), GOAL: (10, 6), ENEMY: (14, 10), AVATAR: (10, 10)}  # stage-1 slots
    state = custom_state(cfg, layout)
    assert tick(state, UP, cfg).reward[0] == 0
    events = tick(state, UP, cfg)  # the message, without carrying it: +1 and the game ends
    assert events.reward[0] == 1 and state.won[0] and state.done[0]
    state = custom_state(cfg, layout, carrying=True)
    tick(state, UP, cfg)
    events = tick(state, UP, cfg)  # the message again while carrying it: -1
    assert events.reward[0] == -1 and state.done[0] and not state.won[0]
    state = custom_state(cfg, layout, carrying=True)
    tick(state, LEFT, cfg)
    assert tick(state, LEFT, cfg).reward[0] == 1 and state.won[0]


# --- observations -----------------------------------------------------------------------------

def test_state_vector_lists_every_sprite_with_the_avatar_last():
    env = MessengerEnv(expert_length=False)
    orders = set()
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        for _ in range(4):
            triples = obs.reshape(6, 3)
            state = env.engine_state
            cells = engine.cells(state)[0]
            expected = {(int(state.entity[0, s]), *map(int, cells[s])) for s in range(5)}
            assert {tuple(map(int, t)) for t in triples[:5]} == expected
            assert tuple(triples[5]) == (15, *cells[AVATAR])
            orders.add(tuple(triples[:5, 0]))
            obs, *_ = env.step(STAY)
    assert len(orders) > 5  # the entity order is re-shuffled


def test_unshuffled_state_vector_follows_slot_order():
    env = MessengerEnv(shuffle_entities=False, expert_length=False)
    obs, _ = env.reset(seed=3)
    ids = obs.reshape(6, 3)[:, 0]
    assert ids.tolist() == [9, 7, 12, 7, 12, 15]     # ship, scientist, queen, decoys, avatar


def test_entity_grid_matches_the_state_vector():
    env = MessengerEnv(expert_length=False)
    obs, _ = env.reset(seed=11)
    grid = env.entity_grid()
    assert grid["entities"].shape == (10, 10, 5) and grid["avatar"].shape == (10, 10, 1)
    for channel, (i, r, c) in enumerate(obs.reshape(6, 3)[:5]):
        assert grid["entities"][int(r), int(c), channel] == i
    r, c = obs.reshape(6, 3)[5, 1:].astype(int)
    assert grid["avatar"][r, c, 0] == 15


# --- tables -----------------------------------------------------------------------------------

def test_games_table_structure():
    games = engine.GAMES
    assert len(games["train_mc"]) == 40 and len(games["train_sc"]) == 4
    assert len(games["val"]) == 32 and len(games["test"]) == 32
    assert engine.LTDT_GAME in games["train_mc"]
    roles = ("enemy", "message", "goal")
    seen = {(n, r) for g in games["train_mc"] + games["train_sc"] for n, r in zip(g, roles)}
    mc_entities = {n for g in games["train_mc"] for n in g}
    assert len(mc_entities) == 6
    assert all(sum((n, r) in seen for r in roles) == 2 for n in mc_entities)
    for split in ("val", "test"):
        assert all((n, r) not in seen for g in games[split] for n, r in zip(g, roles))
    assert not set(games["val"]) & set(games["test"])


def test_variants():
    stage3 = engine.VARIANTS[3]
    assert len(stage3) == 18
    for e, m, g, dm, dg in stage3.values():
        assert len({e, m, g}) == 3 and dm != m and dg != g and dm != dg
    ltdt = engine.VARIANT_PRESETS[(3, "ltdt")]
    assert [stage3[v] for v in ltdt] == [(FLEEING, IMMOVABLE, CHASER, FLEEING, IMMOVABLE),
                                         (IMMOVABLE, CHASER, FLEEING, IMMOVABLE, CHASER),
                                         (IMMOVABLE, FLEEING, CHASER, IMMOVABLE, FLEEING)]
    assert MessengerConfig().variants == ltdt
    assert MessengerConfig(variants=("dom_4_2",)).variants == ("ICF-IC",)
    assert len(MessengerConfig(stage=2, variants="new_dynamics").variants) == 27
    assert len(engine.LAYOUTS[3]) == 720 and len(engine.LAYOUTS[2]) == 24


@pytest.mark.parametrize("kwargs, field", [
    ({"stage": 4}, "stage"), ({"game": ("ship", "ship", "queen")}, "game"),
    ({"task_order": "backwards"}, "task_order"), ({"variants": ("XYZ",)}, "variants"),
    ({"reward_mode": "dense"}, "reward_mode"), ({"max_steps": 0}, "max_steps"),
])
def test_bad_config_names_the_field(kwargs, field):
    with pytest.raises(ValueError, match=field):
        MessengerConfig(**kwargs)


def test_bad_actions_are_refused():
    env = MessengerEnv(expert_length=False)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="Discrete"):
        env.step(7)


# --- reproducibility --------------------------------------------------------------------------

def _rollout(env, seed, actions):
    obs, info = env.reset(seed=seed)
    out = [obs]
    for a in actions:
        obs, r, term, trunc, info = env.step(int(a))
        out.append(np.append(obs, r))
        if term or trunc:
            break
    return out, info["task"]


def test_reset_seed_reproduces_the_episode():
    actions = np.random.default_rng(0).integers(5, size=50)
    a, task_a = _rollout(MessengerEnv(expert_length=False), 7, actions)
    b, task_b = _rollout(MessengerEnv(expert_length=False), 7, actions)
    c, _ = _rollout(MessengerEnv(expert_length=False), 8, actions)
    assert task_a == task_b
    assert len(a) == len(b) and all((x == y).all() for x, y in zip(a, b))
    assert len(a) != len(c) or any((x != y).any() for x, y in zip(a, c))


def test_batch_game_equals_single_game():
    seeds = [3, 14, 15, 92, 65]
    actions = np.random.default_rng(1).integers(5, size=(50, len(seeds)))
    batch = MessengerBatch(len(seeds), feedback=False)
    obs, _ = batch.reset(seeds)
    history = [[o] for o in obs]
    for t in range(50):
        alive = ~batch.ended
        obs, rewards, *_ = batch.step(actions[t])
        for i in np.flatnonzero(alive):
            history[i].append(np.append(obs[i], rewards[i]))
    for i, seed in enumerate(seeds):
        single, _ = _rollout(MessengerEnv(expert_length=False), seed, actions[:, i])
        assert len(single) == len(history[i])
        assert all((x == y).all() for x, y in zip(single, history[i]))


def test_every_layout_cell_is_distinct():
    for stage, layouts in engine.LAYOUTS.items():
        for layout in itertools.islice(layouts, 50):
            assert len(set(layout)) == len(layout)
