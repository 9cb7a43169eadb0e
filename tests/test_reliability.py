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
    from experiments.teacher_options import resolve_teacher_options

    args = rq1.parse(["--env", "toy", "--teacher", "aligned", "--teacher-setting", "pool_hf"])
    assert resolve_teacher_options(args, "aligned", None) == {"setting": "pool_hf"}
    args = rq1.parse(["--env", "toy", "--teacher", "frequency", "--teacher-p", "0.25"])
    assert resolve_teacher_options(args, "frequency", None) == {"p": 0.25}
    assert resolve_teacher_options(args, "frequency", {"p": 1.0}) == {"p": 1.0}  # a command's own option wins


def test_batch_size_flag_sets_the_train_batch():
    from conftest import random_dataset
    from envs.registry import get_spec
    from experiments import rq1
    from experiments.presets import SIZES
    from experiments.run_directory import RunDirectory

    args = rq1.parse(["--env", "toy", "--batch-size", "16"])
    ctx = object.__new__(RunDirectory)  # configs() reads only the arguments, the sizes and the spec
    ctx.args, ctx.spec, ctx.sizes = args, get_spec("toy"), SIZES[("smoke", "toy")]
    dataset = random_dataset(state_shape=ctx.spec.state_shape, action_heads=ctx.spec.action_heads)
    assert ctx.configs(dataset)[1].batch_size == 16
    assert ctx.configs(dataset, adapt=True)[1].batch_size != 16  # adaptation keeps its preset's


# -- run directories: moved, damaged, shared ---------------------------------------------------

SETTINGS = ["--settings", "none", "pool_hf"]


@pytest.fixture(scope="module")
def finished_run(tmp_path_factory):
    """A finished tiny rq1 run (two settings); tests that change it work on a copy."""
    from experiments import rq1

    run_dir = tmp_path_factory.mktemp("finished") / "run"
    rq1.run(["--env", "toy", "--run-dir", str(run_dir), *SETTINGS, *FAST])
    return run_dir


def copy_run(finished_run, tmp_path) -> Path:
    target = tmp_path / "moved" / "run"
    shutil.copytree(finished_run, target)
    return target


@pytest.fixture
def record_work(monkeypatch):
    """Count the calls of train and evaluate (still doing the work)."""
    import ltdt_jax.evaluate
    import ltdt_jax.train

    calls = []
    real_train, real_evaluate = ltdt_jax.train.train, ltdt_jax.evaluate.evaluate
    monkeypatch.setattr(ltdt_jax.train, "train", lambda *a, **k: (calls.append(("train", Path(a[3]).name)),
                                                                  real_train(*a, **k))[1])
    monkeypatch.setattr(ltdt_jax.evaluate, "evaluate", lambda *a, **k: (calls.append(("evaluate",)),
                                                                        real_evaluate(*a, **k))[1])
    return calls


def rows_of(run_dir):
    return json.loads((run_dir / "results.json").read_text())["rows"]


@pytest.mark.slow  # end to end: reruns of a finished toy rq1 run (CI's slow step); bad input is checked above
def test_a_copied_run_directory_is_reused_as_it_is(finished_run, tmp_path, record_work, monkeypatch):
    import ltdt_jax.agent
    from experiments import rq1

    moved = copy_run(finished_run, tmp_path)
    restored = []
    real = ltdt_jax.agent.load_agent
    monkeypatch.setattr(ltdt_jax.agent, "load_agent", lambda *a, **k: (restored.append(a[0]), real(*a, **k))[1])
    rq1.run(["--env", "toy", "--run-dir", str(moved), *SETTINGS, *FAST])
    assert record_work == [] and restored == []  # a cached evaluation restores no train state
    assert rows_of(moved) == rows_of(finished_run)


