"""The project on its own: a copy of the repository in an empty folder, with nothing beside it (no
``../shared``, no ALFWorld data, a fresh cache), runs ALFWorld from the games it ships; an
installed wheel carries them too; and with the games gone, the command fails in one line before
any work."""
import os
import shutil
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
SAMPLE = Path("envs/alfworld/sample/alfworld_json_2.1.1_games.tar.xz")


def tracked_files() -> list[Path]:
    """The files a clone has (tracked, or new and not ignored), but ``results/``: 61 MB of committed
    run outputs that no command reads."""
    listing = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=REPO,
                             capture_output=True, text=True, check=True).stdout.splitlines()
    return [Path(name) for name in listing if not name.startswith("results/") and (REPO / name).is_file()]


@pytest.fixture(scope="module")
def clone(tmp_path_factory) -> Path:
    if shutil.which("git") is None:
        pytest.skip("git is not installed")
    root = tmp_path_factory.mktemp("empty") / "ltdt-jax"  # its parent holds nothing else
    for name in tracked_files():
        (root / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(REPO / name, root / name)
    return root


def alone(tmp_path: Path) -> dict:
    """An environment with no way to ALFWorld games but the ones in the copy."""
    env = {k: v for k, v in os.environ.items() if k not in ("ALFWORLD_DATA", "LTDT_ALFWORLD_SAMPLE", "PYTHONPATH")}
    env["LTDT_ALFWORLD_CACHE"] = str(tmp_path / "alfworld-cache")
    return env


def test_a_copy_with_nothing_beside_it_finds_its_own_alfworld_games(clone, tmp_path):
    assert not (clone.parent / "shared").exists() and sorted(p.name for p in clone.parent.iterdir()) == ["ltdt-jax"]
    run = subprocess.run([sys.executable, "-m", "envs.alfworld.setup_data"], cwd=clone, env=alone(tmp_path),
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert f"ALFWorld games under {tmp_path / 'alfworld-cache' / 'json_2.1.1'}" in run.stdout
    counts = {line.split()[0]: int(line.split()[1]) for line in run.stdout.splitlines()[1:]}
    assert counts == {"train": 108, "valid_seen": 78, "valid_unseen": 78}


def test_without_games_the_command_fails_in_one_line_before_any_work(clone, tmp_path):
    bare = tmp_path / "bare"
    shutil.copytree(clone, bare, ignore=shutil.ignore_patterns("sample"))
    assert not (bare / SAMPLE).exists()
    run_dir = tmp_path / "run"
    run = subprocess.run([sys.executable, "-m", "experiments.rq1", "--env", "alfworld", "--preset", "smoke",
                          "--run-dir", str(run_dir)], cwd=bare, env=alone(tmp_path),
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 2, run.stderr
    lines = run.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("error: --env alfworld: no ALFWorld games found"), run.stderr
    assert "ALFWORLD_DATA" in lines[0] and "alfworld-download" in lines[0]
    assert not run_dir.exists() and not (tmp_path / "alfworld-cache").exists()


@pytest.mark.slow  # builds a wheel (CI's slow step)
def test_an_installed_wheel_carries_the_games_and_finds_them(clone, tmp_path):
    wheels = tmp_path / "wheels"
    subprocess.run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-build-isolation", "-q", "-w",
                    str(wheels), str(clone)], check=True, capture_output=True, timeout=300)
    (wheel,) = wheels.glob("ltdt_jax-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    assert {SAMPLE.as_posix(), "envs/alfworld/sample/LICENSE", "envs/alfworld/sample/README.md"} <= names
    site = tmp_path / "site"
    with zipfile.ZipFile(wheel) as archive:  # what `pip install` lays out: the wheel's files, as they are
        archive.extractall(site)
    env = alone(tmp_path) | {"PYTHONPATH": str(site)}
    probe = ("from envs.alfworld import data; import sys; "
             "root = data.find_data_root(); print(data.SAMPLE_DIR); "
             "print(len(data.discover_games(root, 'eval', data.PAPER_TASK_TYPES)))")
    run = subprocess.run([sys.executable, "-c", probe], cwd=tmp_path, env=env, capture_output=True, text=True,
                         timeout=300)
    assert run.returncode == 0, run.stderr
    sample_dir, count = run.stdout.split()
    assert Path(sample_dir) == site / "envs" / "alfworld" / "sample" and int(count) == 156


@pytest.mark.slow
def test_the_alfworld_smoke_command_runs_in_a_copy_with_nothing_beside_it(clone, tmp_path):
    run_dir = tmp_path / "rq1-alfworld-smoke"
    run = subprocess.run([sys.executable, "-m", "experiments.rq1", "--env", "alfworld", "--preset", "smoke",
                          "--run-dir", str(run_dir), "--no-progress"], cwd=clone, env=alone(tmp_path),
                         capture_output=True, text=True, timeout=3600)
    assert run.returncode == 0, run.stderr[-3000:]
    assert (run_dir / "results.json").is_file() and "pool_hf" in (run_dir / "summary.md").read_text()
