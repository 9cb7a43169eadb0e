"""Training mechanics: window sampling, schedule, compile-once, determinism, resume, seeds, NaN."""
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import random_dataset
from ltdt_jax import train as T
from ltdt_jax import train_step as S
from ltdt_jax.agent import checkpoint_reads_constant_std_as_one, load_agent
from ltdt_jax.checkpoint import Checkpointer
from ltdt_jax.config import ModelConfig, TrainConfig

MODEL = ModelConfig(state_shape=(3,), action_heads=(4,), lang_dim=8, embed_dim=16, n_layers=1,
                    n_heads=1, context_len=3, max_timestep=16, dropout=0.1)
TRAIN = TrainConfig(batch_size=8, learning_rate=3e-3, warmup_steps=4, num_steps=20, steps_per_call=5,
                    checkpoint_every=10, grad_clip=1.0)


def params_of(result):
    return jax.tree_util.tree_map(np.asarray, result.state["params"])


def assert_trees_equal(a, b, exact=True):
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
        if exact:
            np.testing.assert_array_equal(x, y)
        else:
            np.testing.assert_allclose(x, y, rtol=2e-5, atol=2e-6)


def test_windows_are_left_padded_and_aligned(dataset):
    data = S.to_device(dataset, return_scale=1.0)
    batch = S.sample_windows(data, jax.random.key(0), 256, 4)
    mask = np.asarray(batch["mask"])
    # padding only on the left, and the window is never empty
    assert np.all(np.diff(mask.astype(int), axis=1) >= 0) and mask[:, -1].all()
    # each real step carries the dataset's values at its timestep
    ts = np.asarray(batch["timesteps"])
    states = np.asarray(batch["states"])
    for b in range(16):
        real = np.flatnonzero(mask[b])
        match = [i for i in range(dataset.num_trajectories)
                 if np.allclose(dataset.states[i, ts[b, real]], states[b, real])]
        assert match, "window does not come from any trajectory"
        assert np.all(np.diff(ts[b, real]) == 1)
    assert np.all(states[~mask] == 0)


def test_window_starts_are_uniform_over_real_steps():
    ds = random_dataset(num_traj=2, max_len=8)
    ds.valid[1] = np.arange(8) < 2  # lengths 8 and 2
    data = S.to_device(ds, 1.0)
    batch = S.sample_windows(data, jax.random.key(1), 20000, 1)
    first_traj_share = np.mean(np.asarray(batch["task"])[:, 0] == ds.task_table[ds.task_ids[0], 0])
    if ds.task_ids[0] != ds.task_ids[1]:
        assert abs(first_traj_share - 0.8) < 0.02  # 8 of the 10 real steps


def test_learning_rate_schedule():
    warm = S.learning_rate_schedule(TrainConfig(learning_rate=1.0, warmup_steps=10))
    assert float(warm(0)) == pytest.approx(0.1) and float(warm(9)) == 1.0 and float(warm(10_000)) == 1.0
    cos = S.learning_rate_schedule(TrainConfig(learning_rate=1.0, warmup_steps=0, schedule="cosine",
                                               min_learning_rate=0.01, num_steps=100))
    assert float(cos(0)) == pytest.approx(1.0) and float(cos(100)) == pytest.approx(0.01)
    assert float(cos(50)) == pytest.approx(0.505, rel=1e-3)


