"""Fault injection (issue 16, slow): a tiny toy rq1 run is killed by SIGKILL at a random moment
early in each of its phases (rollouts, embedding, training, checkpoint save, evaluation), and
random bytes of its dataset, checkpoint, rollout and evaluation files are corrupted; every rerun
either gives the results of an undisturbed run or refuses with a one-line message that names the
damaged file (or the folder that holds it).

Issue 36 added: a damaged row of the sentence-embedding cache (the undamaged results, and one
log line), a malformed cache file, a full disk, a read-only run directory, --run-dir naming a
file, folders that are not agents given as checkpoints, and damaged XLA compile-cache entries
(dropped and written again once): each gives the undisturbed result or one line naming the input
and the fix. The toy runs are slow; the rest run in the default suite.

    python -m pytest -m "slow or not slow" tests/test_fault_injection.py -s    # prints the outcome of each injection
"""
import json
import os
import shutil
import signal
import sqlite3
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest

from test_embedding import damage_vector_bytes

ROOT = Path(__file__).resolve().parents[1]
ARGV = ["--env", "toy", "--settings", "none", "pool_hf", "--no-progress", "--train-steps", "100",
        "--eval-episodes", "4", "--trajectories", "24", "--seeds", "0", "1"]
KILLS = int(os.environ.get("LTDT_FAULT_KILLS", "6"))
CORRUPTIONS = int(os.environ.get("LTDT_FAULT_CORRUPTIONS", "16"))



def start(run_dir: Path, env: dict | None = None) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT), **(env or {}))
    return subprocess.Popen([sys.executable, "-m", "experiments.rq1", *ARGV, "--run-dir", str(run_dir)], cwd=ROOT,
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)


def finish(run_dir: Path, timeout: float = 1200, env: dict | None = None) -> tuple[int, str]:
    proc = start(run_dir, env)
    _, err = proc.communicate(timeout=timeout)
    return proc.returncode, err


def one_line_error(err: str, *words: str) -> str:
    """The run's stderr ends in one line ``error: ...`` holding ``words``, with no traceback."""
    lines = [line for line in err.splitlines() if line.strip()]
    assert "Traceback" not in err and lines and lines[-1].startswith("error: "), err[-3000:]
    assert sum(line.startswith("error: ") for line in lines) == 1, err[-3000:]
    for word in words:
        assert word in lines[-1], (word, lines[-1])
    return lines[-1]


def rows(run_dir: Path):
    return json.loads((run_dir / "results.json").read_text())["rows"]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):  # used by slow tests only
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


@pytest.mark.slow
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


@pytest.mark.slow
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


# -- issue 36: the sentence-embedding cache ---------------------------------------------------------


def private_cache_copy(tmp_path: Path) -> Path:
    """A copy of the session's sentence cache (which the reference run filled) in a folder of its
    own, for a run to use through LTDT_CACHE_DIR."""
    folder = tmp_path / "cache"
    folder.mkdir()
    source = sqlite3.connect(Path(os.environ["LTDT_CACHE_DIR"]) / "embeddings.sqlite")
    target = sqlite3.connect(folder / "embeddings.sqlite")
    source.backup(target)  # a consistent copy, the write-ahead log folded in
    source.close()
    target.close()
    return folder


@pytest.mark.slow
def test_a_damaged_embedding_row_gives_the_undamaged_results_and_says_so(reference, tmp_path):
    source, expected, _ = reference
    cache = private_cache_copy(tmp_path)
    sentences = json.loads(next(source.glob("data/*/pool_hf/texts.json")).read_text())["sentences"]
    damaged = next(t for t in sentences if t)  # a sentence of the pool H+F agent's training data
    damage_vector_bytes(cache / "embeddings.sqlite", damaged, size=64)
    run_dir = tmp_path / "run"  # a fresh run directory: its datasets are embedded from the cache
    rc, err = finish(run_dir, env={"LTDT_CACHE_DIR": str(cache)})
    assert rc == 0, err[-3000:]
    assert rows(run_dir) == expected
    said = [line for line in err.splitlines() if "damaged row" in line]
    assert len(said) == 1 and str(cache / "embeddings.sqlite") in said[0] and "held 1 damaged row" in said[0], err


