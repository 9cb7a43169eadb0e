"""The ALFWorld environment on real games of the sample: protocol, expert, flags, feedback rules on
recorded steps, seeding, codec round trip. Steps cost about 0.1-0.4 s here, so these tests play a
few of the smallest games; the per-task-type expert win rate is in test_alfworld_slow.py."""
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("textworld")
pytest.importorskip("alfworld")

import gymnasium  # noqa: E402

from envs.alfworld import GYM_ID, SPEC, codec, data  # noqa: E402
from envs.alfworld.env import AlfworldEnv, planner_library_copies  # noqa: E402
from envs.base import Feedback  # noqa: E402
from envs.registry import get_spec  # noqa: E402

PICK, CLEAN, HEAT = data.PAPER_TASK_TYPES


@pytest.fixture(scope="module")
def root():
    try:
        return data.find_data_root()
    except data.NoGamesError as err:
        pytest.skip(str(err))


def smallest(root, task_type, split="train", n=1):
    """The ``n`` smallest games (fewest objects, so the quickest to reset) of one task type."""
    games = data.discover_games(root, split, [task_type])
    return [g.path for g in sorted(games, key=lambda g: (g.path.stat().st_size, g.name))[:n]]


@pytest.fixture(scope="module")
def small_env(root):
    """One pick & place and one clean & place game, the quickest of the train split."""
    env = AlfworldEnv(games=smallest(root, PICK) + smallest(root, CLEAN), data_root=root, expert_length="off")
    yield env
    env.close()


def play(env, policy, seed, game=None, rng_seed=0):
    """One episode; returns the list of (info_before, action, info_after, reward, flags_before)."""
    rng = np.random.default_rng(rng_seed)
    options = None if game is None else {"game": game}
    state, info = env.reset(seed=seed, options=options)
    policy.reset(rng)
    steps = []
    while True:
        action = policy.act(env, info, rng)
        next_state, reward, terminated, truncated, next_info = env.step(action)
        steps.append(dict(info=info, action=action, next_info=next_info, reward=reward, state=state,
                          perturbed=policy.perturbed, terminated=terminated, truncated=truncated))
        state, info = next_state, next_info
        if terminated or truncated:
            return steps


@pytest.fixture(scope="module")
def recorded(small_env):
    """A perturbed-expert episode on the small clean & place game (30% noise for more mistakes)."""
    return play(small_env, SPEC.make_behaviour(noise=(0.3, 0.3)), seed=3, game=1)


def test_registry_and_spec():
    spec = get_spec("alfworld")
    assert spec is SPEC and spec.name == "alfworld" and spec.observation_text
    assert spec.state_shape == (3,) and spec.state_dtype == "float32" and spec.max_episode_steps == 100
    assert set(spec.tasks) == {"rq1", "rq2_pretrain", "rq2_adapt"}
    assert spec.tasks["rq2_adapt"].env_kwargs["task_types"] == (HEAT,)
    assert set(spec.tasks["rq2_pretrain"].env_kwargs["task_types"]) == {PICK, CLEAN}
    assert spec.pool_path.exists()


def test_task_sets_select_their_games_and_splits_are_disjoint(root):
    adapt = SPEC.make_env(**SPEC.tasks["rq2_adapt"].env_kwargs, expert_length="off")
    adapt_eval = SPEC.make_env(**SPEC.tasks["rq2_adapt"].env_kwargs, split="eval", expert_length="off")
    assert {g.task_type for g in adapt.games} == {HEAT}
    assert {g.split for g in adapt.games} == {"train"}
    assert {g.split for g in adapt_eval.games} == {"valid_seen", "valid_unseen"}
    assert not {g.path for g in adapt.games} & {g.path for g in adapt_eval.games}


def test_reset_info_meets_the_protocol(small_env):
    state, info = small_env.reset(seed=0)
    assert state.shape == SPEC.state_shape and state.dtype == np.dtype(SPEC.state_dtype)
    assert small_env.observation_space.contains(state)
    assert isinstance(info["task"], str) and info["task"] and "Your task" not in info["task"]
    assert info["hindsight"] is None and isinstance(info["foresight"], Feedback)
    assert info["success"] is False and "expert_length" in info
    assert info["expert_action"].shape == (5,)
    admissible = info["admissible"]
    assert admissible.ndim == 2 and admissible.shape[1] == 5 and np.issubdtype(admissible.dtype, np.integer)
    assert any((row == info["expert_action"]).all() for row in admissible)
    assert info["observation_text"].startswith("-= Welcome to TextWorld, ALFRED! =-")
    assert small_env.render_text() == info["observation_text"]
    assert info["summary"].startswith(f"Task: {info['task']}.")
    assert small_env.action_text(info["expert_action"]) == info["expert_command"] == "look"


