"""HomeGrid hindsight and foresight: every rule on a hand-made state, the disturbed-feedback rule,
and the shipped paraphrase pool."""
import numpy as np
import pytest

from envs.base import Feedback
from envs.homegrid import SPEC
from envs.homegrid.env import HomeGridEnv
from envs.homegrid.feedback import FORESIGHT_KEYS, FREE_SPOT, HINDSIGHT_KEYS, disturb
from envs.homegrid.world import (
    DOWN, DROP, GET, GRASP, LEFT, LIFT, PEDAL, PICKUP, RIGHT, UP, BinSpec, Layout, Task,
)
from envs.pools import SETTINGS, load_pool, realise

# A corner of the kitchen (x right, y down):   (1,9) is a bin cell, (0,y) is wall,
# (3,6) is the stove, row 10 the countertop; the agent mostly stands at (3,7).
R, D_, L_, U_ = 0, 1, 2, 3  # facing: right, down, left, up


def fb(key, **slots):
    return Feedback(key, slots)


def start(task, agent_pos, agent_dir, trash=None, bins=(), carrying=None):
    env = HomeGridEnv(expert_length=False)
    _, info = env.reset(options={"layout": Layout(task, tuple(bins), dict(trash or {}), agent_pos, agent_dir, carrying)})
    return env, info


def recycling(**kw):
    return BinSpec("recycling bin", (1, 9), "pedal", **kw)


FIND_FAR = dict(task=Task("find", "bottle"), agent_pos=(3, 7), agent_dir=R, trash={"bottle": (5, 9)})
FACING_BOTTLE = dict(task=Task("get", "bottle"), agent_pos=(3, 7), agent_dir=D_, trash={"bottle": (3, 8)})
HOLDING_TO_DROP = dict(task=Task("rearrange", "bottle", room="K"), agent_pos=(3, 7), agent_dir=D_, carrying="bottle")
FACING_CLOSED_BIN = dict(task=Task("open", "recycling bin"), agent_pos=(1, 8), agent_dir=D_, bins=[recycling()])


def after(state, action):
    env, info = start(**state)
    return env, info, env.step(action)[4]


# --- hindsight ---------------------------------------------------------------------------------
def test_on_track_for_the_expert_action_and_for_an_equally_short_move():
    env, info, step = after(FIND_FAR, RIGHT)
    assert info["expert_action"] == RIGHT and step["hindsight"] == fb("on_track")
    _, _, step = after(FIND_FAR, DOWN)  # down-down-right is as short as right-right-down
    assert step["hindsight"] == fb("on_track")


def test_wrong_way_and_then_turn_back():
    env, _, step = after(FIND_FAR, LEFT)
    assert env.world.agent_pos == (2, 7)
    assert step["hindsight"] == fb("wrong_way") and step["foresight"] == fb("turn_back")


def test_bumped_names_the_obstacle():
    env, _, step = after(FIND_FAR, UP)   # the stove is above (3, 7)
    assert env.world.agent_pos == (3, 7) and step["hindsight"] == fb("bumped", obstacle="stove")
    _, _, step = after(dict(FIND_FAR, agent_pos=(1, 7)), LEFT)
    assert step["hindsight"] == fb("bumped", obstacle="wall")
    _, _, step = after(dict(FACING_BOTTLE, task=Task("find", "fruit"), trash={"bottle": (3, 8), "fruit": (5, 9)},
                            agent_dir=R), DOWN)
    assert step["hindsight"] == fb("bumped", obstacle="bottle")


def test_missed_interactions():
    _, info, step = after(FACING_BOTTLE, RIGHT)
    assert info["expert_action"] == PICKUP and step["hindsight"] == fb("missed_pickup", object="bottle")
    _, info, step = after(HOLDING_TO_DROP, RIGHT)
    assert info["expert_action"] == DROP and step["hindsight"] == fb("missed_drop", object="bottle")
    _, info, step = after(FACING_CLOSED_BIN, UP)
    assert info["expert_action"] == PEDAL and step["hindsight"] == fb("missed_open", bin="recycling bin")
    in_bin = dict(task=Task("get", "bottle"), agent_pos=(1, 8), agent_dir=D_,
                  bins=[recycling(state="open", contains="bottle")])
    _, info, step = after(in_bin, RIGHT)
    assert info["expert_action"] == GET
    assert step["hindsight"] == fb("missed_get", object="bottle", bin="recycling bin")


def test_pick_drop_mistakes():
    _, _, step = after(FACING_BOTTLE, DROP)
    assert step["hindsight"] == fb("drop_instead_of_pick", object="bottle")
    _, _, step = after(HOLDING_TO_DROP, PICKUP)
    assert step["hindsight"] == fb("pick_instead_of_drop", object="bottle")


