"""The warm start: a second process loads its compiled train chunk from the persistent cache."""
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# Tiny train chunks in a fresh process, the cache set up as an experiment command does
# (``--no-compile-cache`` for "off"); "off-then-on" first compiles with it off, reports whether the
# folder is still empty, then turns it on (the reset an in-process second command takes).
SCRIPT = textwrap.dedent("""
    import os, sys
    from pathlib import Path
    from ltdt_jax.compile_cache import setup
    import jax
    from jax._src import monitoring
    hits = []
    monitoring.register_event_listener(lambda name, **kw: hits.append(name) if name.endswith("cache_hits") else None)
    sys.path.insert(0, "tests")
    from conftest import random_dataset
    from ltdt_jax import train as T
    from ltdt_jax.config import ModelConfig, TrainConfig
    model = ModelConfig(state_shape=(3,), action_heads=(4,), lang_dim=8, embed_dim=16, n_layers=1,
                        n_heads=1, context_len=3, max_timestep=16)
    if sys.argv[1] == "off-then-on":
        assert setup(enabled=False) is None
        # any compilation would be cached when it is on; a small one is enough to see it is not
        jax.jit(lambda x: (x @ x.T).sum())(jax.numpy.ones((8, 8))).block_until_ready()
        folder = Path(os.environ["LTDT_CACHE_DIR"]) / "xla"
        print("empty_when_off", not folder.exists() or not any(folder.iterdir()))
    print("folder", setup(enabled=True))
    cfg = TrainConfig(batch_size=4, num_steps=3, steps_per_call=3, warmup_steps=1)
    T.train(model, cfg, random_dataset(), sys.argv[2], seeds=(0,), progress=False)
    print("hits", len(hits))
""")


def run_chunk(tmp_path, cache: str, run: str, cache_dir: Path) -> dict:
    env = {k: v for k, v in os.environ.items() if k != "JAX_COMPILATION_CACHE_DIR"}
    env["LTDT_CACHE_DIR"] = str(cache_dir)  # the default folder is then cache_dir / "xla"
    out = subprocess.run([sys.executable, "-c", SCRIPT, cache, str(tmp_path / run)], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr[-3000:]
    return dict(line.split(" ", 1) for line in out.stdout.splitlines() if line.split(" ", 1)[0] in ("folder", "hits", "empty_when_off"))


@pytest.mark.slow  # two fresh processes, each importing jax and compiling (42 s of a loaded default run)
def test_second_process_hits_the_compile_cache_and_no_cache_writes_none(tmp_path):
    cache_dir = tmp_path / "caches"
    first = run_chunk(tmp_path, "off-then-on", "first", cache_dir)
    assert first["empty_when_off"] == "True", "--no-compile-cache wrote cache entries"
    assert first["folder"] == str(cache_dir / "xla")
    assert list((cache_dir / "xla").iterdir()), "the first process wrote no cache entry"
    assert first["hits"] == "0"
    second = run_chunk(tmp_path, "on", "second", cache_dir)
    assert int(second["hits"]) >= 1, "the second process compiled again instead of loading the cache"
