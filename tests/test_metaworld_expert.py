"""The MetaWorld expert: phase detection on hand-made observations, the disturbance schedules,
the behaviour policy, and the expert's success rates."""
import numpy as np
import pytest

from envs.metaworld import feedback as F
from envs.metaworld import tasks as T
from envs.metaworld.perturbed import (
    DATA_DISTURBANCES, EVAL_DISTURBANCES, NO_DISTURBANCES, DisturbedExpert, make_behaviour,
)
from envs.metaworld.env import MetaWorldMacroEnv
from envs.metaworld.expert import expert_action

ASSEMBLY, HAMMER = T.TASKS["assembly"], T.TASKS["hammer"]


def observation(hand, opening, tool, goal):
    """A 39-d metaworld observation with only the fields the expert reads filled in."""
    obs = np.zeros(39)
    obs[0:3], obs[3], obs[4:7], obs[36:39] = hand, opening, tool, goal
    return obs


# Assembly scene: wrench handle grasp point (0.11, 0.6, 0.02); peg top (0, 0.8, 0.1), so the
# hand hooks the nut over the peg from (0.12, 0.8, 0.24).
WRENCH, PEG = (0.13, 0.6, 0.02), (0.0, 0.8, 0.1)
ASSEMBLY_CASES = [
    # (hand, opening, wrench, expected position, expected gripper, foresight key)
    ((-0.15, 0.45, 0.30), 1.0, WRENCH, T.ABOVE_TOOL, T.GRIPPER_RELAX, "reach_tool"),
    ((-0.15, 0.45, 0.30), 0.5, WRENCH, T.ABOVE_TOOL, T.GRIPPER_OPEN, "reach_tool"),
    ((0.20, 0.60, 0.09), 1.0, WRENCH, T.RAISE_GRIPPER, T.GRIPPER_RELAX, "raise_gripper"),
    ((0.11, 0.60, 0.10), 1.0, WRENCH, T.GRASP_HEIGHT, T.GRIPPER_CLOSE, "grasp_tool"),
    ((0.11, 0.60, 0.10), 0.3, WRENCH, T.HOLD, T.GRIPPER_OPEN, "open_gripper"),
    ((0.11, 0.60, 0.05), 0.8, WRENCH, T.GRASP_HEIGHT, T.GRIPPER_CLOSE, "grasp_tool"),
    ((0.11, 0.60, 0.05), 0.5, WRENCH, T.LIFT_TOOL, T.GRIPPER_CLOSE, "lift_tool"),
    ((0.11, 0.60, 0.24), 0.5, (0.13, 0.6, 0.21), T.TO_GOAL, T.GRIPPER_CLOSE, "move_to_goal"),
    ((0.12, 0.80, 0.23), 0.5, (0.14, 0.8, 0.20), T.AIM, T.GRIPPER_CLOSE, "place_tool"),
    ((0.12, 0.80, 0.06), 0.5, (0.14, 0.8, 0.03), T.LIFT_TOOL, T.GRIPPER_CLOSE, "lift_tool"),
]

# Hammer scene: handle grasp point (-0.04, 0.45, 0.018); strike point (0.05, 0.71, 0.16).
HAMMER_ON_TABLE, NAIL = (0.0, 0.45, 0.028), (0.24, 0.74, 0.11)
HAMMER_CASES = [
    ((0.20, 0.45, 0.20), 1.0, HAMMER_ON_TABLE, T.ABOVE_TOOL, T.GRIPPER_RELAX, "reach_tool"),
    ((0.05, 0.45, 0.08), 1.0, HAMMER_ON_TABLE, T.RAISE_GRIPPER, T.GRIPPER_RELAX, "raise_gripper"),
    ((-0.04, 0.45, 0.10), 1.0, HAMMER_ON_TABLE, T.GRASP_HEIGHT, T.GRIPPER_RELAX, "grasp_tool"),
    ((-0.04, 0.45, 0.10), 0.5, HAMMER_ON_TABLE, T.HOLD, T.GRIPPER_OPEN, "open_gripper"),
    ((-0.04, 0.45, 0.05), 0.9, HAMMER_ON_TABLE, T.GRASP_HEIGHT, T.GRIPPER_CLOSE, "grasp_tool"),
    ((-0.04, 0.45, 0.05), 0.5, HAMMER_ON_TABLE, T.AIM, T.GRIPPER_CLOSE, "lift_tool"),
    ((0.05, 0.50, 0.16), 0.5, (0.09, 0.5, 0.14), T.TO_GOAL, T.GRIPPER_CLOSE, "move_to_goal"),
]


@pytest.mark.parametrize("hand, opening, tool, position, gripper, key", ASSEMBLY_CASES)
def test_assembly_phase_detection(hand, opening, tool, position, gripper, key):
    action = expert_action(ASSEMBLY, observation(hand, opening, tool, PEG))
    assert action.tolist() == [position, gripper] and action.dtype == np.int64
    assert F.phase_key(ASSEMBLY, action[0]) == key


