"""ALFWorld as a gymnasium environment with structured actions, task-progress flags, the hand-coded
expert's next action, and LLF-style hindsight and foresight in ``info`` (see ``envs.base``).

The simulator is ALFWorld's TextWorld PDDL game (pip ``alfworld==0.4.2``, ``textworld``), run
in-process without AI2-THOR. One episode plays one game; ``reset(seed=s)`` plays game
``games[s % len(games)]`` (a fixed order over all task types, ``envs.alfworld.data``), so seeds
select games reproducibly, and the expert's own random choices are seeded by ``s`` too.

    env = AlfworldEnv(task_types=("pick_heat_then_place_in_recep",), split="eval")
    state, info = env.reset(seed=0)         # state: float32 (3,) progress flags
    info["observation_text"], info["task"], info["admissible"]   # str, str, int (M, 5)
    state, reward, terminated, truncated, info = env.step(info["expert_action"])

With ``text_observation=True`` (what ``gymnasium.make("ltdt/ALFWorld-v0")`` builds) the observation
is ``{"state": flags, "text": the game's text}``, a ``Dict`` of a ``Box`` and a ``Text`` space. The
project's pipeline keeps the default (the flags alone): it embeds the text, which it takes from
``info["observation_text"]``, through the sentence cache, and stores it as ids into the dataset's
sentence table, not as characters.

Costs on this project's 2-core machines (with ``envs.alfworld.speedups``): a step 0.02-0.2 s, most
of it TextWorld wording every admissible command; a reset 0.1-0.6 s, or 1-5 s the first time a
game is met (its PDDL is translated once, then cached on disk).
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import string
import sys
from pathlib import Path
from typing import Any, Sequence

import gymnasium
import numpy as np

from envs.alfworld import codec, data, feedback, speedups
from envs.alfworld.expert import HandCodedExpert
from envs.base import Feedback

MAX_EPISODE_STEPS = 100  # the paper's setting (LLF-ALFWorld's horizon)
EXPERT_MAX_STEPS = 10 * MAX_EPISODE_STEPS  # the hand-coded expert's own step budget

# Task-progress flags the state may hold, each 0/1 from the admissible commands and the game facts.
# The first three are the official code's state ("object found, tool found, place found"): the key
# sub-goal command is available right now.
STATE_FLAGS = {
    "object_found": "a target-class object can be taken here and none is held",
    "tool_found": "the held target object can be cleaned / heated / cooled / lit here",
    "place_found": "the held target object can be put into the goal receptacle here",
    "holding_object": "the agent holds a target-class object",
    "object_treated": "the held target object is already clean / hot / cool (pick & place: held)",
}
DEFAULT_STATE_FLAGS = ("object_found", "tool_found", "place_found")
EXPERT_LENGTH_MODES = ("compute", "cache_only", "off")

# Which verb and receptacle class treat the object, per task type.
_TREATMENT = {
    "pick_clean_then_place_in_recep": ("clean", ("sinkbasin", "bathtubbasin"), "isclean"),
    "pick_heat_then_place_in_recep": ("heat", ("microwave",), "ishot"),
    "pick_cool_then_place_in_recep": ("cool", ("fridge",), "iscool"),
    "look_at_obj_in_light": ("use", ("desklamp", "floorlamp"), None),
}
_TASK_RE = re.compile(r"Your task is to: (.*?)\.?\s*$", re.S)
# The ``Text`` part of the observation (text_observation=True): printable ASCII, what TextWorld
# writes; anything else becomes "?", and text beyond the cap is cut (a room's description is a
# few hundred characters).
TEXT_CHARSET = string.printable
MAX_TEXT_LENGTH = 8192


@contextlib.contextmanager
def _keep_argv():
    """fast_downward's PDDL translator overwrites ``sys.argv``; put it back."""
    saved = list(sys.argv)
    try:
        yield
    finally:
        sys.argv[:] = saved


