"""Messenger's language: the paraphrase pool, the hindsight/foresight rules on hand-made scenes,
the disturbed-feedback rule, realisation through ``envs.pools``, and the manual bank."""
import string

import numpy as np
import pytest

from envs.base import Feedback
from envs.pools import SETTINGS, load_pool, realise
from envs.messenger import SPEC, engine
from envs.messenger.engine import (
    AVATAR, DECOY_GOAL, DOWN, ENEMY, GOAL, LEFT, MESSAGE, RIGHT, STAY, UP, MessengerConfig,
    custom_state,
)
from envs.messenger.env import MessengerEnv
from envs.messenger.expert import expert_action
from envs.messenger.feedback import (
    FORESIGHT_KEYS, HINDSIGHT_KEYS, MOVE_WORDS, TEMPLATE_SLOTS, disturb, foresight, hindsight,
)
from envs.messenger.manual import ENTITY_WORDS, MOVEMENTS, ROLES, SENTENCES, build_manual, describe

CFG = MessengerConfig()
POOL = load_pool(SPEC.pool_path)


def scene_of(positions, carrying=False, config=CFG):
    """A Scene from cell positions (row, col)."""
    state = custom_state(config, {s: (2 * r, 2 * c) for s, (r, c) in positions.items()},
                         carrying=carrying)
    return engine.scene(config, state)


# --- the pool ---------------------------------------------------------------------------------

def test_pool_is_valid_and_large_enough():
    hind, fore = POOL.keys("hindsight"), POOL.keys("foresight")
    assert len(hind) >= 4 and len(fore) >= 4
    assert set(hind) == set(HINDSIGHT_KEYS) and set(fore) == set(FORESIGHT_KEYS)
    for key, template in POOL.templates.items():
        assert len(template.paraphrases) >= 80, key
        assert template.slots == TEMPLATE_SLOTS[key]
        assert template.template not in template.paraphrases
        assert all(len(template.part(s)) >= 8 for s in ("train", "validation", "test"))


def test_pool_paraphrases_are_varied():
    for key, template in POOL.templates.items():
        starts = {p.split()[0].strip(",!:;") for p in template.paraphrases}
        lengths = [len(p.split()) for p in template.paraphrases]
        assert len(starts) >= 12, key                  # not one sentence frame reworded
        assert min(lengths) <= 7 and max(lengths) >= 20, key   # short and long
    assert any("?" in p for t in POOL.templates.values() for p in t.paraphrases)


# --- foresight --------------------------------------------------------------------------------

def test_foresight_direct_without_and_with_an_enemy():
    scene = scene_of({MESSAGE: (1, 4), GOAL: (9, 9), ENEMY: (9, 0), AVATAR: (5, 4)})
    assert foresight(scene, expert_action(scene)) == Feedback(
        "foresight_approach", {"direction": "up", "target": "message scientist"})
    scene = scene_of({MESSAGE: (1, 4), GOAL: (9, 9), ENEMY: (5, 6), AVATAR: (5, 4)})
    assert foresight(scene, expert_action(scene)) == Feedback(
        "foresight_approach_wary",
        {"direction": "up", "target": "message scientist", "enemy": "enemy ship"})


def test_foresight_dodge_names_the_nearest_enemy():
    # The message is straight up but the enemy sits right above: the expert side-steps.
    scene = scene_of({MESSAGE: (0, 4), GOAL: (9, 9), ENEMY: (3, 4), DECOY_GOAL: (9, 0),
                      AVATAR: (5, 4)})
    action = expert_action(scene)
    assert action in (LEFT, RIGHT)
    assert foresight(scene, action) == Feedback(
        "foresight_dodge", {"direction": MOVE_WORDS[action], "enemy": "enemy ship"})


def test_foresight_targets_the_goal_once_carrying():
    scene = scene_of({GOAL: (5, 9), ENEMY: (0, 0), AVATAR: (5, 4)}, carrying=True)
    assert foresight(scene, expert_action(scene)) == Feedback(
        "foresight_approach", {"direction": "right", "target": "goal queen"})