def test_wrong_bin_action_breaks_and_the_second_bin_recovers_after_one_tick():
    env, _, step = after(FACING_CLOSED_BIN, GRASP)
    assert step["hindsight"] == fb("wrong_bin_action", action="grasp", bin="recycling bin")
    assert env.world.things["recycling bin"].state == "broken"
    # reset_broken_after=1: the bin closes on the next tick, before the next action.
    assert step["expert_action"] == PEDAL
    assert step["foresight"] == fb("open_bin", action="pedal", bin="recycling bin")
    _, reward, terminated, _, last = env.step(PEDAL)
    assert reward == 1.0 and terminated and last["hindsight"] == fb("on_track")


def test_bin_state_failures():
    broken = dict(FACING_CLOSED_BIN, bins=[recycling(state="broken", reset_broken_after=200)])
    env, info, step = after(broken, GET)
    assert info["expert_action"] == PEDAL and step["hindsight"] == fb("bin_broken", bin="recycling bin")
    assert env.step(PEDAL)[4]["hindsight"] == fb("on_track")          # the expert waits ...
    assert env.world.things["recycling bin"].state == "broken"         # ... on a bin still broken
    assert env.step(LIFT)[4]["hindsight"] == fb("bin_broken", bin="recycling bin")

    carry_to_bin = dict(task=Task("cleanup", "bottle", bin="recycling bin"), agent_pos=(1, 8), agent_dir=D_,
                        carrying="bottle")
    _, info, step = after(dict(carry_to_bin, bins=[recycling()]), DROP)
    assert info["expert_action"] == PEDAL and step["hindsight"] == fb("bin_closed", bin="recycling bin")
    _, info, step = after(dict(carry_to_bin, bins=[recycling(state="open")]), PEDAL)
    assert info["expert_action"] == DROP and step["hindsight"] == fb("bin_already_open", bin="recycling bin")
    _, _, step = after(dict(carry_to_bin, bins=[recycling(state="open", contains="fruit")]), DROP)
    assert step["hindsight"] == fb("bin_full", bin="recycling bin")
    _, _, step = after(dict(FIND_FAR, agent_pos=(1, 8), agent_dir=D_, bins=[recycling(state="open")]), GET)
    assert step["hindsight"] == fb("bin_empty", bin="recycling bin")


def test_nothing_in_front_and_actions_the_front_does_not_allow():
    _, _, step = after(FIND_FAR, PICKUP)                      # empty floor in front
    assert step["hindsight"] == fb("nothing_to_use")
    _, _, step = after(dict(FIND_FAR, agent_dir=U_), PEDAL)   # the stove: furniture, no object
    assert step["hindsight"] == fb("nothing_to_use")
    _, _, step = after(dict(FIND_FAR, agent_pos=(1, 8), agent_dir=D_, bins=[recycling()]), PICKUP)
    assert step["hindsight"] == fb("cannot_use_on", action="pick up", thing="recycling bin")
    facing_other = dict(FACING_BOTTLE, task=Task("find", "fruit"), trash={"bottle": (3, 8), "fruit": (10, 8)})
    _, _, step = after(facing_other, LIFT)
    assert step["hindsight"] == fb("cannot_use_on", action="lift", thing="bottle")
    _, _, step = after(facing_other, GET)
    assert step["hindsight"] == fb("cannot_use_on", action="take things out of", thing="bottle")
    at_wall = dict(task=Task("get", "bottle"), agent_pos=(1, 7), agent_dir=L_, trash={"bottle": (5, 9)}, carrying="fruit")
    _, _, step = after(at_wall, DROP)
    assert step["hindsight"] == fb("cannot_use_on", action="put things on", thing="wall")


def test_hands_full_nothing_to_drop_and_unneeded_action():
    _, _, step = after(dict(FACING_BOTTLE, carrying="fruit"), PICKUP)
    assert step["hindsight"] == fb("hands_full", object="fruit")
    _, _, step = after(FIND_FAR, DROP)
    assert step["hindsight"] == fb("nothing_to_drop")
    facing_fruit = dict(FACING_BOTTLE, task=Task("find", "bottle"), trash={"fruit": (3, 8), "bottle": (5, 9)})
    env, _, step = after(facing_fruit, PICKUP)
    assert env.world.carrying == "fruit" and step["hindsight"] == fb("unneeded_action", action="pick up the fruit")


def test_every_hindsight_key_is_exercised_above():
    """The tests above cover all 20 hindsight templates; this guards the list against drift."""
    import inspect, sys
    source = inspect.getsource(sys.modules[__name__])
    assert all(f'fb("{key}"' in source for key in HINDSIGHT_KEYS)
    assert all(f'fb("{key}"' in source for key in FORESIGHT_KEYS)


# --- foresight ---------------------------------------------------------------------------------
def test_foresight_after_reset():
    _, info = start(**FIND_FAR)
    assert info["hindsight"] is None and info["foresight"] == fb("step_toward", direction="right", target="bottle")
    _, info = start(**dict(FACING_BOTTLE, agent_dir=U_))  # the bottle is below: a turn only
    assert info["expert_action"] == DOWN
    assert info["foresight"] == fb("face_target", direction="down", target="bottle")
    assert start(**FACING_BOTTLE)[1]["foresight"] == fb("pick_up", object="bottle")
    assert start(**HOLDING_TO_DROP)[1]["foresight"] == fb("drop", object="bottle")
    assert start(**FACING_CLOSED_BIN)[1]["foresight"] == fb("open_bin", action="pedal", bin="recycling bin")
    in_bin = dict(task=Task("get", "bottle"), agent_pos=(1, 8), agent_dir=D_,
                  bins=[recycling(state="open", contains="bottle")])
    assert start(**in_bin)[1]["foresight"] == fb("take_out", object="bottle", bin="recycling bin")


