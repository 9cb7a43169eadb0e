"""The A* expert, the perturbed behaviour policy, and the statistical check of the dynamics
against the original engine's figures (env_rules A, "Checks run")."""
import heapq
import math

import numpy as np
import pytest

from envs.messenger import SPEC, engine
from envs.messenger.engine import AVATAR, ENEMY, GOAL, MESSAGE, MessengerConfig, custom_state
from envs.messenger.env import MessengerBatch
from envs.messenger.expert import expert_action, plan, step_costs
from envs.messenger.perturbed import PerturbedExpert


def dijkstra_cost(start, target, enemies):
    """Independent least-cost search (no heuristic) for checking A*'s optimality."""
    cost = step_costs(enemies)
    best = {start: 0.0}
    frontier = [(0.0, start)]
    while frontier:
        g, (r, c) = heapq.heappop(frontier)
        if (r, c) == target:
            return g
        if g > best[(r, c)]:
            continue
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            if 0 <= nr < 10 and 0 <= nc < 10:
                ng = g + cost[nr * 10 + nc]
                if ng < best.get((nr, nc), math.inf):
                    best[(nr, nc)] = ng
                    heapq.heappush(frontier, (ng, (nr, nc)))


def path_cells(start, actions):
    deltas = {0: (-1, 0), 1: (1, 0), 2: (0, -1), 3: (0, 1)}
    cells = [start]
    for a in actions:
        r, c = cells[-1]
        cells.append((r + deltas[a][0], c + deltas[a][1]))
    return cells


def test_astar_paths_are_least_cost():
    rng = np.random.default_rng(0)
    for _ in range(200):
        cells = [tuple(int(v) for v in rng.integers(10, size=2)) for _ in range(5)]
        start, target, enemies = cells[0], cells[1], cells[2:]
        actions = plan(start, target, enemies)
        visited = path_cells(start, actions)
        assert visited[-1] == target
        cost = step_costs(enemies)
        assert sum(cost[r * 10 + c] for r, c in visited[1:]) == pytest.approx(
            dijkstra_cost(start, target, enemies))


def test_expert_goes_around_an_enemy_in_the_way():
    start, target, enemy = (4, 1), (4, 7), (4, 4)
    visited = path_cells(start, plan(start, target, [enemy]))
    assert visited[-1] == target
    assert all(math.dist(cell, enemy) >= 2 for cell in visited)
    assert len(visited) - 1 == 10   # the shortest detour that keeps 2 cells away


def test_goal_is_an_obstacle_until_the_message_is_held():
    cfg = MessengerConfig()
    state = custom_state(cfg, {GOAL: (8, 8), MESSAGE: (8, 16), ENEMY: (18, 0), AVATAR: (8, 2)})
    scene = engine.scene(cfg, state)
    assert scene.target == MESSAGE and GOAL in scene.dangers
    visited = path_cells(scene.avatar, plan(scene.avatar, scene.cells[MESSAGE],
                                            [scene.cells[s] for s in scene.dangers]))
    assert all(math.dist(cell, (4, 4)) >= 2 for cell in visited)
    state.carrying[0] = True
    state.present[0, MESSAGE] = False
    scene = engine.scene(cfg, state)
    assert scene.target == GOAL and GOAL not in scene.dangers
    assert expert_action(scene) == 3  # straight right, towards the goal


def _expert_statistics(n, seed0, **config):
    batch = MessengerBatch(n, feedback=True, **config)
    _, infos = batch.reset(range(seed0, seed0 + n))
    lengths = np.zeros(n)
    while not batch.ended.all():
        running = ~batch.ended
        actions = [i["expert_action"] if i["expert_action"] is not None else 4 for i in infos]
        _, _, _, _, infos = batch.step(actions)
        lengths += running
    return batch.state.won.mean(), lengths.mean()


def _random_statistics(n, seed0):
    batch = MessengerBatch(n, feedback=False)
    batch.reset(range(seed0, seed0 + n))
    rng = np.random.default_rng(seed0)
    lengths, picked = np.zeros(n), np.zeros(n, bool)
    while not batch.ended.all():
        running = ~batch.ended
        batch.step(rng.integers(5, size=n))
        lengths += running
        picked |= batch.state.carrying
    won = batch.state.won
    died = batch.terminated & ~won
    return died.mean(), won.mean(), lengths.mean(), picked.mean()


# The original engine's figures (py-vgdl with the paper's three variants, 50-step cap):
# random policy death 0.992, win 0.007, mean length 16.1-16.6, pickup 0.144-0.148;
# A*-style expert win 0.977-0.983, mean length 14.5.

def test_random_policy_statistics():
    death, win, length, pickup = _random_statistics(3000, 0)
    assert death == pytest.approx(0.992, abs=0.006)
    assert win < 0.012
    assert length == pytest.approx(16.4, abs=0.7)
    assert pickup == pytest.approx(0.146, abs=0.025)


def test_expert_statistics():
    win, length = _expert_statistics(1000, 10**6)
    assert win == pytest.approx(0.98, abs=0.02)
    assert length == pytest.approx(14.5, abs=0.6)


@pytest.mark.slow
def test_full_size_statistics():
    death, win, length, pickup = _random_statistics(10000, 10**7)
    assert death == pytest.approx(0.992, abs=0.004)
    assert win < 0.01
    assert length == pytest.approx(16.4, abs=0.5)
    assert pickup == pytest.approx(0.146, abs=0.015)
    win, length = _expert_statistics(4000, 2 * 10**7)
    assert win == pytest.approx(0.98, abs=0.01)
    assert length == pytest.approx(14.5, abs=0.4)


def test_expert_solves_the_reversed_task():
    win, _ = _expert_statistics(300, 0, task_order="goal_first")
    assert win >= 0.9


def test_behaviour_policy_perturbs_ten_to_twenty_percent():
    env = SPEC.make_env(expert_length=False, summary=False)
    policy = SPEC.make_behaviour()
    rng = np.random.default_rng(0)
    fractions, wins, deviations = [], 0, 0
    for seed in range(200):
        obs, info = env.reset(seed=seed)
        policy.reset(rng)
        perturbed = steps = 0
        while True:
            expert = info["expert_action"]
            action = policy.act(env, info, rng)
            perturbed += policy.perturbed
            deviations += policy.perturbed and action != expert
            assert policy.perturbed or action == expert
            obs, _, terminated, truncated, info = env.step(action)
            steps += 1
            if terminated or truncated:
                break
        fractions.append(perturbed / steps)
        wins += info["success"]
    assert 0.10 <= np.mean(fractions) <= 0.20
    assert deviations > 0 and 0.8 <= wins / 200 < 0.98  # sub-optimal, but mostly successful


def test_behaviour_policy_is_seeded_and_configurable():
    def actions(policy, seed):
        env = SPEC.make_env(expert_length=False, summary=False)
        rng = np.random.default_rng(seed)
        obs, info = env.reset(seed=0)
        policy.reset(rng)
        out = []
        for _ in range(15):
            out.append(policy.act(env, info, rng))
            obs, _, terminated, truncated, info = env.step(out[-1])
            if terminated or truncated:
                break
        return out

    assert actions(PerturbedExpert(), 3) == actions(PerturbedExpert(), 3)
    never = PerturbedExpert(burst_probability=0.0)
    actions(never, 0)
    assert not never.perturbed
    with pytest.raises(ValueError, match="burst_probability"):
        PerturbedExpert(burst_probability=1.5)
    with pytest.raises(ValueError, match="burst_length"):
        PerturbedExpert(burst_length=0)
