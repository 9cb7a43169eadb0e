"""benchmarks/accelerator.py, the prepared GPU benchmark, through its --dry-run on this CPU: every
part runs and reports, with the environments' packages made unimportable as on the GPU machine,
so the command cannot rot before a GPU is at hand."""
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("torch")

from benchmarks import accelerator as A  # noqa: E402
from benchmarks.compare import fmt  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
# Not on the GPU machine (issue 35): importing any of them must not be needed.
ABSENT = ("gymnasium", "gym", "metaworld", "mujoco", "homegrid", "alfworld", "textworld", "jericho", "minari",
          "tensorboardX", "envs")
RUN = ("import runpy, sys\n"
       f"for name in {ABSENT!r}:\n"
       "    sys.modules[name] = None  # makes `import name` raise ImportError\n"
       "sys.argv = ['benchmarks/accelerator.py', *sys.argv[1:]]\n"
       "runpy.run_path('benchmarks/accelerator.py', run_name='__main__')\n")
# Keys whose numbers are measurements: each must be finite and positive.
MEASURED = {"steps_per_s", "ratio", "gflop_per_step", "compile_s", "seed_steps_per_s", "sequential_seed_steps_per_s",
            "vs_torch", "extrapolated_s", "speedup_vs_paper", "jax_env_steps_per_s", "torch_env_steps_per_s",
            "temp_bytes", "argument_bytes", "float32", "bfloat16", "fp32", "tf32", "bf16", "elapsed_s"}


def run(out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", RUN, str(out), "--dry-run", *args], cwd=ROOT, capture_output=True,
                          text=True, timeout=900, env=dict(os.environ, PYTHONUNBUFFERED="1"))


def measured_numbers(tree, key=None):
    """(key, number) of every number under a MEASURED key, anywhere in the JSON."""
    if isinstance(tree, dict):
        for k, v in tree.items():
            yield from measured_numbers(v, k)
    elif isinstance(tree, list):
        for v in tree:
            yield from measured_numbers(v, key)
    elif isinstance(tree, (int, float)) and not isinstance(tree, bool) and key in MEASURED:
        yield key, tree


@pytest.fixture(scope="module")
def dry_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("accelerator")
    proc = run(out)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return out, proc, json.loads((out / "accelerator.json").read_text())


@pytest.mark.slow  # the whole benchmark at tiny sizes, 40-80 s (CI's slow step); bad arguments are checked below
def test_dry_run_measures_every_part_without_the_environments(dry_run):
    _, proc, report = dry_run
    assert report["status"] == "complete" and not report["failed"] and not report["skipped"], report["parts"]
    assert set(report["parts"]) == set(A.PARTS)
    for part in ("train", "seeds", "rq1", "policy", "capacity"):
        assert report["parts"][part]["rows"], part
    train = report["parts"]["train"]["rows"][0]
    assert set(train["jax"]) == set(A.DTYPES) and train["torch"]["steps_per_s"] > 0
    assert {r["mode"] for r in report["parts"]["seeds"]["rows"]} == set(A.SEED_MODES)
    # the capacity search doubled from --num-seeds until its cap (no CPU runs out of memory here)
    assert [r["seeds"] for r in report["parts"]["capacity"]["rows"]] == [2, 4]
    assert any("cap" in n for n in report["parts"]["capacity"]["notes"])
    rq1 = report["parts"]["rq1"]["rows"][0]
    seeds_row = next(r for r in report["parts"]["seeds"]["rows"] if r["used_by_train"])
    expected = A.RQ1_SETTINGS * A.RQ1_STEPS * seeds_row["seeds"] / seeds_row["seed_steps_per_s"] + seeds_row["compile_s"]
    assert rq1["extrapolated_s"] == pytest.approx(expected)
    numbers = list(measured_numbers(report))
    assert len(numbers) > 30
    bad = [(k, v) for k, v in numbers if not (math.isfinite(v) and v > 0)]
    assert not bad, bad
    assert "Dry run" in proc.stdout and "Train step" in proc.stdout


@pytest.mark.slow  # the dry run above
def test_the_table_is_the_json(dry_run):
    out, proc, report = dry_run
    table = (out / "accelerator.md").read_text()
    assert table == A.markdown(report) + "\n"
    assert A.markdown(report) in proc.stdout
    train = report["parts"]["train"]["rows"][0]
    line = next(l for l in table.splitlines() if l.startswith(f"| {train['preset']} | {train['batch_size']} |"))
    for value in (train["jax"]["float32"]["steps_per_s"], train["jax"]["bfloat16"]["steps_per_s"],
                  train["torch"]["steps_per_s"]):
        assert f"| {fmt(value)} |" in line
    for r in report["parts"]["policy"]["rows"]:
        assert fmt(r["jax_env_steps_per_s"]) in table and fmt(r["torch_env_steps_per_s"]) in table
    assert not list(out.glob(".*.tmp"))  # the atomic writes left no temporary file


@pytest.mark.slow  # a second run of the benchmark (CI's slow step)
def test_a_passed_deadline_skips_every_part_with_a_note(tmp_path):
    proc = run(tmp_path, "--deadline", "0.001", "--parts", "devices,train,capacity")
    assert proc.returncode == 0, proc.stderr[-3000:]
    report = json.loads((tmp_path / "accelerator.json").read_text())
    assert report["status"] == "partial" and set(report["skipped"]) == {"train", "capacity"}
    assert report["devices"]["name"] == "cpu"
    for part in ("train", "capacity"):
        assert not report["parts"][part]["rows"] and any("skipped" in n for n in report["parts"][part]["notes"])
    assert "skipped for time" in (tmp_path / "accelerator.md").read_text()


@pytest.mark.parametrize("args, word", [(["--parts", "train,nope"], "--parts"), (["--presets", "toy"], "--presets"),
                                        (["--deadline", "0"], "--deadline"), (["--num-seeds", "0"], "--num-seeds"),
                                        (["--no-such-flag"], "arguments")])
def test_bad_arguments_are_one_line_before_any_work(tmp_path, capsys, args, word):
    out = tmp_path / "out"
    assert A.main([str(out), "--dry-run", *args]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "\n" not in err and word in err
    assert not out.exists()
