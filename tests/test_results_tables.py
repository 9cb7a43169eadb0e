"""The documents' result tables against the committed result folders, both ways: every table that
``results/tables.py`` prints stands in README.md or results/README.md, and every table there is
exactly what it prints now, so a number edited by hand or left stale after a rerun fails here."""
from __future__ import annotations

import importlib.util
import json
import shutil
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DOCUMENTS = (ROOT / "README.md", ROOT / "results" / "README.md")


def load_tables(results_dir: Path):
    """``results/tables.py`` as a module reading ``results_dir``."""
    spec = importlib.util.spec_from_file_location("results_tables", ROOT / "results" / "tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.HERE = results_dir
    return module


def tables_only(folder: str, names: list[str]) -> list[str]:
    """A copytree filter: keep the folders and the two files each table reads."""
    return [n for n in names if not (Path(folder, n).is_dir() or n in ("results.json", "command.txt"))]


def blocks(module) -> list[tuple[Path, str, str]]:
    """(document, table name, the table as it stands there) for every marked block."""
    return [(path, match["name"], match["table"]) for path in DOCUMENTS
            for match in module.BLOCK.finditer(path.read_text())]


def test_every_table_stands_in_the_documents_exactly_once():
    tables = load_tables(ROOT / "results")
    names = [name for _, name, _ in blocks(tables)]
    assert sorted(names) == sorted(tables.TABLES), "each table of results/tables.py is shown once"


def test_every_table_in_the_documents_is_what_tables_py_prints():
    tables = load_tables(ROOT / "results")
    stale = [f"{path.relative_to(ROOT)}: {name}" for path, name, shown in blocks(tables)
             if shown != tables.render(name) + "\n"]
    assert not stale, "tables that differ from `python results/tables.py` (run `python results/tables.py --update`): " + ", ".join(stale)
    assert sum(len(tables.render(name).splitlines()) for name in tables.TABLES) > 100  # they printed something


def test_a_changed_result_is_caught(tmp_path):
    """The check above can fail: one success rate changed in a copy of a result folder changes the
    table, so the document's block no longer matches."""
    copy = tmp_path / "results"
    shutil.copytree(ROOT / "results", copy, ignore=tables_only)
    path = copy / "rq1-messenger" / "results.json"
    results = json.loads(path.read_text())
    results["rows"][0]["success_mean"] += 0.01
    path.write_text(json.dumps(results))
    tables = load_tables(copy)
    shown = {name: table for _, name, table in blocks(tables)}
    assert shown["rq1"] != tables.render("rq1") + "\n"


def test_every_row_names_folders_that_exist():
    tables = load_tables(ROOT / "results")
    for name in ("rq1", "voice", "options", "rq2", "frequency", "corrupted", "aligned", "difficulty", "hindsight"):
        folders = [cell.strip("`/ ") for line in tables.render(name).splitlines()[2:]
                   for cell in line.split(" | ")[-1].rstrip(" |").split(", ") if cell.strip()]
        assert folders and all((ROOT / "results" / folder / "results.json").is_file() for folder in folders), name


def test_runs_below_the_paper_protocol_are_labelled_in_tables_without_that_column():
    tables = load_tables(ROOT / "results")
    assert tables.env_label({"env": "alfworld", "seeds": [0, 1, 2, 3, 4], "eval_episodes": 100}) == "alfworld"
    assert tables.env_label({"env": "alfworld", "seeds": [0, 1, 2, 3, 4], "eval_episodes": 20}) == "alfworld (5 x 20)"
    assert tables.env_label({"env": "messenger", "seeds": [0, 1], "eval_episodes": 100}) == "messenger (2 x 100)"


def test_claim_verdicts_follow_the_intervals():
    tables = load_tables(ROOT / "results")
    assert tables.versus((0.5, 0.1), (0.2, 0.1)) == "holds"
    assert tables.versus((0.3, 0.1), (0.2, 0.1)) == "holds, CIs overlap"
    assert tables.versus((0.2, 0.1), (0.3, 0.1)) == "fails, CIs overlap"
    assert tables.versus((0.1, 0.05), (0.5, 0.1)) == "fails"


def edit_results(folder: Path, pool_hf: dict | None = None, **fields) -> None:
    """Change a copied folder's results.json: top-level ``fields``, and pool H+F's robustness entry."""
    path = folder / "results.json"
    results = json.loads(path.read_text())
    results.update(fields)
    results["robustness"]["pool_hf"].update(pool_hf or {})
    path.write_text(json.dumps(results))


def _voices_family(copy: Path) -> None:
    """A family of voices_table folders in a copy of results/: voice-messenger-x-first and -stranger
    from one results file (first voice, then the stranger)."""
    results = json.loads((ROOT / "results" / "rq1-messenger-s0.7" / "results.json").read_text())
    command = (ROOT / "results" / "rq1-messenger-s0.7" / "command.txt").read_text()
    for suffix, voice in (("-first", "pool_eval_voice.json"), ("-stranger", "pool_eval_stranger.json")):
        folder = copy / f"voice-messenger-x{suffix}"
        folder.mkdir()
        (folder / "results.json").write_text(json.dumps(dict(results, voice_pool=f"envs/messenger/{voice}")))
        (folder / "command.txt").write_text(command)


def test_voices_table_pairs_a_family_and_refuses_a_mismatch(tmp_path):
    copy = tmp_path / "results"
    shutil.copytree(ROOT / "results", copy, ignore=tables_only)
    _voices_family(copy)
    tables = load_tables(copy)
    row = next(r for r in tables.voices_table() if "voice-messenger-x-first" in r)
    assert "`voice-messenger-x-first/`, `voice-messenger-x-stranger/`" in row and row.count(" (1.17") == 2

    tables._load.cache_clear()
    path = copy / "voice-messenger-x-stranger" / "results.json"
    results = json.loads(path.read_text())
    results["robustness"]["pool_hf"]["success_own"]["mean"] += 0.01  # not the same agents' evaluation
    path.write_text(json.dumps(results))
    with pytest.raises(SystemExit, match="disagree on the own-split successes"):
        tables.voices_table()

    tables._load.cache_clear()
    path.write_text(json.dumps(dict(results, voice_pool="envs/messenger/pool_eval_voice.json")))
    with pytest.raises(SystemExit, match="not what its name says"):
        tables.voices_table()


def test_stranger_claim_judges_only_the_teachers_with_a_gain(tmp_path):
    """Without a clear gain under one teacher the verdict is the other teacher's, not "no clear gain"."""
    copy = tmp_path / "results"
    shutil.copytree(ROOT / "results", copy, ignore=tables_only)
    tables = load_tables(copy)

    def change(suffix: str, **entry) -> None:
        edit_results(copy / f"voice-messenger{suffix}", entry)
        tables._load.cache_clear()

    gain = {"mean": 0.3, "ci95": 0.1}
    change("-stranger", gain_own=gain, fraction=0.95)
    change("-p1-stranger", gain_own=gain, fraction=0.5)
    assert tables.claim_stranger("messenger", 0.0)[1] == "holds under the default teacher only (default: 0.95; p = 1: 0.50)"
    change("-stranger", gain_own={"mean": 0.05, "ci95": 0.1})  # the default teacher's gain: not clear
    assert tables.claim_stranger("messenger", 0.0)[1] == "fails (default: no clear gain (+0.05 ± 0.10); p = 1: 0.50)"
    change("-p1-stranger", fraction=0.9)
    assert tables.claim_stranger("messenger", 0.0)[1] == "holds (default: no clear gain (+0.05 ± 0.10); p = 1: 0.900)"
    change("-p1-stranger", gain_own={"mean": 0.0, "ci95": 0.1})
    assert tables.claim_stranger("messenger", 0.0)[1].startswith("no clear gain to keep")


def test_aligned_claims_read_rq2_from_its_own_folder(tmp_path):
    """The RQ2 rows judge aligned-messenger-rq2 (RQ1's rows judge aligned-messenger): an online
    pool H+F above every aligned setting turns the RQ2 verdict, and RQ1's stays as it was."""
    copy = tmp_path / "results"
    shutil.copytree(ROOT / "results", copy, ignore=tables_only)
    tables = load_tables(copy)
    rq1_before = tables.claim_aligned_below_pool("messenger", 0.0)[1]
    assert tables.claim_aligned_below_pool("messenger", 0.0, rq=2)[1].startswith("fails")
    path = copy / "aligned-messenger-rq2" / "results.json"
    results = json.loads(path.read_text())
    for row in results["rows"]:
        if (row["setting"], row["evaluation"]) == ("pool_hf", "simulated-human"):
            row.update(success_mean=0.99, success_ci95=0.01)
    path.write_text(json.dumps(results))
    tables._load.cache_clear()
    assert tables.claim_aligned_below_pool("messenger", 0.0, rq=2)[1].startswith("holds (pool H+F online 0.99")
    assert tables.claim_aligned_below_pool("messenger", 0.0)[1] == rq1_before
    shutil.rmtree(copy / "aligned-homegrid-rq2")
    tables._load.cache_clear()
    assert tables.claim_aligned_below_pool("homegrid", 0.0, rq=2) is None  # not run: no such folder


def test_stranger_claim_labels_each_teacher_below_the_protocol(tmp_path):
    """A family whose two teachers ran at different sizes labels the smaller one in its own figure,
    not the whole cell by the first folder's size."""
    copy = tmp_path / "results"
    shutil.copytree(ROOT / "results", copy, ignore=tables_only)
    tables = load_tables(copy)
    for suffix, episodes in (("-stranger", 100), ("-p1-stranger", 20)):
        edit_results(copy / f"voice-messenger{suffix}", eval_episodes=episodes)
    tables._load.cache_clear()
    cell = tables.verdict_cell(tables.claim_stranger, "messenger", 0.0)
    assert cell.endswith("p = 1: 0.55 [5 x 20])") and cell.count("[5 x 20]") == 1
    edit_results(copy / "voice-messenger-stranger", eval_episodes=20)
    tables._load.cache_clear()
    assert tables.verdict_cell(tables.claim_stranger, "messenger", 0.0).endswith("p = 1: 0.55) [5 x 20]")


def test_target_cell_misses_on_a_lost_share_or_own_split_and_waits_for_both_teachers(tmp_path):
    """An option meets the target in an environment only with both teachers run, at least KEEP of
    a clear gain kept under each, and its own split not below the paper training's interval."""
    copy = tmp_path / "results"
    shutil.copytree(ROOT / "results", copy, ignore=tables_only)
    tables = load_tables(copy)
    option = "voice-homegrid-trainvoice-wordnoise0.1"

    def homegrid_cell() -> str:
        tables._load.cache_clear()
        row = next(r for r in tables.target_table()
                   if r.startswith("| 0 | --word-noise 0.1, --train-voice pool_eval_voice.json |"))
        return row.split(" | ")[2 + sorted(tables.ENVS).index("homegrid")]

    def change(suffix: str, **entry) -> None:
        edit_results(copy / f"{option}{suffix}", entry)

    assert homegrid_cell().startswith("meets (default: keeps 1.07; p = 1: keeps 0.93)")
    change("-p1-stranger", fraction=0.5)
    assert homegrid_cell() == "misses (default: keeps 1.07; p = 1: keeps 0.50)"
    change("-p1-stranger", fraction=1.2, success_own={"mean": 0.5, "ci95": 0.05})  # the paper's: 0.75 ± 0.08
    assert homegrid_cell() == "misses (default: keeps 1.07; p = 1: keeps 1.20, own split 0.50 below the paper's 0.75 ± 0.08)"
    shutil.rmtree(copy / f"{option}-stranger")
    assert homegrid_cell().startswith("misses (default: not run; p = 1:")
    shutil.rmtree(copy / f"{option}-p1-stranger")
    assert homegrid_cell() == "not run"


def test_target_judges_a_silence_trained_option_against_the_paper_training_without_silence(tmp_path):
    """Silence training is an option like the others: a silence-trained agent's own split is held to
    the interval of the paper's training (train silence 0), not to that of the silence-trained
    paper-default agent."""
    copy = tmp_path / "results"
    shutil.copytree(ROOT / "results", copy, ignore=tables_only)
    tables = load_tables(copy)
    paper = json.loads((copy / "voice-messenger-p1-stranger" / "results.json").read_text())
    paper = paper["robustness"]["pool_hf"]["success_own"]

    def messenger_p1() -> str:
        tables._load.cache_clear()
        row = next(r for r in tables.target_table() if r.startswith("| 0.7 | --train-voice pool_eval_voice.json |"))
        return row.split(" | ")[2 + sorted(tables.ENVS).index("messenger")].split("p = 1: ")[1]

    option = copy / "voice-messenger-s0.7-trainvoice-p1-stranger"
    edit_results(option, {"fraction": 1.2, "success_own": {"mean": paper["mean"], "ci95": 0.05}})
    assert messenger_p1() == "keeps 1.20)"
    low = paper["mean"] - paper["ci95"] - 0.02  # above the silence-trained paper default's interval
    edit_results(option, {"success_own": {"mean": low, "ci95": 0.05}})
    assert messenger_p1() == f"keeps 1.20, own split {low:.2f} below the paper's {paper['mean']:.2f} ± {paper['ci95']:.2f})"


def test_a_train_steps_override_is_an_option_of_its_own(tmp_path):
    """A run trained for other than the preset's steps is not the same option as one trained for
    them: its command line's --train-steps (runs before results.json recorded it) or results.json's
    train_steps gives it its own row of the target table."""
    copy = tmp_path / "results"
    shutil.copytree(ROOT / "results", copy, ignore=tables_only)
    tables = load_tables(copy)
    for teacher in ("", "p1-"):
        folder = copy / f"voice-messenger-trainvoice-steps3000-{teacher}stranger"
        shutil.copytree(copy / f"voice-messenger-trainvoice-{teacher}stranger", folder)
        command = folder / "command.txt"
        first, rest = command.read_text().split("\n", 1)
        command.write_text(f"{first} --train-steps 3000\n{rest}")
    edit_results(folder, train_steps=4500)  # results.json's own record wins over the command line
    rows = [r.split(" | ")[1] for r in tables.target_table()[2:] if r.startswith("| 0 |")]
    assert rows.count("--train-voice pool_eval_voice.json") == 1
    # as a multiple of the preset's steps (Messenger's medium: 1,500), the same in every environment
    assert "--train-voice pool_eval_voice.json, train steps x2" in rows
    assert "--train-voice pool_eval_voice.json, train steps x3" in rows


def test_target_all_four_needs_every_environment_and_names_those_below_the_protocol(tmp_path):
    copy = tmp_path / "results"
    shutil.copytree(ROOT / "results", copy, ignore=tables_only)
    tables = load_tables(copy)

    def verdict() -> str:
        tables._load.cache_clear()
        row = next(r for r in tables.target_table() if r.startswith("| 0 | --train-voice pool_eval_voice.json |"))
        return row.split(" | ")[-1].rstrip(" |")

    # ALFWorld, HomeGrid and Messenger miss with this option (they keep 0.72, 0.899 and 0.897)
    assert verdict() == "no"
    for env in ("alfworld", "homegrid", "messenger"):
        for teacher in ("", "p1-"):
            edit_results(copy / f"voice-{env}-trainvoice-{teacher}stranger", {"fraction": 1.0})
    assert verdict() == "meets"
    shutil.rmtree(copy / "voice-alfworld-e20-trainvoice-p1-stranger")  # the same family's 5 x 20 run
    for folder in ("voice-alfworld-trainvoice-stranger", "voice-alfworld-trainvoice-p1-stranger"):
        edit_results(copy / folder, eval_episodes=20)
    assert verdict() == "meets, alfworld below 5 x 100"
    shutil.rmtree(copy / "voice-metaworld-trainvoice-p1-stranger")  # MetaWorld incomplete
    assert verdict() == "not all run"
    edit_results(copy / "voice-homegrid-trainvoice-stranger", {"fraction": 0.5})  # HomeGrid misses
    assert verdict() == "no"



def test_seeds_table_pools_a_rerun_with_other_seeds_and_keeps_it_out_of_the_other_tables(tmp_path):
    """A voices family rerun with --seeds 5 6 7 8 9 gets a row per seed set and one over all ten
    seeds, held to the paper training over the same seeds; the voices and target tables keep to the
    first five seeds."""
    copy = tmp_path / "results"
    shutil.copytree(ROOT / "results", copy, ignore=tables_only)
    for rerun in copy.glob("voice-*-seeds*"):  # the committed reruns: this test makes its own
        shutil.rmtree(rerun)
    tables = load_tables(copy)
    before = tables.voices_table(), tables.target_table()
    assert tables.seeds_table()[2:] == []  # nothing rerun
    option = "voice-messenger-s0.1-trainvoice-wordnoise0.05-steps3000"
    for family in (option, "voice-messenger"):
        shutil.copytree(copy / f"{family}-p1-stranger", copy / f"{family}-seeds5-9-p1-stranger")
        edit_results(copy / f"{family}-seeds5-9-p1-stranger", seeds=[5, 6, 7, 8, 9])
    tables._load.cache_clear()
    assert (tables.voices_table(), tables.target_table()) == before
    rows = [r.split(" | ") for r in tables.seeds_table()[2:]]
    # the paper training, then the option, each at p = 1: seeds 0-4, 5-9 (copies of 0-4), all ten
    assert [(r[2] == "paper default (clean sentences)", r[4]) for r in rows] == [
        (True, "0-4 (5)"), (True, "5-9 (5)"), (True, "0-9 (10)"), (False, "0-4 (5)"), (False, "5-9 (5)"), (False, "0-9 (10)")]
    first, ten = rows[3], rows[5]
    assert ten[6].split(" ± ")[0] == first[6].split(" ± ")[0]  # the same mean, over twice the seeds
    assert float(ten[6].split(" ± ")[1]) < float(first[6].split(" ± ")[1])
    assert ten[10].count("`") == 4
    # 0.74 is within the paper training's 0.79 ± 0.08 over five seeds, not within its ± 0.04 over ten
    assert [r[9] for r in rows[3:]] == ["meets", "meets", "misses"]
    # a rerun that loses own-split success misses, on its own and in the ten seeds' row
    edit_results(copy / f"{option}-seeds5-9-p1-stranger", {"success_own_per_seed": [0.3] * 5})
    tables._load.cache_clear()
    assert [r.split(" | ")[9] for r in tables.seeds_table()[5:]] == ["meets", "misses", "misses"]
    shutil.rmtree(copy / "voice-messenger-seeds5-9-p1-stranger")  # the paper training not rerun
    tables._load.cache_clear()
    rows = tables.seeds_table()[2:]
    assert len(rows) == 3  # the paper training has one seed set left: no row of its own
    assert [r.split(" | ")[8:10] for r in rows[1:]] == [["not run with these seeds", "no paper run to compare"]] * 2