# TextWorld environments of closed AlfworldEnvs, for the next ones to reuse. Each textworld PDDL
# environment loads its own copy of fast-downward's 33 MB shared library (from a temporary file it
# then deletes) and nothing ever unloads it (``dlclose`` of it crashes at exit), so every
# environment made held 4.4 MB of memory and 33 MB of disk until the process ended: an evaluation
# makes its environments anew for each chunk of episodes, and ALFWorld's RQ2 at 5 x 20 (12 agents)
# peaked at 8.45 GB. Reused, a process holds as many copies as it ever had environments open at once.
_IDLE_TEXTWORLD: list = []


def planner_library_copies() -> int:
    """Copies of fast-downward's library mapped into this process (Linux ``/proc/self/maps``): one
    per textworld environment ever loaded, unless reused through ``_IDLE_TEXTWORLD``."""
    with open("/proc/self/maps") as maps:
        return len({line.split()[4] for line in maps if "libdownward" in line})  # inode: one per copy


def _close_game_files() -> None:
    """Make textworld's ``PddlEnv.load`` close the game file it reads (textworld 1.7 does
    ``json.load(open(path))``, leaving one open file per load, which ``check_env`` reports as a
    ResourceWarning): read the file here and hand it the parsed game. Same result otherwise."""
    from textworld.envs.pddl.pddl import PddlEnv

    original = PddlEnv.load
    if getattr(original, "closes_game_files", False):
        return

    def load(self, filename_or_data):
        if not isinstance(filename_or_data, (str, os.PathLike)):
            return original(self, filename_or_data)
        with open(filename_or_data) as f:
            game = json.load(f)
        original(self, game)
        self._game_file = filename_or_data  # as the original sets it for a file name

    load.closes_game_files = True
    PddlEnv.load = load


