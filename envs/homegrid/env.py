"""The HomeGrid adapter: the PyPI ``homegrid==0.1.1`` simulator behind the project's protocol.

``HomeGridEnv`` is a gymnasium ``Env`` (registered as ``ltdt/HomeGrid-v0``). The package's
``HomeGridBase`` does the world dynamics (moves, pickup/drop/get, the bin state machine and its
per-step tick); this module supplies what LTDT needs on top of it:

* episodes drawn from one seeded generator (the package draws from the global ``random``), with
  the official LTDT settings: bins start closed, teleport, spawn and spill are off, the first
  bin stays broken for 200 ticks and the second for 1;
* the 38 tasks, reward 1 on completion (which ends the episode) and 0.5 once for carrying the
  object of a clean-up or rearrange task, and a step cap;
* the (3, 3) uint8 symbolic view as the observation (``envs.homegrid.tiles``; images via
  ``envs.homegrid.render``);
* the replanning expert's action, hindsight and foresight in ``info`` (``envs.base`` protocol).

The package's own gym wrappers are not used, so gym 0.26's passive checker (which crashes on
NumPy 2 with ``np.bool8``) is never built.
"""
from __future__ import annotations

import contextlib
import io
import operator
from typing import Any, Sequence

import gymnasium
import numpy as np

from envs.base import Feedback
from envs.homegrid import expert, feedback
from envs.homegrid.tiles import NUM_TILES, VIEW_SHAPE, encode_view
from envs.homegrid.world import (
    BIN_NAMES, FLOOR_CELLS, FURNITURE, FURNITURE_WORDS, HEIGHT, NUM_ACTIONS, ROOM_NAMES, ROOM_OF,
    TASK_TYPES, TRASH_NAMES, WALLS, WIDTH, Layout, Task, Thing, World, check_task_types, sample_layout,
)

with contextlib.redirect_stderr(io.StringIO()):  # gym 0.26's import-time notice; see world.py
    from homegrid.base import Grid, Pickable, Storage
    from homegrid.homegrid_base import HomeGridBase
    from homegrid.layout import ThreeRoom

MAX_EPISODE_STEPS = 100
_ACTION_TEXT = (
    "move left", "move right", "move up", "move down", "pick up the object in front",
    "drop the carried object in front", "take the object out of the bin in front",
    "pedal the bin in front", "grasp the bin in front", "lift the bin in front",
)


def _be(name: str) -> str:
    return "are" if name in ("papers", "plates") else "is"