def test_room_hints():
    to_living = dict(HOLDING_TO_DROP, task=Task("rearrange", "bottle", room="L"))
    assert start(**to_living)[1]["foresight"] == fb("go_to_room", room="living room")
    far_bin = dict(task=Task("find", "trash bin"), agent_pos=(3, 7), agent_dir=R,
                   bins=[BinSpec("trash bin", (12, 10), "lift")])
    assert start(**far_bin)[1]["foresight"] == fb("target_in_room", target="trash bin", room="dining room")


def test_free_spot_when_the_hands_must_be_emptied():
    at_wall = dict(task=Task("get", "bottle"), agent_pos=(1, 7), agent_dir=L_, trash={"bottle": (5, 9)}, carrying="fruit")
    env, info = start(**at_wall)
    assert info["foresight"].slots["target"] == FREE_SPOT and info["foresight"].key in ("face_target", "step_toward")
    while env.world.carrying == "fruit":
        info = env.step(info["expert_action"])[4]
    assert env.world.things["fruit"].pos is not None and info["foresight"] is not None


def test_success_ends_with_praise_and_no_foresight():
    env, _ = start(**FACING_BOTTLE)
    _, reward, terminated, _, info = env.step(PICKUP)
    assert reward == 1.0 and terminated and info["success"]
    assert info["hindsight"] == fb("on_track") and info["foresight"] is None and info["expert_action"] is None


# --- disturbed feedback --------------------------------------------------------------------------
def test_disturb_flips_hindsight_and_misleads_foresight():
    pool = load_pool(SPEC.pool_path)
    rng = np.random.default_rng(0)
    assert disturb(fb("on_track"), rng) == fb("wrong_way")
    for key in HINDSIGHT_KEYS[1:]:
        template = pool.templates[key]
        slots = {s: "bottle" for s in template.slots}
        assert disturb(fb(key, **slots), rng) == fb("on_track")
    examples = [
        fb("turn_back"), fb("go_to_room", room="kitchen"), fb("target_in_room", target="bottle", room="kitchen"),
        fb("step_toward", direction="up", target="bottle"), fb("face_target", direction="left", target="fruit"),
        fb("pick_up", object="bottle"), fb("drop", object="plates"), fb("open_bin", action="lift", bin="trash bin"),
        fb("take_out", object="papers", bin="compost bin"),
    ]
    assert {e.key for e in examples} == set(FORESIGHT_KEYS)
    for original in examples:
        for _ in range(10):
            bad = disturb(original, rng)
            assert bad != original
            pool.template_text(bad)  # the disturbed feedback is still a valid template filling
    assert disturb(fb("pick_up", object="bottle"), rng) == fb("drop", object="bottle")
    assert disturb(fb("open_bin", action="lift", bin="trash bin"), rng).slots["action"] in ("pedal", "grasp")
    with pytest.raises(ValueError, match="not a HomeGrid feedback key"):
        disturb(fb("move_up"), rng)


# --- the pool ------------------------------------------------------------------------------------
def test_pool_shape_matches_the_paper_table():
    pool = load_pool(SPEC.pool_path)
    assert pool.keys("hindsight") == list(HINDSIGHT_KEYS) and pool.keys("foresight") == list(FORESIGHT_KEYS)
    for key, template in pool.templates.items():
        assert len(template.paraphrases) >= 70, key
        assert not any(p.startswith("{") for p in template.paraphrases), key  # slot values are lower case
        assert len(template.part("test")) >= 7 and len(template.part("validation")) >= 7
        assert template.template not in template.paraphrases


def test_rollout_feedback_is_worded_in_every_setting_and_split():
    pool = load_pool(SPEC.pool_path)
    env, policy = HomeGridEnv(expert_length=False), SPEC.make_behaviour(noise_range=(0.3, 0.4))
    rng = np.random.default_rng(0)
    seen = set()
    for seed in range(25):
        _, info = env.reset(seed=seed)
        policy.reset(rng)
        while True:
            for setting in SETTINGS:
                for split in ("train", "validation", "test"):
                    hind, fore = realise(pool, info["hindsight"], info["foresight"], setting, rng, split)
                    assert "{" not in hind + fore
            seen.update(f.key for f in (info["hindsight"], info["foresight"]) if f is not None)
            _, _, terminated, truncated, info = env.step(policy.act(env, info, rng))
            if terminated or truncated:
                break
    assert {"on_track", "wrong_way", "turn_back", "step_toward", "target_in_room"} <= seen
