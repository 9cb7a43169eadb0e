"""HomeGrid against the project's protocol: SPEC, registry, gymnasium, info keys, seeding, the
38 tasks, rewards, termination and truncation, state restoration and the text views."""
import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from envs.base import EnvSpec, Feedback
from envs.homegrid import GYM_ID, SPEC
from envs.homegrid.env import HomeGridEnv
from envs.homegrid.tiles import NUM_TILES
from envs.homegrid.world import (
    AGENT_CELLS, BIN_CELLS, DOWN, DROP, LEFT, PICKUP, RIGHT, ROOM_OF, TASK_TYPES, TRASH_CELLS, UP,
    WALKABLE, BinSpec, Layout, Task, all_tasks, sample_layout,
)
from envs.registry import get_spec

RESET_KEYS = {"task", "expert_action", "hindsight", "foresight", "success", "expert_length", "summary"}


def run_expert(env, seed=None, options=None):
    """Run the expert to the end; returns (actions, rewards, last info)."""
    _, info = env.reset(seed=seed, options=options)
    actions, rewards = [], []
    while True:
        actions.append(info["expert_action"])
        _, reward, terminated, truncated, info = env.step(actions[-1])
        rewards.append(reward)
        if terminated or truncated:
            return actions, rewards, info


def test_registry_and_spec():
    spec = get_spec("homegrid")
    assert spec is SPEC and isinstance(spec, EnvSpec)
    assert spec.action_heads == (10,) and spec.state_shape == (3, 3) and spec.state_dtype == "uint8"
    assert spec.max_episode_steps == 100 and spec.target_return == 1.5 and spec.return_scale == 1.0
    assert spec.tasks["rq1"].env_kwargs["task_types"] == ("find", "get", "rearrange", "open")
    assert spec.tasks["rq2_pretrain"].env_kwargs == spec.tasks["rq1"].env_kwargs
    assert spec.tasks["rq2_adapt"].env_kwargs["task_types"] == ("cleanup",)
    assert spec.pool_path.exists() and spec.action_description


def test_gymnasium_make_and_env_checker():
    env = gym.make(GYM_ID, task_types=("open",))
    obs, info = env.reset(seed=0)
    assert obs.shape == (3, 3) and obs.dtype == np.uint8 and info["task"].startswith("open the")
    check_env(HomeGridEnv(expert_length=False), skip_render_check=True)
    assert gym.make(GYM_ID, render_mode="rgb_array").unwrapped.render_mode == "rgb_array"


def test_driver_loop_meets_the_protocol():
    """Drive the env exactly as the data generator does and check every info."""
    env = SPEC.make_env(**SPEC.tasks["rq1"].env_kwargs)
    policy = SPEC.make_behaviour()
    rng = np.random.default_rng(0)
    for seed in range(8):
        obs, info = env.reset(seed=seed)
        policy.reset(rng)
        assert RESET_KEYS <= set(info)
        assert obs.shape == SPEC.state_shape and obs.dtype == np.dtype(SPEC.state_dtype)
        assert obs.max() < NUM_TILES
        assert info["hindsight"] is None and isinstance(info["foresight"], Feedback)
        assert info["expert_action"] in range(10) and info["expert_length"] >= 1
        assert info["task"].split()[0] in ("find", "get", "move", "open")
        while True:
            obs, reward, terminated, truncated, info = env.step(policy.act(env, info, rng))
            assert obs.shape == SPEC.state_shape and obs.dtype == np.uint8
            assert isinstance(info["hindsight"], Feedback) and "expert_length" not in info
            assert reward in (0.0, 0.5, 1.0)
            if terminated or truncated:
                assert info["expert_action"] is None and info["foresight"] is None
                break
            assert info["expert_action"] in range(10) and isinstance(info["foresight"], Feedback)
        with pytest.raises(RuntimeError, match="reset"):
            env.step(0)