# --- hindsight --------------------------------------------------------------------------------

def test_hindsight_rules():
    clear = scene_of({MESSAGE: (1, 4), GOAL: (9, 9), ENEMY: (9, 0), AVATAR: (5, 4)})
    assert hindsight(clear, UP, UP).key == "hindsight_closer"
    assert hindsight(clear, DOWN, UP) == Feedback(
        "hindsight_farther", {"direction": "down", "target": "message scientist"})
    assert hindsight(clear, STAY, UP).slots["direction"] == "nowhere"
    # Towards the target but not the expert's move: still praised for the target.
    diagonal = scene_of({MESSAGE: (1, 1), GOAL: (9, 9), ENEMY: (9, 0), AVATAR: (5, 5)})
    assert hindsight(diagonal, LEFT, UP).key == "hindsight_closer"
    # An enemy within 2 cells, moved towards: the enemy criticism outranks the target praise.
    near = scene_of({MESSAGE: (1, 3), GOAL: (9, 9), ENEMY: (4, 4), AVATAR: (5, 5)})
    assert hindsight(near, UP, LEFT) == Feedback(
        "hindsight_exposed", {"direction": "up", "enemy": "enemy ship"})
    # An enemy 3 cells away, moved towards, target praise would apply: the target comes first
    # only if bad; here it is good, so the (weaker) enemy criticism is given.
    far = scene_of({MESSAGE: (1, 5), GOAL: (9, 9), ENEMY: (3, 4), AVATAR: (5, 5)})
    assert hindsight(far, UP, RIGHT).key == "hindsight_exposed"
    # Same as the expert on a dodge: credited for evading the enemy.
    dodge = scene_of({MESSAGE: (0, 4), GOAL: (9, 9), ENEMY: (3, 4), AVATAR: (5, 4)})
    assert hindsight(dodge, LEFT, LEFT) == Feedback(
        "hindsight_evaded", {"direction": "left", "enemy": "enemy ship"})
    # Same as the expert, off the target direction, no enemy near: a good detour.
    detour = scene_of({MESSAGE: (0, 4), GOAL: (9, 9), ENEMY: (9, 0), AVATAR: (5, 4)})
    assert hindsight(detour, RIGHT, RIGHT).key == "hindsight_good_detour"
    # Death names what killed the avatar.
    assert hindsight(clear, RIGHT, UP, killer=GOAL) == Feedback(
        "hindsight_died", {"direction": "right", "enemy": "goal queen"})


def test_env_hindsight_compares_with_the_previous_expert_action():
    env = MessengerEnv(expert_length=False)
    _, info = env.set_state(custom_state(env.config, {MESSAGE: (2, 8), GOAL: (18, 18),
                                                      ENEMY: (18, 0), AVATAR: (10, 8)}))
    assert info["hindsight"] is None and info["foresight"].key == "foresight_approach"
    _, _, _, _, info = env.step(DOWN)
    assert info["hindsight"] == Feedback("hindsight_farther",
                                         {"direction": "down", "target": "message scientist"})
    _, _, _, _, info = env.step(UP)
    assert info["hindsight"].key == "hindsight_closer"
    # Bumping the edge is read from the displacement: "nowhere".
    _, info = env.set_state(custom_state(env.config, {MESSAGE: (2, 8), GOAL: (18, 18),
                                                      ENEMY: (18, 0), AVATAR: (10, 18)}))
    _, _, _, _, info = env.step(RIGHT)
    assert info["hindsight"].slots["direction"] == "nowhere"


def test_env_death_hindsight():
    env = MessengerEnv(expert_length=False)
    env.set_state(custom_state(env.config, {MESSAGE: (2, 8), GOAL: (18, 18), ENEMY: (8, 10),
                                            AVATAR: (8, 8)}))
    _, reward, terminated, _, info = env.step(RIGHT)
    assert terminated and reward == -1
    assert info["hindsight"] == Feedback("hindsight_died",
                                         {"direction": "right", "enemy": "enemy ship"})
    assert info["foresight"] is None


