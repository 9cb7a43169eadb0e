"""docs/new_environment.md runs: its files are written to a temporary folder, its checks and its
commands run there, so the tutorial cannot drift from the code.

A fenced block whose info string names a path (```python corridor/env.py) is a file; ```python check
blocks run as scripts and ```bash run blocks as shell commands, in the order of the page."""
import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TUTORIAL = ROOT / "docs" / "new_environment.md"
BLOCK = re.compile(r"^```(\w+) ([^\n`]+)\n(.*?)^```$", re.S | re.M)


def blocks():
    return [(lang, target.strip(), body) for lang, target, body in BLOCK.findall(TUTORIAL.read_text())]


def test_the_tutorial_names_every_file_of_the_layout():
    files = {target for _, target, _ in blocks() if "/" in target}
    assert files == {f"corridor/{name}" for name in ("__init__.py", "env.py", "expert.py", "perturbed.py",
                                                     "feedback.py", "pool.json", "rq1.py")}
    assert [target for _, target, _ in blocks() if "/" not in target] == ["run", "check", "check", "run"]


@pytest.mark.slow  # end to end: trains and runs a command (CI's slow step)
def test_the_tutorial_runs(tmp_path):
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep))
    outputs = []
    for lang, target, body in blocks():
        if "/" in target:
            (tmp_path / target).parent.mkdir(parents=True, exist_ok=True)
            (tmp_path / target).write_text(body)
            continue
        command = [sys.executable, "-c", body] if target == "check" else ["bash", "-euc", body]
        done = subprocess.run(command, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
        assert done.returncode == 0, f"{lang} {target} block failed:\n{body}\n{done.stdout}\n{done.stderr}"
        outputs.append(done.stdout)
    assert "from all 100 starts" in outputs[1]
    results = json.loads((tmp_path / "runs" / "corridor" / "results.json").read_text())
    assert results["command"] == "rq1" and results["env"] == "corridor" and results["trajectories"] == 40
    rows = {row["setting"]: row for row in results["rows"]}
    assert set(rows) == {"none", "template_hf"} and all(row["runs"] == 1 for row in rows.values())
    assert all(0.0 <= row["success_mean"] <= 1.0 for row in rows.values())
