"""The Messenger environment: a batched stepper and a gymnasium ``Env`` (``ltdt/Messenger-v0``).

Both meet the protocol of ``envs.base``: the observation is the model's 18-d state vector, and
``info`` carries ``task`` (the manual), ``expert_action``, ``hindsight``, ``foresight``,
``success``, ``expert_length`` (on reset), ``summary``, plus ``last_action_text`` (on step: the
action just taken, in words, for a teacher's prompt) and Messenger's ``carrying`` (the sub-goal:
the message is held). ``MessengerEnv`` is ``MessengerBatch`` with one game, so a batch
game reset with seed ``s`` plays exactly like ``MessengerEnv().reset(seed=s)``.
"""
from __future__ import annotations

from typing import Any, Sequence

import gymnasium as gym
import numpy as np

from envs.messenger import engine, feedback
from envs.messenger.engine import (
    ACTION_NAMES, AVATAR, NUM_ACTIONS, STATE_SIZE, MessengerConfig, Scene,
)
from envs.messenger.expert import expert_action
from envs.messenger.manual import build_manual

ENV_ID = "ltdt/Messenger-v0"
ACTION_DESCRIPTION = ("Five discrete actions: 0 moves up (towards row 0), 1 moves down, 2 moves "
                      "left, 3 moves right, 4 stays in place. Each move is one cell.")
_NO_TARGET_DISTANCE = 10000  # the official shaping's distance once the goal is gone


def official_reward(game_reward: float, scene: Scene) -> float:
    """The official code's stored reward: 100 x game reward + 5/d_target - 1/d_enemy (cells)."""
    if scene.avatar is None:
        return 100.0 * game_reward
    d_target = (engine.manhattan(scene.avatar, scene.cells[scene.target])
                if scene.target is not None else _NO_TARGET_DISTANCE)
    d_enemy = min((engine.manhattan(scene.avatar, scene.cells[s]) for s in scene.dangers),
                  default=0)
    shaping = 0.0 if d_enemy == 0 else 5.0 / max(d_target, 1) - 1.0 / d_enemy
    return 100.0 * game_reward + shaping


def _config(config: MessengerConfig | None, config_kwargs: dict) -> MessengerConfig:
    if config is not None and config_kwargs:
        raise ValueError(f"give either config= or config fields, not both (got config and "
                         f"{sorted(config_kwargs)})")
    if config is not None:
        return config
    try:
        return MessengerConfig(**config_kwargs)
    except TypeError as err:
        raise TypeError(f"{err}; Messenger's options are the MessengerConfig fields "
                        f"{sorted(MessengerConfig.__dataclass_fields__)}") from None


