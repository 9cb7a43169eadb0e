"""Fault injection (issue 16, slow): a tiny toy rq1 run is killed by SIGKILL at a random moment
early in each of its phases (rollouts, embedding, training, checkpoint save, evaluation), and
random bytes of its dataset, checkpoint, rollout and evaluation files are corrupted; every rerun
either gives the results of an undisturbed run or refuses with a one-line message that names the
damaged file (or the folder that holds it).

    python -m pytest -m slow tests/test_fault_injection.py -s    # prints the outcome of each injection
"""
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
ARGV = ["--env", "toy", "--settings", "none", "pool_hf", "--no-progress", "--train-steps", "100",
        "--eval-episodes", "4", "--trajectories", "24", "--seeds", "0", "1"]
KILLS = int(os.environ.get("LTDT_FAULT_KILLS", "6"))
CORRUPTIONS = int(os.environ.get("LTDT_FAULT_CORRUPTIONS", "16"))

pytestmark = pytest.mark.slow


def start(run_dir: Path) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([sys.executable, "-m", "experiments.rq1", *ARGV, "--run-dir", str(run_dir)], cwd=ROOT,
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def finish(run_dir: Path, timeout: float = 1200) -> tuple[int, str]:
    proc = start(run_dir)
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


def rows(run_dir: Path):
    return json.loads((run_dir / "results.json").read_text())["rows"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """(run directory, results rows) of the undisturbed run."""
    run_dir = tmp_path_factory.mktemp("reference") / "run"
    rc, err = finish(run_dir)
    assert rc == 0, err
    return run_dir, rows(run_dir), None


PHASES = {  # phase -> what the run has written once it is in that phase
    "rollouts": lambda d: bool(list(d.glob("data/*/rollouts/*.pkl"))),
    "embedding": lambda d: len(list(d.glob("data/*/rollouts/*.pkl"))) >= 24,
    "training": lambda d: bool(list(d.glob("agents/*/metrics.jsonl"))),
    "checkpoint save": lambda d: bool(list(d.glob("agents/*/checkpoints/*"))),
    "evaluation": lambda d: len(list(d.glob("agents/*/DONE"))) >= 2,
}


def test_sigkill_in_each_phase_then_rerun_gives_the_undisturbed_results(reference, tmp_path):
    _, expected, _ = reference
    rng = np.random.default_rng(16)
    outcomes = []
    for i in range(KILLS):
        name = list(PHASES)[i % len(PHASES)]
        run_dir = tmp_path / f"kill{i}"
        proc = start(run_dir)
        while proc.poll() is None and not PHASES[name](run_dir):
            time.sleep(0.02)
        delay = float(rng.uniform(0.0, 0.5))  # a random moment early in the phase
        time.sleep(delay)
        killed = proc.poll() is None
        if killed:
            proc.send_signal(signal.SIGKILL)
        proc.wait()
        rc, err = finish(run_dir)
        assert rc == 0, err
        assert rows(run_dir) == expected, f"killed {delay:.2f} s into {name}"
        outcomes.append((name, round(delay, 2), "killed" if killed else "finished first"))
    print(f"\nSIGKILL injections: {KILLS}, (phase, seconds into it): {outcomes}; every rerun gave the "
          "undisturbed results")


def damageable(run_dir: Path) -> list[Path]:
    """The files the issue names: datasets, checkpoints, rollouts, evaluations."""
    files = []
    for pattern in ("data/*/*/*.npy", "data/*/*/*.json", "data/*/rollouts/*.pkl", "agents/*/checkpoints/**/*",
                    "eval/*.json"):
        files += [p for p in run_dir.glob(pattern) if p.is_file()]
    return sorted(files)


def test_corrupted_bytes_are_rebuilt_or_refused_by_name(reference, tmp_path):
    source, expected, _ = reference
    rng = np.random.default_rng(61)
    outcomes = {"equal results": 0, "refused naming the file": 0}
    log = []
    for i in range(CORRUPTIONS):
        run_dir = tmp_path / f"corrupt{i}"
        shutil.copytree(source, run_dir)
        files = damageable(run_dir)
        target = files[int(rng.integers(len(files)))]
        data = bytearray(target.read_bytes())
        if not data:
            continue
        for offset in rng.integers(0, len(data), size=int(rng.integers(1, 6))):
            data[offset] = (data[offset] + int(rng.integers(1, 256))) % 256
        target.write_bytes(bytes(data))
        rc, err = finish(run_dir)
        name = str(target.relative_to(run_dir))
        if rc == 0:
            assert rows(run_dir) == expected, name
            outcomes["equal results"] += 1
            log.append((name, "equal"))
            continue
        lines = [line for line in err.splitlines() if line.strip()]
        assert rc in (1, 2) and "Traceback" not in err, (name, err[-3000:])
        assert lines[-1].startswith("error: "), (name, err[-3000:])
        holders = [target, *target.parents]
        named = [p for p in holders if str(p) in lines[-1] and run_dir in p.parents]
        assert named, (name, lines[-1])
        outcomes["refused naming the file"] += 1
        log.append((name, "refused"))
    print(f"\ncorruption injections: {CORRUPTIONS}: {outcomes}")
    for name, outcome in log:
        print(f"  {outcome:8s} {name}")
