"""ALFWorld game discovery, the offline sample and the grammar fix (no simulator needed)."""
import json
from pathlib import Path

import pytest

from envs.alfworld import data


def sample_archive():
    """The sample that ships inside the package (no other copy is looked for by default)."""
    return data.SAMPLE_DIR / data.SAMPLE_ARCHIVE


def test_the_sample_ships_inside_the_package_with_its_licence(monkeypatch):
    monkeypatch.delenv("LTDT_ALFWORLD_SAMPLE", raising=False)
    assert data.sample_archive_candidates() == [sample_archive()]
    assert sample_archive().is_file() and Path(data.__file__).parent in sample_archive().parents
    licence = (data.SAMPLE_DIR / "LICENSE").read_text()
    assert "MIT License" in licence and "ALFWorld" in licence and "ALFRED" in licence


def test_no_games_error_says_where_it_looked_and_both_ways_to_get_games(tmp_path, monkeypatch):
    monkeypatch.setenv("ALFWORLD_DATA", str(tmp_path / "empty"))
    monkeypatch.setenv("LTDT_ALFWORLD_CACHE", str(tmp_path / "cache"))
    monkeypatch.setattr(data, "sample_archive_candidates", lambda: [tmp_path / "nowhere" / data.SAMPLE_ARCHIVE])
    for look in (data.find_data_root, data.check_games_available):
        with pytest.raises(data.NoGamesError) as err:
            look()
        message = str(err.value)
        assert "\n" not in message
        assert str(tmp_path / "empty") in message and str(tmp_path / "cache") in message
        assert str(tmp_path / "nowhere") in message
        assert "alfworld-download" in message and "ALFWORLD_DATA" in message
        assert "LTDT_ALFWORLD_SAMPLE" in message and "setup_data" in message
    assert not (tmp_path / "cache").exists()  # looking wrote nothing


def test_checking_for_games_unpacks_nothing(tmp_path, monkeypatch):
    monkeypatch.delenv("ALFWORLD_DATA", raising=False)
    monkeypatch.delenv("LTDT_ALFWORLD_SAMPLE", raising=False)
    monkeypatch.setenv("LTDT_ALFWORLD_CACHE", str(tmp_path / "cache"))
    data.check_games_available()
    assert not (tmp_path / "cache").exists()


@pytest.fixture(scope="module")
def unpacked(tmp_path_factory):
    """The sample unpacked into a fresh cache folder."""
    return data.unpack_sample(sample_archive(), tmp_path_factory.mktemp("alfworld_cache"))


def test_sample_unpacks_into_the_alfworld_layout_with_the_grammar_fixed(unpacked):
    base = unpacked / "json_2.1.1"
    assert sorted(p.name for p in base.iterdir()) == ["train", "valid_seen", "valid_unseen"]
    games = sorted(base.glob("*/*/*/game.tw-pddl"))
    assert len(games) == 264
    for game in games[::20]:
        grammar = json.loads(game.read_text())["grammar"]
        assert '"move {o} to {r}"' in grammar and "in/on {r}" not in grammar
        assert (game.parent / "traj_data.json").exists()
    # A second call finds it ready and does nothing.
    assert data.unpack_sample(sample_archive(), unpacked) == unpacked


def test_sample_counts_per_split_and_task_type(unpacked):
    counts = {}
    for split in ("train", "valid_seen", "valid_unseen"):
        games = data.discover_games(unpacked, split, data.PAPER_TASK_TYPES)
        counts[split] = [sum(g.task_type == t for g in games) for t in data.PAPER_TASK_TYPES]
    assert counts == {"train": [46, 37, 25], "valid_seen": [35, 27, 16], "valid_unseen": [24, 31, 23]}


def test_train_and_eval_games_are_disjoint_and_in_a_fixed_mixed_order(unpacked):
    train = data.discover_games(unpacked, "train", data.PAPER_TASK_TYPES)
    evaluation = data.discover_games(unpacked, "eval", data.PAPER_TASK_TYPES)
    assert {g.split for g in train} == {"train"}
    assert {g.split for g in evaluation} == {"valid_seen", "valid_unseen"}
    assert not {g.path.parent for g in train} & {g.path.parent for g in evaluation}
    assert train == data.discover_games(unpacked, "train", data.PAPER_TASK_TYPES)
    # The order mixes task types (seeds 0..9 do not all land on one type).
    assert len({g.task_type for g in evaluation[:10]}) > 1
    heat = data.discover_games(unpacked, "eval", ["pick_heat_then_place_in_recep"])
    assert heat and all(g.task_type == "pick_heat_then_place_in_recep" for g in heat)
    assert all(g.object_target and g.parent_target for g in heat)