class MessengerBatch:
    """Many Messenger games stepped at once in NumPy (no autoreset: ended games stay frozen).

    ``feedback=True`` also computes, per game and step, the expert's action and the hindsight and
    foresight (the per-game A* is plain Python), and ``reset``/``step`` return one info dict per
    game. ``feedback=False`` steps the dynamics only, fully vectorised, and returns the info as a
    dict of per-game arrays (``success``, ``carrying``) and the list of ``task`` strings.
    """

    def __init__(self, num_envs: int, config: MessengerConfig | None = None, *,
                 feedback: bool = True, summary: bool = False, expert_length: bool = False,
                 **config_kwargs):
        if not isinstance(num_envs, (int, np.integer)) or num_envs < 1:
            raise ValueError(f"num_envs={num_envs!r}: use a positive int")
        self.num_envs = int(num_envs)
        self.config = _config(config, config_kwargs)
        self.with_feedback = feedback
        self.with_summary = summary
        self.with_expert_length = expert_length
        self.state: engine.EngineState | None = None

    # -- reset / step ------------------------------------------------------------------------

    def reset(self, seeds: Sequence[int]) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """Start one episode per seed. Returns obs [B, 18] float32 and one info dict per game."""
        seeds = [int(s) for s in seeds]
        if len(seeds) != self.num_envs:
            raise ValueError(f"reset got {len(seeds)} seeds; give one per game ({self.num_envs})")
        cfg = self.config
        self.setups = [engine.draw_setup(cfg, s) for s in seeds]
        self.state = engine.initial_state(cfg, self.setups)
        self.tasks = [
            build_manual(cfg.stage, cfg.manual_style, setup.game, setup.movement, cfg.task_order,
                         np.random.default_rng([setup.seed, 2]), cfg.resolved_manual_split,
                         cfg.task_sentence, cfg.unknown_probability)
            for setup in self.setups
        ]
        self.steps = np.zeros(self.num_envs, np.int32)
        self.ended = np.zeros(self.num_envs, bool)
        self.terminated = np.zeros(self.num_envs, bool)
        self.truncated = np.zeros(self.num_envs, bool)
        if not self._per_game:
            self.scenes, self.experts = [], []
            return self.observe(), self._array_info()
        self.scenes = [engine.scene(cfg, self.state, b) for b in range(self.num_envs)]
        self.experts = [expert_action(s) if self.with_feedback else None for s in self.scenes]
        infos = []
        for b in range(self.num_envs):
            info = self._info(b, hindsight=None)
            if self.with_expert_length:
                info["expert_length"] = self.expert_length(b)
            infos.append(info)
        return self.observe(), infos

    def set_state(self, state: engine.EngineState,
                  tasks: Sequence[str] | None = None) -> tuple[np.ndarray, list[dict[str, Any]]]:
        """Start from an arbitrary engine state (e.g. ``engine.custom_state``), as if just reset.

        Returns what ``reset`` returns (``expert_length`` is left out).
        """
        if state.batch_size != self.num_envs:
            raise ValueError(f"the state holds {state.batch_size} games; this batch has "
                             f"{self.num_envs}")
        self.state = state
        self.setups = []
        self.tasks = list(tasks) if tasks is not None else [""] * self.num_envs
        self.steps = np.zeros(self.num_envs, np.int32)
        self.ended = state.done.copy()
        self.terminated = state.done.copy()
        self.truncated = np.zeros(self.num_envs, bool)
        self.scenes = [engine.scene(self.config, state, b) for b in range(self.num_envs)]
        self.experts = [expert_action(s) if self.with_feedback else None for s in self.scenes]
        if not self._per_game:
            return self.observe(), self._array_info()
        return self.observe(), [self._info(b, hindsight=None) for b in range(self.num_envs)]

    def step(self, actions: Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray,
                                                    np.ndarray, list[dict[str, Any]]]:
        """One tick of every game still running.

        Returns:
          obs [B, 18] float32, reward [B] float64 (0 for games that had already ended),
          terminated [B] bool, truncated [B] bool, and one info dict per game.
        """
        if self.state is None:
            raise RuntimeError("call reset(seeds) before step(actions)")
        actions = np.asarray(actions)
        if actions.ndim == 0:
            actions = actions[None]
        if actions.shape != (self.num_envs,) or not np.issubdtype(actions.dtype, np.integer):
            raise ValueError(f"actions must be {self.num_envs} ints in 0..{NUM_ACTIONS - 1}; got "
                             f"{actions.tolist()}")
        cfg = self.config
        running = ~self.ended
        before = engine.cells(self.state)[:, AVATAR].copy()
        events = engine.step(cfg, self.state, actions, running)
        after = engine.cells(self.state)[:, AVATAR]
        self.steps += running
        self.terminated |= running & self.state.done
        if cfg.max_steps is not None:
            self.truncated |= running & ~self.state.done & (self.steps >= cfg.max_steps)
        self.ended = self.terminated | self.truncated
        if not self._per_game:  # the vectorised path: dynamics and rewards only
            rewards = np.where(running, events.reward, 0.0)
            if cfg.reward_mode == "sparse":
                rewards = np.where(running & events.delivered, 1.0, 0.0)
            return (self.observe(), rewards, self.terminated.copy(), self.truncated.copy(),
                    self._array_info())

        rewards = np.zeros(self.num_envs)
        infos = []
        for b in range(self.num_envs):
            if not running[b]:
                infos.append(self._info(b, hindsight=None, frozen=True))
                continue
            previous_scene, previous_expert = self.scenes[b], self.experts[b]
            self.scenes[b] = engine.scene(cfg, self.state, b)
            if self.with_feedback:
                self.experts[b] = None if self.ended[b] else expert_action(self.scenes[b])
                killer = int(events.killer[b]) if events.died[b] else None
                moved = feedback.effective_action(tuple(before[b]), tuple(after[b]))
                hindsight = feedback.hindsight(previous_scene, moved, previous_expert, killer)
            else:
                hindsight = None
            rewards[b] = self._reward(float(events.reward[b]), bool(events.delivered[b]), b)
            infos.append(self._info(b, hindsight))
            infos[-1]["last_action_text"] = action_text(int(actions[b]))
        return (self.observe(), rewards, self.terminated.copy(), self.truncated.copy(), infos)

    # -- observations and info ---------------------------------------------------------------

    @property
    def _per_game(self) -> bool:
        """Whether a step needs each game's Scene (feedback, summaries, the official shaping)."""
        return self.with_feedback or self.with_summary or self.config.reward_mode == "official"

    def _array_info(self) -> dict[str, Any]:
        return {"task": self.tasks, "success": self.state.won.copy(),
                "carrying": self.state.carrying.copy()}

    def observe(self) -> np.ndarray:
        """[B, 18] float32 state vectors (entity order re-shuffled each tick if configured)."""
        return engine.state_vectors(self.state, self.config.shuffle_entities)

    def entity_grids(self) -> dict[str, np.ndarray]:
        """The original game's grid observation ([B, 10, 10, 5] entities, [B, 10, 10, 1] avatar)."""
        return engine.entity_grids(self.state, self.config.shuffle_entities)

    def _reward(self, game_reward: float, delivered: bool, b: int) -> float:
        mode = self.config.reward_mode
        if mode == "game":
            return game_reward
        if mode == "sparse":  # the paper's wording: 1 when the task is completed
            return 1.0 if delivered else 0.0
        return official_reward(game_reward, self.scenes[b])

    def _info(self, b: int, hindsight, frozen: bool = False) -> dict[str, Any]:
        scene = self.scenes[b]
        if frozen or not self.with_feedback or self.ended[b]:
            expert, foresight = None, None
        else:
            expert = self.experts[b]
            foresight = feedback.foresight(scene, expert)
        info = {
            "task": self.tasks[b],
            "expert_action": expert,
            "hindsight": hindsight,
            "foresight": foresight,
            "success": bool(self.state.won[b]),
            "carrying": bool(self.state.carrying[b]),
        }
        if self.with_summary:
            info["summary"] = feedback.summary(scene, self.config.first_slot, self.config.second_slot)
        return info

    def expert_length(self, b: int) -> int | None:
        """The expert's episode length from game ``b``'s current state, if it wins within the cap.

        The exact state is deep-copied, so the expert meets the very NPC moves this seed makes.
        ``None`` when the expert does not win within ``max_steps`` (50 if there is no cap).
        """
        cfg = self.config
        state = self.state.take(b)
        limit = (cfg.max_steps or 50) - int(self.steps[b])
        for t in range(limit):
            action = expert_action(engine.scene(cfg, state, 0))
            if action is None:
                break
            engine.step(cfg, state, np.array([action]))
            if state.done[0]:
                return t + 1 if state.won[0] else None
        return None

    # -- text --------------------------------------------------------------------------------

    def render_text(self, b: int = 0) -> str:
        """An ASCII picture of game ``b`` (rows from the top) with a legend."""
        scene = engine.scene(self.config, self.state, b)
        symbols = engine.SYMBOLS
        grid = [["." for _ in range(engine.GRID)] for _ in range(engine.GRID)]
        placed = list(scene.cells.items())
        if scene.avatar is not None:
            placed.append((AVATAR, scene.avatar))
        for slot, (r, c) in placed:
            symbol = ("&" if scene.carrying else "@") if slot == AVATAR else symbols[slot]
            grid[r][c] = symbol if grid[r][c] == "." else "+"
        lines = ["   " + " ".join(str(c) for c in range(engine.GRID))]
        lines += [f"{r:2d} " + " ".join(row) for r, row in enumerate(grid)]
        you = "& you, carrying the message" if scene.carrying else "@ you"
        lines.append(f"{you}; + several sprites in one cell")
        lines += [engine.describe(scene, slot) for slot in scene.cells]
        return "\n".join(lines)

    def render_rgb(self, b: int = 0) -> np.ndarray:
        """A picture of game ``b``: the grid in coloured cells and a legend ([H, W, 3] uint8;
        see ``envs.messenger.render``)."""
        from envs.messenger.render import render_scene  # Pillow is loaded only for pictures

        return render_scene(engine.scene(self.config, self.state, b))


