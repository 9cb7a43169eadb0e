"""Shared fixtures. Tests never touch the network or the user's caches."""
import os
import shutil
import tempfile

# The sentence-cache folders this process made: removed when its pytest session ends.
MADE_CACHE_DIRS: list[str] = []


def fresh_cache_dir(prefix: str) -> str:
    MADE_CACHE_DIRS.append(tempfile.mkdtemp(prefix=prefix))
    return MADE_CACHE_DIRS[-1]


# Before anything imports sentence-transformers / huggingface_hub.
os.environ.setdefault("HF_HUB_OFFLINE", "1")
os.environ.setdefault("TRANSFORMERS_OFFLINE", "1")
if "LTDT_CACHE_DIR" not in os.environ:
    os.environ["LTDT_CACHE_DIR"] = fresh_cache_dir("ltdt-test-cache-")
WORKER = os.environ.get("PYTEST_XDIST_WORKER")
CACHE_NAME = os.path.basename(os.environ["LTDT_CACHE_DIR"])
if WORKER and CACHE_NAME.startswith("ltdt-test-cache-") and not CACHE_NAME.startswith(f"ltdt-test-cache-{WORKER}-"):
    # Each pytest-xdist worker gets its own sentence cache: two processes that embed the same
    # sentence in different batches get embeddings that differ in the last bits, and the tests
    # compare a sentence's embedding with the cached one exactly. A process a test starts that
    # imports this file keeps its worker's cache (it would leave a new one behind).
    os.environ["LTDT_CACHE_DIR"] = fresh_cache_dir(f"ltdt-test-cache-{WORKER}-")
# XLA compilations are shared between the tests' processes (the SIGKILL test starts several).
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", os.path.join(tempfile.gettempdir(), "ltdt-test-xla-cache"))
# Tests check behaviour, not speed: without XLA's backend optimisation a fresh machine compiles the
# suite's programs in about half the time (tests/test_train.py with an empty cache, one core:
# 169 s -> 76 s). The test processes started by tests inherit it.
if "xla_backend_optimization_level" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                               " --xla_backend_optimization_level=0 --xla_llvm_disable_expensive_passes=true").strip()

from pathlib import Path

import numpy as np
import pytest

from ltdt_jax.data import Dataset, vector_state_stats


def random_dataset(num_traj=12, max_len=9, state_shape=(3,), action_heads=(4,), lang_dim=8,
                   num_sentences=5, seed=0) -> Dataset:
    """A small, valid dataset of random content (for format and training-mechanics tests)."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(2, max_len + 1, num_traj)
    lengths[0] = max_len
    valid = np.arange(max_len)[None] < lengths[:, None]
    states = rng.normal(size=(num_traj, max_len, *state_shape)).astype(np.float32) * valid.reshape(valid.shape + (1,) * len(state_shape))
    actions = np.stack([rng.integers(0, n, (num_traj, max_len)) for n in action_heads], -1).astype(np.int32)
    actions[~valid] = 0
    rewards = np.where(valid, rng.random((num_traj, max_len)), 0).astype(np.float32)
    mean, std = vector_state_stats(states, valid)
    return Dataset(
        states=states, actions=actions, rewards=rewards, valid=valid,
        task_ids=rng.integers(0, 2, num_traj).astype(np.int32),
        task_table=rng.normal(size=(2, lang_dim)).astype(np.float32),
        lang_ids=np.where(valid, rng.integers(0, num_sentences, (num_traj, max_len)), 0).astype(np.int32),
        lang_table=rng.normal(size=(num_sentences, lang_dim)).astype(np.float32),
        state_mean=mean, state_std=std,
        sentences=[f"sentence {i}" for i in range(num_sentences)], tasks=["task a", "task b"],
        meta={"env": "synthetic", "language_setting": "none", "embedding_model": "random"},
    )


@pytest.fixture
def dataset():
    return random_dataset()


@pytest.fixture(scope="session")
def encoder():
    from ltdt_jax.embedding import SentenceEncoder

    return SentenceEncoder()


@pytest.fixture(scope="session")
def toy_agent(tmp_path_factory, encoder) -> Path:
    """A tiny pool-H+F agent (two seeds) on the toy environment, in a run's agent-directory layout
    (trained once per test run: the teaching tests share it)."""
    from envs.registry import get_spec
    from ltdt_jax.config import make_configs
    from ltdt_jax.generate import build_dataset, collect
    from ltdt_jax.train import train

    spec = get_spec("toy")
    trajectories = collect("toy", "rq1", range(150), progress=False)
    dataset = build_dataset(trajectories, "toy", "pool_hf", encoder, extra_meta={"task_set": "rq1"})
    model_cfg, train_cfg = make_configs(
        "tiny", state_shape=spec.state_shape, action_heads=spec.action_heads, lang_dim=encoder.dim,
        max_timestep=spec.max_episode_steps + 1, model_overrides=dict(embed_dim=32, dropout=0.0),
        train_overrides=dict(num_steps=100, steps_per_call=100, return_scale=spec.return_scale,
                             target_return=spec.target_return))
    agent = tmp_path_factory.mktemp("teach") / "agents" / "toy-pool_hf"
    train(model_cfg, train_cfg, dataset, agent, seeds=(0, 1), extra_meta={"agent": "toy-pool_hf"}, progress=False)
    return agent


def small_alfworld_kwargs(count: int = 1) -> dict:
    """gym.make keyword arguments for the ``count`` smallest pick-and-place training games (skips
    the test where ALFWorld or its games are missing)."""
    pytest.importorskip("textworld")
    pytest.importorskip("alfworld")
    from envs.alfworld import data

    try:
        root = data.find_data_root()
    except data.NoGamesError as err:
        pytest.skip(str(err))
    games = sorted(data.discover_games(root, "train", ["pick_and_place_simple"]),
                   key=lambda g: (g.path.stat().st_size, g.name))[:count]
    return {"games": [g.path for g in games], "data_root": root, "expert_length": "off"}


def pytest_unconfigure(config):
    """A test run leaves none of its sentence caches behind in the temporary folder."""
    for path in MADE_CACHE_DIRS:
        shutil.rmtree(path, ignore_errors=True)