def test_admissible_commands_round_trip_on_a_sample_of_games(root, recorded):
    games = []
    for task_type in (PICK, CLEAN, HEAT):
        games += smallest(root, task_type, split="valid_seen", n=1)
    env = AlfworldEnv(games=games, data_root=root, expert_length="off")
    try:
        seen = 0
        for index in range(len(games)):
            _, info = env.reset(seed=index, options={"game": index})
            commands = info["admissible_commands"]
            assert [codec.decode_action(row) for row in info["admissible"]] == commands
            seen += len(commands)
    finally:
        env.close()
    for step in recorded:
        info = step["next_info"]
        assert [codec.decode_action(row) for row in info["admissible"]] == info["admissible_commands"]
        seen += len(info["admissible_commands"])
    assert seen > 100


def test_the_expert_wins_a_small_game_and_the_episode_ends_cleanly(small_env):
    steps = play(small_env, SPEC.make_behaviour(noise=(0.0, 0.0)), seed=0, game=0)
    last = steps[-1]
    assert last["terminated"] and not last["truncated"] and last["reward"] == 1.0
    assert last["next_info"]["success"] is True
    assert last["next_info"]["expert_action"] is None and last["next_info"]["foresight"] is None
    assert isinstance(last["next_info"]["hindsight"], Feedback)
    assert all(s["reward"] == 0.0 for s in steps[:-1]) and len(steps) <= 30
    with pytest.raises(RuntimeError, match="reset"):
        small_env.step(last["action"])


def test_progress_flags_along_the_expert_path(small_env):
    steps = play(small_env, SPEC.make_behaviour(noise=(0.0, 0.0)), seed=0, game=1)  # clean & place
    names = small_env.state_flags
    flags = {s["info"]["expert_command"]: dict(zip(names, s["state"])) for s in steps}
    commands = [s["info"]["expert_command"] for s in steps]
    take = next(c for c in commands if c.startswith("take "))
    clean = next(c for c in commands if c.startswith("clean "))
    move = commands[-1]
    assert move.startswith("move ")
    assert flags[take]["object_found"] == 1.0 and flags[take]["tool_found"] == 0.0
    assert flags[clean]["tool_found"] == 1.0 and flags[clean]["object_found"] == 0.0
    assert flags[move]["place_found"] == 1.0
    assert steps[0]["state"].tolist() == [0.0, 0.0, 0.0]


def test_more_state_flags_are_configurable(root):
    env = AlfworldEnv(games=smallest(root, PICK), data_root=root, expert_length="off",
                      state_flags=("holding_object", "object_treated", "place_found"))
    try:
        state, _ = env.reset(seed=0)
        assert state.shape == (3,) and env.observation_space.shape == (3,)
    finally:
        env.close()
    with pytest.raises(ValueError, match="state_flags"):
        AlfworldEnv(games=smallest(root, PICK), data_root=root, state_flags=("wings",))


def test_hindsight_on_recorded_steps_follows_the_bad_action_rule(recorded):
    assert any(s["perturbed"] for s in recorded)
    for step in recorded:
        before, after = step["info"], step["next_info"]
        taken = after["command"]
        hind = after["hindsight"]
        assert hind.key in ("mistake_bad_action", "correct_bad_action")
        bad = hind.slots["action"]
        assert bad in before["admissible_commands"] and bad != before["expert_command"]
        assert hind.key == ("mistake_bad_action" if taken == bad else "correct_bad_action")
        assert step["perturbed"] == (taken != before["expert_command"])


def test_foresight_on_recorded_steps_names_the_expert_action(recorded):
    for step in recorded:
        info = step["info"]
        assert info["foresight"] == Feedback("follow_expert_action", {"action": info["expert_command"]})
        assert codec.decode_action(info["expert_action"]) == info["expert_command"]
        assert info["expert_command"] in info["admissible_commands"]