def test_a_malformed_embedding_cache_is_one_line_naming_the_file_and_the_variable(tmp_path):
    cache = tmp_path / "cache"
    cache.mkdir()
    (cache / "embeddings.sqlite").write_bytes(b"not an SQLite database " * 400)
    rc, err = finish(tmp_path / "run", timeout=600, env={"LTDT_CACHE_DIR": str(cache)})
    assert rc == 1
    line = one_line_error(err, str(cache / "embeddings.sqlite"), "is damaged", "delete that file", "LTDT_CACHE_DIR")
    assert "cache_path" not in line


# -- issue 36: full disk, run directories --------------------------------------------------------


def test_a_full_disk_is_one_line_saying_so_with_the_file(tmp_path, capsys):
    """/dev/full fails every write with ENOSPC: numpy's short write (``ndarray.tofile``) names no
    file and no errno, Python's write() no file; the line names both."""
    from experiments.error_exit import main_guard

    full = tmp_path / "states.npy"
    full.symlink_to("/dev/full")

    def save_array(argv):
        with open(full, "wb") as f:  # as np.save's format.write_array does with a regular file
            np.zeros(100_000).tofile(f)

    for run in (save_array, lambda argv: full.write_text("x" * 100_000)):
        with pytest.raises(SystemExit) as exit_info:
            main_guard(run, [])
        assert exit_info.value.code == 1
        one_line_error(capsys.readouterr().err, "disk full", f"writing {full}", "free space")