@pytest.mark.slow  # a rerun of the finished toy run (end to end)
def test_done_agent_without_its_checkpoint_is_trained_again(finished_run, tmp_path, record_work, capsys):
    from experiments import rq1

    moved = copy_run(finished_run, tmp_path)
    agent = next((moved / "agents").glob("rq1-none-*"))
    shutil.rmtree(agent / "checkpoints")
    for f in (moved / "eval").glob(f"{agent.name}--*"):
        f.unlink()
    rq1.run(["--env", "toy", "--run-dir", str(moved), *SETTINGS, *FAST])
    assert [c for c in record_work if c[0] == "train"] == [("train", agent.name)]
    assert "checkpoint of step 40 is missing" in capsys.readouterr().err
    assert rows_of(moved) == rows_of(finished_run)  # training is deterministic


@pytest.mark.slow  # a rerun of the finished toy run (end to end)
def test_a_damaged_evaluation_file_is_named_and_computed_again(finished_run, tmp_path, record_work, capsys):
    from experiments import rq1

    moved = copy_run(finished_run, tmp_path)
    damaged = sorted((moved / "eval").glob("*.json"))
    damaged[0].write_text(damaged[0].read_text()[:100])  # truncated
    text = damaged[1].read_text()
    damaged[1].write_text(text.replace('"return": ', '"return": 1', 1))  # a digit more, still valid JSON
    rq1.run(["--env", "toy", "--run-dir", str(moved), *SETTINGS, *FAST])
    err = capsys.readouterr().err
    assert str(damaged[0]) in err and str(damaged[1]) in err
    assert record_work == [("evaluate",), ("evaluate",)]
    assert rows_of(moved) == rows_of(finished_run)


@pytest.mark.slow  # a rerun of the finished toy run (end to end)
def test_an_evaluation_cached_before_the_constant_std_rule_is_not_reused(finished_run, tmp_path, record_work,
                                                                          monkeypatch):
    """An older checkpoint whose constant feature loads with std 1 (data.stored_std) is evaluated
    again: its cached evaluations divided that feature by 1e-6."""
    import ltdt_jax.agent
    from experiments import rq1

    moved = copy_run(finished_run, tmp_path)
    monkeypatch.setattr(ltdt_jax.agent, "checkpoint_reads_constant_std_as_one", lambda d: "pool_hf" in str(d))
    rq1.run(["--env", "toy", "--run-dir", str(moved), *SETTINGS, *FAST])
    assert record_work == [("evaluate",)]  # pool H+F's only; no language's cached evaluation is reused


@pytest.mark.slow  # a rerun of the finished toy run (end to end)
def test_a_damaged_dataset_is_refused_in_one_line_naming_the_file(finished_run, tmp_path, capsys):
    from experiments import rq1

    moved = copy_run(finished_run, tmp_path)
    states = next((moved / "data").glob("*/none/states.npy"))
    data = bytearray(states.read_bytes())
    data[-5] ^= 0xFF
    states.write_bytes(bytes(data))
    with pytest.raises(SystemExit) as exit_info:
        rq1.main(["--env", "toy", "--run-dir", str(moved), *SETTINGS, *FAST])
    assert exit_info.value.code == 1
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("error: ") and str(states) in last and "delete" in last


def test_a_second_process_on_a_run_directory_is_refused(tmp_path, capsys):
    from experiments import rq1

    run_dir = tmp_path / "run"
    run_dir.mkdir()
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time; from experiments.lock import lock_run_dir; "
         "lock_run_dir(sys.argv[1]); print('locked', flush=True); time.sleep(60)", str(run_dir)],
        cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == "locked"
        with pytest.raises(SystemExit) as exit_info:
            rq1.main(["--env", "toy", "--run-dir", str(run_dir), *SETTINGS, *FAST])
        assert exit_info.value.code == 1
        last = capsys.readouterr().err.strip().splitlines()[-1]
        assert "in use by process" in last and str(holder.pid) in last and "--run-dir" in last
        assert not (run_dir / "agents").exists()
    finally:
        holder.kill()
        holder.wait()


