"""Training across devices: a data-sharded step equals the one-device step, seeds spread evenly
over devices, and the multi-process launch path works (4 host CPU devices stand in for 4 chips)."""
import json
import re
import os
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from ltdt_jax import parallel

ROOT = Path(__file__).resolve().parents[1]

# Runs in a fresh interpreter: the host device count is fixed when JAX starts.
SCRIPT = textwrap.dedent("""
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    sys.path.insert(0, "tests")
    from conftest import random_dataset
    from ltdt_jax import parallel, train_step as T
    from ltdt_jax.config import ModelConfig, TrainConfig

    assert jax.device_count() == 4, jax.devices()
    model = ModelConfig(state_shape=(3,), action_heads=(4,), lang_dim=8, embed_dim=16, n_layers=1, n_heads=2,
                        context_len=3, max_timestep=16, dropout=0.1)
    train = TrainConfig(batch_size=8, learning_rate=3e-3, warmup_steps=2, num_steps=3, steps_per_call=3, grad_clip=1.0)
    cases = [(mode, int(n)) for mode, n in (c.split("-") for c in sys.argv[1:])]
    ds = random_dataset(num_traj=12, max_len=9)
    data = T.to_device(ds, 1.0)
    stats = {"mean": jnp.asarray(ds.state_mean), "std": jnp.asarray(ds.state_std)}
    init = jax.jit(jax.vmap(lambda s: T.init_train_state(jax.random.key(s), model, train)))
    # One reference run of every seed (vmapped seed i equals a single run of seed i: test_train).
    all_seeds = jnp.arange(8, dtype=jnp.int32) * 3 + 1
    ref_state, ref_metrics = T.train_chunk_fn(model, train, 3)(init(all_seeds), data, stats, all_seeds)
    ref_params = parallel.fetch(ref_state["params"])
    out = {}
    for mode, num_seeds in cases:
        seeds = np.asarray(all_seeds[:num_seeds])
        mesh = parallel.make_mesh(mode, num_seeds, train.batch_size)
        chunk = parallel.train_chunk_fn(model, train, 3, mesh)
        placed = parallel.place(mesh, parallel.fetch(init(jnp.asarray(seeds))), parallel.fetch(data),
                                parallel.fetch(stats), seeds)
        compiled = chunk.lower(*placed).compile()
        state, metrics = compiled(*placed)
        leaves = jax.tree_util.tree_leaves(parallel.fetch(state["params"]))
        ref_leaves = [x[:num_seeds] for x in jax.tree_util.tree_leaves(ref_params)]
        out[f"{mode}-{num_seeds}"] = {
            "mesh": dict(mesh.shape),
            "loss": np.asarray(metrics["loss"]).tolist(),
            "ref_loss": np.asarray(ref_metrics["loss"])[:num_seeds].tolist(),
            "param_diff": max(float(np.abs(a - b).max()) for a, b in zip(leaves, ref_leaves)),
            "param_scale": max(float(np.abs(b).max()) for b in ref_leaves),
            "seeds_per_device": parallel.seeds_per_device(state["params"]),
            "all_reduce": "all-reduce" in compiled.as_text(),
            "steps": np.asarray(state["step"]).tolist(),
        }
    print("RESULT" + json.dumps(out))
""")


def host_devices_env(count: int, **extra: str) -> dict:
    """The environment of a test subprocess with ``count`` CPU devices, keeping the tests' XLA flags."""
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={count}".strip()
    return dict(os.environ, XLA_FLAGS=flags, JAX_PLATFORMS="cpu", **extra)


