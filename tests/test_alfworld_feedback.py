"""ALFWorld hindsight / foresight rules, the disturbed-feedback rule and the paraphrase pool
(pure functions; the rules on steps recorded from the real game are in test_alfworld_env.py)."""
import numpy as np
import pytest

from envs.alfworld import POOL_PATH, SPEC, feedback, pool_source
from envs.alfworld.feedback import FORESIGHT_KEYS, HINDSIGHT_KEYS, disturb, foresight, hindsight
from envs.base import Feedback
from envs.pools import load_pool, realise

ADMISSIBLE = ["go to bed 1", "go to drawer 1", "go to sidetable 1", "inventory", "look"]
EXPERT = "go to sidetable 1"


def rng(seed=0):
    return np.random.default_rng(seed)


def test_bad_action_hindsight_says_mistake_only_when_the_bad_action_was_taken():
    for seed in range(50):
        taken = ADMISSIBLE[seed % len(ADMISSIBLE)]
        fb = hindsight(taken, EXPERT, ADMISSIBLE, rng(seed))
        bad = fb.slots["action"]
        assert bad != EXPERT and bad in ADMISSIBLE
        assert fb.key == ("mistake_bad_action" if bad == taken else "correct_bad_action")


def test_bad_action_is_drawn_uniformly_from_the_non_expert_commands():
    draws = [hindsight(EXPERT, EXPERT, ADMISSIBLE, rng(s)).slots["action"] for s in range(400)]
    counts = {c: draws.count(c) for c in ADMISSIBLE}
    assert counts[EXPERT] == 0
    assert all(70 <= counts[c] <= 130 for c in ADMISSIBLE if c != EXPERT), counts


def test_taken_sampling_names_the_wrong_action_taken():
    fb = hindsight("look", EXPERT, ADMISSIBLE, rng(), bad_action_sampling="taken")
    assert fb == Feedback("mistake_bad_action", {"action": "look"})
    # The expert's action taken: nothing wrong was taken, so a bad action is drawn and was avoided.
    fb = hindsight(EXPERT, EXPERT, ADMISSIBLE, rng(), bad_action_sampling="taken")
    assert fb.key == "correct_bad_action" and fb.slots["action"] != EXPERT


def test_expert_action_hindsight():
    assert hindsight(EXPERT, EXPERT, ADMISSIBLE, rng(), mode="expert_action") == \
        Feedback("correct_expert_action", {"action": EXPERT})
    assert hindsight("look", EXPERT, ADMISSIBLE, rng(), mode="expert_action") == \
        Feedback("mistake_expert_action", {"action": EXPERT})


def test_bad_action_hindsight_falls_back_when_only_the_expert_action_was_admissible():
    assert hindsight(EXPERT, EXPERT, [EXPERT], rng()) == Feedback("correct_expert_action", {"action": EXPERT})


def test_random_hindsight_mixes_both_kinds():
    keys = {hindsight("look", EXPERT, ADMISSIBLE, rng(s), mode="random").key for s in range(40)}
    assert "mistake_expert_action" in keys and keys & {"mistake_bad_action", "correct_bad_action"}


def test_foresight_rules():
    assert foresight(EXPERT, ADMISSIBLE, rng()) == Feedback("follow_expert_action", {"action": EXPERT})
    avoid = foresight(EXPERT, ADMISSIBLE, rng(), mode="bad_action")
    assert avoid.key == "avoid_bad_action" and avoid.slots["action"] in ADMISSIBLE
    assert avoid.slots["action"] != EXPERT
    assert foresight(EXPERT, [EXPERT], rng(), mode="bad_action").key == "follow_expert_action"
    # The plain style (default) ignores the context; the contextual style marks start and recovery.
    assert foresight(EXPERT, ADMISSIBLE, rng(), first_step=True).key == "follow_expert_action"
    assert foresight(EXPERT, ADMISSIBLE, rng(), style="contextual", first_step=True).key == "start_expert_action"
    assert foresight(EXPERT, ADMISSIBLE, rng(), style="contextual", left_expert_path=True).key == "recover_expert_action"
    assert foresight(EXPERT, ADMISSIBLE, rng(), style="contextual").key == "follow_expert_action"


def test_unknown_modes_are_refused_by_name():
    with pytest.raises(ValueError, match="hindsight mode"):
        hindsight(EXPERT, EXPERT, ADMISSIBLE, rng(), mode="both")
    with pytest.raises(ValueError, match="foresight style"):
        foresight(EXPERT, ADMISSIBLE, rng(), style="fancy")


@pytest.mark.parametrize("key", HINDSIGHT_KEYS)
def test_disturbed_hindsight_flips_praise_and_criticism(key):
    fb = Feedback(key, {"action": "take mug 1 from countertop 2"})
    out = disturb(fb, rng())
    assert out.slots == fb.slots
    praise = {"correct_bad_action", "correct_expert_action"}
    assert (out.key in praise) != (key in praise)
    assert (out.key.endswith("bad_action")) == (key.endswith("bad_action"))  # same subject, opposite verdict