@pytest.mark.parametrize("hand, opening, tool, position, gripper, key", HAMMER_CASES)
def test_hammer_phase_detection(hand, opening, tool, position, gripper, key):
    action = expert_action(HAMMER, observation(hand, opening, tool, NAIL))
    assert action.tolist() == [position, gripper]
    assert F.phase_key(HAMMER, action[0]) == key


def test_target_points_of_the_macro_library():
    obs = observation((0.0, 0.6, 0.2), 1.0, WRENCH, PEG)
    point = lambda task, position, o=obs: T.target_point(task, position, o).round(6).tolist()
    assert point(ASSEMBLY, T.RAISE_GRIPPER) == [0.0, 0.6, 0.3]
    assert point(ASSEMBLY, T.HOLD) == [0.0, 0.6, 0.2]
    assert point(ASSEMBLY, T.ABOVE_TOOL) == [0.11, 0.6, 0.12]
    assert point(ASSEMBLY, T.GRASP_HEIGHT) == [0.11, 0.6, 0.05]
    assert point(ASSEMBLY, T.LIFT_TOOL) == [0.0, 0.6, 0.24]
    # The peg targets carry the hand's x offset from the grasp point (here -0.11).
    assert point(ASSEMBLY, T.AIM) == [0.01, 0.8, 0.04]
    assert point(ASSEMBLY, T.TO_GOAL) == [0.01, 0.795, 0.24]
    hammer_obs = observation((0.0, 0.4, 0.2), 1.0, HAMMER_ON_TABLE, NAIL)
    assert point(HAMMER, T.AIM, hammer_obs) == [0.05, 0.4, 0.16]
    assert point(HAMMER, T.TO_GOAL, hammer_obs) == point(HAMMER, T.LIFT_TOOL, hammer_obs) == [0.05, 0.71, 0.16]
    with pytest.raises(ValueError, match="position id 7"):
        T.target_point(ASSEMBLY, 7, obs)


def test_disturbance_schedules():
    for schedule, gap in ((DATA_DISTURBANCES, (3, 7)), (EVAL_DISTURBANCES, (4, 8))):
        for seed in range(300):
            forced = schedule.draw(np.random.default_rng(seed), n_position_ids=6, horizon=30)
            steps = sorted(forced)
            bursts = np.split(steps, np.flatnonzero(np.diff(steps) > 1) + 1)
            assert 2 <= steps[0] <= 6 and 1 <= len(bursts) <= 3
            for burst in bursts:
                assert len(burst) <= 3 and len({forced[t] for t in burst}) == 1
                assert all(0 <= forced[t] < 6 for t in burst)
            for before, after in zip(bursts, bursts[1:]):
                assert gap[0] + 1 <= after[0] - before[-1] <= gap[1] + 1
    assert NO_DISTURBANCES.draw(np.random.default_rng(0), 7, 30) == {}


def test_behaviour_policy_disturbs_and_keeps_the_gripper():
    env = MetaWorldMacroEnv(task="hammer")
    policy = make_behaviour()
    rng = np.random.default_rng(3)
    _, info = env.reset(seed=3)
    policy.reset(rng)
    log = []
    while True:
        action = policy.act(env, info, rng)
        log.append((action, info["expert_action"], policy.disturbed))
        assert policy.perturbed == (policy.disturbed and not F.same_action(HAMMER, action, info["expert_action"]))
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break
    disturbed = [t for t, (*_, d) in enumerate(log) if d]
    assert disturbed and 2 <= disturbed[0] <= 6
    for t, (action, expert, was_disturbed) in enumerate(log):
        if was_disturbed:
            assert action[0] < HAMMER.n_position_ids and action[1] == log[t - 1][0][1]
        else:
            assert np.array_equal(action, expert)
    with pytest.raises(ValueError, match="expert_action"):
        policy.act(env, {"expert_action": None}, rng)
    clean = DisturbedExpert(NO_DISTURBANCES)
    clean.reset(rng)
    _, info = env.reset(seed=3)
    assert np.array_equal(clean.act(env, info, rng), info["expert_action"]) and not clean.perturbed


def success_rate(task, seeds, disturbances):
    env = MetaWorldMacroEnv(task=task)
    policy = make_behaviour(disturbances=disturbances)
    successes = []
    for seed in seeds:
        _, info = env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        policy.reset(rng)
        while True:
            _, _, terminated, truncated, info = env.step(policy.act(env, info, rng))
            if terminated or truncated:
                break
        successes.append(info["success"])
    return float(np.mean(successes))


@pytest.mark.parametrize("task", ["assembly", "hammer"])
def test_clean_expert_succeeds_on_a_few_seeds(task):
    assert success_rate(task, range(200, 208), disturbances=False) == 1.0


@pytest.mark.slow
@pytest.mark.parametrize("task, clean_floor, disturbed_floor", [("assembly", 0.95, 0.6), ("hammer", 0.8, 0.6)])
def test_expert_success_over_100_seeds(task, clean_floor, disturbed_floor):
    clean = success_rate(task, range(100), disturbances=False)
    disturbed = success_rate(task, range(100), disturbances=True)
    print(f"{task}: clean {clean:.2f}, with data disturbances {disturbed:.2f}")
    assert clean >= clean_floor and disturbed >= disturbed_floor