def test_same_seed_same_episode_and_seeds_differ():
    a, b = HomeGridEnv(), HomeGridEnv()
    for seed in (0, 1, 17):
        obs_a, info_a = a.reset(seed=seed)
        obs_b, info_b = b.reset(seed=seed)
        assert np.array_equal(obs_a, obs_b) and info_a == info_b
        for action in (RIGHT, DOWN, DOWN, LEFT, PICKUP, UP):
            out_a, out_b = a.step(action), b.step(action)
            assert np.array_equal(out_a[0], out_b[0]) and out_a[1:] == out_b[1:]
            if out_a[2] or out_a[3]:
                break
    summaries = {HomeGridEnv().reset(seed=s)[1]["summary"] for s in range(20)}
    assert len(summaries) == 20


def test_the_38_tasks_and_task_type_selection():
    tasks = all_tasks()
    assert len(tasks) == 38 and len({t.text for t in tasks}) == 38
    counts = {kind: sum(t.kind == kind for t in tasks) for kind in TASK_TYPES}
    assert counts == {"find": 7, "get": 4, "cleanup": 12, "rearrange": 12, "open": 3}
    rng = np.random.default_rng(0)
    seen = {sample_layout(rng).task.text for _ in range(3000)}
    assert seen == {t.text for t in tasks}
    for kinds in (("cleanup",), ("find", "open")):
        drawn = {sample_layout(rng, kinds).task.kind for _ in range(200)}
        assert drawn == set(kinds)


def test_sampled_layouts_are_legal():
    rng = np.random.default_rng(1)
    for _ in range(500):
        layout = sample_layout(rng)
        layout.validate()
        assert len(layout.bins) == 2 and len(layout.trash) == 2
        assert all(b.pos in BIN_CELLS and b.state == "closed" for b in layout.bins)
        assert [b.reset_broken_after for b in layout.bins] == [200, 1]
        assert all(p in TRASH_CELLS for p in layout.trash.values())
        assert layout.agent_pos in AGENT_CELLS and layout.agent_pos in WALKABLE
        if layout.task.kind == "rearrange":  # deliberate deviation: never already solved
            assert ROOM_OF[layout.trash[layout.task.target]] != layout.task.room
    states = {b.state for _ in range(200) for b in sample_layout(rng, initial_bin_state="random").bins}
    assert states == {"open", "closed"}


def test_bad_arguments_name_the_fix():
    with pytest.raises(ValueError, match="task_types"):
        HomeGridEnv(task_types=("clean",))
    with pytest.raises(ValueError, match="initial_bin_state"):
        HomeGridEnv(initial_bin_state="shut")
    env = HomeGridEnv(expert_length=False)
    with pytest.raises(ValueError, match="reset options"):
        env.reset(seed=0, options={"level": 3})
    env.reset(seed=0)
    for bad in (10, -1, 2.5, "up"):
        with pytest.raises(ValueError, match="not an integer in"):
            env.step(bad)
    with pytest.raises(ValueError, match="needs a free walkable cell"):
        env.reset(options={"layout": Layout(Task("find", "bottle"), (), {"bottle": (3, 8)}, (3, 6), 0)})
    with pytest.raises(ValueError, match="lacks"):
        env.reset(options={"layout": Layout(Task("find", "fruit"), (), {"bottle": (3, 8)}, (3, 7), 0)})


def _layout(task, agent_pos, agent_dir, trash=None, bins=(), carrying=None):
    return Layout(task, tuple(bins), dict(trash or {}), agent_pos, agent_dir, carrying)


