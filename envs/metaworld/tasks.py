"""The two MetaWorld tasks LTDT uses and their macro-action library (NumPy only).

The paper calls MetaWorld's action space discrete. It means the macro-actions of the official code:
the agent picks a *position id* (a named 3-D target point computed from the current observation)
and a *gripper level*; a proportional controller then drives the arm to that point for a few
simulator steps (``envs.metaworld.env``). This module holds the per-task constants and the
mapping (position id, observation) -> target point.

Observation layout (MetaWorld v3, goal observable, 39 floats): ``[0:3]`` hand xyz, ``[3]``
gripper opening in [0, 1] (1 = open), ``[4:7]`` tool position (assembly: the wrench's nut site;
hammer: the hammer body), ``[7:11]`` its quaternion, ``[11:18]`` a second object (hammer: the
nail), ``[18:36]`` the same 18 values one simulator step earlier, ``[36:39]`` the goal (assembly:
the top of the peg; hammer: the nail's goal site).
"""
from __future__ import annotations

import dataclasses

import numpy as np

# Position ids, shared by both tasks so that a model pre-trained on assembly adapts to hammer
# with the same action head. The names say what the target point is.
RAISE_GRIPPER = 0  # the hand, 10 cm higher
HOLD = 1  # the hand where it is (the expert uses it to wait while the gripper opens)
ABOVE_TOOL = 2  # 10 cm above the tool's grasp point
AIM = 3  # assembly: down over the peg; hammer: the goal's x and height, the hand's y
GRASP_HEIGHT = 4  # 3 cm above the tool's grasp point
LIFT_TOOL = 5  # assembly: the peg's height above the hand; hammer: an alias of TO_GOAL
TO_GOAL = 6  # assembly: over the peg; hammer: the nail-striking point
N_POSITION_IDS = 7  # the official code's 7-way position head
GRIPPER_OPEN, GRIPPER_RELAX, GRIPPER_CLOSE = 0, 1, 2
N_GRIPPER_LEVELS = 3

POSITION_NAMES = (
    "raise_gripper", "hold", "above_tool", "aim", "grasp_height", "lift_tool", "to_goal",
)
GRIPPER_NAMES = ("open", "relax", "close")

# Fixed offsets of the stock metaworld v3 scripted policies (facts, not code).
WRENCH_GRASP_OFFSET = np.array([-0.02, 0.0, 0.0])  # grasp point of the wrench handle
PEG_TARGET_OFFSET = np.array([0.12, 0.0, 0.14])  # where the hand goes to hook the nut on the peg
HAMMER_GRASP_OFFSET = np.array([-0.04, 0.0, -0.01])  # grasp point of the hammer handle
HAMMER_STRIKE_POINT = np.array([0.05, 0.71, 0.16])  # hand position that drives the nail home


@dataclasses.dataclass(frozen=True)
class TaskConfig:
    """Constants of one task.

    Attributes:
      name: the task description given to the model (``info["task"]``).
      env_name: the metaworld v3 environment.
      tool, goal: the objects' names, used to word the language.
      substeps: most simulator steps per macro step (official code: 7 assembly, 4 hammer).
      grip_efforts: grab effort of each gripper level (official code: assembly 0.2 to close,
        hammer 0.8; -0.2 opens).
      n_position_ids: position ids with their own target point; a random disturbance draws from
        ``range(n_position_ids)`` (hammer has 6: id 6 is an alias of id 5).
    """

    name: str
    env_name: str
    tool: str
    goal: str
    substeps: int
    grip_efforts: tuple[float, float, float]
    n_position_ids: int


TASKS = {
    "assembly": TaskConfig("assembly", "assembly-v3", "wrench", "peg", 7, (-0.2, 0.0, 0.2), 7),
    "hammer": TaskConfig("hammer", "hammer-v3", "hammer", "nail", 4, (-0.2, 0.0, 0.8), 6),
}


def get_task(name: str) -> TaskConfig:
    """The ``TaskConfig`` named ``name``; an unknown name lists the known ones."""
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown MetaWorld task {name!r}; choose one of {sorted(TASKS)}") from None


def canonical_position(task: TaskConfig, position: int) -> int:
    """The position id with aliases resolved: hammer's id 5 is the same point as id 6."""
    if task.name == "hammer" and position == LIFT_TOOL:
        return TO_GOAL
    return int(position)


def grasp_point(task: TaskConfig, obs: np.ndarray) -> np.ndarray:
    """Where the fingers close on the tool: [3]."""
    offset = WRENCH_GRASP_OFFSET if task.name == "assembly" else HAMMER_GRASP_OFFSET
    return obs[4:7] + offset


def goal_point(task: TaskConfig, obs: np.ndarray) -> np.ndarray:
    """The hand position that completes the task (before the grip correction): [3]."""
    if task.name == "assembly":
        return obs[36:39] + PEG_TARGET_OFFSET
    return HAMMER_STRIKE_POINT.copy()


def target_point(task: TaskConfig, position: int, obs: np.ndarray) -> np.ndarray:
    """The 3-D point position id ``position`` names, from the 39-d observation ``obs``: [3].

    The points are those of the official macro-action library (env_rules C.2), recomputed from
    the current observation, so a target that depends on the hand moves with it.
    """
    if not 0 <= position < N_POSITION_IDS:
        raise ValueError(f"position id {position} is out of range; use 0..{N_POSITION_IDS - 1}")
    hand = obs[0:3]
    grasp = grasp_point(task, obs)
    goal = goal_point(task, obs)
    position = canonical_position(task, position)
    if position == RAISE_GRIPPER:
        return hand + np.array([0.0, 0.0, 0.1])
    if position == HOLD:
        return hand.copy()
    if position == ABOVE_TOOL:
        return grasp + np.array([0.0, 0.0, 0.1])
    if position == GRASP_HEIGHT:
        return grasp + np.array([0.0, 0.0, 0.03])
    if task.name == "assembly":
        # The hand holds the wrench off its grasp point; shift the peg target by that x offset.
        grip_dx = hand[0] - grasp[0]
        if position == AIM:
            return goal + np.array([grip_dx, 0.0, -0.2])
        if position == LIFT_TOOL:
            return np.array([hand[0], hand[1], goal[2]])
        return goal + np.array([grip_dx, -0.005, 0.0])  # TO_GOAL
    if position == AIM:
        return np.array([goal[0], hand[1], goal[2]])
    return goal  # TO_GOAL
