"""Checkpoints are verified on restore (issue 16): damaged or missing files (by the step's
manifest of SHA-256s, before Orbax reads them), arrays that do not match their checksums and
non-finite parameters are refused with the folder to delete, the evaluator refuses non-finite outputs, and a resumed run
says so and keeps one metrics row per step."""
import json
import logging
import shutil
import sys
import types

import jax
import numpy as np
import pytest

from conftest import random_dataset
from ltdt_jax import train as T
from ltdt_jax.agent import load_agent
from ltdt_jax.checkpoint import FILES_MANIFEST, Checkpointer
from ltdt_jax.train_step import abstract_train_state
from ltdt_jax.errors import CheckpointError, PolicyError
from test_train import MODEL, TRAIN


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    run_dir = tmp_path_factory.mktemp("agent")
    T.train(MODEL, TRAIN, random_dataset(), run_dir, seeds=[3, 4], progress=False, extra_meta={"agent": "probe"})
    return run_dir


def copy_of(trained, tmp_path, manifest=True):
    """A copy of the trained agent; ``manifest=False``: without its steps' file manifests, as a
    checkpoint written before they existed."""
    shutil.copytree(trained, tmp_path / "agent")
    if not manifest:
        for path in (tmp_path / "agent" / "checkpoints").glob(f"*/{FILES_MANIFEST}"):
            path.unlink()
    return tmp_path / "agent"


def test_a_restored_checkpoint_equals_the_saved_one(trained):
    _, _, params, _, meta = load_agent(trained / "checkpoints")
    assert meta["agent"] == "probe" and "checksums" not in meta
    assert all(np.isfinite(x).all() for x in jax.tree_util.tree_leaves(params))


def test_flipped_bytes_are_refused_or_harmless(trained, tmp_path):
    """Flip bytes at random places of the latest step's array files: each restore either raises a
    CheckpointError naming the step's folder or gives exactly the original parameters."""
    _, _, reference, _, _ = load_agent(trained / "checkpoints")
    rng = np.random.default_rng(0)
    files = sorted(p.relative_to(trained) for p in (trained / "checkpoints" / "20").rglob("*") if p.is_file())
    outcomes = {"refused": 0, "equal": 0}
    for trial in range(8):
        agent = tmp_path / f"t{trial}"
        shutil.copytree(trained, agent)
        target = agent / files[int(rng.integers(len(files)))]
        data = bytearray(target.read_bytes())
        for offset in rng.integers(0, len(data), size=3):
            data[offset] ^= 0xFF
        target.write_bytes(bytes(data))
        try:
            _, _, params, _, _ = load_agent(agent / "checkpoints")
        except CheckpointError as err:
            assert str(agent / "checkpoints") in str(err), err
            assert "\n" not in str(err)
            outcomes["refused"] += 1
            continue
        for x, y in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(reference)):
            np.testing.assert_array_equal(x, y)
        outcomes["equal"] += 1
    assert outcomes["refused"] > 0, outcomes


def test_a_damaged_or_missing_file_is_refused_by_name_before_orbax_reads(trained, tmp_path, monkeypatch):
    agent = copy_of(trained, tmp_path)
    step_dir = agent / "checkpoints" / "20"
    names = json.loads((step_dir / FILES_MANIFEST).read_text())
    on_disk = sorted(str(p.relative_to(step_dir)) for p in step_dir.rglob("*") if p.is_file())
    assert sorted(names) == [n for n in on_disk if n != FILES_MANIFEST]
    assert any(n.startswith("state/") for n in names) and "meta/metadata" in names
    orbax_reads = []
    monkeypatch.setattr(Checkpointer, "_orbax_restore", lambda self, step, **items: orbax_reads.append(step))
    meta = step_dir / "meta" / "metadata"
    meta.write_text(meta.read_text().replace('"probe"', '"prob3"'))  # still JSON, so Orbax would read it
    with pytest.raises(CheckpointError, match="file meta/metadata of checkpoint step 20 does not match") as err:
        load_agent(agent / "checkpoints")
    assert str(step_dir) in str(err.value) and "delete that folder" in str(err.value)
    shutil.rmtree(agent)
    agent = copy_of(trained, tmp_path)
    victim = sorted(n for n in names if n.startswith("state/"))[-1]
    (agent / "checkpoints" / "20" / victim).unlink()
    with pytest.raises(CheckpointError, match=f"file {victim} of checkpoint step 20 is missing"):
        load_agent(agent / "checkpoints")
    (agent / "checkpoints" / "20" / FILES_MANIFEST).write_text("{not json")
    with pytest.raises(CheckpointError, match=f"{FILES_MANIFEST} cannot be read"):
        load_agent(agent / "checkpoints")
    assert orbax_reads == []


def test_a_checkpoint_without_the_file_manifest_still_loads(trained, tmp_path):
    _, _, reference, _, _ = load_agent(trained / "checkpoints")
    _, _, params, _, _ = load_agent(copy_of(trained, tmp_path, manifest=False) / "checkpoints")
    for x, y in zip(jax.tree_util.tree_leaves(params), jax.tree_util.tree_leaves(reference)):
        np.testing.assert_array_equal(x, y)


