"""Where the ALFWorld games come from: the real data, or the project's offline sample, made playable.

Two sources, tried in this order (``find_data_root``):

1. ``$ALFWORLD_DATA`` when it holds ``json_2.1.1/`` with games: the full data that
   ``alfworld-download`` fetches (3,553 train, 140 valid_seen, 134 valid_unseen games).
2. The sample archive that ships inside this package, ``envs/alfworld/sample/`` (264 real games of
   task types 1, 3, 4; MIT licence, see its LICENSE), unpacked once into the cache
   (``$LTDT_ALFWORLD_CACHE``, default ``~/.cache/ltdt_jax/alfworld``) as
   ``json_2.1.1/{train,valid_seen,valid_unseen}`` (its ``valid_train`` folder becomes ``train``).
   ``$LTDT_ALFWORLD_SAMPLE`` (the archive or its folder) names another copy of it.

The grammar fix. The json_2.1.1 games write "put X in/on Y", while the hand-coded expert of
alfworld 0.4 proposes "move X to Y", which such a game does not admit (so the expert falls back to
"look" and rarely wins). ``fix_game`` rewrites a game so that the two agree, in one of two ways:

- ``"rewrite"`` (default): keep the game's own grammar and only turn the "put {o} in/on {r}"
  command and its feedback into the "move {o} to {r}" form (no other text changes);
- ``"package"``: replace the game's domain and grammar by alfworld 0.4's own ``alfred.pddl`` and
  ``alfred.twl2`` (with the game's goal sentence put into the grammar), which is what alfworld's
  generation script produces; the texts then read as in alfworld 0.4 ("You arrive at cabinet 1.").

Fixed games are written into the cache (the sample is fixed as it is unpacked; a real game is copied
there on first use), never over the user's data. Plain Python: no textworld import here.
"""
from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import os
import re
import shutil
import tarfile
import tempfile
from pathlib import Path
from typing import Iterable, Iterator, Sequence

# ALFWorld's task-type ids (alfworld.agents.environment.alfred_tw_env.TASK_TYPES).
TASK_TYPES: dict[int, str] = {
    1: "pick_and_place_simple",
    2: "look_at_obj_in_light",
    3: "pick_clean_then_place_in_recep",
    4: "pick_heat_then_place_in_recep",
    5: "pick_cool_then_place_in_recep",
    6: "pick_two_obj_and_place",
}
# The three the paper uses: RQ1 all three; RQ2 pre-trains on the first two and adapts to heat.
PAPER_TASK_TYPES = (TASK_TYPES[1], TASK_TYPES[3], TASK_TYPES[4])

SPLIT_FOLDERS: dict[str, tuple[str, ...]] = {
    "train": ("train",),
    "eval": ("valid_seen", "valid_unseen"),
    "valid_seen": ("valid_seen",),
    "valid_unseen": ("valid_unseen",),
}
GRAMMAR_FIXES = ("rewrite", "package", "none")
SAMPLE_ARCHIVE = "alfworld_json_2.1.1_games.tar.xz"
_SAMPLE_FOLDER_NAMES = {"valid_train": "train", "valid_seen": "valid_seen", "valid_unseen": "valid_unseen"}
_READY_MARKER = ".ltdt_sample_ready"
_OLD_PUT_TEMPLATE = '"put {o} in/on {r}"'
_OLD_PUT_FEEDBACK = "You put the {o.name} in/on the {r.name}."


class NoGamesError(FileNotFoundError):
    """No ALFWorld games were found; the message says where we looked and how to get games."""


# The sample ships as package data (pyproject.toml), so it is found in editable and wheel installs.
SAMPLE_DIR = Path(__file__).resolve().parent / "sample"


def cache_dir() -> Path:
    return Path(os.environ.get("LTDT_ALFWORLD_CACHE", "~/.cache/ltdt_jax/alfworld")).expanduser()