def run_on_four_devices(*cases: str) -> dict:
    """Run SCRIPT for cases "mode-num_seeds" on 4 host devices; its results by case."""
    env = host_devices_env(4)
    proc = subprocess.run([sys.executable, "-c", SCRIPT, *cases], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    line = next(l for l in proc.stdout.splitlines() if l.startswith("RESULT"))
    return json.loads(line[len("RESULT"):])


@pytest.fixture(scope="module")
def four_devices():
    # One interpreter for the default cases: each case costs two compilations.
    return run_on_four_devices("data-2", "seeds-8")


@pytest.mark.slow  # a fresh 4-device process (33 s on a fresh machine; CI's slow step); the layouts' checks are below
def test_data_sharded_step_matches_the_single_device_step(four_devices):
    r = four_devices["data-2"]
    assert r["mesh"] == {"seeds": 1, "data": 4}
    assert r["all_reduce"], "a batch sharded over 4 devices needs an all-reduce of the gradients"
    np.testing.assert_allclose(r["loss"], r["ref_loss"], rtol=1e-5, atol=1e-6)
    assert r["param_diff"] < 2e-5 * max(1.0, r["param_scale"]), r
    assert r["steps"] == [3, 3]
    # parameters are replicated: each of the 4 devices holds both seeds in full
    assert len(r["seeds_per_device"]) == 4 and set(r["seeds_per_device"].values()) == {2}


@pytest.mark.slow  # the 4-device process above
def test_seeds_are_spread_evenly_over_devices_and_match_unsharded_runs(four_devices):
    r, per_device = four_devices["seeds-8"], 2
    assert r["mesh"] == {"seeds": 4, "data": 1}
    assert len(r["seeds_per_device"]) == 4 and set(r["seeds_per_device"].values()) == {per_device}
    assert not r["all_reduce"], "independent seeds must not communicate"
    np.testing.assert_allclose(r["loss"], r["ref_loss"], rtol=1e-5, atol=1e-6)
    assert r["param_diff"] < 2e-5 * max(1.0, r["param_scale"]), r


@pytest.mark.slow
def test_auto_mode_shards_seeds_and_batch_together():
    r = run_on_four_devices("auto-2")["auto-2"]
    assert r["mesh"] == {"seeds": 2, "data": 2}
    assert set(r["seeds_per_device"].values()) == {1} and r["all_reduce"]
    np.testing.assert_allclose(r["loss"], r["ref_loss"], rtol=1e-5, atol=1e-6)
    assert r["param_diff"] < 2e-5 * max(1.0, r["param_scale"]), r


def test_uneven_layouts_are_refused_with_the_fix_named():
    assert parallel.mesh_shape("none", 3, 64, 8) == (1, 1)
    assert parallel.mesh_shape("auto", 6, 64, 4) == (2, 2)
    assert parallel.mesh_shape("auto", 3, 1, 4) == (1, 1)  # batch 1 (Messenger adaptation): one device
    assert parallel.mesh_shape("auto", 2, 6, 8) == (2, 2)
    with pytest.raises(ValueError, match="multiple of 4 seeds"):
        parallel.mesh_shape("seeds", 6, 64, 4)
    with pytest.raises(ValueError, match="batch_size 6 .* multiple of 4"):
        parallel.mesh_shape("data", 1, 6, 4)
    with pytest.raises(ValueError, match="choose one of"):
        parallel.mesh_shape("model", 1, 8, 4)


def test_initialize_checks_its_arguments_before_touching_jax():
    with pytest.raises(ValueError, match="host:port"):
        parallel.initialize("localhost", 2, 0)
    with pytest.raises(ValueError, match=r"process_id=2.*\[0, 2\)"):
        parallel.initialize("localhost:1234", 2, 2)
    with pytest.raises(ValueError, match="num_processes=0"):
        parallel.initialize("localhost:1234", 0, 0)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_two_processes_train_like_one_device():
    """The README's multi-host launch, on one machine: 2 processes x 2 CPU devices each."""
    port = _free_port()
    env = host_devices_env(2)
    cmd = [sys.executable, "-m", "ltdt_jax.parallel", "--parallel", "auto", "--seeds", "2", "--steps", "3",
           "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2"]
    procs = [subprocess.Popen(cmd + ["--process-id", str(i)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = [p.communicate(timeout=600) for p in procs]
    for p, (stdout, stderr) in zip(procs, outs):
        assert p.returncode == 0, stderr[-4000:]
    lines = outs[0][0].splitlines()
    assert any("4 devices, mesh {'seeds': 2, 'data': 2}" in l for l in lines), lines
    diff = next(l for l in lines if l.startswith("one-device run"))
    loss_diff = float(diff.split("loss difference| ")[1].split(",")[0])
    param_diff = float(diff.split("parameter difference| ")[1])
    assert loss_diff < 1e-5 and param_diff < 1e-4, diff


TRAIN_SCRIPT = textwrap.dedent("""
    import json, sys
    import jax, numpy as np
    sys.path.insert(0, "tests")
    from conftest import random_dataset
    from ltdt_jax import train as T
    from ltdt_jax.agent import load_agent
    from ltdt_jax.config import ModelConfig, TrainConfig

    model = ModelConfig(state_shape=(3,), action_heads=(4,), lang_dim=8, embed_dim=16, n_layers=1, n_heads=2,
                        context_len=3, max_timestep=16, dropout=0.1)
    train = TrainConfig(batch_size=8, learning_rate=3e-3, warmup_steps=2, num_steps=6, steps_per_call=3,
                        checkpoint_every=3, grad_clip=1.0)
    ds = random_dataset(num_traj=12, max_len=9)
    root = sys.argv[1]
    T.train(model, train, ds, root + "/one", seeds=[1, 2, 3, 4], progress=False)
    T.train(model, train, ds, root + "/mesh", seeds=[1, 2, 3, 4], progress=False, parallel="auto", stop_at=3)
    T.train(model, train, ds, root + "/mesh", seeds=[1, 2, 3, 4], progress=False, parallel="auto")  # resumes
    one, mesh = (jax.tree_util.tree_leaves(load_agent(root + d + "/checkpoints")[2]) for d in ("/one", "/mesh"))
    print("RESULT" + json.dumps({"diff": max(float(np.abs(a - b).max()) for a, b in zip(one, mesh)),
                                 "shape": list(one[0].shape)}))
""")


@pytest.mark.slow  # a fresh 4-device process (32 s)
def test_train_over_a_device_mesh_resumes_and_equals_one_device(tmp_path):
    """``train(..., parallel=...)`` (the experiments' --parallel): 4 seeds and the batch over 4
    devices, interrupted after one chunk and resumed, end where the one-device run ends."""
    env = host_devices_env(4)
    proc = subprocess.run([sys.executable, "-c", TRAIN_SCRIPT, str(tmp_path)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-4000:]
    result = json.loads(next(l for l in proc.stdout.splitlines() if l.startswith("RESULT"))[len("RESULT"):])
    assert result["shape"][0] == 4 and result["diff"] < 1e-5, result


@pytest.mark.parametrize("argv, message", [
    (["--num-processes", "2"], "needs --coordinator host:port"),
    (["--coordinator", "localhost", "--num-processes", "2"], "give host:port of process 0"),
    (["--coordinator", "localhost:1234", "--num-processes", "2", "--process-id", "5"], r"process_id=5"),
])
def test_experiment_multi_process_flags_are_checked_before_any_work(argv, message, capsys):
    from experiments import rq1

    with pytest.raises(SystemExit) as exit_info:
        rq1.main(["--env", "toy", "--run-dir", "/nonexistent/never-made", *argv])
    assert exit_info.value.code == 2
    assert re.search(message, capsys.readouterr().err)


@pytest.mark.slow
def test_an_experiment_runs_over_two_processes(tmp_path):
    """The README's multi-host rq1 launch on one machine: 2 processes x 2 CPU devices, one run dir."""
    port = _free_port()
    env = host_devices_env(2, HF_HUB_OFFLINE="1")
    cmd = [sys.executable, "-m", "experiments.rq1", "--env", "toy", "--trajectories", "40", "--train-steps", "40",
           "--eval-episodes", "2", "--seeds", "0", "1", "--parallel", "auto", "--run-dir", str(tmp_path / "run"),
           "--coordinator", f"127.0.0.1:{port}", "--num-processes", "2", "--no-progress"]
    procs = [subprocess.Popen(cmd + ["--process-id", str(i)], cwd=ROOT, env=env, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = [p.communicate(timeout=900) for p in procs]
    for p, (_, stderr) in zip(procs, outs):
        assert p.returncode == 0, stderr[-4000:]
    results = json.loads((tmp_path / "run" / "results.json").read_text())
    assert {row["setting"] for row in results["rows"]} == {"none", "template_h", "template_f", "template_hf", "pool_hf"}