def test_after_a_refused_restore_only_its_leftover_reads_are_quieted(trained, tmp_path, monkeypatch):
    """A refused restore leaves reads in flight that may print "Event loop is closed" and "Task
    exception was never retrieved" tracebacks after the one-line error (seen in the
    fault-injection test, before the file manifests): those, and only those, are dropped from
    then on. Only a step without a manifest gets that far with a damaged file."""
    seen = []
    monkeypatch.setattr(sys, "unraisablehook", seen.append)
    agent = copy_of(trained, tmp_path, manifest=False)
    manifest = sorted((agent / "checkpoints" / "20").rglob("manifest.ocdbt"))[0]
    manifest.write_bytes(bytes(b ^ 0xFF for b in manifest.read_bytes()[:16]) + manifest.read_bytes()[16:])
    with pytest.raises(CheckpointError, match="cannot be read"):
        load_agent(agent / "checkpoints")

    def unraisable(err):
        return types.SimpleNamespace(exc_type=type(err), exc_value=err, exc_traceback=None, err_msg=None, object=None)

    sys.unraisablehook(unraisable(RuntimeError("Event loop is closed")))
    sys.unraisablehook(unraisable(RuntimeError("another failure")))
    messages = [str(u.exc_value) for u in seen]
    assert "another failure" in messages and "Event loop is closed" not in messages
    records = []
    handler = logging.Handler()
    handler.emit = records.append
    logging.getLogger("asyncio").addHandler(handler)
    try:
        logging.getLogger("asyncio").error("Task exception was never retrieved\nfuture: <Task finished>")
        logging.getLogger("asyncio").error("another asyncio error")
    finally:
        logging.getLogger("asyncio").removeHandler(handler)
    assert [r.getMessage() for r in records] == ["another asyncio error"]


def test_checksum_mismatch_names_the_array_and_the_folder(trained, tmp_path):
    agent = copy_of(trained, tmp_path, manifest=False)  # with it, the edited file is refused first
    meta_file = agent / "checkpoints" / "20" / "meta" / "metadata"
    meta = json.loads(meta_file.read_text())
    name = sorted(meta["checksums"]["state"])[0]
    meta["checksums"]["state"][name] = "0" * 64
    meta_file.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="does not match its checksum") as err:
        load_agent(agent / "checkpoints")
    assert str(agent / "checkpoints" / "20") in str(err.value)


def test_non_finite_parameters_are_refused_naming_agent_and_seed(trained, tmp_path):
    ckpt = Checkpointer(trained / "checkpoints")
    state, stats, meta = ckpt.restore(abstract_train_state(MODEL, TRAIN, 2))
    ckpt.close()
    state = jax.tree_util.tree_map(np.array, state)  # writable copies
    leaf = jax.tree_util.tree_leaves(state["params"])[0]
    leaf[1].flat[0] = np.nan  # seed index 1: seed 4
    out = Checkpointer(tmp_path / "bad" / "checkpoints")
    out.save(20, state, stats, meta)
    out.close()
    with pytest.raises(CheckpointError, match="non-finite parameters .* for seed 4 of agent probe"):
        load_agent(tmp_path / "bad" / "checkpoints")


def test_the_evaluator_refuses_non_finite_policy_outputs(trained, encoder):
    from ltdt_jax.evaluate import ModelPolicy

    model_cfg, _, params, stats, _ = load_agent(trained / "checkpoints")
    params = jax.tree_util.tree_map(lambda x: np.full_like(x, np.nan), params)
    policy = ModelPolicy(model_cfg, params, stats)
    K, D = model_cfg.context_len, model_cfg.lang_dim
    context = {"states": np.zeros((2, 1, K, 3), np.float32), "actions": np.zeros((2, 1, K, 1), np.int32),
               "rtg": np.zeros((2, 1, K), np.float32), "lang": np.zeros((2, 1, K, D), np.float32),
               "timesteps": np.zeros((2, 1, K), np.int32), "mask": np.ones((2, 1, K), bool),
               "task": np.zeros((2, 1, D), np.float32)}
    with pytest.raises(PolicyError, match="not finite"):
        policy(context, [{}, {}])


def test_resume_is_logged_and_metrics_keep_one_row_per_step(tmp_path):
    dataset = random_dataset()
    T.train(MODEL, TRAIN, dataset, tmp_path, seeds=[0, 1], progress=False, stop_at=10)
    # A run killed after step 15's metrics were written but before its checkpoint (at 20).
    with open(tmp_path / "metrics.jsonl", "a") as f:
        for seed in (0, 1):
            f.write(json.dumps({"step": 15, "seed": seed, "loss": 9.0}) + "\n")
    said = []
    T.train(MODEL, TRAIN, dataset, tmp_path, seeds=[0, 1], progress=False, log=said.append,
            extra_meta={"agent": "probe"})
    assert said == ["resuming probe from step 10"]
    rows = [json.loads(line) for line in (tmp_path / "metrics.jsonl").read_text().splitlines()]
    assert [(r["step"], r["seed"]) for r in rows] == [(s, seed) for s in (5, 10, 15, 20) for seed in (0, 1)]
    assert all(r["loss"] != 9.0 for r in rows)