def sample_archive_candidates() -> list[Path]:
    """Where the sample archive may be, most specific first: ``$LTDT_ALFWORLD_SAMPLE``, then the
    copy inside this package."""
    candidates = []
    if os.environ.get("LTDT_ALFWORLD_SAMPLE"):
        given = Path(os.environ["LTDT_ALFWORLD_SAMPLE"]).expanduser()
        candidates.append(given if given.suffix == ".xz" else given / SAMPLE_ARCHIVE)
    candidates.append(SAMPLE_DIR / SAMPLE_ARCHIVE)
    return candidates


def _has_games(root: Path) -> bool:
    base = root / "json_2.1.1"
    return base.is_dir() and any(base.glob("*/*/*/game.tw-pddl"))


GET_GAMES = (
    "set ALFWORLD_DATA to the folder that holds json_2.1.1/ (the full data: `pip install "
    "alfworld==0.4.2`, then `alfworld-download` with internet), or reinstall this project "
    f"(`pip install -e .`), whose envs/alfworld/sample/{SAMPLE_ARCHIVE} holds 264 games "
    "(LTDT_ALFWORLD_SAMPLE names another copy of it); `python -m envs.alfworld.setup_data` then "
    "says what it finds"
)


def how_to_get_games(looked: Sequence[str]) -> str:
    """One paragraph (printed as one line by the commands): where we looked, and the fix."""
    return f"no ALFWorld games found (looked in: {'; '.join(looked)}). Fix: {GET_GAMES}"


def _locate() -> tuple[Path | None, Path | None, list[str]]:
    """(a folder with games ready, else None; else the sample archive to unpack, or None; where we
    looked). Reads nothing but file names."""
    looked = []
    env_root = os.environ.get("ALFWORLD_DATA")
    if env_root:
        if _has_games(Path(env_root).expanduser()):
            return Path(env_root).expanduser(), None, looked
        looked.append(f"ALFWORLD_DATA={env_root} (no json_2.1.1/*/*/*/game.tw-pddl there)")
    else:
        looked.append("ALFWORLD_DATA (not set)")
    cache = cache_dir()
    if (cache / _READY_MARKER).exists() and _has_games(cache):
        return cache, None, looked
    looked.append(f"{cache} (the unpacked sample; not there yet)")
    for archive in sample_archive_candidates():
        if archive.is_file():
            return None, archive, looked
        looked.append(f"{archive} (the sample archive; missing)")
    return None, None, looked


def check_games_available() -> None:
    """Raise ``NoGamesError`` (saying where we looked and how to get games) when neither real data
    nor the sample is there; unpacks nothing, so commands call it before any work."""
    root, archive, looked = _locate()
    if root is None and archive is None:
        raise NoGamesError(how_to_get_games(looked))


def find_data_root() -> Path:
    """The folder that holds ``json_2.1.1/``: real data, or the sample unpacked on first use."""
    root, archive, looked = _locate()
    if root is not None:
        return root
    if archive is not None:
        return unpack_sample(archive, cache_dir())
    raise NoGamesError(how_to_get_games(looked))


@contextlib.contextmanager
def _file_lock(path: Path) -> Iterator[None]:
    """An exclusive lock between processes (data-generation workers may unpack at the same time)."""
    import fcntl

    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def unpack_sample(archive: Path, cache: Path | None = None) -> Path:
    """Unpack the sample archive into ``cache`` as json_2.1.1/{train,valid_seen,valid_unseen}, with
    the default grammar fix applied; a no-op when it is already there. Returns ``cache``."""
    cache = cache_dir() if cache is None else Path(cache)
    with _file_lock(cache.parent / f".{cache.name}.lock"):
        if (cache / _READY_MARKER).exists() and _has_games(cache):
            return cache
        cache.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=cache) as scratch:
            with tarfile.open(archive, "r:xz") as tar:
                tar.extractall(scratch, filter="data")
            target = cache / "json_2.1.1"
            if target.exists():
                shutil.rmtree(target)
            target.mkdir()
            for folder in Path(scratch).iterdir():
                if folder.name not in _SAMPLE_FOLDER_NAMES:
                    continue
                destination = target / _SAMPLE_FOLDER_NAMES[folder.name]
                shutil.move(str(folder), destination)
                for game in destination.glob("*/*/game.tw-pddl"):
                    data = json.loads(game.read_text())
                    game.write_text(json.dumps(fix_game_data(data, "rewrite")))
        (cache / _READY_MARKER).write_text(f"unpacked from {archive}\n")
    return cache


