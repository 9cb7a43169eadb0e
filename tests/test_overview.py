"""results/overview.py against the committed result folders: the figure is made, every value it
plots is the one in its folder's results.json (so a rerun that changes a folder changes the
figure's data, and a stale results/overview.png is one command away), and a missing or
off-protocol folder is refused in one line."""
from __future__ import annotations

import copy
import functools
import importlib.util
import json
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def overview():
    spec = importlib.util.spec_from_file_location("results_overview", ROOT / "results" / "overview.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def data(overview):
    return overview.plotted_data()


@functools.cache
def rows_of(folder: str) -> list[dict]:
    return json.loads((ROOT / "results" / folder / "results.json").read_text())["rows"]


def points(data: dict):
    """(setting, shots or None, point) of every plotted point."""
    for by_silence in data["rq1"].values():
        for by_setting in by_silence.values():
            yield from ((setting, None, p) for setting, p in by_setting.items())
    for by_silence in data["rq2"].values():
        for by_setting in by_silence.values():
            yield from ((setting, shots, p) for setting, by_shots in by_setting.items() for shots, p in by_shots.items())


def test_the_figure_is_written_from_the_committed_results(overview, tmp_path):
    out = tmp_path / "figure" / "overview.png"
    overview.main(["--out", str(out)])
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert [p.name for p in out.parent.iterdir()] == ["overview.png"]  # no temporary file left beside it


def test_every_plotted_value_is_its_folders(data):
    """Each point equals the one row of its folder with that setting (and shots; RQ1: the own test
    split), read here straight from the file."""
    plotted = list(points(data))
    for setting, shots, p in plotted:
        rows = [r for r in rows_of(p["folder"]) if r["setting"] == setting and r.get("shots") == shots
                and r.get("wording", "own split") == "own split"]
        assert len(rows) == 1 and (p["mean"], p["ci95"]) == (rows[0]["success_mean"], rows[0]["success_ci95"])
    # RQ1: 4 environments x 2 silences x 5 settings; RQ2: 4 settings x 3 shots in 7 panels, 0 shots in 2
    assert len(plotted) == 40 + 7 * 12 + 2 * 4


def test_the_panels_read_the_protocols_folders(data):
    folders = {p["folder"] for _, _, p in points(data)}
    expected = {f"rq1-{env}{s}" for env in ("homegrid", "alfworld", "messenger", "metaworld") for s in ("", "-s0.7")}
    expected |= {"rq2-homegrid", "rq2-homegrid-s0.7", "rq2-alfworld", "rq2-alfworld-poolh-poolf", "rq2-messenger",
                 "rq2-messenger-s0.7", "rq2-metaworld", "rq2-metaworld-0shot", "rq2-metaworld-s0.7"}
    assert folders == expected
    for folder in folders:
        results = json.loads((ROOT / "results" / folder / "results.json").read_text())
        assert (len(results["seeds"]), results["eval_episodes"]) == (5, 100)


def test_the_drawn_bars_and_lines_are_the_data(overview, data):
    fig = overview.draw(data)
    rq1_axes, rq2_axes = (sub.axes for sub in fig.subfigs)
    for ax, env in zip(rq1_axes, overview.ENVS):
        by_silence = data["rq1"][env]
        assert [p.get_height() for p in ax.patches] == [by_silence[s][k]["mean"] for s in (0.0, 0.7) for k in overview.tables.ORDER["rq1"]]
    for ax, env in zip(rq2_axes, overview.ENVS):
        drawn = sorted(y for c in ax.containers for y in c.lines[0].get_ydata())
        assert drawn == sorted(p["mean"] for by in data["rq2"][env].values() for s in by.values() for p in s.values())


def test_a_missing_folder_is_named_with_the_command_that_makes_it(tmp_path):
    results = tmp_path / "results"
    results.mkdir()
    for name in ("overview.py", "tables.py", "sweep.txt"):
        shutil.copy(ROOT / "results" / name, results / name)
    shutil.copytree(ROOT / "results" / "rq1-homegrid", results / "rq1-homegrid")
    out = tmp_path / "overview.png"
    done = subprocess.run([sys.executable, str(results / "overview.py"), "--out", str(out)], capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.startswith("error: no results.json in results/rq1-homegrid-s0.7/") and done.stderr.count("\n") == 1
    assert "python -m experiments.rq1 --env homegrid --preset medium --run-dir runs/med-homegrid --train-silence 0.7" in done.stderr
    assert not out.exists()


def test_a_folder_off_the_protocol_is_refused(overview):
    results = json.loads((ROOT / "results" / "rq1-homegrid" / "results.json").read_text())
    command = "python -m experiments.rq1 --env homegrid --preset medium"
    overview.check_protocol("rq1-homegrid", results, "homegrid", 0.0, command)
    short = copy.deepcopy(results)
    short["eval_episodes"] = 20
    for row in short["rows"]:
        row["episodes_per_run"] = 20
    with pytest.raises(overview.InputError, match=r"\(5, 20\).*5 x 100 runs"):
        overview.check_protocol("rq1-homegrid", short, "homegrid", 0.0, command)
    with pytest.raises(overview.InputError, match="pad silence"):
        overview.check_protocol("rq1-homegrid", {**results, "pad_language": "silence"}, "homegrid", 0.0, command)
    with pytest.raises(overview.InputError, match="train silence 0.0"):
        overview.check_protocol("rq1-homegrid", results, "homegrid", 0.7, command)