def test_expert_action_hindsight_and_contextual_foresight_on_recorded_steps(root):
    env = AlfworldEnv(games=smallest(root, CLEAN), data_root=root, expert_length="off",
                      hindsight="expert_action", foresight_style="contextual")
    try:
        steps = play(env, SPEC.make_behaviour(noise=(0.3, 0.3)), seed=3, game=0)
    finally:
        env.close()
    assert steps[0]["info"]["foresight"].key == "start_expert_action"
    for step in steps:
        before, after = step["info"], step["next_info"]
        right = after["command"] == before["expert_command"]
        assert after["hindsight"] == Feedback(
            "correct_expert_action" if right else "mistake_expert_action", {"action": before["expert_command"]}
        )
        if after["foresight"] is not None:
            assert after["foresight"].key == ("follow_expert_action" if right else "recover_expert_action")


def test_same_seed_same_episode(small_env, recorded):
    again = play(small_env, SPEC.make_behaviour(noise=(0.3, 0.3)), seed=3, game=1)
    assert [s["next_info"]["command"] for s in again] == [s["next_info"]["command"] for s in recorded]
    assert [s["next_info"]["hindsight"] for s in again] == [s["next_info"]["hindsight"] for s in recorded]
    for a, b in zip(again, recorded):
        np.testing.assert_array_equal(a["state"], b["state"])


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="counts mapped libraries in /proc/self/maps")
def test_a_closed_envs_textworld_is_reused_and_plays_the_same_episode(root, small_env, recorded):
    first = AlfworldEnv(games=[g.path for g in small_env.games], data_root=root, expert_length="off")
    first.reset(seed=0)
    copies = planner_library_copies()
    first.close()
    second = AlfworldEnv(games=[g.path for g in small_env.games], data_root=root, expert_length="off")
    again = play(second, SPEC.make_behaviour(noise=(0.3, 0.3)), seed=3, game=1)
    assert planner_library_copies() == copies  # the second env loaded no copy of its own
    assert [s["next_info"]["command"] for s in again] == [s["next_info"]["command"] for s in recorded]
    assert [s["next_info"]["hindsight"] for s in again] == [s["next_info"]["hindsight"] for s in recorded]
    for a, b in zip(again, recorded):
        np.testing.assert_array_equal(a["state"], b["state"])
    second.close()


def test_seeds_select_games(small_env):
    for seed in range(4):
        small_env.reset(seed=seed)
        assert small_env.game == small_env.games[seed % len(small_env.games)]


def test_truncation_at_the_cap(root):
    env = AlfworldEnv(games=smallest(root, PICK), data_root=root, expert_length="off", max_episode_steps=3)
    try:
        env.reset(seed=0)
        look = codec.encode_command("look")
        results = [env.step(look) for _ in range(3)]
        assert [r[3] for r in results] == [False, False, True] and not any(r[2] for r in results)
        assert results[-1][4]["foresight"] is None and results[-1][4]["expert_action"] is None
    finally:
        env.close()


def test_inadmissible_and_malformed_actions(small_env):
    small_env.reset(seed=0)
    state, reward, terminated, truncated, info = small_env.step(codec.encode_command("go to fridge 9"))
    assert info["observation_text"] == "Nothing happens." and reward == 0.0
    with pytest.raises(codec.CommandError, match="shape"):
        small_env.step(np.zeros(3, dtype=np.int64))


def test_expert_length_is_computed_once_and_cached(root, tmp_path, monkeypatch):
    monkeypatch.setenv("LTDT_ALFWORLD_CACHE", str(tmp_path))  # a fresh cache: compute for real
    env = AlfworldEnv(games=smallest(root, PICK), data_root=root, expert_length="compute")
    try:
        _, info = env.reset(seed=5)
        length = info["expert_length"]
        assert isinstance(length, int) and 2 <= length <= 100
        assert list((tmp_path / "expert_length").glob("*.json"))
        assert env.expert_rollout(0, seed=0) == (True, length)
        cached = AlfworldEnv(games=smallest(root, PICK), data_root=root, expert_length="cache_only")
        assert cached.reset(seed=1)[1]["expert_length"] == length
        cached.close()
    finally:
        env.close()


def test_gymnasium_id(root):
    env = gymnasium.make(GYM_ID, games=smallest(root, PICK), data_root=root, expert_length="off")
    try:
        obs, info = env.reset(seed=0)
        obs, reward, terminated, truncated, info = env.step(info["expert_action"])
        assert obs["state"].shape == (3,) and obs["text"] == info["observation_text"] and not terminated
    finally:
        env.close()


