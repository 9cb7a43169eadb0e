"""The recovering expert: phase rules that pick a macro-action from the current observation.

Derived from metaworld's stock v3 scripted policies for assembly and hammer and the official
LTDT rewrite of them (env_rules C.3), which added "raise" and "wait for the gripper" branches.
Every decision is a function of the current observation alone, so after a disturbance the expert
picks up from wherever the arm and the tool are. Where the official rules stall under v3 physics
we changed them (each change is marked in a comment):
  * close to the tool but low: always raise (the official rule could hold still for ever);
  * fingers shut above the handle (closed on nothing): hold still and open them first;
  * assembly: lower onto the peg only once the wrench is above the peg's top, else lift it;
  * hammer: stay at the handle until the fingers have closed, close only within 5 cm of it,
    and head for the nail once within 4 cm (not 2 cm) of its x and height.
Clean success over seeds 0..99: 100% on both tasks (tests/test_metaworld_expert.py, slow).
"""
from __future__ import annotations

import numpy as np

from envs.metaworld import tasks as T


def _assembly_position(obs: np.ndarray) -> int:
    task = T.TASKS["assembly"]
    hand, opening = obs[0:3], obs[3]
    grasp = T.grasp_point(task, obs)
    peg = T.goal_point(task, obs)
    xy_to_grasp = np.linalg.norm(hand[:2] - grasp[:2])
    height = abs(hand[2] - grasp[2])
    if xy_to_grasp > 0.02 and height >= 0.06:
        # Away from the wrench. Close to it but low: raise first, so the fingers do not knock it.
        # (The official rule held still instead when the hand was above 0.2, which never ends.)
        if xy_to_grasp < 0.2 and hand[2] < grasp[2] + 0.1:
            return T.RAISE_GRIPPER
        return T.ABOVE_TOOL
    if 0.05 < height <= 0.12 and opening < 0.6:
        # Added: above the handle with the fingers (nearly) shut, e.g. closed on nothing after a
        # disturbance; they would rest on the handle. Hold still until they have opened.
        return T.HOLD
    if np.linalg.norm(grasp[:2] - peg[:2]) <= 0.02:  # the wrench is lined up with the peg
        wrench_z, peg_top_z = obs[6], obs[38]
        if wrench_z > peg_top_z - 0.02:  # added check: and above the peg's top, so it can go down
            return T.AIM
        if height <= 0.05 and opening <= 0.6:  # added: held but too low; lift it clear first
            return T.LIFT_TOOL
    if height > 0.05 or opening > 0.6:  # not yet down on the handle, or not yet closed
        return T.GRASP_HEIGHT
    if abs(hand[2] - peg[2]) > 0.04:
        return T.LIFT_TOOL
    return T.TO_GOAL


def _assembly_gripper(obs: np.ndarray) -> int:
    task = T.TASKS["assembly"]
    hand, opening = obs[0:3], obs[3]
    grasp = T.grasp_point(task, obs)
    height = abs(hand[2] - grasp[2])
    far = np.linalg.norm(hand[:2] - grasp[:2]) > 0.02 or height > 0.12
    shut_above = 0.05 < height <= 0.12 and opening < 0.6  # added, see _assembly_position
    if far or shut_above:
        return T.GRIPPER_OPEN if opening < 0.9 else T.GRIPPER_RELAX
    return T.GRIPPER_CLOSE


def _hammer_position(obs: np.ndarray) -> int:
    task = T.TASKS["hammer"]
    hand, opening = obs[0:3], obs[3]
    grasp = T.grasp_point(task, obs)
    strike = T.goal_point(task, obs)
    xy_to_grasp = np.linalg.norm(hand[:2] - grasp[:2])
    if xy_to_grasp > 0.04:
        if xy_to_grasp < 0.2 and hand[2] < grasp[2] + 0.1:
            return T.RAISE_GRIPPER  # official: hold still above 0.1, a deadlock in v3
        return T.ABOVE_TOOL
    on_table = grasp[2] < 0.03
    if abs(hand[2] - grasp[2]) > 0.05 and on_table:  # above the hammer lying on the table
        return T.HOLD if opening < 0.8 else T.GRASP_HEIGHT  # wait until the fingers are open
    # Added (as in assembly): stay at the handle until the fingers have closed on it. With 4
    # simulator steps per macro step the stock rule lifts away before the grip holds.
    if on_table and opening > 0.6:
        return T.GRASP_HEIGHT
    # Official threshold 0.02; at 0.04 the last centimetres of x and height are made up on the
    # way to the nail (the controller clips per axis, so the diagonal costs no extra steps).
    if np.linalg.norm(hand[[0, 2]] - strike[[0, 2]]) > 0.04:
        return T.AIM
    return T.TO_GOAL


def _hammer_gripper(obs: np.ndarray) -> int:
    task = T.TASKS["hammer"]
    hand, opening = obs[0:3], obs[3]
    grasp = T.grasp_point(task, obs)
    height = abs(hand[2] - grasp[2])
    far = np.linalg.norm(hand[:2] - grasp[:2]) > 0.04 or height > 0.1
    # Changed from the stock rule (close within 10 cm): on the table, close only within 5 cm, so
    # the fingers are still open when they reach the handle, and never while waiting for them
    # to open (the official rules could deadlock there, closing while waiting).
    if far or (grasp[2] < 0.03 and height > 0.05):
        return T.GRIPPER_OPEN if opening < 0.9 else T.GRIPPER_RELAX
    return T.GRIPPER_CLOSE


def expert_action(task: T.TaskConfig, obs: np.ndarray) -> np.ndarray:
    """The expert's macro-action for the 39-d observation ``obs``: int64 [2] (position, gripper)."""
    if task.name == "assembly":
        return np.array([_assembly_position(obs), _assembly_gripper(obs)], dtype=np.int64)
    return np.array([_hammer_position(obs), _hammer_gripper(obs)], dtype=np.int64)
