"""Minari round trip: a generated dataset exported with ``python -m ltdt_jax.minari_io export ...
--minari NAME`` is a real Minari dataset (read back with ``minari.load_dataset``) whose
observations carry the state, the task and the step's feedback text; read back into our format
(the text embedded again through the sentence cache) it is the same data, and it trains to the
same agent. Minari datasets live in a temporary MINARI_DATASETS_PATH; nothing is downloaded."""
from pathlib import Path

import numpy as np
import pytest

minari = pytest.importorskip("minari")

from conftest import random_dataset  # noqa: E402
from ltdt_jax import data as D  # noqa: E402
from ltdt_jax import minari_export, minari_import, minari_io  # noqa: E402
from ltdt_jax.config import ModelConfig, TrainConfig  # noqa: E402
from ltdt_jax.generate import collect, write_language_datasets  # noqa: E402

NAME = "ltdt/toy-pool_hf-v0"


@pytest.fixture(autouse=True)
def minari_root(tmp_path, monkeypatch):
    root = tmp_path / "minari"
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(root))
    return root


@pytest.fixture(scope="module")
def toy_dataset(tmp_path_factory, encoder):
    trajectories = collect("toy", "rq1", range(12), progress=False)
    out = tmp_path_factory.mktemp("toy-data")
    return write_language_datasets(trajectories, "toy", ["pool_hf"], out, encoder,
                                   extra_meta={"task_set": "rq1"})["pool_hf"]


def same_data(a: D.Dataset, b: D.Dataset) -> None:
    for field in ("states", "actions", "rewards", "valid"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field), err_msg=field)
    v = a.valid
    # Sentence tables may be laid out differently; every step's embedding must be the same.
    np.testing.assert_array_equal(a.lang_table[a.lang_ids][v], b.lang_table[b.lang_ids][v])
    np.testing.assert_array_equal(a.task_table[a.task_ids], b.task_table[b.task_ids])
    assert [a.sentences[i] for i in a.lang_ids[v]] == [b.sentences[i] for i in b.lang_ids[v]]
    silence = [d.lang_table[int(d.meta["silence_id"])] for d in (a, b)]
    np.testing.assert_array_equal(*silence)
    np.testing.assert_allclose(a.state_mean, b.state_mean)
    np.testing.assert_allclose(a.state_std, b.state_std)


def test_export_is_a_minari_dataset_with_text_in_its_observations(toy_dataset, minari_root, capsys):
    minari_io.main(["export", str(toy_dataset), "--minari", NAME])
    assert "12 episodes" in capsys.readouterr().out
    files = list((minari_root / NAME).rglob("*.hdf5"))
    assert files and all(f.stat().st_size > 0 for f in files)

    original = D.load_dataset(toy_dataset)
    loaded = minari.load_dataset(NAME)
    assert loaded.total_episodes == 12 and loaded.total_steps == int(original.valid.sum())
    assert set(loaded.observation_space.spaces) == {"state", "task", "feedback"}
    assert loaded.env_spec.id == "ltdt/Toy-v0"
    for i, episode in enumerate(loaded.iterate_episodes()):
        L = int(original.lengths[i])
        obs = episode.observations
        assert len(episode) == L and len(obs["state"]) == L + 1  # Minari keeps the final observation
        np.testing.assert_array_equal(obs["state"][:L], original.states[i, :L])
        np.testing.assert_array_equal(episode.actions, original.actions[i, :L, 0])
        np.testing.assert_array_equal(episode.rewards, original.rewards[i, :L])
        assert list(obs["feedback"][:L]) == [original.sentences[j] for j in original.lang_ids[i, :L]]
        assert set(obs["task"]) == {original.tasks[original.task_ids[i]]}
        assert episode.terminations[-1] == (original.rewards[i, L - 1] != 0) != episode.truncations[-1]
        assert loaded.observation_space.contains({k: v[0] for k, v in obs.items()})
    assert minari_import.minari_meta(loaded)["language_setting"] == "pool_hf"
    with pytest.raises(SystemExit) as exit:  # and the first one is kept
        minari_io.main(["export", str(toy_dataset), "--minari", NAME])
    assert exit.value.code == 2 and "already exists" in capsys.readouterr().err
    assert minari.load_dataset(NAME).total_episodes == 12


