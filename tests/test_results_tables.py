"""The README's result tables against the committed result folders: every row that
``results/tables.py`` prints from ``results/*/results.json`` stands in the README as printed, so a
number edited by hand or left stale after a rerun fails here."""
from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import shutil
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def load_tables(results_dir: Path):
    """``results/tables.py`` as a module reading ``results_dir``."""
    spec = importlib.util.spec_from_file_location("results_tables", ROOT / "results" / "tables.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    module.HERE = results_dir
    return module


def printed_rows(module) -> list[str]:
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        module.main(["rq1", "voice", "voice-settings", "options", "rq2", "frequency", "corrupted", "aligned", "difficulty"])
    return [line for line in out.getvalue().splitlines() if line.startswith("| ") and not line.startswith("|---")]


def test_every_row_the_result_folders_give_stands_in_the_readme():
    rows = printed_rows(load_tables(ROOT / "results"))
    assert len(rows) > 50  # every table printed something
    readme = (ROOT / "README.md").read_text().splitlines()
    missing = [row for row in rows if row not in readme]
    assert not missing, ("README rows that differ from `python results/tables.py` (rerun it and paste "
                         "its rows):\n" + "\n".join(missing))


def test_a_changed_result_is_caught(tmp_path):
    """The check above can fail: one success rate changed in a copy of a result folder gives a row
    the README does not have."""
    copy = tmp_path / "results"
    shutil.copytree(ROOT / "results" / "rq1-messenger", copy / "rq1-messenger")
    path = copy / "rq1-messenger" / "results.json"
    results = json.loads(path.read_text())
    results["rows"][0]["success_mean"] += 0.01
    path.write_text(json.dumps(results))
    readme = (ROOT / "README.md").read_text().splitlines()
    rows = printed_rows(load_tables(copy))
    assert any(row.startswith("| messenger |") and row not in readme for row in rows)


def test_runs_below_the_paper_protocol_are_labelled_in_tables_without_that_column():
    tables = load_tables(ROOT / "results")
    assert tables.env_label({"env": "alfworld", "seeds": [0, 1, 2, 3, 4], "eval_episodes": 100}) == "alfworld"
    assert tables.env_label({"env": "alfworld", "seeds": [0, 1, 2, 3, 4], "eval_episodes": 20}) == "alfworld (5 x 20)"
    assert tables.env_label({"env": "messenger", "seeds": [0, 1], "eval_episodes": 100}) == "messenger (2 x 100)"