class _Simulator(HomeGridBase):
    """The package's ``HomeGridBase``, loaded from a ``Layout`` instead of its global ``random``.

    Teleport, spawn and spill are switched off (they draw from NumPy's global generator even at
    probability 0, so we skip them rather than set their probabilities to 0). The package's
    step cap is disabled; ``HomeGridEnv`` counts steps itself.
    """

    def __init__(self):
        super().__init__(layout=ThreeRoom, view_size=3, max_steps=2**31 - 1, p_teleport=0.0, p_unsafe=0.0)
        self._layout: Layout | None = None
        self._map_cells = None

    def load(self, layout: Layout) -> None:
        self._layout = layout
        self.reset()
        if layout.carrying is not None:  # after reset: MiniGridEnv.reset empties the hands
            self.carrying = self._make_trash(layout.carrying)
            self.carrying.cur_pos = (-1, -1)
            self.objs.append(self.carrying)

    def _make_trash(self, name: str) -> Pickable:
        return Pickable(name, self.textures[name])

    def _gen_grid(self, width, height):
        # The fixed map (walls, floors, furniture) is built by the package once and reused: only
        # the objects change between episodes, and rebuilding the floor textures costs ~8 ms.
        if self._map_cells is None:
            self._create_layout(width, height)
            self._map_cells = (list(self.grid.grid), list(self.grid.floor_grid))
        else:
            self.grid = Grid(width, height)
            self.grid.grid, self.grid.floor_grid = list(self._map_cells[0]), list(self._map_cells[1])
        layout = self._layout
        self.objs = []
        for spec in layout.bins:
            stem = spec.name.replace(" ", "_")
            obj = Storage(stem, {"open": self.textures[f"{stem}_open"], "closed": self.textures[f"{stem}_closed"]},
                          state=spec.state, action=spec.action, reset_broken_after=spec.reset_broken_after)
            self.put_obj(obj, *spec.pos)
            self.objs.append(obj)
            if spec.contains is not None:
                inner = self._make_trash(spec.contains)
                inner.cur_pos = (-1, -1)
                obj.contains.append(inner)
                self.objs.append(inner)
        for name, pos in layout.trash.items():
            obj = self._make_trash(name)
            self.put_obj(obj, *pos)
            self.objs.append(obj)
        self.agent_pos = tuple(layout.agent_pos)
        self.agent_dir = int(layout.agent_dir)

    def _maybe_teleport(self):
        return False

    def _maybe_spawn(self):
        return None

    def _maybe_unsafe(self):
        return None

    # -- a cheap snapshot of everything a step can change (for the expert-length rollout) -------
    def snapshot(self):
        objs = [(o, o.cur_pos, getattr(o, "state", None), getattr(o, "broken_t", None),
                 list(o.contains) if isinstance(o, Storage) else None) for o in self.objs]
        return (self.agent_pos, self.agent_dir, self.carrying, self.step_count, list(self.grid.grid), objs)

    def restore(self, snap) -> None:
        self.agent_pos, self.agent_dir, self.carrying, self.step_count, cells, objs = snap
        self.grid.grid = list(cells)
        for obj, pos, state, broken_t, contains in objs:
            obj.cur_pos = pos
            if isinstance(obj, Storage):
                obj.state, obj.broken_t, obj.contains = state, broken_t, list(contains)

    def world(self) -> World:
        """The true state as a plain ``World``."""
        inside = {c.name: o.name for o in self.objs if isinstance(o, Storage) for c in o.contains}
        things = {}
        for o in self.objs:
            pos = None if o.cur_pos[0] == -1 else (int(o.cur_pos[0]), int(o.cur_pos[1]))
            if isinstance(o, Storage):
                things[o.name] = Thing(o.name, "bin", pos, o.state, o.action, tuple(c.name for c in o.contains),
                                       o.broken_t, o.reset_broken_after)
            else:
                things[o.name] = Thing(o.name, "trash", pos, inside=inside.get(o.name))
        carrying = self.carrying.name if self.carrying is not None else None
        return World((int(self.agent_pos[0]), int(self.agent_pos[1])), int(self.agent_dir), carrying, things)


def task_done(world: World, task: Task) -> bool:
    """The task's completion test on the true state (the package's reward functions)."""
    target = world.things[task.target]
    if task.kind == "find":
        return world.occupied.get(world.front) == task.target
    if task.kind == "get":
        return world.carrying == task.target
    if task.kind == "open":
        return target.state == "open"
    if task.kind == "cleanup":
        return task.target in world.things[task.bin].contents
    return target.pos is not None and ROOM_OF.get(target.pos) == task.room


def subgoal_reached(world: World, task: Task) -> bool:
    """Clean up and rearrange have a sub-goal: carrying the object (rewarded 0.5, once)."""
    return task.kind in ("cleanup", "rearrange") and world.carrying == task.target