class AlfworldEnv(gymnasium.Env):
    """ALFWorld text games behind the project's environment protocol (``envs.base``).

    Args:
      task_types: ALFWorld task types (names or ids 1..6); default the paper's three.
      split: "train" (data generation), "eval" (valid_seen + valid_unseen), "valid_seen" or
        "valid_unseen". Train and evaluation games are disjoint folders of ALFWorld.
      data_root: folder holding json_2.1.1/; default ``data.find_data_root()``.
      games: an explicit list of game files (overrides split/task_types discovery).
      max_episode_steps: truncation cap (100, the paper's setting).
      state_flags: names from ``STATE_FLAGS`` making up the state vector.
      hindsight, foresight: what the step's feedback is about (``feedback.HINDSIGHT_MODES``,
        ``feedback.FORESIGHT_MODES``); default bad-action hindsight + expert-action foresight.
      bad_action_sampling, foresight_style: see ``envs.alfworld.feedback``.
      expert_length: "compute" (run the expert once per game and cache its episode length on
        disk), "cache_only" (use a cached length, else None), "off" (always None).
      grammar_fix: "rewrite" (default), "package" or "none"; see ``envs.alfworld.data``.
      text_observation: the observation is ``{"state": flags, "text": str}`` (a ``Dict`` space
        with a ``Text``) instead of the flags alone; the text is in ``info`` either way.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}

    def __init__(
        self,
        task_types: Sequence[str | int] | str | None = None,
        split: str = "train",
        data_root: str | Path | None = None,
        games: Sequence[str | Path] | None = None,
        max_episode_steps: int = MAX_EPISODE_STEPS,
        state_flags: Sequence[str] = DEFAULT_STATE_FLAGS,
        hindsight: str = feedback.HINDSIGHT_DEFAULT,
        foresight: str = feedback.FORESIGHT_DEFAULT,
        bad_action_sampling: str = "uniform",
        foresight_style: str = "plain",
        expert_length: str = "compute",
        grammar_fix: str = "rewrite",
        render_mode: str | None = None,
        text_observation: bool = False,
    ):
        for name, value, choices in (
            ("hindsight", hindsight, feedback.HINDSIGHT_MODES),
            ("foresight", foresight, feedback.FORESIGHT_MODES),
            ("bad_action_sampling", bad_action_sampling, feedback.BAD_ACTION_SAMPLING),
            ("foresight_style", foresight_style, feedback.FORESIGHT_STYLES),
            ("expert_length", expert_length, EXPERT_LENGTH_MODES),
            ("grammar_fix", grammar_fix, data.GRAMMAR_FIXES),
        ):
            if value not in choices:
                raise ValueError(f"AlfworldEnv: {name}={value!r} is not one of {tuple(choices)}")
        unknown = [f for f in state_flags if f not in STATE_FLAGS]
        if unknown or not state_flags:
            raise ValueError(f"AlfworldEnv: state_flags {list(state_flags)}: choose a non-empty subset of {list(STATE_FLAGS)}")
        if max_episode_steps < 1:
            raise ValueError(f"AlfworldEnv: max_episode_steps={max_episode_steps} must be at least 1")

        self.task_types = data.normalise_task_types(task_types)
        self.split = split
        self.state_flags = tuple(state_flags)
        self.max_episode_steps = int(max_episode_steps)
        self.hindsight_mode, self.foresight_mode = hindsight, foresight
        self.bad_action_sampling, self.foresight_style = bad_action_sampling, foresight_style
        self.expert_length_mode, self.grammar_fix = expert_length, grammar_fix
        self.render_mode = render_mode

        if games is not None:
            self.data_root = Path(data_root) if data_root is not None else None
            self.games = [self._game_from_file(Path(g)) for g in games]
        else:
            self.data_root = Path(data_root) if data_root is not None else data.find_data_root()
            self.games = data.discover_games(self.data_root, split, self.task_types)
        if not self.games:
            where = self.data_root / "json_2.1.1" if self.data_root else "the given list"
            raise data.NoGamesError(
                f"no solvable games of task types {list(self.task_types)} in split {split!r} under {where}. "
                f"Fix: {data.GET_GAMES}"
            )

        self.text_observation = bool(text_observation)
        flags_space = gymnasium.spaces.Box(0.0, 1.0, (len(self.state_flags),), np.float32)
        if self.text_observation:
            self.observation_space = gymnasium.spaces.Dict({
                "state": flags_space,
                "text": gymnasium.spaces.Text(MAX_TEXT_LENGTH, min_length=0, charset=TEXT_CHARSET),
            })
        else:
            self.observation_space = flags_space
        self.action_space = gymnasium.spaces.MultiDiscrete(np.asarray(codec.ACTION_HEADS))

        self._textworld = None      # the loaded TextWorld game
        self._loaded_file: Path | None = None
        self._playable: dict[Path, Path] = {}  # game file -> the grammar-fixed file we load
        self._np_random_feedback = np.random.default_rng(0)
        self._episode_active = False
        self.game: data.Game | None = None
        self._facts_of: tuple[Any, tuple] | None = None  # (the game state, its facts), see _facts

    # -- set-up helpers ------------------------------------------------------------------------

    @staticmethod
    def _game_from_file(path: Path) -> data.Game:
        traj = json.loads((path.parent / "traj_data.json").read_text())
        params = traj["pddl_params"]
        return data.Game(path, path.parent.parent.parent.name, traj["task_type"],
                         params["object_target"].lower(), params["parent_target"].lower(),
                         params.get("toggle_target", "").lower())

    def _load(self, game: data.Game) -> Path:
        """Load ``game`` into TextWorld (kept loaded while consecutive episodes play the same game)."""
        import textworld
        from alfworld.agents.environment.alfred_tw_env import AlfredDemangler, AlfredInfos

        speedups.install()
        _close_game_files()
        playable = self._playable.get(game.path)
        if playable is None:
            root = self.data_root if self.data_root is not None else game.path.parents[4]  # above json_2.1.1/
            playable = self._playable[game.path] = data.playable_game(game.path, root, self.grammar_fix)
        if playable != self._loaded_file:
            request = textworld.EnvInfos(won=True, admissible_commands=True, facts=True, feedback=True)
            with _keep_argv():
                if self._textworld is None and not _IDLE_TEXTWORLD:
                    self._textworld = textworld.start(
                        str(playable), request, wrappers=[AlfredDemangler(shuffle=False), AlfredInfos]
                    )
                else:  # loading a game sets up the whole game state, as for consecutive games in one env
                    self._textworld = self._textworld or _IDLE_TEXTWORLD.pop()
                    self._textworld.load(str(playable))
            self._loaded_file = playable
        return playable

    def _expert_length(self, playable: Path) -> int | None:
        """The clean expert's episode length on the loaded game (cached on disk per game)."""
        if self.expert_length_mode == "off":
            return None
        record = data.read_expert_length(playable)
        if record is None or record.get("max_steps") != self.max_episode_steps:
            if self.expert_length_mode == "cache_only":
                return None
            won, length = self._run_expert(playable, seed=0)
            record = {"won": won, "length": length, "max_steps": self.max_episode_steps, "game": self.game.name}
            data.write_expert_length(playable, record)
        return record["length"] if record["won"] else None

    def _run_expert(self, playable: Path, seed: int) -> tuple[bool, int]:
        """Play the loaded game with the expert alone; (won, steps)."""
        with _keep_argv():
            state = self._textworld.reset()
        expert = HandCodedExpert(playable, seed, EXPERT_MAX_STEPS)
        command = expert.first(state)
        for step in range(1, self.max_episode_steps + 1):
            state, _, _ = self._textworld.step(command)
            if state["won"]:
                return True, step
            command = expert.next(state, command)
        return False, self.max_episode_steps

    def expert_rollout(self, game_index: int, seed: int = 0) -> tuple[bool, int]:
        """Play ``games[game_index]`` with the clean expert (its random choices seeded by ``seed``);
        returns (won, steps). Ends any episode in progress. With seed 0 this is the run whose
        length ``info["expert_length"]`` reports, and the result is cached the same way."""
        self._episode_active = False
        self.game, self.game_index = self.games[game_index], game_index
        playable = self._load(self.game)
        if seed == 0 and self.expert_length_mode == "compute":
            self._expert_length(playable)
            record = data.read_expert_length(playable)
            return bool(record["won"]), int(record["length"])
        return self._run_expert(playable, seed)

    # -- the protocol ------------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Start an episode. ``options={"game": i}`` plays ``self.games[i]`` (an int index) whatever
        the seed; otherwise the seed picks the game (no seed: the env's own stream picks one)."""
        super().reset(seed=seed)
        options = options or {}
        if "game" in options:
            index = int(options["game"])
            if not 0 <= index < len(self.games):
                raise ValueError(f"reset: options['game']={index} is outside [0, {len(self.games)})")
        elif seed is not None:
            index = int(seed) % len(self.games)
        else:
            index = int(self.np_random.integers(len(self.games)))
        episode_seed = int(seed) if seed is not None else int(self.np_random.integers(2**31))
        self.game = self.games[index]
        self.game_index = index
        playable = self._load(self.game)
        expert_length = self._expert_length(playable)

        with _keep_argv():
            self._state = self._textworld.reset()
        self._expert = HandCodedExpert(playable, episode_seed, EXPERT_MAX_STEPS)
        self._np_random_feedback = np.random.default_rng(episode_seed)
        self._t = 0
        self._episode_active = True
        self._location = None
        self._task = self._parse_task(self._state["feedback"])
        self._observation = self._state["feedback"].strip()
        self._admissible = list(self._state["admissible_commands"])
        self._admissible_rows = codec.encode_commands(self._admissible)
        self._expert_command = self._expert.first(self._state)
        fore = feedback.foresight(
            self._expert_command, self._admissible, self._np_random_feedback,
            self.foresight_mode, self.foresight_style, first_step=True,
        )
        info = self._info(hindsight=None, foresight=fore, success=False)
        info["expert_length"] = expert_length
        return self._observe(), info

    def step(self, action):
        if not self._episode_active:
            raise RuntimeError("AlfworldEnv.step called before reset or after the episode ended; call reset()")
        command = codec.decode_action(np.asarray(action), strict=False)
        previous_expert, previous_admissible = self._expert_command, self._admissible

        self._state, _, _ = self._textworld.step(command)
        self._t += 1
        if command.startswith("go to ") and command in previous_admissible:
            self._location = command[len("go to "):]
        won = bool(self._state["won"])
        reward = 1.0 if won else 0.0
        terminated = won
        truncated = not won and self._t >= self.max_episode_steps
        self._episode_active = not (terminated or truncated)
        self._observation = self._state["feedback"].strip()
        self._admissible = list(self._state["admissible_commands"])
        self._admissible_rows = codec.encode_commands(self._admissible)

        # Judged against the previous state (LLF-Bench's code passes the two states the other way round).
        hind = feedback.hindsight(
            command, previous_expert, previous_admissible, self._np_random_feedback,
            self.hindsight_mode, self.bad_action_sampling,
        )
        fore = None
        if self._episode_active:
            self._expert_command = self._expert.next(self._state, command)
            fore = feedback.foresight(
                self._expert_command, self._admissible, self._np_random_feedback,
                self.foresight_mode, self.foresight_style, left_expert_path=command != previous_expert,
            )
        else:
            self._expert_command = None
        info = self._info(hindsight=hind, foresight=fore, success=won)
        info["command"] = command
        return self._observe(), reward, terminated, truncated, info

    # -- state, text and info ----------------------------------------------------------------

    @staticmethod
    def _parse_task(intro: str) -> str:
        match = _TASK_RE.search(intro)
        if match is None:
            raise ValueError(f"the game's opening text has no 'Your task is to: ...': {intro[-200:]!r}")
        return match.group(1).strip()

    def _facts(self) -> tuple[tuple[str, tuple[str, ...]], ...]:
        """The facts of the current game state, (predicate, entity names). Computed once per state
        (TextWorld makes a new state at every reset and step): a step asks for them three or four
        times, which was a fifth of an evaluation step (py-spy of an ALFWorld evaluation)."""
        state = self._state
        if self._facts_of is None or self._facts_of[0] is not state:
            self._facts_of = (state, tuple((f.name, tuple(n.strip() for n in f.names)) for f in state["facts"]))
        return self._facts_of[1]

    def _held(self) -> list[str]:
        return [names[1] for name, names in self._facts() if name == "holds"]

    @staticmethod
    def _class_of(entity: str) -> str:
        return entity.split()[0]

    def _observe(self):
        """The observation: the flags, or with ``text_observation`` the flags and the text."""
        if not self.text_observation:
            return self._flags()
        text = "".join(c if c in TEXT_CHARSET else "?" for c in self._observation[:MAX_TEXT_LENGTH])
        return {"state": self._flags(), "text": text}

    def _flags(self) -> np.ndarray:
        """The state vector: ``self.state_flags`` read off the admissible commands and the facts."""
        game = self.game
        rows = self._admissible_rows  # (M, 5): verb, obj1, idx1, obj2, idx2
        verbs, objects_1, objects_2 = rows[:, 0], rows[:, 1], rows[:, 3]
        held = [h for h in self._held() if self._class_of(h) == game.object_target]
        held_ids = [tuple(codec.encode_command(f"examine {h}")[1:3]) for h in held]  # (class, index)
        holds_arg_1 = np.array([tuple(r[1:3]) in held_ids for r in rows], dtype=bool)

        def in_classes(column: np.ndarray, names: Sequence[str]) -> np.ndarray:
            return np.isin(column, [codec.OBJECT_ID.get(n, -1) for n in names])

        treatment = _TREATMENT.get(game.task_type)
        if treatment is None or not held:
            tool_found = False
        elif treatment[0] == "use":  # look_at_obj_in_light: switch the lamp on while holding the object
            tool_found = bool(np.any((verbs == codec.VERB_ID["use"]) & in_classes(objects_1, treatment[1])))
        else:
            tool_found = bool(np.any(
                (verbs == codec.VERB_ID[treatment[0]]) & holds_arg_1 & in_classes(objects_2, treatment[1])
            ))
        put_verbs = np.isin(verbs, [codec.VERB_ID["move"], codec.VERB_ID["put"]])
        place_found = bool(np.any(put_verbs & holds_arg_1 & in_classes(objects_2, [game.parent_target])))
        take_target = (verbs == codec.VERB_ID["take"]) & in_classes(objects_1, [game.object_target])
        if treatment is None or treatment[2] is None:
            treated = bool(held)
        else:
            facts = set(self._facts())
            treated = any((treatment[2], (h,)) in facts for h in held)
        values = {
            "object_found": not held and bool(np.any(take_target)),
            "tool_found": tool_found,
            "place_found": place_found,
            "holding_object": bool(held),
            "object_treated": treated,
        }
        return np.asarray([values[f] for f in self.state_flags], dtype=np.float32)

    def _info(self, hindsight: Feedback | None, foresight: Feedback | None, success: bool) -> dict[str, Any]:
        expert = None if self._expert_command is None else codec.encode_command(self._expert_command)
        return {
            "task": self._task,
            "expert_action": expert,
            "hindsight": hindsight,
            "foresight": foresight,
            "success": success,
            "admissible": self._admissible_rows.copy(),
            "admissible_commands": list(self._admissible),
            "expert_command": self._expert_command,
            "observation_text": self._observation,
            "summary": self.summary(),
            "game": self.game.name,
            "task_type": self.game.task_type,
        }

    def summary(self) -> str:
        """A short text picture of the true state, for an LLM teacher."""
        game, facts = self.game, self._facts()
        where = {}
        for name, names in facts:
            if name == "inreceptacle":
                where.setdefault(names[0], names[1])
        held = self._held()
        targets = sorted(e for e in where if self._class_of(e) == game.object_target)
        parts = [f"Task: {self._task}."]
        parts.append(f"You are at {self._location}." if self._location else "You are in the middle of the room.")
        if held:
            states = {h: [p[2:] for p, names in facts if names == (h,) and p in ("isclean", "ishot", "iscool")] for h in held}
            parts.append("You hold " + ", ".join(f"{h}" + (f" ({', '.join(states[h])})" if states[h] else "") for h in held) + ".")
        else:
            parts.append("Your hands are empty.")
        if targets:
            parts.append(f"Each {game.object_target}: " + ", ".join(f"{t} in/on {where[t]}" for t in targets) + ".")
        receptacles = sorted({names[0] for name, names in facts if name == "receptacleatlocation"})
        goals = [r for r in receptacles if self._class_of(r) == game.parent_target]
        if goals:
            parts.append(f"Goal receptacles: {', '.join(goals)}.")
        treatment = _TREATMENT.get(game.task_type)
        if treatment is not None:
            tools = [r for r in receptacles if self._class_of(r) in treatment[1]]
            tools += [e for e in where if self._class_of(e) in treatment[1] and e not in tools]
            if tools:
                parts.append(f"Use for {treatment[0]}: {', '.join(tools)}.")
        return " ".join(parts)

    def render_text(self) -> str:
        """The current observation text."""
        return self._observation

    def render(self):
        return self.render_text() if self.render_mode == "ansi" else None

    def action_text(self, action) -> str:
        """An action array (5,) in words: its command."""
        return codec.decode_action(np.asarray(action), strict=False)

    @property
    def admissible_commands(self) -> list[str]:
        return list(self._admissible)

    def close(self):
        if self._textworld is not None:
            self._textworld.close()
            _IDLE_TEXTWORLD.append(self._textworld)  # see _IDLE_TEXTWORLD
            self._textworld = None
            self._loaded_file = None
        self._episode_active = False