# -- the grammar fix ---------------------------------------------------------------------------


def needs_fix(data: dict) -> bool:
    """The game still has the old "put X in/on Y" command the alfworld 0.4 expert cannot use."""
    return _OLD_PUT_TEMPLATE in data["grammar"]


def goal_sentence(grammar: str) -> str:
    """The game's "Your task is to: ..." sentence, read from its grammar."""
    match = re.search(r'"rhs":\s*"Your task is to: ([^"]*)"', grammar)
    if match is None:
        raise ValueError("the game's grammar has no 'Your task is to: ...' rule; is it an ALFWorld game?")
    return match.group(1)


def fix_game_data(data: dict, mode: str = "rewrite") -> dict:
    """A copy of a parsed game.tw-pddl whose command grammar matches the alfworld 0.4 expert."""
    if mode not in GRAMMAR_FIXES:
        raise ValueError(f"unknown grammar fix {mode!r}; choose one of {GRAMMAR_FIXES}")
    data = dict(data)
    if mode == "rewrite":
        data["grammar"] = (
            data["grammar"]
            .replace(_OLD_PUT_TEMPLATE, '"move {o} to {r}"')
            .replace(_OLD_PUT_FEEDBACK, "You move the {o.name} to the {r.name}.")
        )
    elif mode == "package":
        import alfworld.info  # the package's own domain and grammar files

        goal = goal_sentence(data["grammar"])
        data["pddl_domain"] = Path(alfworld.info.ALFRED_PDDL_PATH).read_text()
        data["grammar"] = Path(alfworld.info.ALFRED_TWL2_PATH).read_text().replace(
            "Your task is to: UNKNOWN GOAL.", f"Your task is to: {goal}"
        )
    return data


def playable_game(game_file: Path, data_root: Path, mode: str = "rewrite") -> Path:
    """The path of a version of ``game_file`` the expert can finish, writing it into the cache if
    needed (beside a copy of its traj_data.json, which the expert reads)."""
    game_file = Path(game_file)
    if mode == "none":
        return game_file
    data = json.loads(game_file.read_text())
    if mode == "rewrite" and not needs_fix(data):
        return game_file
    relative = game_file.resolve().relative_to(Path(data_root).resolve())
    root_tag = hashlib.sha1(str(Path(data_root).resolve()).encode()).hexdigest()[:10]
    target = cache_dir() / "fixed" / f"{mode}-{root_tag}" / relative
    if target.exists() and target.stat().st_mtime >= game_file.stat().st_mtime:
        return target
    target.parent.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(game_file.parent / "traj_data.json", target.parent / "traj_data.json")
    scratch = target.with_suffix(f".tmp{os.getpid()}")
    scratch.write_text(json.dumps(fix_game_data(data, mode)))
    os.replace(scratch, target)  # atomic: a parallel worker never reads half a file
    return target


# -- game discovery ----------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Game:
    """One ALFWorld game: its file, its split folder and its task."""

    path: Path            # .../json_2.1.1/<split>/<task folder>/<trial>/game.tw-pddl
    split: str            # "train", "valid_seen" or "valid_unseen"
    task_type: str        # e.g. "pick_clean_then_place_in_recep"
    object_target: str    # e.g. "mug" (lower case, as the text names it)
    parent_target: str    # e.g. "coffeemachine"
    toggle_target: str    # e.g. "desklamp" (look_at_obj_in_light only; else "")

    @property
    def name(self) -> str:
        """``<split>/<task folder>/<trial>``: unique within one data root."""
        return f"{self.split}/{self.path.parent.parent.name}/{self.path.parent.name}"