class HomeGridEnv(gymnasium.Env):
    """HomeGrid with LTDT's tasks, rewards, expert and language (see the module docstring).

    Args:
      task_types: which of find / get / cleanup / rearrange / open to draw from (uniformly).
      max_steps: the episode cap (truncation). The official evaluation runs episodes to 100
        steps (its env's 50-step truncation is ignored by its loop), so 100 is the default.
      initial_bin_state: "closed" (official LTDT code) or "random" (the package: open or closed).
      bin_reset_after: ticks after which a broken bin closes again, first and second bin
        (official LTDT code: 200 and 1; the package: 200 and 5).
      rearrange_to_other_room: deliberate deviation from both the package and the official code,
        which draw the rearrange room independently of the object so that about a third of those
        tasks are solved by any first action; set False for that behaviour.
      expert_length: compute ``info["expert_length"]`` at reset by running the expert on a copy
        of the start state (costs about one expert episode per reset).
    Observation: the (3, 3) uint8 tile-id view (``envs.homegrid.tiles``). Actions: Discrete(10).
    """

    metadata = {"render_modes": ["rgb_array", "ansi"], "render_fps": 10}

    def __init__(self, task_types: Sequence[str] = TASK_TYPES, max_steps: int = MAX_EPISODE_STEPS,
                 initial_bin_state: str = "closed", bin_reset_after: tuple[int, int] = (200, 1),
                 rearrange_to_other_room: bool = True, expert_length: bool = True,
                 render_mode: str | None = None):
        self.task_types = check_task_types(task_types)
        if initial_bin_state not in ("closed", "random"):
            raise ValueError(f"initial_bin_state={initial_bin_state!r}: use 'closed' or 'random'")
        if int(max_steps) < 1:
            raise ValueError(f"max_steps={max_steps}: the episode cap must be at least 1")
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r}: use None or one of {self.metadata['render_modes']}")
        self.max_steps = int(max_steps)
        self.initial_bin_state = initial_bin_state
        self.bin_reset_after = tuple(int(t) for t in bin_reset_after)
        self.rearrange_to_other_room = bool(rearrange_to_other_room)
        self.compute_expert_length = bool(expert_length)
        self.render_mode = render_mode
        self.observation_space = gymnasium.spaces.Box(0, NUM_TILES - 1, VIEW_SHAPE, np.uint8)
        self.action_space = gymnasium.spaces.Discrete(NUM_ACTIONS)
        self._sim = _Simulator()
        self._task: Task | None = None
        self._world: World | None = None
        self._plan: expert.Plan | None = None
        self._done = True

    # -- protocol -------------------------------------------------------------------------------
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode. ``options={"layout": Layout(...)}`` starts from a given state instead
        of drawing one (for tests and hand-made situations)."""
        super().reset(seed=seed)
        options = dict(options or {})
        layout = options.pop("layout", None)
        if options:
            raise ValueError(f"reset options {sorted(options)} are unknown; the only option is 'layout'")
        if layout is None:
            layout = sample_layout(self.np_random, self.task_types, initial_bin_state=self.initial_bin_state,
                                   bin_reset_after=self.bin_reset_after,
                                   rearrange_to_other_room=self.rearrange_to_other_room)
        else:
            layout.validate()
        self._task = layout.task
        self._sim.load(layout)
        self._t = 0
        self._subgoal_paid = False
        self._done = False
        self._world = self._sim.world()
        self._plan = expert.plan(self._world, self._task)
        info = self._info(hindsight=None, foresight=feedback.foresight(self._world, self._plan), success=False)
        info["expert_length"] = self._expert_length() if self.compute_expert_length else None
        return encode_view(self._world), info

    def step(self, action):
        if self._done:
            raise RuntimeError("HomeGridEnv.step called after the episode ended; call reset() first")
        given = action
        try:
            action = operator.index(action)
        except TypeError:
            action = -1
        if not 0 <= action < NUM_ACTIONS:
            raise ValueError(f"action {given!r} is not an integer in [0, {NUM_ACTIONS}); see action_text()")
        before, plan_before = self._world, self._plan
        self._sim.step(action)
        self._t += 1
        after = self._sim.world()
        success = task_done(after, self._task)
        reward = 1.0 if success else 0.0
        if not success and not self._subgoal_paid and subgoal_reached(after, self._task):
            reward, self._subgoal_paid = 0.5, True
        terminated = success
        truncated = not terminated and self._t >= self.max_steps
        self._done = terminated or truncated
        replan = None if success else expert.plan(after, self._task)
        hindsight = feedback.hindsight(before, action, after, plan_before, replan, success)
        foresight = None
        if not self._done:
            moved = after.agent_pos != before.agent_pos
            foresight = feedback.foresight(after, replan, action, moved)
        self._world, self._plan = after, (None if self._done else replan)
        info = self._info(hindsight=hindsight, foresight=foresight, success=success)
        return encode_view(after), reward, terminated, truncated, info

    def _info(self, hindsight: Feedback | None, foresight: Feedback | None, success: bool) -> dict[str, Any]:
        return {
            "task": self._task.text,
            "expert_action": None if self._plan is None else self._plan.action,
            "hindsight": hindsight,
            "foresight": foresight,
            "success": success,
            "summary": self.summary(),
        }

    def _expert_length(self) -> int | None:
        """Steps the expert needs from the current (start) state; None if it fails in the cap."""
        snap, world = self._sim.snapshot(), self._world
        try:
            for t in range(1, self.max_steps + 1):
                self._sim.step(expert.plan(world, self._task).action)
                world = self._sim.world()
                if task_done(world, self._task):
                    return t
            return None
        finally:
            self._sim.restore(snap)

    # -- extras ----------------------------------------------------------------------------------
    @property
    def task(self) -> Task:
        return self._task

    @property
    def world(self) -> World:
        """The true state (read-only view; the expert and the feedback rules read this)."""
        return self._world

    @property
    def expert_plan(self) -> expert.Plan | None:
        """The expert's plan at the current state (None once the episode has ended)."""
        return self._plan

    @property
    def steps(self) -> int:
        return self._t

    def replay(self, seed: int, actions: Sequence[int], options: dict | None = None):
        """Restore a state: reset with ``seed`` and replay ``actions``; returns the last (obs, info).

        Raises if the episode ends before the prefix does.
        """
        obs, info = self.reset(seed=seed, options=options)
        for i, action in enumerate(actions):
            if self._done:
                raise ValueError(f"replay: the episode from seed {seed} ended after {i} of {len(actions)} actions")
            obs, _, _, _, info = self.step(action)
        return obs, info

    def action_text(self, action: int) -> str:
        """An action in words."""
        return _ACTION_TEXT[int(action)]

    def summary(self) -> str:
        """A short text of the true state, for an LLM teacher (includes hidden bin actions)."""
        w = self._world
        where = ROOM_NAMES.get(ROOM_OF.get(w.agent_pos), "hallway")
        facing = ("right", "down", "left", "up")[w.agent_dir]
        front_kind, front_words = w.describe_cell(w.front)
        holding = f"holding the {w.carrying}" if w.carrying else "holding nothing"
        parts = [f"Task: {self._task.text}.",
                 f"The agent is in the {where} at {w.agent_pos}, facing {facing}, {holding}; "
                 f"in front of it is the {front_words}."]
        for thing in w.things.values():
            if thing.kind == "bin":
                inside = f"holds the {thing.contents[0]}" if thing.contents else "is empty"
                parts.append(f"The {thing.name} ({ROOM_NAMES[ROOM_OF[thing.pos]]}, {thing.pos}) is {thing.state}, "
                             f"{inside}, and opens with {thing.action}.")
            elif thing.pos is not None:
                on = f" on the {FURNITURE_WORDS[FURNITURE[thing.pos]]}" if thing.pos in FURNITURE else ""
                parts.append(f"The {thing.name} {_be(thing.name)}{on} in the {ROOM_NAMES[ROOM_OF[thing.pos]]} "
                             f"at {thing.pos}.")
            elif thing.inside is not None:
                parts.append(f"The {thing.name} {_be(thing.name)} inside the {thing.inside}.")
        return " ".join(parts)

    def render_text(self) -> str:
        """A text map of the whole house with a legend."""
        w = self._world
        symbols = {name: sym for name, sym in zip(TRASH_NAMES + BIN_NAMES, "bfplRTC")}
        rows = []
        for y in range(HEIGHT):
            row = []
            for x in range(WIDTH):
                cell = (x, y)
                if cell == w.agent_pos:
                    row.append(">v<^"[w.agent_dir])
                elif cell in w.occupied:
                    row.append(symbols[w.occupied[cell]])
                elif cell in WALLS:
                    row.append("#")
                elif cell in FURNITURE:
                    row.append("+")
                elif cell in FLOOR_CELLS:
                    row.append(".")
                else:
                    row.append(" ")
            rows.append("".join(row))
        legend = ("legend: >v<^ agent, # wall, + furniture, . floor, b bottle, f fruit, p papers, "
                  "l plates, R recycling bin, T trash bin, C compost bin")
        return "\n".join(rows + [legend, self.summary()])

    def render(self):
        if self.render_mode == "ansi":
            return self.render_text()
        if self.render_mode == "rgb_array":
            from envs.homegrid.render import render_view
            return render_view(encode_view(self._world))
        return None

    def package_frame(self) -> np.ndarray:
        """The package's own 96x96x3 rendering of the agent's view (the test oracle for render)."""
        return self._sim.get_frame(tile_size=32, agent_pov=True)
