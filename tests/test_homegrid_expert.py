"""The replanning BFS expert, the perturbed data-collection agent, and the mistake injection of
the paper's hindsight study."""
import numpy as np
import pytest

from envs.homegrid import SPEC
from envs.homegrid.perturbed import (
    MISTAKE_KINDS, MistakeNotApplicable, PerturbedExpert, inject_mistake, mistake_kind, mistake_steps,
)
from envs.homegrid.env import HomeGridEnv
from envs.homegrid.expert import UNREACHABLE, plan, search
from envs.homegrid.world import (
    DROP, LEFT, MOVES, OPEN_ACTIONS, OPPOSITE_MOVE, PICKUP, RIGHT, TASK_TYPES, BinSpec, Layout, Task,
)


def expert_success_rate(task_type: str, seeds) -> tuple[float, list[int]]:
    env = HomeGridEnv(task_types=(task_type,))
    failures = []
    for seed in seeds:
        _, info = env.reset(seed=seed)
        steps = 0
        while True:
            _, _, terminated, truncated, info = env.step(info["expert_action"])
            steps += 1
            if terminated or truncated:
                break
        if not info["success"] or steps != env.steps:
            failures.append(seed)
    return 1 - len(failures) / len(seeds), failures


@pytest.mark.parametrize("task_type", TASK_TYPES)
def test_expert_solves_every_task_type(task_type):
    rate, failures = expert_success_rate(task_type, range(100))
    assert rate >= 0.99, f"{task_type}: failed seeds {failures}"


@pytest.mark.slow
@pytest.mark.parametrize("task_type", TASK_TYPES)
def test_expert_solves_1000_seeded_episodes_per_task_type(task_type):
    rate, failures = expert_success_rate(task_type, range(1000))
    assert rate >= 0.99, f"{task_type}: success {rate:.3f}, failed seeds {failures[:20]}"


def test_expert_replans_after_any_deviation():
    """From the state after any single wrong action, the expert still finishes the task."""
    env = HomeGridEnv(expert_length=False)
    rng = np.random.default_rng(0)
    for seed in range(30):
        _, info = env.reset(seed=seed)
        for _ in range(int(rng.integers(0, 6))):
            _, _, terminated, truncated, info = env.step(info["expert_action"])
            if terminated or truncated:
                break
        else:
            _, _, terminated, truncated, info = env.step(int(rng.choice(MOVES + (PICKUP, DROP))))
            while not (terminated or truncated):
                _, _, terminated, truncated, info = env.step(info["expert_action"])
        assert info["success"], seed


def test_search_is_breadth_first_in_right_down_left_up_order():
    layout = Layout(Task("find", "bottle"), (), {"bottle": (5, 9)}, (3, 7), 0)
    env = HomeGridEnv(expert_length=False)
    env.reset(options={"layout": layout})
    world = env.world
    assert search(world, lambda front: front == (5, 9)) == (RIGHT, 3)
    assert search(world, lambda front: front == (4, 7)) == (None, 0)
    assert search(world, lambda front: front == (0, 0))[1] == UNREACHABLE
    # With the agent boxed in by objects the goal is unreachable and the plan says so.
    boxed = Layout(Task("get", "bottle"), (BinSpec("recycling bin", (1, 9), "pedal"),),
                   {"bottle": (5, 9), "fruit": (2, 8), "papers": (1, 7)}, (1, 8), 0)
    env.reset(options={"layout": boxed})
    assert plan(env.world, boxed.task).moves == UNREACHABLE


def test_expert_handles_a_bin_holding_another_object():
    """Clean-up into a bin that already holds something: empty it first, then put ours in."""
    bins = (BinSpec("recycling bin", (1, 9), "lift", state="open", contains="fruit"),)
    layout = Layout(Task("cleanup", "bottle", bin="recycling bin"), bins, {"bottle": (3, 8)}, (4, 7), 2)
    env = HomeGridEnv()
    _, info = env.reset(options={"layout": layout})
    assert info["expert_length"] is not None
    total = 0.0
    while True:
        _, reward, terminated, truncated, info = env.step(info["expert_action"])
        total += reward
        if terminated or truncated:
            break
    assert info["success"] and total == 1.5
    assert env.world.things["recycling bin"].contents == ("bottle",) and env.world.things["fruit"].pos is not None


# --- the perturbed agent -------------------------------------------------------------------------
def rollouts(policy, n, seed=0, **env_kwargs):
    env = HomeGridEnv(expert_length=False, **env_kwargs)
    rng = np.random.default_rng(seed)
    stats = []
    for episode in range(n):
        _, info = env.reset(seed=episode)
        policy.reset(rng)
        while True:
            expert_action = info["expert_action"]
            action = policy.act(env, info, rng)
            assert (action != expert_action) == policy.perturbed
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
        stats.append((policy.noise, policy.num_perturbed, policy.num_steps, info["success"]))
    return np.array(stats, dtype=float)


