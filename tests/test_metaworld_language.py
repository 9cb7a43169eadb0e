"""MetaWorld language: the pool file, every hindsight and foresight rule, and the
disturbed-feedback rule."""
import itertools

import numpy as np
import pytest

from envs.base import Feedback
from envs.pools import load_pool, realise
from envs.metaworld import SPEC
from envs.metaworld import feedback as F
from envs.metaworld import tasks as T

ASSEMBLY, HAMMER = T.TASKS["assembly"], T.TASKS["hammer"]
ALL_ACTIONS = [np.array(a) for a in itertools.product(range(T.N_POSITION_IDS), range(T.N_GRIPPER_LEVELS))]


@pytest.fixture(scope="module")
def pool():
    return load_pool(SPEC.pool_path)


def every_feedback():
    """Every Feedback the rules can produce, for both tasks."""
    out = set()
    for task in (ASSEMBLY, HAMMER):
        for taken, expert in itertools.product(ALL_ACTIONS, ALL_ACTIONS):
            out.add(F.hindsight(task, taken, expert))
        for expert in ALL_ACTIONS:
            out.add(F.foresight(task, expert))
    return out


def test_pool_templates_sizes_and_split(pool):
    assert set(pool.keys("hindsight")) == set(F.HINDSIGHT_KEYS)
    assert set(pool.keys("foresight")) == set(F.FORESIGHT_KEYS)
    for key, template in pool.templates.items():
        assert template.slots == set(F.TEMPLATE_SLOTS[key]), key
        assert len(template.paraphrases) >= 180, key
        train, val, test = (template.part(s) for s in ("train", "validation", "test"))
        n = len(template.paraphrases)
        assert len(train) == int(0.8 * n) and len(val) >= 18 and len(test) >= 18
        assert not set(test) & set(train) and template.template not in template.paraphrases
        for sentence in template.paraphrases:  # a slot never opens a sentence (capitalisation)
            assert sentence[0].isupper() and sentence[-1] in ".?!", sentence


def test_every_feedback_the_rules_produce_is_in_the_pool(pool):
    rng = np.random.default_rng(0)
    for feedback in every_feedback():
        for split in ("train", "validation", "test"):
            text = pool.sample_text(feedback, rng, split)
            assert all(value in text for value in feedback.slots.values()), (feedback, text)
        assert pool.template_text(feedback)


def test_foresight_follows_the_expert_phase():
    assembly_keys = {F.foresight(ASSEMBLY, np.array([p, 0])).key for p in range(7)}
    hammer_keys = {F.foresight(HAMMER, np.array([p, 0])).key for p in range(7)}
    assert assembly_keys == set(F.FORESIGHT_KEYS)  # seven templates
    assert hammer_keys == set(F.FORESIGHT_KEYS) - {"place_tool"}  # six
    assert F.foresight(ASSEMBLY, np.array([T.AIM, 2])) == Feedback("place_tool", {"tool": "wrench", "goal": "peg"})
    assert F.foresight(HAMMER, np.array([T.AIM, 2])) == Feedback("lift_tool", {"tool": "hammer"})
    assert F.foresight(HAMMER, np.array([T.LIFT_TOOL, 2])) == F.foresight(HAMMER, np.array([T.TO_GOAL, 2]))
    assert F.foresight(ASSEMBLY, np.array([T.HOLD, 0])) == Feedback("open_gripper", {})
    assert F.foresight(HAMMER, np.array([T.ABOVE_TOOL, 1])) == Feedback("reach_tool", {"tool": "hammer"})


def test_hindsight_rules():
    expert = np.array([T.GRASP_HEIGHT, T.GRIPPER_CLOSE])
    # Both heads match: praise that names the move.
    assert F.hindsight(ASSEMBLY, expert, expert) == Feedback("hindsight_good", {"move": "go down to grasp the wrench"})
    # Holding still is about the gripper, so the praise names the gripper move.
    hold_open = np.array([T.HOLD, T.GRIPPER_OPEN])
    assert F.hindsight(HAMMER, hold_open, hold_open).slots["move"] == "open the gripper"
    # Wrong position: name the position move taken.
    taken = np.array([T.RAISE_GRIPPER, T.GRIPPER_CLOSE])
    assert F.hindsight(ASSEMBLY, taken, expert) == Feedback("hindsight_bad", {"move": "raise the gripper"})
    taken = np.array([T.TO_GOAL, T.GRIPPER_CLOSE])
    assert F.hindsight(HAMMER, taken, expert) == Feedback("hindsight_bad", {"move": "drive the hammer into the nail"})
    # Right position, wrong gripper: name the gripper move taken.
    taken = np.array([T.GRASP_HEIGHT, T.GRIPPER_OPEN])
    assert F.hindsight(ASSEMBLY, taken, expert) == Feedback("hindsight_bad", {"move": "open the gripper"})
    # Hammer's ids 5 and 6 are the same move.
    assert F.hindsight(HAMMER, np.array([5, 2]), np.array([6, 2])).key == "hindsight_good"
    assert F.hindsight(ASSEMBLY, np.array([5, 2]), np.array([6, 2])).key == "hindsight_bad"


def test_disturb_misleads_within_the_templates(pool):
    rng = np.random.default_rng(1)
    for feedback in every_feedback():
        disturbed = SPEC.disturb(feedback, rng)
        assert disturbed != feedback and pool.template_text(disturbed)
        if feedback.key in F.HINDSIGHT_KEYS:
            assert {feedback.key, disturbed.key} == set(F.HINDSIGHT_KEYS)  # praise <-> criticism
        else:
            assert disturbed.key in F.FORESIGHT_KEYS and disturbed.key != feedback.key
    # Some disturbed foresight names the other task's objects.
    names = {SPEC.disturb(Feedback("grasp_tool", {"tool": "wrench"}), rng).slots.get("tool") for _ in range(50)}
    assert "hammer" in names
    a = [SPEC.disturb(f, np.random.default_rng(7)) for f in sorted(every_feedback(), key=repr)]
    b = [SPEC.disturb(f, np.random.default_rng(7)) for f in sorted(every_feedback(), key=repr)]
    assert a == b
    with pytest.raises(ValueError, match="not a MetaWorld template"):
        SPEC.disturb(Feedback("go", {"direction": "up"}), rng)


def test_realise_a_step_for_every_setting(pool):
    rng = np.random.default_rng(2)
    hind = F.hindsight(ASSEMBLY, np.array([0, 0]), np.array([2, 1]))
    fore = F.foresight(ASSEMBLY, np.array([2, 1]))
    assert realise(pool, hind, fore, "template_hf", rng) == (
        "It was a mistake to raise the gripper.", "Move the gripper above the wrench.")
    h, f = realise(pool, hind, fore, "pool_hf", rng, split="test")
    assert h in {s.format(move="raise the gripper") for s in pool.templates["hindsight_bad"].part("test")}
    assert f in {s.format(tool="wrench") for s in pool.templates["reach_tool"].part("test")}
