"""MetaWorld assembly / hammer behind a discrete macro-action layer (NumPy and MuJoCo, no JAX).

One macro step: the agent gives ``(position id, gripper level)``; the position id names a 3-D
target point computed from the observation at the start of the step (``tasks.target_point``);
a proportional controller with gain 10 then drives the hand towards it for at most 7 (assembly)
or 4 (hammer) simulator steps, stopping early once every axis is within 1e-4 and the fingers are
still, while the gripper applies the level's grab effort. Episodes end (``terminated``) on
metaworld's ``info["success"]``, or are truncated after 30 macro steps; metaworld's own episode
never ends by itself (its limit is 500 simulator steps, which 30 macro steps never reach).

Each ``info`` carries the protocol's keys (``envs.base``) plus ``executed_action`` (the action
actually run, which differs from the one given on a forced disturbance) and ``disturbed``.

Scenes: ``reset(seed=s)`` draws the task's random layout (assembly: the peg; hammer: the hammer)
from ``np.random.default_rng(s)``, so a seed always gives the same scene. These are not the scenes
metaworld's own ``seed=`` constructor or the official v2 code give for the same number.
"""
from __future__ import annotations

import os
import pickle
from typing import Any

import gymnasium
import numpy as np

from envs.metaworld import perturbed as B
from envs.metaworld import expert as E
from envs.metaworld import feedback as F
from envs.metaworld import tasks as T

STATE_DIM = 10
FULL_OBS_DIM = 39
SIM_STEP_LIMIT = 500  # metaworld raises past this many simulator steps per episode
REWARDS = ("sparse", "shaped")
SUCCESS_BONUS_SHAPED = 20.0  # official code: +20 on success, +-0.5 per step for (not) matching


def _make_simulator(task: T.TaskConfig, render_mode: str | None = None):
    """A goal-observable metaworld v3 environment for ``task`` (scene set at each reset); with
    ``render_mode="rgb_array"`` it draws through MuJoCo's offscreen renderer."""
    try:
        from metaworld.env_dict import ALL_V3_ENVIRONMENTS
    except ImportError as err:  # pragma: no cover - depends on the installation
        raise ImportError(
            "the MetaWorld environment needs metaworld and MuJoCo: pip install metaworld==3.1.1 "
            f"(it brings mujoco==3.3.0); import failed with: {err}"
        ) from None
    return ALL_V3_ENVIRONMENTS[task.env_name](render_mode=render_mode)


def _choose_offscreen_gl() -> None:
    """EGL for MuJoCo's offscreen renderer where there is no display and ``MUJOCO_GL`` does not
    choose: gymnasium's renderer would try GLFW first, which aborts the process without a display."""
    if "MUJOCO_GL" not in os.environ and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        os.environ["MUJOCO_GL"] = "egl"