def test_noise_rate_is_within_the_configured_range():
    policy = SPEC.make_behaviour()
    stats = rollouts(policy, 150)
    noise, perturbed, steps, success = stats.T
    assert np.all((noise >= 0.1) & (noise <= 0.2))
    pooled = perturbed.sum() / steps.sum()
    per_trajectory = np.mean(perturbed / steps)
    assert 0.1 <= pooled <= 0.2, pooled
    assert 0.1 <= per_trajectory <= 0.2, per_trajectory
    assert success.mean() >= 0.95  # the expert recovers from the perturbations
    high = rollouts(PerturbedExpert(noise_range=(0.4, 0.5)), 60)
    assert 0.4 <= high[:, 1].sum() / high[:, 2].sum() <= 0.5


def test_perturbation_kinds():
    assert [mistake_kind(a) for a in (LEFT, PICKUP, DROP, 6, 7)] == \
        ["navigation", "pick_drop", "pick_drop", "pick_drop", "bin"]
    env = HomeGridEnv(expert_length=False)
    policy = PerturbedExpert(noise_range=(1.0, 1.0), kinds=("navigation",))
    rng = np.random.default_rng(1)
    for seed in range(10):
        _, info = env.reset(seed=seed)
        policy.reset(rng)
        for _ in range(20):
            expert_action = info["expert_action"]
            action = policy.act(env, info, rng)
            if expert_action in MOVES:
                assert policy.perturbed and action == OPPOSITE_MOVE[expert_action]
            else:
                assert not policy.perturbed and action == expert_action
            _, _, terminated, truncated, info = env.step(action)
            if terminated or truncated:
                break
    with pytest.raises(ValueError, match="noise_range"):
        PerturbedExpert(noise_range=(0.3, 0.1))
    with pytest.raises(ValueError, match="unknown"):
        PerturbedExpert(kinds=("teleport",))


def test_unrecoverable_bin_mistakes_are_skipped_by_default():
    """A wrong opening action on the first bin (broken for 200 ticks) is never made."""
    always = PerturbedExpert(noise_range=(1.0, 1.0), kinds=("bin",))
    first_bin = BinSpec("recycling bin", (1, 9), "pedal", reset_broken_after=200)
    layout = Layout(Task("open", "recycling bin"), (first_bin,), {}, (1, 8), 1)
    env = HomeGridEnv(expert_length=False)
    _, info = env.reset(options={"layout": layout})
    always.reset(np.random.default_rng(0))
    assert always.act(env, info, np.random.default_rng(0)) == 7 and not always.perturbed
    careless = PerturbedExpert(noise_range=(1.0, 1.0), kinds=("bin",), recoverable_only=False)
    careless.reset(np.random.default_rng(0))
    assert careless.act(env, info, np.random.default_rng(0)) in (8, 9) and careless.perturbed


# --- the hindsight mistake study -----------------------------------------------------------------
@pytest.mark.parametrize("mistake", MISTAKE_KINDS)
def test_inject_mistake(mistake):
    seed, steps = next((s, n) for s in range(200) if (n := mistake_steps(s, mistake, task_types=("open", "get"))))
    probe = inject_mistake(seed, steps[0], mistake, task_types=("open", "get"))
    expected = {"navigation": {"wrong_way"}, "pick_drop": {"drop_instead_of_pick", "pick_instead_of_drop"},
                "bin": {"wrong_bin_action"}}[mistake]
    assert probe.info["hindsight"].key in expected
    assert probe.expert_action == probe.info["expert_action"] is not None
    if mistake == "navigation":
        assert probe.expert_action == OPPOSITE_MOVE[probe.mistake_action]  # go back
    if mistake == "bin":
        assert probe.mistake_action in OPEN_ACTIONS
    replayed = HomeGridEnv(task_types=("open", "get"), expert_length=False)
    obs, info = replayed.replay(seed, probe.prefix)
    assert np.array_equal(obs, probe.obs) and info == probe.info and replayed.world == probe.env.world
    not_applicable = next((n for n in range(steps[-1]) if n not in steps), None)
    if not_applicable is not None:
        with pytest.raises(MistakeNotApplicable, match="mistake_steps"):
            inject_mistake(seed, not_applicable, mistake, task_types=("open", "get"))
    with pytest.raises(MistakeNotApplicable, match="finished"):
        inject_mistake(seed, 1000, mistake, task_types=("open", "get"))


def test_mistake_probe_counts_for_a_500_run_study():
    """Every mistake type turns up along expert episodes often enough for a 500-probe study."""
    counts = {m: 0 for m in MISTAKE_KINDS}
    for seed in range(20):
        for mistake in MISTAKE_KINDS:
            counts[mistake] += len(mistake_steps(seed, mistake))
    assert counts["navigation"] > 100 and counts["pick_drop"] > 10 and counts["bin"] > 3