def test_compiles_once_and_same_seed_gives_identical_results(tmp_path, dataset):
    S.TRACE_COUNTS.clear()
    a = T.train(MODEL, TRAIN, dataset, tmp_path / "a", seeds=[3], progress=False)
    b = T.train(MODEL, TRAIN, dataset, tmp_path / "b", seeds=[3], progress=False)
    assert sum(S.TRACE_COUNTS.values()) == 1, S.TRACE_COUNTS  # 8 chunks, one trace
    assert_trees_equal(params_of(a), params_of(b))
    c = T.train(MODEL, TRAIN, dataset, tmp_path / "c", seeds=[4], progress=False)
    assert not np.allclose(jax.tree_util.tree_leaves(params_of(a))[0], jax.tree_util.tree_leaves(params_of(c))[0])
    lines = (tmp_path / "a" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == TRAIN.num_steps // TRAIN.steps_per_call


def test_resume_equals_uninterrupted(tmp_path, dataset):
    full = T.train(MODEL, TRAIN, dataset, tmp_path / "full", seeds=[0], progress=False)
    T.train(MODEL, TRAIN, dataset, tmp_path / "split", seeds=[0], stop_at=10, progress=False)
    assert Checkpointer(tmp_path / "split" / "checkpoints").latest_step() == 10
    resumed = T.train(MODEL, TRAIN, dataset, tmp_path / "split", seeds=[0], progress=False)
    assert_trees_equal(params_of(full), params_of(resumed))


def test_resume_refuses_a_different_config(tmp_path, dataset):
    T.train(MODEL, TRAIN, dataset, tmp_path / "r", seeds=[0], stop_at=10, progress=False)
    other = TrainConfig(**{**TRAIN.__dict__, "learning_rate": 1e-2})
    with pytest.raises(ValueError, match="different train config"):
        T.train(MODEL, other, dataset, tmp_path / "r", seeds=[0], progress=False)


def test_seeds_trained_together_equal_single_runs(tmp_path, dataset):
    both = T.train(MODEL, TRAIN, dataset, tmp_path / "both", seeds=[1, 2], progress=False)
    single = T.train(MODEL, TRAIN, dataset, tmp_path / "single", seeds=[2], progress=False)
    second = jax.tree_util.tree_map(lambda x: x[1], params_of(both))
    assert_trees_equal(second, jax.tree_util.tree_map(lambda x: x[0], params_of(single)), exact=False)


@pytest.mark.parametrize("over_seeds", ["vmap", "sequence"])
def test_each_way_over_seeds_gives_the_single_seed_trajectory(dataset, over_seeds):
    """Both ways of stacking seeds (vmap on accelerators, lax.map on CPU) equal the unstacked step."""
    data = S.to_device(dataset, TRAIN.return_scale)
    stats = {"mean": jnp.asarray(dataset.state_mean), "std": jnp.asarray(dataset.state_std)}
    seeds = jnp.array([1, 2], jnp.int32)
    stacked = jax.vmap(lambda k: S.init_train_state(jax.random.key(k), MODEL, TRAIN))(seeds)
    stacked, _ = S.train_chunk_fn(MODEL, TRAIN, 20, over_seeds)(stacked, data, stats, seeds)
    state = S.init_train_state(jax.random.key(2), MODEL, TRAIN)
    state, _ = S.train_chunk_fn(MODEL, TRAIN, 20, "single")(state, data, stats, jnp.int32(2))
    assert_trees_equal(jax.tree_util.tree_map(lambda x: np.asarray(x[1]), stacked["params"]),
                       jax.tree_util.tree_map(np.asarray, state["params"]), exact=False)


def test_unknown_way_over_seeds_is_refused():
    with pytest.raises(ValueError, match="choose one of auto, vmap, sequence, single"):
        S.train_chunk_fn(MODEL, TRAIN, 2, "pmap")


def test_checkpoint_holds_everything_evaluation_needs(tmp_path, dataset):
    result = T.train(MODEL, TRAIN, dataset, tmp_path / "run", seeds=[5, 6], progress=False)
    model_cfg, train_cfg, params, stats, meta = load_agent(tmp_path / "run" / "checkpoints")
    assert model_cfg == MODEL and train_cfg == TRAIN and meta["seeds"] == [5, 6]
    np.testing.assert_array_equal(stats["mean"], dataset.state_mean)
    assert_trees_equal(params, params_of(result))
    ckpt = Checkpointer(tmp_path / "run" / "checkpoints")
    assert ckpt.manager.all_steps() == [10, 20]


def test_a_constant_feature_trains_and_loads_with_std_one_and_the_same_weights(tmp_path, dataset, monkeypatch):
    """A dataset written before data.safe_std holds std 1e-6 for a constant feature: training reads
    it as 1, and a checkpoint that still holds 1e-6 loads as 1, marked, with the same weights."""
    from ltdt_jax import data as D

    old = random_dataset()
    old.states[..., 2] = np.where(old.valid, np.float32(0.1), 0)
    old.state_mean[2], old.state_std[2] = np.float32(0.1), np.float32(1e-6)
    assert D.stats_dict(old)["std"][2] == 1.0
    fixed = T.train(MODEL, TRAIN, old, tmp_path / "fixed", seeds=[0], progress=False)
    monkeypatch.setattr(T, "stats_dict",
                        lambda ds, atlas=None, normalise=True: {"mean": ds.state_mean, "std": ds.state_std})
    raw = T.train(MODEL, TRAIN, old, tmp_path / "raw", seeds=[0], progress=False)
    assert raw.stats["std"][2] == np.float32(1e-6)
    assert_trees_equal(params_of(fixed), params_of(raw))  # the feature's input is 0 either way
    _, _, _, stats, meta = load_agent(tmp_path / "raw" / "checkpoints")
    assert stats["std"][2] == 1.0 and meta["constant_std_read_as_one"]
    np.testing.assert_array_equal(stats["std"][:2], old.state_std[:2])
    assert "constant_std_read_as_one" not in load_agent(tmp_path / "fixed" / "checkpoints")[4]
    assert checkpoint_reads_constant_std_as_one(tmp_path / "raw" / "checkpoints")
    assert not checkpoint_reads_constant_std_as_one(tmp_path / "fixed" / "checkpoints")


def test_nan_loss_stops_with_the_step_and_keeps_the_last_checkpoint(tmp_path, dataset):
    T.train(MODEL, TRAIN, dataset, tmp_path / "nan", seeds=[0], stop_at=10, progress=False)
    dataset.rewards[:] = np.nan  # returns-to-go become NaN -> the loss does too
    with pytest.raises(T.TrainingDiverged, match=r"at step 11 .*last good checkpoint is step 10"):
        T.train(MODEL, TRAIN, dataset, tmp_path / "nan", seeds=[0], progress=False)
    assert Checkpointer(tmp_path / "nan" / "checkpoints").latest_step() == 10


SCRIPT = textwrap.dedent("""
    import sys, time
    sys.path.insert(0, {tests!r})
    from conftest import random_dataset
    from ltdt_jax import train as T
    from ltdt_jax.config import ModelConfig, TrainConfig
    model = ModelConfig(state_shape=(3,), action_heads=(4,), lang_dim=8, embed_dim=16, n_layers=1,
                        n_heads=1, context_len=3, max_timestep=16, dropout=0.1)
    cfg = TrainConfig(batch_size=8, learning_rate=3e-3, warmup_steps=4, num_steps=60, steps_per_call=5,
                      checkpoint_every=5, grad_clip=1.0, max_to_keep=2)
    T.train(model, cfg, random_dataset(), sys.argv[1], seeds=[0, 1], progress=False)
    print("DONE")
""")


# Slow (47 s, three processes): the default suite checks resuming in process
# (test_resume_equals_uninterrupted, test_checkpoint_integrity.py); the slow fault injection kills
# whole runs in every phase.
@pytest.mark.slow
def test_sigkill_mid_run_resumes_from_the_latest_checkpoint(tmp_path):
    script = tmp_path / "run.py"
    script.write_text(SCRIPT.format(tests=str(Path(__file__).parent)))
    env = dict(os.environ, PYTHONPATH=str(Path(__file__).parents[1]))
    run_dir = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, str(script), str(run_dir)], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    ckpt_dir = run_dir / "checkpoints"
    deadline = time.time() + 240
    while time.time() < deadline:  # wait until a few checkpoints exist, then kill hard
        steps = [p for p in ckpt_dir.glob("[0-9]*")] if ckpt_dir.exists() else []
        if len(steps) >= 2 or proc.poll() is not None:
            break
        time.sleep(0.2)
    assert proc.poll() is None, "training finished before it could be killed; make it longer"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    killed_at = Checkpointer(ckpt_dir).latest_step()
    assert killed_at is not None and 0 < killed_at < 60
    out = subprocess.run([sys.executable, str(script), str(run_dir)], env=env, capture_output=True, text=True, timeout=300)
    assert "DONE" in out.stdout, out.stdout + out.stderr
    fresh = subprocess.run([sys.executable, str(script), str(tmp_path / "fresh")], env=env, capture_output=True, text=True, timeout=300)
    assert "DONE" in fresh.stdout
    _, _, resumed, _, _ = load_agent(ckpt_dir)
    _, _, uninterrupted, _, _ = load_agent(tmp_path / "fresh" / "checkpoints")
    assert_trees_equal(resumed, uninterrupted)


@pytest.mark.slow  # CNN compilations, 25 s on a fresh machine (CI's slow step); vector states' seeds are checked above
def test_cnn_seeds_run_one_after_another_and_equal_single_runs(tmp_path):
    """On CPU, seeds run in sequence inside the jit (vmapped convolutions and GEMMs are slow there)."""
    ds = random_dataset(state_shape=(8, 8, 3))
    model = ModelConfig(state_shape=(8, 8, 3), action_heads=(4,), lang_dim=8, embed_dim=16, n_layers=1,
                        context_len=3, max_timestep=16, state_encoder="cnn", cnn_channels=(4, 4), cnn_hidden=8)
    cfg = TrainConfig(batch_size=4, num_steps=10, steps_per_call=5, checkpoint_every=10, warmup_steps=2)
    assert S.seeds_in_sequence()
    both = T.train(model, cfg, ds, tmp_path / "both", seeds=[1, 2], progress=False)
    single = T.train(model, cfg, ds, tmp_path / "single", seeds=[2], progress=False)
    assert_trees_equal(jax.tree_util.tree_map(lambda x: x[1], params_of(both)),
                       jax.tree_util.tree_map(lambda x: x[0], params_of(single)), exact=False)