def test_disturbed_foresight_is_always_wrong():
    fb = Feedback("follow_expert_action", {"action": "heat mug 1 with microwave 1"})
    seen = set()
    for seed in range(40):
        out = disturb(fb, rng(seed))
        if out.key == "avoid_bad_action":
            assert out.slots == fb.slots  # now says to avoid the right action
            seen.add("flip")
        else:
            assert out.key == "follow_expert_action" and out.slots["action"] != fb.slots["action"]
            seen.add("wrong_action")
    assert seen == {"flip", "wrong_action"}
    assert disturb(Feedback("avoid_bad_action", {"action": "look"}), rng()) == \
        Feedback("follow_expert_action", {"action": "look"})  # recommends the bad action


@pytest.mark.parametrize("command", ["look", "go to cabinet 3", "take mug 2 from countertop 1",
                                     "clean cloth 1 with sinkbasin 1", "examine sofa"])
def test_wrong_action_differs_and_is_a_command(command):
    for seed in range(30):
        wrong = feedback.wrong_action(command, rng(seed))
        assert wrong != command
        assert feedback.codec.canonical(wrong) == wrong


def test_spec_disturb_is_the_mixed_rule():
    fb = Feedback("correct_bad_action", {"action": "look"})
    assert SPEC.disturb(fb, rng()) == Feedback("mistake_bad_action", {"action": "look"})
    with pytest.raises(KeyError, match="unknown ALFWorld feedback key"):
        SPEC.disturb(Feedback("nope", {"action": "look"}), rng())


def test_the_disturbed_teacher_follows_its_mode():
    """``--disturb-mode``: flip keeps every action and swaps praise and criticism, wrong_action
    keeps every key and names another action; the default is the spec's mixed rule."""
    from ltdt_jax.teachers import make_teacher

    info = {"hindsight": Feedback("correct_expert_action", {"action": "go to bed 1"}),
            "foresight": Feedback("follow_expert_action", {"action": "go to drawer 1"})}
    pool = load_pool(SPEC.pool_path)
    said = {}
    for mode in ("flip", "wrong_action", None):
        teacher = make_teacher("disturbed", SPEC, pool=pool, **({} if mode is None else {"mode": mode}))
        teacher.reset(1, 0)
        parts = []
        for _ in range(40):
            seen = []
            teacher.word = lambda fb, rng, seen=seen: seen.append(fb) or ""
            teacher.speak(0, info, None)
            parts.append(tuple(seen))
        said[mode] = parts
    assert all(h == Feedback("mistake_expert_action", {"action": "go to bed 1"})
               and f == Feedback("avoid_bad_action", {"action": "go to drawer 1"}) for h, f in said["flip"])
    assert all(h.key == "correct_expert_action" and h.slots["action"] != "go to bed 1"
               and f.key == "follow_expert_action" and f.slots["action"] != "go to drawer 1"
               for h, f in said["wrong_action"])
    kinds = {f.key for _, f in said[None]}
    assert kinds == {"avoid_bad_action", "follow_expert_action"}  # mixed: flipped or a wrong action
    with pytest.raises(ValueError, match="no disturbance mode 'backwards'.*mixed, flip, wrong_action"):
        make_teacher("disturbed", SPEC, pool=pool, mode="backwards")


# -- the pool ------------------------------------------------------------------------------------


def test_pool_has_four_hindsight_and_four_foresight_templates_of_200_plus():
    pool = load_pool(SPEC.pool_path)
    assert pool.env == "alfworld"
    assert set(pool.keys("hindsight")) == set(HINDSIGHT_KEYS)
    assert set(pool.keys("foresight")) == set(FORESIGHT_KEYS)
    for template in pool.templates.values():
        assert template.slots == {"action"}
        assert len(template.paraphrases) >= 200


def test_pool_file_is_built_from_its_source():
    assert pool_source.main(["--check"]) == 0, "run python -m envs.alfworld.pool_source"


def test_evaluation_wordings_use_cores_never_seen_in_training():
    pool = load_pool(POOL_PATH)
    for key, entry in pool_source.TEMPLATES.items():
        template = pool.templates[key]
        train, test = set(template.part("train")), set(template.part("test"))
        test_cores = [c for c in entry["cores"] if any(c in p for p in test)]
        assert test_cores and not any(c in p for c in test_cores for p in train)


def test_every_key_an_env_can_emit_realises():
    pool = load_pool(POOL_PATH)
    for key in HINDSIGHT_KEYS + FORESIGHT_KEYS:
        fb = Feedback(key, {"action": "go to cabinet 3"})
        kind = pool.templates[key].kind
        for setting in ("template_hf", "pool_hf"):
            for split in ("train", "test"):
                hind, fore = realise(pool, fb if kind == "hindsight" else None,
                                     fb if kind == "foresight" else None, setting, rng(), split)
                text = hind or fore
                assert "go to cabinet 3" in text and "{" not in text