def mount_tmpfs(folder: Path, *options: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    done = subprocess.run(["mount", "-t", "tmpfs", "-o", ",".join(options), "tmpfs", str(folder)], capture_output=True)
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here ({done.stderr.decode().strip()})")


@pytest.mark.slow
@pytest.mark.skipif(os.geteuid() != 0 or not shutil.which("mount"), reason="mounts a small tmpfs (root)")
def test_a_run_on_a_full_disk_stops_in_one_line_then_finishes_once_there_is_space(reference, tmp_path):
    _, expected, _ = reference
    disk = tmp_path / "disk"
    mount_tmpfs(disk, "size=3m")
    try:
        run_dir = disk / "run"
        rc, err = finish(run_dir)
        assert rc == 1
        line = one_line_error(err, "disk full", f"writing {disk}", "free space")
        subprocess.run(["mount", "-o", "remount,size=256m", str(disk)], check=True)
        rc, err = finish(run_dir)
        assert rc == 0, err[-3000:]
        assert rows(run_dir) == expected, line
    finally:
        subprocess.run(["umount", "-l", str(disk)])


def usage_error(run_dir: Path) -> str:
    done = subprocess.run([sys.executable, "-m", "experiments.rq1", *ARGV, "--run-dir", str(run_dir)], cwd=ROOT,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True, timeout=300)
    assert done.returncode == 2, done.stderr[-3000:]
    return one_line_error(done.stderr, "--run-dir", str(run_dir))


def test_run_dir_naming_a_file_is_one_line(tmp_path):
    target = tmp_path / "results.txt"
    target.write_text("mine")
    assert "is a file" in usage_error(target)
    assert "is a file" in usage_error(target / "run")
    assert target.read_text() == "mine"


def test_a_read_only_run_directory_is_one_line(tmp_path):
    folder = tmp_path / "readonly"
    if os.geteuid() == 0:  # root writes through permissions: a read-only file system
        if not shutil.which("mount"):
            pytest.skip("needs mount (root) or a non-root user")
        mount_tmpfs(folder, "ro", "size=1m")
    else:
        folder.mkdir()
        folder.chmod(0o500)
    try:
        assert "cannot be written" in usage_error(folder / "run")
        assert "cannot be written" in usage_error(folder)
    finally:
        if os.geteuid() == 0:
            subprocess.run(["umount", "-l", str(folder)])
        else:
            folder.chmod(0o700)


# -- issue 36: folders that are not agents -------------------------------------------------------


def teach_error(folder: Path) -> str:
    done = subprocess.run([sys.executable, "-m", "experiments.teach", "--env", "toy", "--checkpoint", str(folder)],
                          cwd=ROOT, env=dict(os.environ, PYTHONPATH=str(ROOT)), capture_output=True, text=True,
                          timeout=300, stdin=subprocess.DEVNULL)
    assert done.returncode in (1, 2), done.stderr[-3000:]
    return one_line_error(done.stderr, str(folder), "pass a trained agent's directory")


def test_a_folder_of_other_numbered_folders_is_not_called_a_damaged_checkpoint(tmp_path):
    photos = tmp_path / "photos"
    for year in ("2023", "2024"):
        (photos / year).mkdir(parents=True)
        (photos / year / "beach.jpg").write_bytes(b"\xff\xd8")
    line = teach_error(photos)
    assert "2024/ is not a checkpoint step written by ltdt-jax" in line and "delete" not in line
    assert sorted(p.name for p in photos.iterdir()) == ["2023", "2024"]
    if Path("/proc/1").is_dir():
        line = teach_error(Path("/proc"))
        assert "not a checkpoint step written by ltdt-jax" in line and "delete" not in line


# -- issue 36: the XLA compile cache ---------------------------------------------------------------

COMPILE = textwrap.dedent("""
    import sys, warnings
    import jax, jax.numpy as jnp
    from jax._src import monitoring
    from ltdt_jax.compile_cache import setup
    hits = []
    monitoring.register_event_listener(lambda name, **kw: hits.append(name) if name.endswith("cache_hits") else None)
    setup(path=sys.argv[1])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        for i in range(4):
            jax.jit(lambda x, i=i: jnp.tanh(x @ x.T + i).sum() * (i + 1))(jnp.ones((8 + i, 8))).block_until_ready()
    print("hits", len(hits), "warnings", sum("persistent compilation cache" in str(w.message) for w in caught))
""")


def compile_in_a_process(folder: Path) -> tuple[int, int, str]:
    done = subprocess.run([sys.executable, "-c", COMPILE, str(folder)], cwd=ROOT, capture_output=True, text=True,
                          env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    _, hits, _, warned = done.stdout.split()
    return int(hits), int(warned), done.stderr


@pytest.mark.slow  # three toy runs in fresh processes (11 s; CI's slow step)
def test_damaged_compile_cache_entries_are_dropped_and_written_again_once(tmp_path):
    folder = tmp_path / "xla"
    hits, warned, _ = compile_in_a_process(folder)
    entries = sorted(folder.glob("*-cache"))
    assert hits == 0 and warned == 0 and len(entries) >= 4
    assert len(list(folder.glob("*-sha256"))) == len(entries)
    rng = np.random.default_rng(8)
    for entry in entries[:2]:  # one with bytes overwritten, one truncated (a write cut short)
        data = bytearray(entry.read_bytes())
        data[len(data) // 2:len(data) // 2 + 64] = rng.bytes(64)
        entry.write_bytes(bytes(data) if entry == entries[0] else bytes(data[:len(data) // 3]))
    for entry in entries[2:3]:  # an entry written before the digests, intact: kept as it is
        (folder / entry.name.replace("-cache", "-sha256")).unlink()
    hits, warned, err = compile_in_a_process(folder)
    assert warned == 0 and hits == len(entries) - 2
    said = [line for line in err.splitlines() if "XLA compile cache" in line]
    assert len(said) == 1 and str(folder) in said[0], err
    hits, warned, err = compile_in_a_process(folder)  # written again: every entry loads, nothing said
    assert (hits, warned) == (len(entries), 0) and "XLA compile cache" not in err