def action_text(action: int) -> str:
    """An action in words."""
    if not 0 <= int(action) < NUM_ACTIONS:
        raise ValueError(f"action {action!r} is not one of 0..{NUM_ACTIONS - 1}")
    return "stay in place" if action == engine.STAY else f"move {ACTION_NAMES[int(action)]}"


class MessengerEnv(gym.Env):
    """Messenger as a gymnasium environment (one game); see ``MessengerConfig`` for the options.

    ``reset(seed=s)`` fixes everything about the episode (layout, variant, manual wording, NPC
    moves, observation shuffles). ``step`` after the end returns a zero reward and changes nothing.
    """

    metadata = {"render_modes": ["ansi", "rgb_array"], "render_fps": 4}

    def __init__(self, config: MessengerConfig | None = None, *, render_mode: str | None = None,
                 expert_length: bool = True, summary: bool = True, **config_kwargs):
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode={render_mode!r}: use None, 'ansi' (text) or 'rgb_array' "
                             "(a picture)")
        self.render_mode = render_mode
        self._games = MessengerBatch(1, config, feedback=True, summary=summary,
                                     expert_length=expert_length, **config_kwargs)
        self.config = self._games.config
        self.observation_space = gym.spaces.Box(0.0, float(engine.AVATAR_WITH_MESSAGE),
                                                (STATE_SIZE,), np.float32)
        self.action_space = gym.spaces.Discrete(NUM_ACTIONS)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if seed is None:  # continue the env's own seed stream
            seed = int(self.np_random.integers(2**63 - 1))
        obs, infos = self._games.reset([seed])
        return obs[0], infos[0]

    def step(self, action):
        if not self.action_space.contains(action):
            raise ValueError(f"action {action!r} is not in Discrete(5): use 0 up, 1 down, 2 left, "
                             "3 right, 4 stay")
        obs, reward, terminated, truncated, infos = self._games.step(np.array([int(action)]))
        return obs[0], float(reward[0]), bool(terminated[0]), bool(truncated[0]), infos[0]

    def render(self):
        """``render_mode="rgb_array"``: the picture (``render_rgb``); otherwise the text."""
        if self.render_mode == "rgb_array":
            return self.render_rgb()
        return self.render_text()

    def render_text(self) -> str:
        return self._games.render_text(0)

    def render_rgb(self) -> np.ndarray:
        """The game as a picture: the 10x10 grid in coloured cells with a legend in words
        ([H, W, 3] uint8, deterministic; see ``envs.messenger.render``)."""
        return self._games.render_rgb(0)

    def action_text(self, action: int) -> str:
        return action_text(action)

    def entity_grid(self) -> dict[str, np.ndarray]:
        """The original game's grid observation: ``entities`` [10, 10, 5], ``avatar`` [10, 10, 1]."""
        return {k: v[0] for k, v in self._games.entity_grids().items()}

    def set_state(self, state: engine.EngineState, task: str = ""):
        """Start from an arbitrary one-game engine state (see ``engine.custom_state``)."""
        obs, infos = self._games.set_state(state, [task])
        return obs[0], infos[0]

    @property
    def scene(self) -> Scene:
        """The true state in cells with roles (for teachers and tests)."""
        return self._games.scenes[0]

    @property
    def engine_state(self) -> engine.EngineState:
        return self._games.state


def make_env(**kwargs) -> MessengerEnv:
    """``SPEC.make_env``: a ``MessengerEnv`` with the given options."""
    return MessengerEnv(**kwargs)