@pytest.mark.slow  # end to end: an agent trained on each side of the round trip (CI's slow step)
def test_round_trip_gives_the_same_data_and_the_same_agent(toy_dataset, encoder, tmp_path):
    from ltdt_jax.train import train

    minari_export.to_minari(toy_dataset, NAME)
    original = D.load_dataset(toy_dataset)
    back = minari_import.from_minari(NAME, encoder)
    same_data(original, back)
    assert back.meta["source"] == {"minari": NAME, "episodes": 12, "of": 12}
    assert back.meta["trajectory_seeds"] == original.meta["trajectory_seeds"]
    first = minari_import.from_minari(NAME, encoder, num=5)
    assert first.num_trajectories == 5 and first.meta["trajectory_seeds"] == list(range(5))

    model = ModelConfig(state_shape=(2,), action_heads=(4,), lang_dim=encoder.dim, embed_dim=16, n_layers=1,
                        n_heads=1, context_len=3, max_timestep=16, dropout=0.1)
    steps = TrainConfig(batch_size=8, learning_rate=3e-3, warmup_steps=2, num_steps=4, steps_per_call=4,
                        checkpoint_every=4)
    a = train(model, steps, original, tmp_path / "a", seeds=(0,), progress=False, tensorboard=False)
    b = train(model, steps, back, tmp_path / "b", seeds=(0,), progress=False, tensorboard=False)
    np.testing.assert_array_equal(a.final_loss, b.final_loss)


def test_text_observations_travel_too(encoder, tmp_path):
    """ALFWorld-shaped data: the text observation of each step is a field of its own."""
    pytest.importorskip("textworld")
    from envs.alfworld import ACTION_HEADS, data

    try:
        data.find_data_root()
    except data.NoGamesError as err:
        pytest.skip(str(err))
    ds = random_dataset(num_traj=4, max_len=5, state_shape=(3,), action_heads=ACTION_HEADS, lang_dim=encoder.dim)
    rows = len(ds.sentences)
    texts = ["You are in the middle of a room.", "You arrive at countertop 1.", "Nothing happens."]
    ds.lang_table = np.concatenate([ds.lang_table, encoder.encode(texts)])
    ds.sentences = ds.sentences + texts
    ds.obs_text_ids = np.where(ds.valid, rows + np.arange(ds.max_length)[None] % 3, 0).astype(np.int32)
    ds.meta = {"env": "alfworld", "task_set": "rq1", "language_setting": "pool_hf", "combine": "join",
               "generator": {"env_kwargs": {"split": "train"}}}
    path = D.write_dataset(ds, tmp_path / "alfworld")
    loaded = minari_export.to_minari(path, "ltdt/alfworld-test-v0", infos=False, reference_episodes=0)  # random data
    assert "observation_text" in loaded.observation_space.spaces
    back = minari_import.from_minari("ltdt/alfworld-test-v0", encoder)
    v = ds.valid
    assert [back.sentences[i] for i in back.obs_text_ids[v]] == [ds.sentences[i] for i in ds.obs_text_ids[v]]
    np.testing.assert_array_equal(back.lang_table[back.obs_text_ids][v], ds.lang_table[ds.obs_text_ids][v])
    np.testing.assert_array_equal(back.actions, ds.actions)


def test_mean_combined_dataset_is_refused(tmp_path):
    ds = random_dataset()
    ds.meta = {"env": "toy", "task_set": "rq1", "language_setting": "pool_hf", "combine": "mean"}
    path = D.write_dataset(ds, tmp_path / "mean")
    with pytest.raises(D.DatasetError, match="combine"):
        minari_export.to_minari(path, "ltdt/mean-v0")


def test_from_minari_flag_refuses_bad_names_before_any_work(toy_dataset, tmp_path, capsys):
    from experiments import rq1

    minari_export.to_minari(toy_dataset, NAME)
    base = ["--env", "toy", "--run-dir", str(tmp_path / "run"), "--no-progress"]
    for argv, message in (
        (["--from-minari", "ltdt/nothing-v0"], "not found"),
        (["--env", "messenger", "--from-minari", NAME], "another environment"),
    ):
        with pytest.raises(SystemExit):
            rq1.main([*base, *argv])
        assert message in capsys.readouterr().err
    with pytest.raises(SystemExit):  # the default settings ask for languages the dataset does not hold
        rq1.main([*base, "--from-minari", NAME, "--train-steps", "1"])
    assert "no dataset holds task set 'rq1' in language 'none'" in capsys.readouterr().err
    with pytest.raises(SystemExit):  # data exported without silence does not stand in for silenced data
        rq1.main([*base, "--from-minari", NAME, "--settings", "pool_hf", "--train-silence", "0.5", "--train-steps", "1"])
    assert "with train silence 0.5" in capsys.readouterr().err