# --- disturbance ------------------------------------------------------------------------------

def test_disturb_gives_wrong_but_valid_feedback():
    rng = np.random.default_rng(0)
    right = Feedback("foresight_approach", {"direction": "up", "target": "goal queen"})
    for _ in range(50):
        wrong = disturb(right, rng)
        assert wrong.key == right.key and wrong.slots["target"] == "goal queen"
        assert wrong.slots["direction"] in MOVE_WORDS and wrong.slots["direction"] != "up"
        POOL.template_text(wrong)
    praise = Feedback("hindsight_closer", {"direction": "left", "target": "message scientist"})
    outcomes = {disturb(praise, rng).key for _ in range(50)}
    assert outcomes == {"hindsight_closer", "hindsight_farther"}
    flipped = [d for d in (disturb(praise, rng) for _ in range(50)) if d.key != praise.key]
    assert all(d.slots == praise.slots for d in flipped)
    same = [d for d in (disturb(praise, rng) for _ in range(50)) if d.key == praise.key]
    assert all(d.slots["direction"] != "left" for d in same)
    assert disturb(None, rng) is None
    with pytest.raises(ValueError, match="unknown Messenger feedback key"):
        disturb(Feedback("nonsense", {}), rng)


def test_every_disturbed_key_is_in_the_pool():
    rng = np.random.default_rng(1)
    for key, slots in TEMPLATE_SLOTS.items():
        feedback = Feedback(key, {s: ("up" if s == "direction" else "enemy ship") for s in slots})
        for _ in range(10):
            POOL.sample_text(disturb(feedback, rng), rng, split="test")


# --- realisation ------------------------------------------------------------------------------

def test_realise_an_episode_in_every_setting():
    env = SPEC.make_env(expert_length=False, summary=False)
    policy = SPEC.make_behaviour()
    rng = np.random.default_rng(3)
    obs, info = env.reset(seed=2)
    policy.reset(rng)
    steps = [(info["hindsight"], info["foresight"])]
    while True:
        obs, _, terminated, truncated, info = env.step(policy.act(env, info, rng))
        steps.append((info["hindsight"], info["foresight"]))
        if terminated or truncated:
            break
    for setting in SETTINGS:
        for split in ("train", "test"):
            for hind, fore in steps:
                h, f = realise(POOL, hind, fore, setting, rng, split)
                assert all(ch not in h + f for ch in "{}")
                if setting != "none" and "h" in setting.split("_")[1] and hind is not None:
                    assert h
                if setting == "template_f" and fore is not None:
                    assert f == POOL.template_text(fore)


# --- the manual -------------------------------------------------------------------------------

def test_manual_bank():
    for role in ROLES:
        for movement in MOVEMENTS:
            patterns = SENTENCES[(role, movement)]
            assert len(patterns) == 10 and len(set(patterns)) == 10
            for p in patterns:
                assert {f for _, f, _, _ in string.Formatter().parse(p) if f} == {"entity"}
    rng = np.random.default_rng(0)
    sentence = describe("ship", "enemy", "chaser", rng)
    assert any(w in sentence for w in ENTITY_WORDS["ship"])
    with pytest.raises(ValueError, match="role"):
        describe("ship", "friend", "chaser", rng)
    with pytest.raises(ValueError, match="entity"):
        describe("spaceship", "enemy", "chaser", rng)


def test_manual_splits_use_different_wordings():
    def sentences(split):
        out = set()
        for seed in range(200):
            out |= set(build_manual(3, "ltdt", ("ship", "scientist", "queen"), (0, 1, 2, 0, 1),
                                    "message_first", np.random.default_rng(seed), split)
                       .split(". "))
        return out
    assert not sentences("train") & sentences("test") - {"Pick up the message first, then "
                                                          "bring it to the goal"}