def normalise_task_types(task_types: Iterable[str | int] | str | int | None) -> tuple[str, ...]:
    """Task types given as ALFWorld ids (1..6) or names -> names; None means the paper's three."""
    if task_types is None:
        return PAPER_TASK_TYPES
    if isinstance(task_types, (str, int)):
        task_types = (task_types,)
    names = []
    for task_type in task_types:
        if isinstance(task_type, int) or (isinstance(task_type, str) and task_type.isdigit()):
            if int(task_type) not in TASK_TYPES:
                raise ValueError(f"unknown ALFWorld task-type id {task_type}; ids are {sorted(TASK_TYPES)}")
            names.append(TASK_TYPES[int(task_type)])
        elif task_type in TASK_TYPES.values():
            names.append(task_type)
        else:
            raise ValueError(
                f"unknown ALFWorld task type {task_type!r}; use an id 1..6 or one of {list(TASK_TYPES.values())}"
            )
    return tuple(dict.fromkeys(names))


def _stable_key(game: Game) -> str:
    # A fixed, content-free shuffle: seeds then select games of all task types evenly, and the
    # order is the same on every machine that has the same games.
    return hashlib.sha1(game.name.encode()).hexdigest()


def is_solvable(game_file: Path) -> bool:
    """The game's "solvable" flag. It is the last key of a 50-500 KB file, so read the tail first."""
    with open(game_file, "rb") as handle:
        handle.seek(0, os.SEEK_END)
        handle.seek(max(0, handle.tell() - 200))
        match = re.search(rb'"solvable":\s*(true|false)\s*}\s*$', handle.read())
    if match is not None:
        return match.group(1) == b"true"
    return bool(json.loads(Path(game_file).read_text()).get("solvable", False))


def discover_games(data_root: Path, split: str, task_types: Sequence[str]) -> list[Game]:
    """The solvable games of ``task_types`` in ``split`` ("train", "eval" = valid_seen +
    valid_unseen, "valid_seen", "valid_unseen"), in a fixed order. The same filters as ALFWorld's
    AlfredTWEnv: skip "movable" and "Sliced" folders and games not marked solvable."""
    if split not in SPLIT_FOLDERS:
        raise ValueError(f"unknown split {split!r}; choose one of {list(SPLIT_FOLDERS)}")
    games = []
    for folder in SPLIT_FOLDERS[split]:
        base = Path(data_root) / "json_2.1.1" / folder
        for traj_file in sorted(base.glob("*/*/traj_data.json")):
            if "movable" in str(traj_file.parent) or "Sliced" in str(traj_file.parent):
                continue
            game_file = traj_file.parent / "game.tw-pddl"
            if not game_file.exists():
                continue
            traj = json.loads(traj_file.read_text())
            if traj["task_type"] not in task_types:
                continue
            if not is_solvable(game_file):
                continue
            params = traj["pddl_params"]
            games.append(Game(
                path=game_file, split=folder, task_type=traj["task_type"],
                object_target=params["object_target"].lower(),
                parent_target=params["parent_target"].lower(),
                toggle_target=params.get("toggle_target", "").lower(),
            ))
    return sorted(games, key=_stable_key)


def expert_length_file(game_file: Path) -> Path:
    """Where the expert's episode length on a game is cached (keyed by the playable file's bytes)."""
    digest = hashlib.sha1(Path(game_file).read_bytes()).hexdigest()
    return cache_dir() / "expert_length" / f"{digest}.json"


def read_expert_length(game_file: Path) -> dict | None:
    path = expert_length_file(game_file)
    try:
        return json.loads(path.read_text())
    except (FileNotFoundError, json.JSONDecodeError):
        return None


def write_expert_length(game_file: Path, record: dict) -> None:
    path = expert_length_file(game_file)
    path.parent.mkdir(parents=True, exist_ok=True)
    scratch = path.with_suffix(f".tmp{os.getpid()}")
    scratch.write_text(json.dumps(record))
    os.replace(scratch, path)