@pytest.mark.slow
def test_experiment_trains_from_a_minari_dataset(toy_dataset, encoder, tmp_path):
    import json

    from experiments import rq1

    minari_export.to_minari(toy_dataset, NAME)
    run_dir = tmp_path / "run"
    rq1.run(["--env", "toy", "--run-dir", str(run_dir), "--no-progress", "--from-minari", NAME, "--settings",
             "pool_hf", "--train-steps", "20", "--eval-episodes", "2", "--seeds", "0"])
    (used,) = (run_dir / "data").glob("minari-*/pool_hf")
    same_data(D.load_dataset(toy_dataset), D.load_dataset(used))
    assert [r["setting"] for r in json.loads((run_dir / "results.json").read_text())["rows"]] == ["pool_hf"]


def test_the_old_export_command_runs_the_new_one(toy_dataset, minari_root):
    """``python -m ltdt_jax.data export ... --minari NAME`` still exports (through ltdt_jax.minari_io)."""
    import os
    import subprocess
    import sys

    done = subprocess.run([sys.executable, "-m", "ltdt_jax.data", "export", str(toy_dataset), "--minari", NAME,
                           "--no-infos", "--reference-episodes", "0"], capture_output=True, text=True, timeout=300,
                          env={**os.environ, "MINARI_DATASETS_PATH": str(minari_root)})
    assert done.returncode == 0, done.stderr[-2000:]
    assert "wrote Minari dataset ltdt/toy-pool_hf-v0: 12 episodes" in done.stdout


def test_export_metadata_a_minari_user_reads(toy_dataset, minari_root, tmp_path):
    """Author, email and code permalink (from flags, else git), the evaluation environment,
    reference scores (random and expert), each step's info, a namespace description, and no
    path of the exporting machine."""
    import json

    from minari.namespace import get_namespace_metadata

    minari_export.to_minari(toy_dataset, NAME, author="Ada", author_email="ada@example.org")
    loaded = minari.load_dataset(NAME)
    meta = loaded.storage.metadata
    assert meta["author"] == {"Ada"} and meta["author_email"] == {"ada@example.org"}
    assert meta["code_permalink"] and minari_export.git_code_permalink() == meta["code_permalink"]
    assert meta["ref_min_score"] < meta["ref_max_score"] == 1.0  # the toy expert always reaches the goal
    assert meta["num_episodes_average_score"] == minari_export.REFERENCE_EPISODES
    np.testing.assert_allclose(minari.get_normalized_score(loaded, np.array([meta["ref_max_score"]])), [1.0])
    assert "description" in get_namespace_metadata("ltdt")
    stored = json.dumps({k: str(v) for k, v in meta.items()})
    for path in (str(toy_dataset), str(tmp_path), str(minari_root), str(Path.home()), "/work/", "/root/"):
        assert path not in stored, path
    pool = minari_import.minari_meta(loaded)["pool"]
    assert pool["name"] == "pool.json" and len(pool["sha256"]) == 64

    original = D.load_dataset(toy_dataset)
    env = loaded.recover_environment()
    for i, episode in enumerate(loaded.iterate_episodes()):
        infos, L = episode.infos, len(episode)
        assert len(infos["expert_action"]) == L + 1 and not infos["hindsight"][0]
        assert infos["expert_action_valid"][:L].all()
        np.testing.assert_array_equal(infos["executed_action"][1:], episode.actions)
        assert infos["expert_length"][0] == original.meta["expert_lengths"][i]
        # The infos are those of the environment Minari recovers, replayed from the episode's seed.
        _, info = env.reset(seed=int(original.meta["trajectory_seeds"][i]))
        assert info["expert_action"] == infos["expert_action"][0] and info["foresight"] == infos["foresight"][0].decode()


def test_metaworld_evaluation_environment_has_the_disturbances():
    pytest.importorskip("metaworld")
    from envs.metaworld import SPEC
    from experiments.presets import EVAL_ENV_KWARGS

    meta = {"env": "metaworld", "task_set": "rq1"}
    assert SPEC.eval_task_set("rq1") != "rq1"
    assert minari_export._eval_env_spec(meta).kwargs["disturbances"] is True
    assert not minari_export._env_spec_and_spaces(meta)[0].kwargs.get("disturbances")
    assert minari_export.EVAL_ENV_KWARGS == EVAL_ENV_KWARGS  # the evaluation's own (ALFWorld: held-out games)
    alfworld = {"env": "alfworld", "task_set": "rq1", "generator": {"env_kwargs": {"split": "train"}}}
    assert minari_export._env_kwargs(alfworld, evaluation=True)["split"] == "eval"
    assert minari_export._env_kwargs(alfworld)["split"] == "train"


