"""Reliability of the experiment commands (issue 16): bad input is refused before any work, in one
line, with exit code 2 and no run directory; damaged or moved run directories are rebuilt,
reused or refused by name; a second process on a run directory is refused; a failing teacher
stops the run."""
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
FAST = ["--no-progress", "--train-steps", "40", "--eval-episodes", "4", "--trajectories", "24", "--seeds", "0", "1"]


def command(*argv, timeout=60, env=None):
    """Run ``python -m experiments.<argv[0]> argv[1:]`` from the repository root; (rc, stderr,
    CPU seconds it used). CPU time, not wall time: it measures the work done before failing, and a
    busy machine does not change it."""
    import resource

    environ = dict(os.environ, PYTHONPATH=str(ROOT), **(env or {}))
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    done = subprocess.run([sys.executable, "-m", f"experiments.{argv[0]}", *argv[1:]], cwd=ROOT, env=environ,
                          capture_output=True, text=True, timeout=timeout)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return done.returncode, done.stderr, cpu


def assert_one_line_error(stderr: str, *words: str) -> str:
    """The failure is reported as one last line ``error: ...`` holding ``words``, with no traceback."""
    assert "Traceback" not in stderr, stderr
    lines = [line for line in stderr.splitlines() if line.strip()]
    last = lines[-1]
    assert last.startswith("error: "), stderr
    assert sum(line.startswith("error: ") for line in lines) == 1, stderr
    for word in words:
        assert word in last, (word, last)
    return last


def toy_pool(tmp_path, name="pool.json", drop=None, env=None) -> Path:
    raw = json.loads((ROOT / "envs" / "toy" / "pool.json").read_text())
    if drop:
        del raw["templates"][drop]
    if env:
        raw["env"] = env
    path = tmp_path / name
    path.write_text(json.dumps(raw))
    return path


# -- bad input: refused at parse time ----------------------------------------------------------

BAD_INPUT = {
    "duplicate seeds": (["--seeds", "0", "0"], ["duplicate seed", "--seeds"]),
    "negative seed": (["--seeds", "-1"], ["out of range", "--seeds"]),
    "seed beyond int32": (["--seeds", "0", str(2**31)], ["out of range", "--seeds"]),
    "unknown teacher": (["--teacher", "nobody"], ["unknown teacher 'nobody'", "--teacher"]),
    "aligned without its setting": (["--teacher", "aligned"], ["--teacher-setting"]),
    "aligned with an unknown setting": (["--teacher", "aligned", "--teacher-setting", "pool_x"], ["--teacher-setting"]),
    "frequency without p": (["--teacher", "frequency"], ["--teacher-p"]),
    "frequency with p above 1": (["--teacher", "frequency", "--teacher-p", "1.5"], ["--teacher-p"]),
    "unknown encoder name": (["--encoder", "no-such-encoder-model-xyz"], ["--encoder", "no-such-encoder-model-xyz"]),
    "missing encoder folder": (["--encoder", "/no/such/encoder/folder"], ["--encoder", "/no/such/encoder/folder"]),
    "bad batch size": (["--batch-size", "0"], ["--batch-size"]),
    "unreachable llm": (["--teacher", "llm", "--llm-base-url", "http://127.0.0.1:9/v1"], ["http://127.0.0.1:9/v1"]),
}


@pytest.mark.parametrize("case", sorted(BAD_INPUT))
def test_bad_arguments_fail_fast_in_one_line_with_no_run_directory(tmp_path, case):
    argv, words = BAD_INPUT[case]
    run_dir = tmp_path / "never"
    rc, stderr, seconds = command("rq1", "--env", "toy", "--run-dir", str(run_dir), *FAST, *argv, timeout=30)
    assert rc == 2, stderr
    assert_one_line_error(stderr, *words)
    assert seconds < 5.0
    assert not run_dir.exists()


@pytest.mark.parametrize("case", ["missing template", "another environment's pool"])
def test_a_pool_that_does_not_fit_the_environment_fails_fast(tmp_path, case):
    pool = toy_pool(tmp_path, drop="away") if case == "missing template" else toy_pool(tmp_path, env="messenger")
    run_dir = tmp_path / "never"
    rc, stderr, seconds = command("rq1", "--env", "toy", "--run-dir", str(run_dir), "--pool", str(pool), *FAST,
                                  timeout=30)
    assert rc == 2, stderr
    words = ["'away'", str(pool)] if case == "missing template" else ["'messenger'", str(pool)]
    assert_one_line_error(stderr, *words)
    assert seconds < 5.0
    assert not run_dir.exists()


def test_debug_shows_the_traceback(tmp_path):
    rc, stderr, _ = command("rq1", "--env", "toy", "--run-dir", str(tmp_path / "never"), "--seeds", "0", "0",
                            "--debug", timeout=30)
    assert rc == 2 and "Traceback" in stderr and "duplicate seed" in stderr


def test_teacher_flags_reach_the_aligned_and_frequency_teachers():
    from experiments import rq1
    from experiments.common import resolve_teacher_options

    args = rq1.parse(["--env", "toy", "--teacher", "aligned", "--teacher-setting", "pool_hf"])
    assert resolve_teacher_options(args, "aligned", None) == {"setting": "pool_hf"}
    args = rq1.parse(["--env", "toy", "--teacher", "frequency", "--teacher-p", "0.25"])
    assert resolve_teacher_options(args, "frequency", None) == {"p": 0.25}
    assert resolve_teacher_options(args, "frequency", {"p": 1.0}) == {"p": 1.0}  # a command's own option wins


def test_batch_size_flag_sets_the_train_batch():
    from conftest import random_dataset
    from envs.registry import get_spec
    from experiments import rq1
    from experiments.common import SIZES, Context

    args = rq1.parse(["--env", "toy", "--batch-size", "16"])
    ctx = object.__new__(Context)  # configs() reads only the arguments, the sizes and the spec
    ctx.args, ctx.spec, ctx.sizes = args, get_spec("toy"), SIZES[("smoke", "toy")]
    dataset = random_dataset(state_shape=ctx.spec.state_shape, action_heads=ctx.spec.action_heads)
    assert ctx.configs(dataset)[1].batch_size == 16
    assert ctx.configs(dataset, adapt=True)[1].batch_size != 16  # adaptation keeps its preset's