def test_behaviour_policy_perturbs_with_admissible_non_expert_actions(recorded):
    perturbed = [s for s in recorded if s["perturbed"]]
    assert perturbed
    for step in perturbed:
        action, info = step["action"], step["info"]
        assert not (action == info["expert_action"]).all()
        assert any((row == action).all() for row in info["admissible"])
    policy = SPEC.make_behaviour()
    rates = []
    for seed in range(20):
        policy.reset(np.random.default_rng(seed))
        rates.append(policy.rate)
    assert 0.1 <= min(rates) and max(rates) <= 0.2
    with pytest.raises(ValueError, match="noise"):
        SPEC.make_behaviour(noise=(0.3, 0.1))


_PLAY_SCRIPT = """
import json, random, sys
from envs.alfworld.env import AlfworldEnv
from envs.alfworld import codec, speedups
env = AlfworldEnv(games=[sys.argv[1]], data_root=sys.argv[2], expert_length="off")
out = {"speedups": speedups.install(), "steps": []}
for seed in (0, 1):  # the second reset of the game is the one the translation cache serves
    state, info = env.reset(seed=seed)
    rng = random.Random(seed)
    for t in range(8):
        facts = sorted(str(f) for f in env._state["facts"])
        out["steps"].append([info["observation_text"], info["admissible_commands"], facts, state.tolist(),
                             info["expert_action"].tolist()])
        # the expert's command, and every third step another admissible one (a detour to recover from)
        command = codec.encode_command(rng.choice(info["admissible_commands"])) if t % 3 == 1 else info["expert_action"]
        state, reward, terminated, truncated, info = env.step(command)
        if terminated:
            break
print(json.dumps(out))
"""


def test_speedups_change_no_observation_command_or_fact(root, tmp_path):
    import json
    import os
    import subprocess
    import sys

    game = smallest(root, CLEAN)[0]
    results = {}
    # Unmodified textworld; with the caches (translating, filling an empty disk cache); again (reading it).
    for run_name, flag in (("plain", "0"), ("cold", "1"), ("warm", "1")):
        environ = dict(os.environ, LTDT_ALFWORLD_SPEEDUPS=flag, LTDT_ALFWORLD_CACHE=str(tmp_path))
        run = subprocess.run([sys.executable, "-c", _PLAY_SCRIPT, str(game), str(root)], env=environ,
                             capture_output=True, text=True, timeout=300, check=True)
        results[run_name] = json.loads(run.stdout.strip().splitlines()[-1])
        if run_name == "cold":
            assert list((tmp_path / "translations").glob("*.pkl.z"))
    assert results["plain"]["speedups"] is False and results["warm"]["speedups"] is True
    assert len(results["plain"]["steps"]) > 6
    assert results["plain"]["steps"] == results["cold"]["steps"] == results["warm"]["steps"]


def test_the_proposition_sort_key_orders_as_propositions_do():
    from textworld.logic import Proposition, Variable

    from envs.alfworld.speedups import proposition_key

    rng = np.random.default_rng(5)
    names, types = ["at", "in", "on", "holds"], ["r", "o", "agent", "obj2"]
    props = {Proposition(str(rng.choice(names)), [Variable(f"v{rng.integers(4)}", str(rng.choice(types)))
                                                 for _ in range(rng.integers(0, 4))]) for _ in range(400)}
    assert len(props) > 100
    assert sorted(props, key=proposition_key) == sorted(props)  # the second by Proposition.__lt__


def test_argv_survives_the_pddl_translator(root):
    import sys

    saved = list(sys.argv)
    env = AlfworldEnv(games=smallest(root, PICK, split="valid_unseen"), data_root=root, expert_length="off")
    try:
        env.reset(seed=0)
        assert sys.argv == saved
    finally:
        env.close()


def test_package_grammar_fix_plays_with_alfworlds_own_texts(root):
    env = AlfworldEnv(games=smallest(root, PICK), data_root=root, expert_length="off", grammar_fix="package")
    try:
        steps = play(env, SPEC.make_behaviour(noise=(0.0, 0.0)), seed=0, game=0)
        assert steps[-1]["terminated"] and steps[-1]["reward"] == 1.0
        arrivals = [s["next_info"]["observation_text"] for s in steps if s["next_info"]["command"].startswith("go to ")]
        assert arrivals and all(not text.startswith("You arrive at loc") for text in arrivals)
    finally:
        env.close()