def _flip_state_bytes(minari_root, episode=0):
    """Flip 8 bytes of an episode's state data in the hdf5 file itself (not through h5py)."""
    import h5py

    (path,) = (minari_root / NAME).rglob("main_data.hdf5")
    with h5py.File(path, "r") as f:
        info = f[f"episode_{episode}/observations/state"].id.get_chunk_info(0)
    with open(path, "r+b") as f:
        f.seek(info.byte_offset)
        data = bytearray(f.read(8))
        f.seek(info.byte_offset)
        f.write(bytes(b ^ 0xFF for b in data))
    return path


def test_damaged_minari_bytes_are_refused_naming_the_dataset_and_the_fix(toy_dataset, minari_root, encoder, capsys,
                                                                          tmp_path):
    from experiments import rq1

    minari_export.to_minari(toy_dataset, NAME, infos=False, reference_episodes=0)
    path = _flip_state_bytes(minari_root)
    with pytest.raises(D.DatasetError) as err:
        minari_import.from_minari(NAME, encoder)
    message = str(err.value)
    assert NAME in message and str(path) in message and "episode 0 does not match the checksum" in message
    assert "python -m ltdt_jax.minari_io export DATASET_DIR --minari ltdt/toy-pool_hf-v0 --overwrite" in message
    with pytest.raises(SystemExit) as exit:  # the experiment stops in one line, before training
        rq1.main(["--env", "toy", "--run-dir", str(tmp_path / "run"), "--no-progress", "--from-minari", NAME,
                  "--settings", "pool_hf", "--train-steps", "2", "--eval-episodes", "1", "--seeds", "0"])
    lines = capsys.readouterr().err.strip().split("\n")
    assert exit.value.code == 1 and lines[-1].startswith("error: Minari dataset ltdt/toy-pool_hf-v0")
    assert not (tmp_path / "run" / "results.json").exists()


def test_damaged_minari_structure_is_refused_in_one_line(toy_dataset, minari_root, capsys, tmp_path):
    from experiments import rq1

    minari_export.to_minari(toy_dataset, NAME, infos=False, reference_episodes=0)
    (path,) = (minari_root / NAME).rglob("main_data.hdf5")
    with open(path, "r+b") as f:  # the superblock: the file no longer opens
        f.write(b"\0" * 64)
    with pytest.raises(SystemExit) as exit:
        rq1.main(["--env", "toy", "--run-dir", str(tmp_path / "run"), "--no-progress", "--from-minari", NAME,
                  "--settings", "pool_hf"])
    lines = capsys.readouterr().err.strip().split("\n")  # progress lines, then the error in one line
    assert exit.value.code == 1 and "Traceback" not in "".join(lines)
    assert lines[-1].startswith(f"error: Minari dataset {NAME}") and [l[:6] for l in lines].count("error:") == 1
    assert "damaged" in lines[-1] and "--overwrite" in lines[-1]


def test_a_foreign_dataset_without_checksums_is_checked_for_finite_values(toy_dataset, minari_root, encoder):
    import json

    import h5py

    minari_export.to_minari(toy_dataset, NAME, infos=False, reference_episodes=0)
    meta_file = next((minari_root / NAME).rglob("metadata.json"))
    meta = json.loads(meta_file.read_text())
    del meta[minari_export.CHECKSUM_KEY], meta[minari_export.META_KEY]  # as a dataset made elsewhere would be
    meta_file.write_text(json.dumps(meta))
    assert minari_import.from_minari(NAME, encoder).num_trajectories == 12  # undamaged: read as before
    (path,) = (minari_root / NAME).rglob("main_data.hdf5")
    with h5py.File(path, "r+") as f:
        f["episode_3/rewards"][1] = np.nan
    with pytest.raises(D.DatasetError, match="episode 3 holds non-finite rewards.*fix or replace the dataset"):
        minari_import.from_minari(NAME, encoder)
    with h5py.File(path, "r+") as f:
        f["episode_3/rewards"][1] = 0.0
        f["episode_5/actions"][0] = 7
    with pytest.raises(D.DatasetError, match="episode 5 holds actions outside the action space"):
        minari_import.from_minari(NAME, encoder)


def test_from_minari_runs_in_a_directory_of_its_own(tmp_path, monkeypatch):
    import argparse

    from experiments.run_directory import run_dir_for

    monkeypatch.chdir(tmp_path)
    args = argparse.Namespace(run_dir=None, env="toy", preset="smoke", from_minari=[NAME], coordinator=None)
    assert run_dir_for(args, "rq1") == Path("runs/rq1-toy-smoke-minari-ltdt_toy-pool_hf-v0")
    args.from_minari = None
    assert run_dir_for(args, "rq1") == Path("runs/rq1-toy-smoke")