# -- the LLM teacher in a run -------------------------------------------------------------------


@pytest.fixture(scope="module")
def chat_server():
    import threading
    import http.server

    from test_teachers import ChatHandler

    httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), ChatHandler)
    httpd.daemon_threads = True
    httpd.requests, httpd.lock = [], threading.Lock()
    threading.Thread(target=httpd.serve_forever, daemon=True).start()
    yield f"http://127.0.0.1:{httpd.server_address[1]}"
    httpd.shutdown()
    httpd.server_close()


@pytest.mark.slow  # a rerun of the finished toy run (end to end)
def test_llm_url_and_model_key_the_evaluation_and_failures_stop_the_run(finished_run, tmp_path, chat_server,
                                                                        capsys):
    from experiments import rq1

    moved = copy_run(finished_run, tmp_path)
    argv = ["--env", "toy", "--run-dir", str(moved), "--settings", "none", *FAST, "--teacher", "llm"]
    rq1.run([*argv, "--llm-base-url", f"{chat_server}/good/v1", "--llm-model", "a"])
    good = set((moved / "eval").glob("*--llm-*.json"))
    assert len(good) == 1
    assert rows_of(moved)[0]["teacher_failed_requests"] == 0.0
    assert "teacher_failed_requests" in (moved / "results.csv").read_text().splitlines()[0]
    assert "Failed teacher requests" in (moved / "summary.md").read_text()
    rq1.run([*argv, "--llm-base-url", f"{chat_server}/good/v1", "--llm-model", "b"])
    rq1.run([*argv, "--llm-base-url", f"{chat_server}/quiet/v1", "--llm-model", "a"])
    assert len(set((moved / "eval").glob("*--llm-*.json"))) == 3  # neither answer is reused for another
    capsys.readouterr()
    with pytest.raises(SystemExit) as exit_info:  # the port answers, but the start-up request fails
        rq1.main([*argv, "--llm-base-url", f"{chat_server}/error/v1", "--llm-model", "a"])
    assert exit_info.value.code == 2
    last = capsys.readouterr().err.strip().splitlines()[-1]
    assert last.startswith("error: ") and f"{chat_server}/error/v1/chat/completions" in last and "HTTP 500" in last
    assert len(set((moved / "eval").glob("*--llm-*.json"))) == 3  # the failed evaluation is not kept


# -- messages -------------------------------------------------------------------------------------


def test_a_damaged_rollout_cache_file_is_named_and_rolled_out_again(tmp_path, capfd):
    from ltdt_jax.generate import collect

    first = collect("toy", "rq1", range(4), cache_dir=tmp_path, progress=False)
    flipped = tmp_path / "1.pkl"
    data = bytearray(flipped.read_bytes())
    data[len(data) // 2] ^= 0xFF
    flipped.write_bytes(bytes(data))
    truncated = tmp_path / "2.pkl"
    truncated.write_bytes(truncated.read_bytes()[:40])
    again = collect("toy", "rq1", range(4), cache_dir=tmp_path, progress=False)
    err = capfd.readouterr().err
    assert str(flipped) in err and str(truncated) in err
    for a, b in zip(first, again):
        assert a.seed == b.seed and (a.states == b.states).all() and (a.actions == b.actions).all()


def test_a_dataset_text_file_with_damaged_bytes_is_a_dataset_error(tmp_path):
    """Found by the fault injection: invalid UTF-8 in texts.json raised a bare UnicodeDecodeError."""
    from conftest import random_dataset
    from ltdt_jax.data import DatasetError, load_dataset, write_dataset

    path = write_dataset(random_dataset(), tmp_path / "d")
    data = bytearray((path / "texts.json").read_bytes())
    data[5] = 0xB3
    (path / "texts.json").write_bytes(bytes(data))
    with pytest.raises(DatasetError, match=str(path)):
        load_dataset(path)