def test_task_types_by_id_or_name():
    assert data.normalise_task_types([1, "3", "pick_heat_then_place_in_recep"]) == data.PAPER_TASK_TYPES
    assert data.normalise_task_types(None) == data.PAPER_TASK_TYPES
    with pytest.raises(ValueError, match="task type"):
        data.normalise_task_types(["pick_and_throw"])
    with pytest.raises(ValueError, match="split"):
        data.discover_games(Path("."), "test", data.PAPER_TASK_TYPES)


OLD_GRAMMAR = (
    '{"task": [{"rhs": "Your task is to: put some pencil on dresser."}], '
    '"PutObject.feedback": [{"rhs": "You put the {o.name} in/on the {r.name}."}]} '
    'action PutObject { template :: "put {o} in/on {r}"; }'
)


def test_rewrite_fix_turns_put_into_move_and_nothing_else():
    game = {"grammar": OLD_GRAMMAR, "pddl_domain": "(domain)", "pddl_problem": "(problem)", "solvable": True}
    assert data.needs_fix(game)
    fixed = data.fix_game_data(game, "rewrite")
    assert not data.needs_fix(fixed)
    assert '"move {o} to {r}"' in fixed["grammar"] and "You move the {o.name} to the {r.name}." in fixed["grammar"]
    assert fixed["pddl_domain"] == game["pddl_domain"] and game["grammar"] == OLD_GRAMMAR  # input untouched
    assert data.goal_sentence(fixed["grammar"]) == "put some pencil on dresser."


def test_package_fix_uses_alfworlds_own_domain_and_grammar_with_the_goal():
    info = pytest.importorskip("alfworld.info")
    game = {"grammar": OLD_GRAMMAR, "pddl_domain": "(domain)", "pddl_problem": "(problem)", "solvable": True}
    fixed = data.fix_game_data(game, "package")
    assert fixed["pddl_domain"] == Path(info.ALFRED_PDDL_PATH).read_text()
    assert "Your task is to: put some pencil on dresser." in fixed["grammar"]
    assert "UNKNOWN GOAL" not in fixed["grammar"]


def test_real_data_is_fixed_into_the_cache_not_in_place(tmp_path, monkeypatch):
    monkeypatch.setenv("LTDT_ALFWORLD_CACHE", str(tmp_path / "cache"))
    root = tmp_path / "real"
    game_dir = root / "json_2.1.1" / "train" / "pick_and_place_simple-Pencil-None-Dresser-1" / "trial_1"
    game_dir.mkdir(parents=True)
    source = game_dir / "game.tw-pddl"
    source.write_text(json.dumps({"grammar": OLD_GRAMMAR, "pddl_domain": "d", "pddl_problem": "p", "solvable": True}))
    (game_dir / "traj_data.json").write_text(json.dumps({"task_type": "pick_and_place_simple"}))
    playable = data.playable_game(source, root, "rewrite")
    assert playable != source and str(playable).startswith(str(tmp_path / "cache"))
    assert not data.needs_fix(json.loads(playable.read_text()))
    assert data.needs_fix(json.loads(source.read_text()))
    assert (playable.parent / "traj_data.json").exists()
    assert data.playable_game(playable, playable.parents[4], "rewrite") == playable  # already fixed
    assert data.playable_game(source, root, "none") == source


def test_alfworld_data_env_var_wins_when_it_holds_games(tmp_path, monkeypatch):
    game_dir = tmp_path / "json_2.1.1" / "train" / "task" / "trial"
    game_dir.mkdir(parents=True)
    (game_dir / "game.tw-pddl").write_text("{}")
    monkeypatch.setenv("ALFWORLD_DATA", str(tmp_path))
    assert data.find_data_root() == tmp_path


def test_solvable_flag_is_read_from_the_tail_or_the_whole_file(tmp_path):
    last = tmp_path / "last.tw-pddl"
    last.write_text(json.dumps({"grammar": "x" * 5000, "solvable": True}))
    first = tmp_path / "first.tw-pddl"
    first.write_text(json.dumps({"solvable": False, "grammar": "x" * 5000}))
    assert data.is_solvable(last) is True and data.is_solvable(first) is False