def test_cleanup_pays_half_once_then_one_and_terminates():
    recycling = BinSpec("recycling bin", (1, 9), "pedal")
    layout = _layout(Task("cleanup", "bottle", bin="recycling bin"), (3, 7), 1, {"bottle": (3, 8)}, [recycling])
    env = HomeGridEnv(expert_length=False)
    env.reset(options={"layout": layout})
    assert env.step(PICKUP)[1] == 0.5
    assert env.step(DROP)[1] == 0.0     # put it back down in front ...
    assert env.step(PICKUP)[1] == 0.0   # ... and picking it up again pays nothing
    _, rewards, info = run_expert_from_here(env)
    assert rewards[-1] == 1.0 and sum(rewards) == 1.0 and info["success"]
    _, rewards, info = run_expert(env, options={"layout": layout})
    assert sum(rewards) == 1.5 and rewards.count(0.5) == 1 and info["success"]


def run_expert_from_here(env):
    info, rewards, actions = {"expert_action": env.expert_plan.action}, [], []
    while True:
        actions.append(info["expert_action"])
        _, reward, terminated, truncated, info = env.step(actions[-1])
        rewards.append(reward)
        if terminated or truncated:
            return actions, rewards, info


@pytest.mark.parametrize("task", [
    Task("find", "bottle"), Task("get", "bottle"), Task("open", "recycling bin"),
    Task("cleanup", "bottle", bin="recycling bin"), Task("rearrange", "bottle", room="D"),
])
def test_each_task_type_rewards_completion(task):
    layout = _layout(task, (4, 8), 0, {"bottle": (2, 10), "fruit": (10, 8)},
                     [BinSpec("recycling bin", (1, 9), "lift"), BinSpec("trash bin", (12, 10), "grasp")])
    env = HomeGridEnv()
    _, info = env.reset(options={"layout": layout})
    actions, rewards, last = run_expert(env, options={"layout": layout})
    assert last["success"] and rewards[-1] == 1.0 and len(actions) == info["expert_length"]
    assert sum(rewards) == (1.5 if task.kind in ("cleanup", "rearrange") else 1.0)
    world = env.world
    if task.kind == "rearrange":
        assert ROOM_OF[world.things["bottle"].pos] == "D"
    if task.kind == "cleanup":
        assert world.things["recycling bin"].contents == ("bottle",)


def test_truncation_at_the_cap():
    env = HomeGridEnv(task_types=("find",), max_steps=7, expert_length=False)
    env.reset(seed=3)
    out = None
    for t in range(7):
        out = env.step(LEFT if t % 2 else RIGHT)  # shuffle in place, never finishing
        assert out[3] == (t == 6) and not out[2]
    assert out[4]["expert_action"] is None


def test_replay_restores_the_state():
    env, other = HomeGridEnv(), HomeGridEnv()
    obs, info = env.reset(seed=5)
    actions = []
    for action in (RIGHT, RIGHT, UP, PICKUP, DOWN):
        actions.append(action)
        obs, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    obs2, info2 = other.replay(5, actions)
    assert np.array_equal(obs, obs2) and info == info2 and env.world == other.world
    with pytest.raises(ValueError, match="ended after"):
        other.replay(5, run_expert(HomeGridEnv(), seed=5)[0] + [RIGHT])


def test_expert_length_leaves_the_start_state_untouched():
    env = HomeGridEnv()
    plain = HomeGridEnv(expert_length=False)
    for seed in range(10):
        obs, info = env.reset(seed=seed)
        obs2, info2 = plain.reset(seed=seed)
        assert np.array_equal(obs, obs2) and env.world == plain.world
        assert {k: v for k, v in info.items() if k != "expert_length"} == \
            {k: v for k, v in info2.items() if k != "expert_length"}
        assert len(run_expert(env, seed=seed)[0]) == info["expert_length"]


def test_text_views():
    env = HomeGridEnv(render_mode="ansi")
    _, info = env.reset(seed=0)
    text = env.render()
    assert text == env.render_text() and len(text.splitlines()[0]) == 14
    assert sum(ch in ">v<^" for ch in "".join(text.splitlines()[:12])) == 1
    assert info["task"] in info["summary"] and "opens with" in info["summary"]
    assert [env.action_text(a) for a in (0, 4, 7)] == ["move left", "pick up the object in front",
                                                      "pedal the bin in front"]