class MetaWorldMacroEnv(gymnasium.Env):
    """Gymnasium environment: MetaWorld with (position id, gripper level) macro-actions.

    Args:
      task: ``"assembly"`` or ``"hammer"``.
      full_obs: observe metaworld's 39-d vector instead of the compact 10-d state.
      reward: ``"sparse"`` (the paper: 1 on success) or ``"shaped"`` (the official code's
        evaluation reward: +0.5 when the action matches the expert's, else -0.5, +20 on success;
        its data-collection reward differed slightly, 0.5 x match - 1 on disturbed steps).
      disturbances: force random disturbances over the agent's actions (evaluation with
        disturbances, as the paper describes); ``info["disturbed"]`` marks those steps.
      goal_in_state: put the goal position in slots 7:10 of the compact state. For hammer the
        official code put zeros there (``goal_in_state=False``); the goal is fixed in hammer, so
        this only changes what the state looks like, not what the agent can know.
      with_expert_length: on reset, run the clean expert from the same scene to fill
        ``info["expert_length"]`` (doubles the cost of a reset; cached per seed).
      max_macro_steps: the episode cap.
      substeps: simulator steps per macro step at most (default: the task's, 7 or 4).
      gain: the proportional controller's gain.
      render_mode: ``"ansi"`` (the state in words) or ``"rgb_array"`` (metaworld's camera picture,
        [480, 480, 3] uint8, through MuJoCo's offscreen renderer; with no display and no
        ``MUJOCO_GL``, it sets ``MUJOCO_GL=egl``).

    Observation: float32 [10] = hand xyz, gripper opening, tool xyz, goal xyz (or [39]).
    Action: int [2] = (position id 0..6, gripper level 0..2: open, relax, close).
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 10}

    def __init__(
        self,
        task: str = "assembly",
        full_obs: bool = False,
        reward: str = "sparse",
        disturbances: bool = False,
        goal_in_state: bool = True,
        with_expert_length: bool = False,
        max_macro_steps: int = 30,
        substeps: int | None = None,
        gain: float = 10.0,
        render_mode: str | None = None,
    ):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r}: use None, 'ansi' (text) or 'rgb_array' (a picture)")
        self.render_mode = render_mode
        if render_mode == "rgb_array":
            _choose_offscreen_gl()
        self.task = T.get_task(task)
        if reward not in REWARDS:
            raise ValueError(f"unknown reward {reward!r}; choose one of {REWARDS}")
        self.substeps = int(substeps if substeps is not None else self.task.substeps)
        if self.substeps < 1 or max_macro_steps < 1:
            raise ValueError(f"substeps ({self.substeps}) and max_macro_steps ({max_macro_steps}) must be >= 1")
        if self.substeps * max_macro_steps > SIM_STEP_LIMIT:
            raise ValueError(
                f"max_macro_steps={max_macro_steps} x substeps={self.substeps} exceeds metaworld's "
                f"{SIM_STEP_LIMIT}-step episode limit; lower one of them"
            )
        self.full_obs = full_obs
        self.reward_kind = reward
        self.disturbances = disturbances
        self.goal_in_state = goal_in_state
        self.with_expert_length = with_expert_length
        self.max_macro_steps = int(max_macro_steps)
        self.gain = float(gain)
        dim = FULL_OBS_DIM if full_obs else STATE_DIM
        self.observation_space = gymnasium.spaces.Box(-np.inf, np.inf, (dim,), np.float32)
        self.action_space = gymnasium.spaces.MultiDiscrete([T.N_POSITION_IDS, T.N_GRIPPER_LEVELS])
        self._sim = _make_simulator(self.task, "rgb_array" if render_mode == "rgb_array" else None)
        self._expert_lengths: dict[int, int | None] = {}
        self._obs: np.ndarray | None = None  # the 39-d observation, float64
        self._expert: np.ndarray | None = None
        self._forced: dict[int, int] = {}
        self._t = 0
        self._previous_gripper: int | None = None
        self._done = True

    # --- the simulator -------------------------------------------------------------------------

    def _scene(self, seed: int) -> np.ndarray:
        """The random layout vector metaworld's reset reads (peg or hammer position)."""
        space = self._sim._random_reset_space
        return np.random.default_rng(seed).uniform(space.low, space.high)

    def _reset_simulator(self, seed: int) -> np.ndarray:
        from metaworld.types import Task

        data = {"env_cls": type(self._sim), "rand_vec": self._scene(seed), "partially_observable": False}
        self._sim.set_task(Task(env_name=self.task.env_name, data=pickle.dumps(data)))
        obs, _ = self._sim.reset()
        return obs

    def _drive(self, obs: np.ndarray, action: np.ndarray) -> tuple[np.ndarray, bool, int]:
        """Run one macro-action from ``obs``: returns (39-d obs, success, simulator steps)."""
        target = T.target_point(self.task, int(action[0]), obs)
        effort = self.task.grip_efforts[int(action[1])]
        success = False
        steps = 0
        for _ in range(self.substeps):
            command = np.clip(self.gain * (target - obs[0:3]), -1.0, 1.0)
            opening_before = obs[3]
            obs, _, _, _, sim_info = self._sim.step(np.append(command, effort).astype(np.float32))
            steps += 1
            if sim_info["success"]:  # stays true: the nut sits on the peg / the nail is in
                success = True
                break
            # Stop early once the hand is on target (1e-4 per axis, as the official code) and,
            # unlike it, the fingers have stopped moving: "hold" then still waits for the
            # gripper, where the official check ended the step before simulating anything.
            if np.all(np.abs(target - obs[0:3]) < 1e-4) and abs(obs[3] - opening_before) < 1e-4:
                break
        return obs, success, steps

    def _state(self, obs: np.ndarray) -> np.ndarray:
        if self.full_obs:
            return obs.astype(np.float32)
        goal = obs[36:39] if (self.goal_in_state or self.task.name == "assembly") else np.zeros(3)
        return np.concatenate([obs[0:4], obs[4:7], goal]).astype(np.float32)

    def _run_clean_expert(self, seed: int) -> int | None:
        """Macro steps the expert needs from ``seed``'s scene, or None if it fails in the cap."""
        obs = self._reset_simulator(seed)
        for t in range(self.max_macro_steps):
            obs, success, _ = self._drive(obs, E.expert_action(self.task, obs))
            if success:
                return t + 1
        return None

    # --- gymnasium API ------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:
            seed = int(self.np_random.integers(2**31 - 1))
        expert_length = None
        if self.with_expert_length:
            if seed not in self._expert_lengths:
                self._expert_lengths[seed] = self._run_clean_expert(seed)
            expert_length = self._expert_lengths[seed]
        self._obs = self._reset_simulator(seed)
        self._t = 0
        self._done = False
        self._previous_gripper = None
        # Evaluation disturbances come from their own stream, so they do not depend on the agent.
        self._forced = (
            B.EVAL_DISTURBANCES.draw(np.random.default_rng([seed, 1]), self.task.n_position_ids,
                                     self.max_macro_steps)
            if self.disturbances else {}
        )
        self._expert = E.expert_action(self.task, self._obs)
        info = {
            "task": self.task.name,
            "expert_action": self._expert.copy(),
            "hindsight": None,
            "foresight": F.foresight(self.task, self._expert),
            "success": False,
            "expert_length": expert_length,
            "summary": self.summary(),
        }
        return self._state(self._obs), info

    def step(self, action):
        """One macro step; ``action`` is an int array [2] = (position id, gripper level)."""
        if self._done:
            raise RuntimeError("step called on a finished episode; call reset() first")
        action = self._check_action(action)
        disturbed = self._t in self._forced
        if disturbed:  # the forced position, with the gripper level of the previous step
            gripper = self._previous_gripper if self._previous_gripper is not None else action[1]
            action = np.array([self._forced[self._t], gripper], dtype=np.int64)
        expert_before = self._expert
        self._obs, success, _ = self._drive(self._obs, action)
        self._t += 1
        self._previous_gripper = int(action[1])
        matched = F.same_action(self.task, action, expert_before)
        if self.reward_kind == "sparse":
            reward = 1.0 if success else 0.0
        else:
            reward = (0.5 if matched else -0.5) + (SUCCESS_BONUS_SHAPED if success else 0.0)
        terminated = success
        truncated = (not terminated) and self._t >= self.max_macro_steps
        self._done = terminated or truncated
        self._expert = None if self._done else E.expert_action(self.task, self._obs)
        info = {
            "task": self.task.name,
            "expert_action": None if self._expert is None else self._expert.copy(),
            "hindsight": F.hindsight(self.task, action, expert_before),
            "foresight": None if self._expert is None else F.foresight(self.task, self._expert),
            "success": bool(success),
            "executed_action": action.copy(),
            "disturbed": disturbed,
            "summary": self.summary(),
        }
        return self._state(self._obs), float(reward), terminated, truncated, info

    def _check_action(self, action) -> np.ndarray:
        array = np.asarray(action)
        if array.shape != (2,) or not np.issubdtype(array.dtype, np.integer):
            raise ValueError(
                f"MetaWorld action must be an int array of shape (2,) = (position id, gripper "
                f"level); got {action!r} (dtype {array.dtype}, shape {array.shape})"
            )
        if not (0 <= array[0] < T.N_POSITION_IDS and 0 <= array[1] < T.N_GRIPPER_LEVELS):
            raise ValueError(
                f"MetaWorld action {array.tolist()} is out of range: position id must be in "
                f"0..{T.N_POSITION_IDS - 1}, gripper level in 0..{T.N_GRIPPER_LEVELS - 1}"
            )
        return array.astype(np.int64)

    # --- text views ---------------------------------------------------------------------------

    def summary(self) -> str:
        """The true state in one line, for an LLM teacher."""
        obs = self._obs
        if obs is None:
            return ""
        hand, opening, tool, goal = obs[0:3], obs[3], obs[4:7], obs[36:39]
        fmt = lambda v: "(" + ", ".join(f"{x:.3f}" for x in v) + ")"
        return (
            f"Task {self.task.name}: the gripper is at {fmt(hand)} and {opening:.0%} open; the "
            f"{self.task.tool} is at {fmt(tool)}; the {self.task.goal} target is at {fmt(goal)}."
        )

    def render_text(self) -> str:
        return self.summary()

    def render(self):
        if self.render_mode == "rgb_array":
            return self._sim.render()
        return self.render_text() if self.render_mode == "ansi" else None

    def close(self):
        self._sim.close()  # frees the offscreen renderer's GL context, if one was made

    def action_text(self, action) -> str:
        """A macro-action in words, e.g. 'lift the wrench (gripper: close)'."""
        action = self._check_action(action)
        return (f"{F.position_phrase(self.task, int(action[0]))} "
                f"(gripper: {T.GRIPPER_NAMES[int(action[1])]})")
